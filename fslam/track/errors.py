"""Errors of the tracking backbones."""

from __future__ import annotations

from fslam.errors import FslamError

__all__ = ["TrackError"]


class TrackError(FslamError):
    """A tracker input is malformed (image size, dtype, intrinsics) or a config value is invalid."""
