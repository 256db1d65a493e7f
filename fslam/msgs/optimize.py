"""Optimize-stage messages: optimised keyframe poses and the frame they apply at."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fslam.msgs.base import Value, message
from fslam.msgs.loop import CandidateStream

__all__ = ["LoopGateDecision", "LoopGateSet", "PoseUpdate"]


@message(version=2)
@dataclass(frozen=True, eq=False)
class PoseUpdate(Value):
    """Optimised keyframe poses, applied at a recorded frame.

    Live, the optimiser may finish while later frames arrive; ``apply_at_frame`` records when its
    result took effect, and replay applies it at the same frame.

    Since v2 an update holds only the keyframes that *changed* (``docs/optimize.md``): those added to
    the graph since the previous update, and those whose optimised pose differs in any bit from the
    pose the last update holding them carried. Every other keyframe keeps that earlier pose, so "the
    latest update that holds the keyframe" rebuilds the optimiser's full solution exactly. v1 updates
    held every keyframe (the same rule reads both).

    Attributes:
        apply_at_frame: First frame whose stages see these poses.
        kf_ids: Keyframe ids, one per pose (ascending).
        T_world_kf: K×4×4 float64 optimised keyframe poses.
        scale: K float64 Sim3 scales (1 for SE3 backbones).
        n_loop_factors: Loop factors in the graph.
        loop_pairs: L×2 int64 keyframe pairs (a, b) of the loop factors, in the order they were added.
        loop_weights: L float64 final weights of the loop factors (GNC weight or robust-kernel weight).
        iterations: Optimiser iterations.
        error_before: Graph error before optimisation.
        error_after: Graph error after optimisation.
        n_graph_keyframes: Keyframes in the pose graph at this update (v2; 0 in v1 logs, whose
            updates held all of them).
    """

    frame: int
    stamp_ns: int
    apply_at_frame: int
    kf_ids: tuple[int, ...]
    T_world_kf: np.ndarray
    scale: np.ndarray
    n_loop_factors: int
    loop_pairs: np.ndarray
    loop_weights: np.ndarray
    iterations: int
    error_before: float
    error_after: float
    n_graph_keyframes: int = 0


@dataclass(frozen=True, eq=False)
class LoopGateDecision(Value):
    """Whether a verified loop entered the pose graph.

    Attributes:
        kf_query: Query keyframe.
        kf_match: Candidate keyframe.
        added: The loop factor was added.
        reason: ``added``, or why the consistency gate refused it.
        trans_discrepancy_m: Translation between the measured and the currently estimated relative pose.
        rot_discrepancy_rad: Rotation between them.
        path_m: Odometry path length between the two keyframes (the drift budget scales with it).
        streams: The streams that proposed the loop (``Verification.streams``; v2, empty in v1 logs).
    """

    kf_query: int
    kf_match: int
    added: bool
    reason: str
    trans_discrepancy_m: float
    rot_discrepancy_rad: float
    path_m: float
    streams: tuple[CandidateStream, ...] = ()


@message(version=2)
@dataclass(frozen=True, eq=False)
class LoopGateSet(Value):
    """The gate decisions on the verified loops of a keyframe (on ``/optimize/loops``; v2: ``streams``)."""

    frame: int
    stamp_ns: int
    decisions: tuple[LoopGateDecision, ...]
