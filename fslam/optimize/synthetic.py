"""Synthetic keyframe pose graphs with known truth (for tests and benchmarks)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fslam.geom.se3 import exp_se3, inv_T, make_T

__all__ = ["SyntheticPoseGraph", "synthetic_pose_graph"]


@dataclass(frozen=True, eq=False)
class SyntheticPoseGraph:
    """Truth and noisy measurements of a keyframe trajectory.

    Attributes:
        T_world_kf: N truth poses (4×4).
        odometry: N-1 noisy relative poses ``T_k_k+1``.
        loops: ``(a, b, T_a_b)`` noisy loop measurements between revisits (``a < b``).
    """

    T_world_kf: list[np.ndarray]
    odometry: list[np.ndarray]
    loops: list[tuple[int, int, np.ndarray]]


def _noise(rng: np.random.Generator, rot: float, trans: float) -> np.ndarray:
    return exp_se3(np.concatenate([rng.normal(0, rot, 3), rng.normal(0, trans, 3)]))


def synthetic_pose_graph(
    n: int,
    *,
    loops_per_100: float = 2.0,
    odom_sigma_rot_rad: float = 0.005,
    odom_sigma_trans_m: float = 0.02,
    loop_sigma_rot_rad: float = 0.002,
    loop_sigma_trans_m: float = 0.01,
    seed: int = 0,
) -> SyntheticPoseGraph:
    """A lawn-mower path of ``n`` keyframes (lanes 1 m apart, 0.1 m steps) with revisit loops.

    Loops connect a keyframe to the keyframe of the previous lane at the same position (true
    revisits), spread evenly over the sequence.
    """
    rng = np.random.default_rng(seed)
    lane_len = max(10, min(100, n // 4))
    truth = []
    for k in range(n):
        lane, pos = divmod(k, lane_len)
        x = pos * 0.1 if lane % 2 == 0 else (lane_len - 1 - pos) * 0.1
        yaw = 0.0 if lane % 2 == 0 else np.pi
        R = exp_se3(np.array([0.0, yaw, 0.0, 0.0, 0.0, 0.0]))[:3, :3]
        truth.append(make_T(R, np.array([x, 0.0, lane * 1.0])))
    odom = [
        inv_T(truth[k]) @ truth[k + 1] @ _noise(rng, odom_sigma_rot_rad, odom_sigma_trans_m)
        for k in range(n - 1)
    ]
    n_loops = round(loops_per_100 * n / 100.0)
    loops: list[tuple[int, int, np.ndarray]] = []
    candidates = [k for k in range(lane_len, n)]
    if n_loops > 0 and candidates:
        picks = np.linspace(0, len(candidates) - 1, n_loops).round().astype(int)
        for i in sorted(set(picks.tolist())):
            b = candidates[i]
            lane, pos = divmod(b, lane_len)
            a = (lane - 1) * lane_len + (lane_len - 1 - pos)
            T_ab = inv_T(truth[a]) @ truth[b] @ _noise(rng, loop_sigma_rot_rad, loop_sigma_trans_m)
            loops.append((a, b, T_ab))
    return SyntheticPoseGraph(truth, odom, loops)
