"""Errors of the synthetic world."""

from __future__ import annotations

from fslam.errors import FslamError

__all__ = ["SyntheticError"]


class SyntheticError(FslamError):
    """A synthetic scene, its serialised form or an exported annotation set is invalid (names the culprit)."""
