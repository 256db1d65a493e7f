"""Errors of the evaluation package."""

from __future__ import annotations

from fslam.errors import FslamError

__all__ = ["EvalError"]


class EvalError(FslamError):
    """Evaluation cannot run: bad inputs, a missing encoder or vocabulary (names the file, key or node)."""
