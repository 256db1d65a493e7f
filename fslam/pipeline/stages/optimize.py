"""The optimize stage: a gtsam pose graph over keyframes with odometry and verified loop factors.

When a verified loop joins the graph it re-optimises and writes ``/optimize/poses`` with the frame the
result applies at (``apply_at_frame``); the runner delivers it to the track stage (and later the
mapper) at that frame, live and in replay alike.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from fslam.config import check_range, setting
from fslam.msgs import PoseUpdate, TrackingResult, TrackStatus, VerificationResult
from fslam.optimize.pose_graph import PoseGraph, PoseGraphConfig
from fslam.pipeline.stage import StageContext, StageEnv, StageSpec

__all__ = ["OPTIMIZE", "OptimizeConfig", "OptimizeStage"]


@dataclass(frozen=True)
class OptimizeConfig(PoseGraphConfig):
    """The keyframe pose graph, and when its results apply."""

    apply_delay_frames: int = setting(
        1, "Frames after the optimisation at which its poses apply (1 = the next frame, as a sequential run)."
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        check_range("optimize.apply_delay_frames", self.apply_delay_frames, lo=1)


class OptimizeStage:
    """Keeps the pose graph and re-optimises it when loops arrive."""

    def __init__(self, cfg: OptimizeConfig, env: StageEnv) -> None:
        self.cfg = cfg
        self.graph = PoseGraph(cfg)
        self.loop_pairs: list[tuple[int, int]] = []

    def step(self, ctx: StageContext) -> Mapping[str, Any]:
        track: TrackingResult = ctx.inputs["/track/result"]
        if track.is_keyframe:
            self.graph.add_keyframe(track.new_kf_id, track.T_world_cam)
            if track.status is not TrackStatus.INIT and track.kf_id != track.new_kf_id:
                self.graph.add_odometry(track.kf_id, track.new_kf_id, track.T_kf_cam)
        ver: VerificationResult | None = ctx.inputs.get("/loop/verification")
        added = 0
        if ver is not None:
            for v in ver.results:
                if v.accepted:
                    self.graph.add_loop(v.kf_query, v.kf_match, v.T_query_match)
                    self.loop_pairs.append((v.kf_query, v.kf_match))
                    added += 1
        if not added:
            return {}
        res = self.graph.optimize()
        pairs = np.array(self.loop_pairs, dtype=np.int64).reshape(-1, 2)
        weights = np.array([lp.weight for lp in res.loops], dtype=np.float64)
        upd = PoseUpdate(
            ctx.frame,
            ctx.stamp_ns,
            ctx.frame + self.cfg.apply_delay_frames,
            tuple(int(k) for k in res.kf_ids),
            np.asarray(res.T_world_kf, dtype=np.float64),
            np.asarray(res.scale, dtype=np.float64),
            len(res.loops),
            pairs,
            weights,
            int(res.iterations),
            float(res.error_before),
            float(res.error_after),
        )
        return {"/optimize/poses": upd}


OPTIMIZE = StageSpec(
    name="optimize",
    config_type=OptimizeConfig,
    outputs={"/optimize/poses": PoseUpdate},
    factory=OptimizeStage,
    inputs=("/track/result", "/loop/verification"),
    doc="Keyframe pose graph (gtsam) with odometry and loop factors; robust kernels, GNC, Sim(3).",
)
