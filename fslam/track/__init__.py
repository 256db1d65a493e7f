"""Geometric backbones: the CPU RGB-D tracker and the ground-truth backbone with drift."""

from __future__ import annotations

from fslam.track.errors import TrackError
from fslam.track.rgbd import (
    RelocCandidateSource,
    RelocEvent,
    RgbdTracker,
    RgbdTrackerConfig,
    TrackResult,
    extract_features,
    rgbd_pointmap,
)

__all__ = [
    "RelocCandidateSource",
    "RelocEvent",
    "RgbdTracker",
    "RgbdTrackerConfig",
    "TrackError",
    "TrackResult",
    "extract_features",
    "rgbd_pointmap",
]
