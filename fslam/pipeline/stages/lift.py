"""The lift stage: detections → node observations with 3D support and relation evidence η (paper Eq. 1).

Per perceived frame it resolves the tracked pointmap once and calls :func:`fslam.lift.lift_frame`, which
derives the gate δ and the owner priors from the frame's own ``FrameResult`` hierarchy. It reads the
sensor frame only for its depth and intrinsics, and no ground truth (no ``/gt`` topic, no attachment).
A frame without detections (perception ran on keyframes only) gets no ``/lift/observations``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from fslam.lift import LiftConfig, LiftError, lift_frame, resolve_pointmap
from fslam.msgs import (
    DetectionSet,
    Frame,
    FrameResult,
    ObservationSet,
    PointMap,
    TrackingResult,
)
from fslam.pipeline.stage import Stage, StageContext, StageEnv, StageSpec

__all__ = ["LIFT", "LiftStage"]

INPUTS = ("/sensor", "/track/result", "/track/pointmap", "/perceive/detections", "/perceive/frame_result")


class LiftStage(Stage):
    """Stateless: each frame's observations depend on that frame's inputs only."""

    def __init__(self, cfg: LiftConfig, env: StageEnv) -> None:
        self.cfg = cfg

    def step(self, ctx: StageContext) -> Mapping[str, Any]:
        detections: DetectionSet | None = ctx.inputs.get("/perceive/detections")
        if detections is None:
            return {}
        missing = [t for t in INPUTS if ctx.inputs.get(t) is None]
        if missing:
            raise LiftError(
                f"lift, frame {ctx.frame}: the frame has detections but no {', '.join(missing)} "
                "(the lift needs the sensor depth, the tracking result, the pointmap and the hierarchy)"
            )
        sensor: Frame = ctx.inputs["/sensor"]
        track: TrackingResult = ctx.inputs["/track/result"]
        pointmap: PointMap = ctx.inputs["/track/pointmap"]
        frame_result: FrameResult = ctx.inputs["/perceive/frame_result"]
        xyz, conf = resolve_pointmap(pointmap, sensor)
        obs = lift_frame(
            detections, frame_result, track, xyz, conf, sensor.camera, self.cfg.for_pointmap(pointmap.source)
        )
        return {"/lift/observations": obs}


LIFT = StageSpec(
    name="lift",
    config_type=LiftConfig,
    outputs={"/lift/observations": ObservationSet},
    inputs=INPUTS,
    factory=LiftStage,
    doc="Masks → 3D support in the camera frame; relation evidence η (Eq. 1), O-C-U chains, remote evidence.",
)
