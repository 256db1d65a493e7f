"""The track stage of the ground-truth backbone (exact poses or seeded random-walk drift)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from fslam.msgs import Frame, PointMap, PointMapSource, TrackingResult, TrackStatus
from fslam.pipeline.errors import PipelineError
from fslam.pipeline.stage import StageContext, StageEnv, StageSpec
from fslam.track.ground_truth import GroundTruthBackbone, GroundTruthConfig

__all__ = ["GROUND_TRUTH_TRACK", "GroundTruthTrackStage"]


class GroundTruthTrackStage:
    """Emits ``/track/result`` and ``/track/pointmap`` from the source's ground-truth poses."""

    def __init__(self, cfg: GroundTruthConfig, env: StageEnv) -> None:
        self.cfg = cfg
        self._backbone: GroundTruthBackbone | None = None

    def step(self, ctx: StageContext) -> Mapping[str, Any]:
        frame: Frame = ctx.inputs["/sensor"]
        if frame.T_world_cam_gt is None:
            raise PipelineError(
                f"track (ground truth), frame {ctx.frame}: the source has no ground-truth pose; "
                "use the rgbd backbone"
            )
        if self._backbone is None:
            self._backbone = GroundTruthBackbone(self.cfg, ctx.rng)
        s = self._backbone.step(frame.T_world_cam_gt)
        result = TrackingResult(
            ctx.frame,
            ctx.stamp_ns,
            s.kf_id,
            s.is_keyframe,
            s.T_kf_cam,
            s.T_world_cam,
            TrackStatus.INIT if ctx.frame == 0 else TrackStatus.OK,
            0,
            0,
            1.0,
            -1,
            "ground truth" if not s.is_keyframe else "ground truth; keyframe by motion",
        )
        pm = PointMap(ctx.frame, ctx.stamp_ns, PointMapSource.DEPTH, None, None, 0.1, 10.0)
        return {"/track/result": result, "/track/pointmap": pm}


GROUND_TRUTH_TRACK = StageSpec(
    name="track",
    config_type=GroundTruthConfig,
    outputs={"/track/result": TrackingResult, "/track/pointmap": PointMap},
    factory=GroundTruthTrackStage,
    inputs=("/sensor",),
    doc="Ground-truth backbone: exact poses or poses with seeded random-walk drift.",
)
