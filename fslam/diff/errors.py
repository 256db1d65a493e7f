"""Errors of the run diff."""

from __future__ import annotations

from fslam.errors import FslamError

__all__ = ["DiffError"]


class DiffError(FslamError):
    """Two runs cannot be compared as asked (names the log, the frame or the option)."""
