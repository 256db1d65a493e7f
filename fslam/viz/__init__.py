"""Rerun timelines of one or two logs (written as .rrd): the graph and every decision.

Modules: :mod:`~fslam.viz.rerun_view` (the orchestrator), :mod:`~fslam.viz.trajectories` (display
alignment, keyframe poses), :mod:`~fslam.viz.graph` (node boxes, edges, graph view),
:mod:`~fslam.viz.decisions` (association tables, posteriors, events), :mod:`~fslam.viz.loops` (loop
panel, pose corrections), :mod:`~fslam.viz.images` (camera, masks), :mod:`~fslam.viz.columns`
(columnar logging), :mod:`~fslam.viz.blueprint` (layout), :mod:`~fslam.viz.launch` (viewers) and
:mod:`~fslam.viz.screenshot` (optional headless screenshots).
"""

from __future__ import annotations

from fslam.viz.rerun_view import RunView, ViewResult, write_rrd

__all__ = ["RunView", "ViewResult", "write_rrd"]
