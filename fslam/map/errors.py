"""Errors of the functional mapper."""

from __future__ import annotations

from fslam.errors import FslamError

__all__ = ["MapError"]


class MapError(FslamError):
    """A mapper input is invalid (names the frame and the channel)."""
