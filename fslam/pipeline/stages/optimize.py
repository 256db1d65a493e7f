"""The optimize stage: a gtsam pose graph over keyframes with odometry and verified loop factors.

When a verified loop joins the graph it re-optimises and writes ``/optimize/poses`` with the frame the
result applies at (``apply_at_frame``); the runner delivers it to the track stage (and later the
mapper) at that frame, live and in replay alike. By default an update holds only the keyframes that
changed (:mod:`fslam.optimize.updates`), and the factors' noise comes from the backbone: the
tracker's information for odometry, the verification's for loops (``docs/optimize.md``).
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from fslam.config import check_range, setting
from fslam.msgs import (
    CandidateStream,
    LoopGateDecision,
    LoopGateSet,
    PoseUpdate,
    TrackingResult,
    TrackStatus,
    VerificationResult,
)
from fslam.optimize.loop_gate import LoopGateLimits, gate_loop, path_between_m
from fslam.optimize.pose_graph import PoseGraph, PoseGraphConfig
from fslam.optimize.updates import ChangedKeyframes
from fslam.pipeline.stage import Stage, StageContext, StageEnv, StageSpec

__all__ = ["OPTIMIZE", "CovarianceSource", "OptimizeConfig", "OptimizeStage", "PoseUpdateMode"]


class CovarianceSource(enum.StrEnum):
    """Where factor noise comes from: the backbone's own uncertainty, or the configured sigmas."""

    BACKBONE = "backbone"
    CONFIG = "config"


class PoseUpdateMode(enum.StrEnum):
    """What a ``/optimize/poses`` update holds: the changed keyframes, or all of them (before v2)."""

    CHANGED = "changed"
    ALL = "all"


@dataclass(frozen=True)
class OptimizeConfig(PoseGraphConfig):
    """The keyframe pose graph, its loop consistency gate, and when its results apply."""

    covariance: CovarianceSource = setting(
        CovarianceSource.BACKBONE,
        "Factor noise: backbone (tracker / verification information, sigmas where a log has none) or config.",
    )
    pose_updates: PoseUpdateMode = setting(
        PoseUpdateMode.CHANGED, "What /optimize/poses holds: changed keyframes, or all (the v1 behaviour)."
    )
    loop_gate: bool = setting(
        True,
        "fslam's safeguard (not in the paper): refuse verified loops inconsistent with the current "
        "estimate beyond the drift budget.",
    )
    gate_trans_m: float = setting(0.15, "Gate: translation discrepancy allowed at zero path length (metres).")
    gate_trans_per_m: float = setting(0.05, "Gate: extra translation discrepancy allowed per metre of path.")
    gate_rot_rad: float = setting(0.15, "Gate: rotation discrepancy allowed at zero path length (radians).")
    gate_rot_per_m: float = setting(
        0.02, "Gate: extra rotation discrepancy allowed per metre of path (rad/m)."
    )
    apply_delay_frames: int = setting(
        1, "Frames after the optimisation at which its poses apply (1 = the next frame, as a sequential run)."
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        check_range("optimize.apply_delay_frames", self.apply_delay_frames, lo=1)
        for name in ("gate_trans_m", "gate_trans_per_m", "gate_rot_rad", "gate_rot_per_m"):
            check_range(f"optimize.{name}", getattr(self, name), lo=0.0)


class OptimizeStage(Stage):
    """Keeps the pose graph and re-optimises it when loops arrive."""

    def __init__(self, cfg: OptimizeConfig, env: StageEnv) -> None:
        self.cfg = cfg
        self.graph = PoseGraph(cfg)
        self.loop_pairs: list[tuple[int, int]] = []
        self.path_m: dict[int, float] = {}
        self.logged = ChangedKeyframes()

    def _gate(
        self, kf_a: int, kf_b: int, T_a_b: np.ndarray, streams: tuple[CandidateStream, ...]
    ) -> LoopGateDecision:
        c = self.cfg
        limits = LoopGateLimits(
            c.loop_gate, c.gate_trans_m, c.gate_trans_per_m, c.gate_rot_rad, c.gate_rot_per_m
        )
        v = gate_loop(
            self.graph.pose_estimate(kf_a),
            self.graph.pose_estimate(kf_b),
            T_a_b,
            path_between_m(self.path_m, kf_a, kf_b),
            limits,
        )
        return LoopGateDecision(
            kf_a, kf_b, v.added, v.reason, v.trans_discrepancy_m, v.rot_discrepancy_rad, v.path_m, streams
        )

    def _info(self, information: np.ndarray | None) -> np.ndarray | None:
        """The backbone's information matrix, unless the config asks for the fixed sigmas."""
        if self.cfg.covariance is CovarianceSource.CONFIG:
            return None
        return information

    def step(self, ctx: StageContext) -> Mapping[str, Any]:
        track: TrackingResult = ctx.inputs["/track/result"]
        if track.is_keyframe:
            self.graph.add_keyframe(track.new_kf_id, track.T_world_cam)
            if track.status is not TrackStatus.INIT and track.kf_id != track.new_kf_id:
                self.graph.add_odometry(
                    track.kf_id,
                    track.new_kf_id,
                    track.T_kf_cam,
                    information=self._info(track.odom_information),
                )
                step = float(np.linalg.norm(track.T_kf_cam[:3, 3]))
                self.path_m[track.new_kf_id] = self.path_m.get(track.kf_id, 0.0) + step
            else:
                self.path_m[track.new_kf_id] = 0.0
        ver: VerificationResult | None = ctx.inputs.get("/loop/verification")
        decisions = []
        if ver is not None:
            for v in ver.results:
                if v.accepted:
                    d = self._gate(v.kf_query, v.kf_match, v.T_query_match, v.streams)
                    decisions.append(d)
                    if d.added:
                        self.graph.add_loop(
                            v.kf_query, v.kf_match, v.T_query_match, information=self._info(v.information)
                        )
                        self.loop_pairs.append((v.kf_query, v.kf_match))
        out: dict[str, Any] = {}
        if decisions:
            out["/optimize/loops"] = LoopGateSet(ctx.frame, ctx.stamp_ns, tuple(decisions))
        if not any(d.added for d in decisions):
            return out
        res = self.graph.optimize()
        pairs = np.array(self.loop_pairs, dtype=np.int64).reshape(-1, 2)
        weights = np.array([lp.weight for lp in res.loops], dtype=np.float64)
        rows = self.logged.select(res.kf_ids, res.T_world_kf, res.scale)
        if self.cfg.pose_updates is PoseUpdateMode.ALL:
            rows = np.arange(len(res.kf_ids))
        upd = PoseUpdate(
            ctx.frame,
            ctx.stamp_ns,
            ctx.frame + self.cfg.apply_delay_frames,
            tuple(int(res.kf_ids[i]) for i in rows),
            np.asarray(res.T_world_kf[rows], dtype=np.float64),
            np.asarray(res.scale[rows], dtype=np.float64),
            len(res.loops),
            pairs,
            weights,
            int(res.iterations),
            float(res.error_before),
            float(res.error_after),
            len(res.kf_ids),
        )
        out["/optimize/poses"] = upd
        return out


OPTIMIZE = StageSpec(
    name="optimize",
    config_type=OptimizeConfig,
    outputs={"/optimize/poses": PoseUpdate, "/optimize/loops": LoopGateSet},
    factory=OptimizeStage,
    inputs=("/track/result", "/loop/verification"),
    doc="Keyframe pose graph (gtsam) with odometry and loop factors; robust kernels, GNC, Sim(3).",
)
