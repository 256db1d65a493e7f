"""Errors of the inspection package."""

from __future__ import annotations

from fslam.errors import FslamError

__all__ = ["InspectError"]


class InspectError(FslamError):
    """An inspection cannot answer: unknown node or keyframe, missing channel (names the id and the log)."""
