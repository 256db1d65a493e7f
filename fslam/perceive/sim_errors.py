"""Errors of the simulated perception (tagger and segmenter)."""

from __future__ import annotations

from fslam.errors import FslamError

__all__ = ["SimPerceptionError"]


class SimPerceptionError(FslamError):
    """The simulated perception got inconsistent inputs (mask sizes, node ids); the message names them."""
