"""Errors of the lift stage."""

from __future__ import annotations

from fslam.errors import FslamError

__all__ = ["LiftError"]


class LiftError(FslamError):
    """A lift input is missing or malformed (names the frame and, where it applies, the detection)."""
