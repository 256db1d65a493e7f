"""Errors of the log layer; every message names the file (and channel, frame or key)."""

from __future__ import annotations

from fslam.errors import FslamError

__all__ = [
    "ForeignLogError",
    "IncompleteMessageError",
    "LogError",
    "LogExistsError",
    "NotMcapError",
    "ParentLogError",
    "SchemaVersionError",
]


class LogError(FslamError):
    """A log cannot be written or read."""


class NotMcapError(LogError):
    """The file is not an MCAP file at all."""


class ForeignLogError(LogError):
    """The file is an MCAP file, but not one written by fslam (e.g. a ROS 2 bag)."""


class SchemaVersionError(LogError):
    """A channel or the log format is newer than this fslam can read."""


class LogExistsError(LogError):
    """The output path exists; fslam never overwrites a recorded log."""


class ParentLogError(LogError):
    """The parent of an overlay log is missing or has changed."""


class IncompleteMessageError(LogError):
    """Some physical parts of a multi-channel message are missing for a frame (e.g. in a truncated log)."""
