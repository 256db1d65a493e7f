"""The keyframe pose graph: loops, robust kernels and GNC against a wrong loop, Sim(3), errors."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from fslam.config import ConfigError
from fslam.geom import Sim3, exp_se3, make_T
from fslam.optimize import OptimizeError, PoseGraph, PoseGraphConfig, PoseGraphResult, RobustKernel, Solver
from fslam.optimize.bench import bench_pose_graph
from fslam.optimize.synthetic import SyntheticPoseGraph, synthetic_pose_graph


def _rmse(T: np.ndarray, case: SyntheticPoseGraph) -> float:
    truth = np.stack(case.T_world_kf)[:, :3, 3]
    return float(np.sqrt(np.mean(np.sum((T[:, :3, 3] - truth) ** 2, axis=1))))


def _graph(case: SyntheticPoseGraph, config: PoseGraphConfig | None = None, loops: bool = True) -> PoseGraph:
    g = PoseGraph(config)
    T = case.T_world_kf[0]
    for k in range(len(case.T_world_kf)):
        if k:
            T = T @ case.odometry[k - 1]
        g.add_keyframe(k, T)
        if k:
            g.add_odometry(k - 1, k, case.odometry[k - 1])
    if loops:
        for a, b, T_ab in case.loops:
            g.add_loop(a, b, T_ab)
    return g


@pytest.fixture(scope="module")
def case() -> SyntheticPoseGraph:
    """300 keyframes on a lawn-mower path with drifting odometry and 9 true loops."""
    return synthetic_pose_graph(300, loops_per_100=3.0, seed=1)


def _wrong_loop(case: SyntheticPoseGraph) -> tuple[int, int, np.ndarray]:
    # Claims keyframe 250 sits 0.2 m in front of keyframe 20, with a 90° twist: far from the truth.
    return (
        20,
        250,
        make_T(exp_se3(np.array([0.0, np.pi / 2, 0.0, 0, 0, 0]))[:3, :3], np.array([0.0, 0.0, 0.2])),
    )


def test_loops_reduce_the_trajectory_error(case: SyntheticPoseGraph) -> None:
    """Odometry alone drifts; the true loops bring the error down by more than half."""
    odo = _graph(case, loops=False).optimize()
    full = _graph(case).optimize()
    assert odo.iterations == 0 or odo.error_after <= odo.error_before
    assert _rmse(full.T_world_kf, case) < 0.5 * _rmse(odo.T_world_kf, case)
    assert full.error_after < full.error_before
    assert len(full.loops) == len(case.loops) and all(lp.accepted for lp in full.loops)
    np.testing.assert_allclose(full.T_world_kf[0], case.T_world_kf[0], atol=1e-3)


@pytest.mark.parametrize(
    ("solver", "kernel", "kernel_k", "max_weight"),
    [
        (Solver.GNC_TLS, RobustKernel.NONE, 1.0, 1e-6),
        (Solver.LM, RobustKernel.CAUCHY, 2.0, 0.01),
        (Solver.LM, RobustKernel.HUBER, 1.345, 0.05),
    ],
)
def test_wrong_loop_is_rejected_or_down_weighted(
    case: SyntheticPoseGraph, solver: Solver, kernel: RobustKernel, kernel_k: float, max_weight: float
) -> None:
    """An injected wrong loop gets a (near) zero weight and barely moves the trajectory, unlike plain LM."""
    clean = _rmse(_graph(case).optimize().T_world_kf, case)
    plain = _graph(case, PoseGraphConfig(loop_kernel=RobustKernel.NONE))
    plain.add_loop(*_wrong_loop(case))
    plain_rmse = _rmse(plain.optimize().T_world_kf, case)
    g = _graph(case, PoseGraphConfig(solver=solver, loop_kernel=kernel, kernel_k=kernel_k))
    idx = g.add_loop(*_wrong_loop(case))
    res = g.optimize()
    rmse = _rmse(res.T_world_kf, case)
    wrong = res.loops[idx]
    assert (wrong.kf_a, wrong.kf_b) == (20, 250)
    assert wrong.weight < max_weight and not wrong.accepted
    assert all(lp.weight > 0.5 for lp in res.loops if lp.loop_index != idx)
    assert plain_rmse > 3.0 * clean
    # GNC removes the wrong loop entirely; a kernel leaves a small pull.
    assert rmse < clean + (0.005 if solver is Solver.GNC_TLS else 0.05), (clean, rmse, plain_rmse)


def test_chain_extension_is_exact_and_skips_the_solver(case: SyntheticPoseGraph) -> None:
    """New keyframes hung on one odometry factor are composed in closed form, equal to a full solve."""
    g = _graph(case)
    g.optimize()
    n = len(case.T_world_kf)
    steps = [exp_se3(np.array([0.0, 0.01 * k, 0.0, 0.1, 0.0, 0.0])) for k in range(3)]
    T = g.pose_estimate(n - 1)
    for k, step in enumerate(steps):
        T = T @ step
        g.add_keyframe(n + k, T)
        g.add_odometry(n + k - 1, n + k, step)
    fast = g.optimize()
    assert fast.iterations == 0 and fast.kf_ids[-3:] == (n, n + 1, n + 2)
    ref = _graph(case)
    for k, step in enumerate(steps):
        ref.add_keyframe(n + k, np.eye(4))
        ref.add_odometry(n + k - 1, n + k, step)
    full = ref.optimize()
    np.testing.assert_allclose(fast.T_world_kf, full.T_world_kf, atol=2e-4)


def test_isam2_matches_the_batch_solution(case: SyntheticPoseGraph) -> None:
    """Incremental ISAM2, fed keyframe by keyframe, ends at the batch LM solution and down-weights a wrong loop."""
    batch = _graph(case).optimize()
    g = PoseGraph(PoseGraphConfig(solver=Solver.ISAM2))
    loops_at = {b: (a, b, T) for a, b, T in case.loops}
    T = case.T_world_kf[0]
    for k in range(len(case.T_world_kf)):
        if k:
            T = g.pose_estimate(k - 1) @ case.odometry[k - 1]
        g.add_keyframe(k, T)
        if k:
            g.add_odometry(k - 1, k, case.odometry[k - 1])
        if k in loops_at:
            g.add_loop(*loops_at[k])
        res = g.optimize()
    assert _rmse(res.T_world_kf, case) == pytest.approx(_rmse(batch.T_world_kf, case), abs=0.01)
    np.testing.assert_allclose(res.T_world_kf[:, :3, 3], batch.T_world_kf[:, :3, 3], atol=0.05)
    idx = g.add_loop(*_wrong_loop(case))
    res = g.optimize()
    assert res.loops[idx].weight < 0.05 and not res.loops[idx].accepted


def _ring(n: int, radius_m: float) -> list[np.ndarray]:
    out = []
    for k in range(n):
        a = 2 * np.pi * k / n
        R = exp_se3(np.array([0.0, -a, 0.0, 0.0, 0.0, 0.0]))[:3, :3]
        out.append(make_T(R, np.array([radius_m * np.cos(a), 0.0, radius_m * np.sin(a)])))
    return out


def test_sim3_graph_corrects_scale_drift() -> None:
    """With monocular-style scale drift (each keyframe's local scale 2 % smaller than the last), the
    Sim(3) graph closes the loop and recovers the metric ring and the scales; an SE(3) graph fed the
    same measurements (scale ignored) cannot."""
    n = 60
    truth = _ring(n, 2.0)
    scales = [0.98**k for k in range(n)]
    S = [Sim3.from_T(T, s) for T, s in zip(truth, scales, strict=True)]
    rng = np.random.default_rng(3)

    def measure(a: int, b: int, noisy: bool) -> Sim3:
        Z = S[a].inverse().compose(S[b])
        if not noisy:
            return Z
        N = exp_se3(np.concatenate([rng.normal(0, 0.002, 3), rng.normal(0, 0.005, 3)]))
        return Z.compose(Sim3.from_T(N, float(np.exp(rng.normal(0, 0.002)))))

    odo = [measure(k, k + 1, True) for k in range(n - 1)]
    loop = measure(n - 1, 0, False)
    errors = {}
    for similarity in (True, False):
        g = PoseGraph(PoseGraphConfig(similarity=similarity))
        g.add_keyframe(0, truth[0])
        for k, Z in enumerate(odo):
            g.add_keyframe(k + 1, np.eye(4))
            g.add_odometry(k, k + 1, Z.rigid(), scale_ab=Z.scale)
        g.add_loop(n - 1, 0, loop.rigid(), scale_ab=loop.scale)
        res = g.optimize()
        pos = res.T_world_kf[:, :3, 3]
        errors[similarity] = float(np.sqrt(np.mean(np.sum((pos - np.stack(truth)[:, :3, 3]) ** 2, axis=1))))
        if similarity:
            np.testing.assert_allclose(res.scale, scales, rtol=0.02)
            assert res.error_after < res.error_before
        else:
            np.testing.assert_array_equal(res.scale, np.ones(n))
    assert errors[True] < 0.05
    assert errors[True] < 0.2 * errors[False], errors


def test_invalid_graph_inputs_are_named() -> None:
    """Unknown, duplicate or disconnected keyframes and bad measurements raise OptimizeError."""
    g = PoseGraph()
    with pytest.raises(OptimizeError, match="no keyframes"):
        g.optimize()
    g.add_keyframe(0, np.eye(4))
    with pytest.raises(OptimizeError, match="keyframe 0 added twice"):
        g.add_keyframe(0, np.eye(4))
    with pytest.raises(OptimizeError, match="keyframe 7 is not in the graph"):
        g.add_odometry(0, 7, np.eye(4))
    g.add_keyframe(1, np.eye(4))
    bad = np.eye(4)
    bad[0, 3] = np.nan
    with pytest.raises(OptimizeError, match=r"odometry 0->1 measurement.*non-finite"):
        g.add_odometry(0, 1, bad)
    with pytest.raises(OptimizeError, match="sigmas must be 6"):
        g.add_loop(0, 1, np.eye(4), sigmas=np.ones(3))
    with pytest.raises(OptimizeError, match=r"keyframes \[1\] are not connected"):
        g.optimize()
    with pytest.raises(ConfigError, match="loop_sigma_trans_m"):
        PoseGraphConfig(loop_sigma_trans_m=0.0)


def test_bench_pose_graph_reports_per_keyframe_cost() -> None:
    """The optimisation benchmark returns per-keyframe and batch timings and the ATE improvement."""
    (b,) = bench_pose_graph((100,), loops_per_100=3.0)
    assert b.n_keyframes == 100 and b.n_loops == 3
    assert 0.0 < b.ms_per_keyframe < b.ms_batch_cold * 10
    assert b.ate_after_m < b.ate_before_m


def _online(
    case: SyntheticPoseGraph, cfg: PoseGraphConfig, check: Callable[[int, PoseGraphResult], None]
) -> PoseGraphResult:
    g = PoseGraph(cfg)
    loops_at = {b: (a, b, T) for a, b, T in case.loops}
    for k in range(len(case.T_world_kf)):
        T = case.T_world_kf[0] if k == 0 else g.pose_estimate(k - 1) @ case.odometry[k - 1]
        g.add_keyframe(k, T)
        if k:
            g.add_odometry(k - 1, k, case.odometry[k - 1])
        if k in loops_at:
            g.add_loop(*loops_at[k])
        res = g.optimize()
        check(k, res)
    return res


def test_window_solver_is_bounded_and_trades_far_corrections(case: SyntheticPoseGraph) -> None:
    """The window solver only moves keyframes inside its window: from ``window_margin_keyframes``
    before the oldest keyframe of a factor since the last solve (the loop's older end, or the odometry
    hanging on the last solve's newest keyframe); older ones keep their estimate bit for bit, and the
    first solve covers the whole graph. With a margin that spans the loops (100 keyframes) it ends
    within 2 cm RMSE / 5 cm per keyframe of the batch LM solution; a 10-keyframe margin leaves the far
    corrections out (worse, by less than 30 % here)."""
    batch = _graph(case).optimize()
    loops_at = {b: a for a, b, _ in case.loops}
    state: dict[str, Any] = {"prev": None, "last": None}

    def check(k: int, res: PoseGraphResult) -> None:
        prev, last = state["prev"], state["last"]
        if k in loops_at and last is not None:
            lo = min(loops_at[k], last) - 10
            assert res.moved and min(res.moved) >= lo
            assert np.array_equal(res.T_world_kf[:lo], prev.T_world_kf[:lo])
            assert not np.array_equal(res.T_world_kf[: len(prev.kf_ids)], prev.T_world_kf)
        if k in loops_at:
            state["last"] = k
        state["prev"] = res

    narrow = _online(case, PoseGraphConfig(solver=Solver.WINDOW, window_margin_keyframes=10), check)
    wide = _online(
        case, PoseGraphConfig(solver=Solver.WINDOW, window_margin_keyframes=100), lambda k, r: None
    )
    assert _rmse(wide.T_world_kf, case) == pytest.approx(_rmse(batch.T_world_kf, case), abs=0.02)
    np.testing.assert_allclose(wide.T_world_kf[:, :3, 3], batch.T_world_kf[:, :3, 3], atol=0.05)
    assert (
        _rmse(batch.T_world_kf, case) < _rmse(narrow.T_world_kf, case) < 1.3 * _rmse(batch.T_world_kf, case)
    )
    assert all(lp.accepted for lp in wide.loops)
