"""Errors of the dataset sources."""

from __future__ import annotations

from fslam.errors import FslamError

__all__ = ["SourceError"]


class SourceError(FslamError):
    """A dataset folder cannot be read: missing or unreadable file, inconsistent index, bad pose."""
