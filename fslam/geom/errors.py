"""Errors of the geometry helpers."""

from __future__ import annotations

from fslam.errors import FslamError

__all__ = ["GeomError"]


class GeomError(FslamError):
    """An input to a geometry helper is malformed (wrong shape, non-finite, not a rotation)."""
