"""Errors of the loop-closure stage (retrieval and verification)."""

from __future__ import annotations

from fslam.errors import FslamError

__all__ = ["LoopError"]


class LoopError(FslamError):
    """A retrieval or verification input is invalid (descriptor shape, duplicate keyframe, bad features)."""
