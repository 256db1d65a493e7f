"""fslam: record, replay, diff and inspect online functional-scene-graph SLAM over MCAP logs."""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__"]
