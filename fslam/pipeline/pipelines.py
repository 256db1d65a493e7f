"""Pipelines without perception: the track stage alone, and the geometric SLAM backbone."""

from __future__ import annotations

from fslam.pipeline.stage import PipelineSpec
from fslam.pipeline.stages.lift import LIFT
from fslam.pipeline.stages.loop import LOOP
from fslam.pipeline.stages.map import MAP
from fslam.pipeline.stages.optimize import OPTIMIZE
from fslam.pipeline.stages.perceive import PERCEIVE
from fslam.pipeline.stages.track import TRACK

__all__ = ["DEMO", "FUNCTIONAL_SLAM", "SLAM"]

DEMO = PipelineSpec(
    name="demo",
    stages=(TRACK,),
    doc="The track stage alone (for the built-in orbit source and quick tests).",
)

SLAM = PipelineSpec(
    name="slam",
    stages=(TRACK, LOOP, OPTIMIZE),
    doc="The geometric backbone: track, visual loop candidates with verification, pose graph.",
)

FUNCTIONAL_SLAM = PipelineSpec(
    name="functional-slam",
    stages=(TRACK, PERCEIVE, LIFT, MAP, LOOP, OPTIMIZE),
    doc="Functional-SLAM: backbone, functional front end, 3D lift, online functional graph, loops, pose graph.",
)
