"""The demo pipeline: the built-in source and the ground-truth backbone with drift."""

from __future__ import annotations

from fslam.pipeline.stage import PipelineSpec
from fslam.pipeline.stages.ground_truth import GROUND_TRUTH_TRACK

__all__ = ["PIPELINE"]

PIPELINE = PipelineSpec(
    name="demo",
    stages=(GROUND_TRUTH_TRACK,),
    doc="Built-in orbit source with the ground-truth backbone (drift configurable).",
)
