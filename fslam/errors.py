"""The one exception family of fslam.

Every package defines its own subclass (``LogError``, ``ConfigError``, ...) in its ``errors`` module or
here when it is shared. Messages name the culprit: the file, channel, frame or key.
"""

from __future__ import annotations

__all__ = ["ConfigError", "FslamError"]


class FslamError(Exception):
    """Base class of every error fslam raises on purpose.

    The CLI turns these into one line on stderr and exit code 1; anything else is a bug and keeps its
    traceback.
    """


class ConfigError(FslamError):
    """A configuration, recipe or ``--set`` value is invalid (names the key)."""
