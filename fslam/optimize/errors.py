"""Errors of the back-end optimiser."""

from __future__ import annotations

from fslam.errors import FslamError

__all__ = ["OptimizeError"]


class OptimizeError(FslamError):
    """A pose-graph input is invalid (unknown or duplicate keyframe, non-finite measurement, bad sigma)."""
