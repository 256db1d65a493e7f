"""Rerun timelines of a log (written as .rrd)."""

from __future__ import annotations

from fslam.viz.rerun_view import ViewResult, write_rrd

__all__ = ["ViewResult", "write_rrd"]
