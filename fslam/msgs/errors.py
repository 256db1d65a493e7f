"""Errors of the message layer."""

from __future__ import annotations

from fslam.errors import FslamError

__all__ = ["MessageError"]


class MessageError(FslamError):
    """A message cannot be encoded or decoded (names the type and field)."""
