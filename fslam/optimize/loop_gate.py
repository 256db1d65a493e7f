"""The loop consistency gate: refuse a verified loop that disagrees with the current estimate.

A verified loop measures keyframe ``b`` in the frame of keyframe ``a`` (``T_a_b``). The gate compares it
with the relative pose the pose graph currently estimates and refuses the loop when the discrepancy is
larger than the drift odometry could have accumulated: a budget that starts at a fixed tolerance and grows
linearly with the odometry path length between the two keyframes. A wrong loop that passed geometric
verification (a repeated cabinet front) typically asks for a correction far beyond that budget.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from fslam.geom.se3 import inv_T, rotation_angle_rad

__all__ = ["LoopGateLimits", "LoopGateVerdict", "gate_loop", "path_between_m"]


@dataclass(frozen=True)
class LoopGateLimits:
    """The drift budget of the gate.

    Attributes:
        enabled: False: every loop passes (the discrepancy is still measured and reported).
        trans_m: Translation discrepancy allowed at zero path length (metres).
        trans_per_m: Extra translation discrepancy allowed per metre of path.
        rot_rad: Rotation discrepancy allowed at zero path length (radians).
        rot_per_m: Extra rotation discrepancy allowed per metre of path (rad/m).
    """

    enabled: bool
    trans_m: float
    trans_per_m: float
    rot_rad: float
    rot_per_m: float


@dataclass(frozen=True)
class LoopGateVerdict:
    """What the gate decided for one loop.

    Attributes:
        added: The loop may enter the graph.
        reason: ``added``, or which limit it broke (``translation 0.42 m > 0.17 m``).
        trans_discrepancy_m: Translation between the measured and the estimated relative pose.
        rot_discrepancy_rad: Rotation between them.
        path_m: The path length the budget was computed for.
    """

    added: bool
    reason: str
    trans_discrepancy_m: float
    rot_discrepancy_rad: float
    path_m: float


def path_between_m(path_m_by_kf: Mapping[int, float], kf_a: int, kf_b: int) -> float:
    """Odometry path length between two keyframes from their cumulative path lengths (0 when unknown)."""
    return abs(path_m_by_kf.get(kf_a, 0.0) - path_m_by_kf.get(kf_b, 0.0))


def gate_loop(
    T_world_a: np.ndarray, T_world_b: np.ndarray, T_a_b: np.ndarray, path_m: float, limits: LoopGateLimits
) -> LoopGateVerdict:
    """Gate one verified loop against the current estimate.

    Args:
        T_world_a: Current estimate of keyframe ``a`` (camera to world, 4×4).
        T_world_b: Current estimate of keyframe ``b``.
        T_a_b: The loop's measured pose of ``b`` in ``a``.
        path_m: Odometry path length between the two keyframes (:func:`path_between_m`).
        limits: The drift budget.
    """
    est_a_b = inv_T(T_world_a) @ T_world_b
    E = inv_T(est_a_b) @ T_a_b
    dt = float(np.linalg.norm(E[:3, 3]))
    dr = rotation_angle_rad(E[:3, :3])
    max_t = limits.trans_m + limits.trans_per_m * path_m
    max_r = limits.rot_rad + limits.rot_per_m * path_m
    if limits.enabled and dt > max_t:
        return LoopGateVerdict(False, f"translation {dt:.2f} m > {max_t:.2f} m", dt, dr, path_m)
    if limits.enabled and dr > max_r:
        return LoopGateVerdict(False, f"rotation {dr:.3f} rad > {max_r:.3f} rad", dt, dr, path_m)
    return LoopGateVerdict(True, "added", dt, dr, path_m)
