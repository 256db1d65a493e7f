"""Pose-graph optimisation benchmark (ms per keyframe at several graph sizes).

Returns numbers and prints nothing; ``fslam bench`` formats them.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fslam.optimize.pose_graph import PoseGraph, PoseGraphConfig
from fslam.optimize.synthetic import synthetic_pose_graph

__all__ = ["PoseGraphBench", "bench_pose_graph"]


@dataclass(frozen=True)
class PoseGraphBench:
    """Pose-graph optimisation cost at one graph size (see :func:`bench_pose_graph`).

    Attributes:
        n_keyframes: Keyframes in the final graph.
        n_loops: Loop factors added over the run.
        ms_per_keyframe: Total optimiser time of an online run (``optimize()`` after every keyframe:
            a chain extension is closed form, a loop triggers a warm-started batch LM), divided by
            ``n_keyframes``.
        ms_loop_median: Median time of the loop-triggered optimisations of the online run (warm start).
        ms_loop_max: The slowest loop-triggered optimisation of the online run.
        ms_batch_cold: One batch LM of the final graph from the odometry chain (the cold worst case).
        iterations_cold: LM iterations of the cold batch run.
        ate_before_m: Position RMSE of the odometry chain against the truth.
        ate_after_m: Position RMSE after the cold batch optimisation.
    """

    n_keyframes: int
    n_loops: int
    ms_per_keyframe: float
    ms_loop_median: float
    ms_loop_max: float
    ms_batch_cold: float
    iterations_cold: int
    ate_before_m: float
    ate_after_m: float


def _rmse(T: np.ndarray, truth: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((T[:, :3, 3] - truth[:, :3, 3]) ** 2, axis=1))))


def bench_pose_graph(
    sizes: Sequence[int] = (100, 1000, 5000),
    *,
    loops_per_100: float = 2.0,
    config: PoseGraphConfig | None = None,
    seed: int = 0,
) -> tuple[PoseGraphBench, ...]:
    """Time the SE(3) pose graph on synthetic lawn-mower trajectories with drifting odometry.

    Odometry noise is 0.005 rad / 0.02 m per step; ``loops_per_100`` revisit loops per 100 keyframes
    (0.002 rad / 0.01 m noise) arrive when their later keyframe is added.
    """
    cfg = config if config is not None else PoseGraphConfig()
    out = []
    for n in sizes:
        case = synthetic_pose_graph(n, loops_per_100=loops_per_100, seed=seed)
        loops_at: dict[int, list[tuple[int, int, np.ndarray]]] = {}
        for a, b, T_ab in case.loops:
            loops_at.setdefault(b, []).append((a, b, T_ab))
        graph = PoseGraph(cfg)
        total = 0.0
        loop_times: list[float] = []
        for k in range(n):
            guess = np.eye(4) if k == 0 else graph.pose_estimate(k - 1) @ case.odometry[k - 1]
            graph.add_keyframe(k, guess)
            if k > 0:
                graph.add_odometry(k - 1, k, case.odometry[k - 1])
            for a, b, T_ab in loops_at.get(k, []):
                graph.add_loop(a, b, T_ab)
            t0 = time.perf_counter()
            graph.optimize()
            dt = (time.perf_counter() - t0) * 1e3
            total += dt
            if k in loops_at:
                loop_times.append(dt)
        chain = [np.eye(4)]
        for T in case.odometry:
            chain.append(chain[-1] @ T)
        cold = PoseGraph(cfg)
        for k in range(n):
            cold.add_keyframe(k, chain[k])
            if k > 0:
                cold.add_odometry(k - 1, k, case.odometry[k - 1])
        for a, b, T_ab in case.loops:
            cold.add_loop(a, b, T_ab)
        t0 = time.perf_counter()
        res_cold = cold.optimize()
        ms_cold = (time.perf_counter() - t0) * 1e3
        truth = np.stack(case.T_world_kf)
        out.append(
            PoseGraphBench(
                n_keyframes=n,
                n_loops=len(case.loops),
                ms_per_keyframe=total / n,
                ms_loop_median=float(np.median(loop_times)) if loop_times else 0.0,
                ms_loop_max=max(loop_times, default=0.0),
                ms_batch_cold=ms_cold,
                iterations_cold=res_cold.iterations,
                ate_before_m=_rmse(np.stack(chain), truth),
                ate_after_m=_rmse(res_cold.T_world_kf, truth),
            )
        )
    return tuple(out)
