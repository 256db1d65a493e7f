"""Pose-graph optimisation benchmarks (ms per keyframe at several graph sizes, pose-update bytes).

Returns numbers and prints nothing; ``fslam bench`` formats them, and
``benchmarks/results/optimize/`` records :func:`bench_online`.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fslam.msgs import PoseUpdate, codec_for
from fslam.optimize.pose_graph import PoseGraph, PoseGraphConfig
from fslam.optimize.synthetic import synthetic_pose_graph
from fslam.optimize.updates import ChangedKeyframes

__all__ = ["OnlineOptimizeBench", "PoseGraphBench", "bench_online", "bench_pose_graph"]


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


@dataclass(frozen=True)
class OnlineOptimizeBench:
    """The optimize stage's work on a synthetic run (see :func:`bench_online`).

    Attributes:
        solver: The solver.
        full_updates: Every update held all keyframes (the v1 behaviour) instead of the changed ones.
        n_keyframes: Keyframes in the final graph.
        n_loops: Loop factors (one update each).
        ms_per_keyframe: Total wall time of ``optimize()`` plus the update selection, / ``n_keyframes``.
        cpu_ms_per_keyframe: The same in process CPU time (less sensitive to a shared machine).
        ms_max: The slowest single keyframe (wall).
        cpu_ms_max: The slowest single keyframe in process CPU time.
        ms_loop_median: Median wall time of a keyframe that added a loop.
        ms_per_keyframe_by_quarter: ``ms_per_keyframe`` over each quarter of the run (flat = scales).
        cpu_ms_per_keyframe_by_quarter: ``cpu_ms_per_keyframe`` over each quarter of the run.
        update_bytes_per_keyframe: Encoded ``PoseUpdate`` bytes over the run / ``n_keyframes``.
        update_bytes_per_keyframe_by_quarter: The same over each quarter of the run.
        keyframes_per_update_mean: Mean keyframes held by an update.
        ate_m: Position RMSE of the final solution against the truth.
    """

    solver: str
    full_updates: bool
    n_keyframes: int
    n_loops: int
    ms_per_keyframe: float
    cpu_ms_per_keyframe: float
    ms_max: float
    cpu_ms_max: float
    ms_loop_median: float
    ms_per_keyframe_by_quarter: tuple[float, ...]
    cpu_ms_per_keyframe_by_quarter: tuple[float, ...]
    update_bytes_per_keyframe: float
    update_bytes_per_keyframe_by_quarter: tuple[float, ...]
    keyframes_per_update_mean: float
    ate_m: float


def bench_online(
    sizes: Sequence[int] = (2000, 10000),
    *,
    loop_every: int = 20,
    config: PoseGraphConfig | None = None,
    full_updates: bool = False,
    seed: int = 0,
) -> tuple[OnlineOptimizeBench, ...]:
    """Drive the pose graph as the optimize stage does: a keyframe with its odometry every step, a
    verified loop about every ``loop_every`` keyframes, ``optimize()`` after every keyframe, and a
    ``/optimize/poses`` update (encoded, to count its bytes) after every loop.

    The trajectory and noise are :func:`bench_pose_graph`'s (lawn-mower lanes of 100 keyframes,
    odometry 0.005 rad / 0.02 m per 0.1 m step, loops to the previous lane).
    """
    cfg = config if config is not None else PoseGraphConfig()
    codec = codec_for(PoseUpdate)
    out = []
    for n in sizes:
        case = synthetic_pose_graph(n, loops_per_100=100.0 / loop_every, seed=seed)
        loops_at: dict[int, list[tuple[int, int, np.ndarray]]] = {}
        for a, b, T_ab in case.loops:
            loops_at.setdefault(b, []).append((a, b, T_ab))
        graph = PoseGraph(cfg)
        logged = ChangedKeyframes()
        ms = np.zeros(n)
        cpu_ms = np.zeros(n)
        nbytes = np.zeros(n)
        held: list[int] = []
        loop_ms: list[float] = []
        res = None
        for k in range(n):
            guess = np.eye(4) if k == 0 else graph.pose_estimate(k - 1) @ case.odometry[k - 1]
            graph.add_keyframe(k, guess)
            if k > 0:
                graph.add_odometry(k - 1, k, case.odometry[k - 1])
            for a, b, T_ab in loops_at.get(k, []):
                graph.add_loop(a, b, T_ab)
            t0, c0 = time.perf_counter(), time.process_time()
            res = graph.optimize()
            rows = None
            if k in loops_at:
                rows = logged.select(res.kf_ids, res.T_world_kf, res.scale)
                if full_updates:
                    rows = np.arange(len(res.kf_ids))
            ms[k] = (time.perf_counter() - t0) * 1e3
            cpu_ms[k] = (time.process_time() - c0) * 1e3
            if rows is not None:
                loop_ms.append(float(ms[k]))
                upd = PoseUpdate(
                    k, k, k + 1, tuple(int(res.kf_ids[i]) for i in rows), res.T_world_kf[rows], res.scale[rows],
                    len(res.loops), np.zeros((len(res.loops), 2), dtype=np.int64),
                    np.array([lp.weight for lp in res.loops]), res.iterations, res.error_before,
                    res.error_after, len(res.kf_ids),
                )  # fmt: skip
                nbytes[k] = len(codec.encode(upd))
                held.append(len(rows))
        assert res is not None
        truth = np.stack(case.T_world_kf)
        quarters = np.array_split(np.arange(n), 4)
        out.append(
            OnlineOptimizeBench(
                solver=cfg.solver.value,
                full_updates=full_updates,
                n_keyframes=n,
                n_loops=len(case.loops),
                ms_per_keyframe=float(ms.sum() / n),
                cpu_ms_per_keyframe=float(cpu_ms.sum() / n),
                ms_max=float(ms.max()),
                cpu_ms_max=float(cpu_ms.max()),
                ms_loop_median=float(np.median(loop_ms)) if loop_ms else 0.0,
                ms_per_keyframe_by_quarter=tuple(float(ms[q].mean()) for q in quarters),
                cpu_ms_per_keyframe_by_quarter=tuple(float(cpu_ms[q].mean()) for q in quarters),
                update_bytes_per_keyframe=float(nbytes.sum() / n),
                update_bytes_per_keyframe_by_quarter=tuple(float(nbytes[q].mean()) for q in quarters),
                keyframes_per_update_mean=float(np.mean(held)) if held else 0.0,
                ate_m=_rmse(res.T_world_kf, truth),
            )
        )
    return tuple(out)
