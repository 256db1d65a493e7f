"""ATE: association, Umeyama alignment (against gtsam), statistics and TUM files."""

from __future__ import annotations

from pathlib import Path

import gtsam
import numpy as np
import pytest

from fslam.eval import (
    AlignMode,
    AteConfig,
    AteError,
    Trajectory,
    associate,
    compute_ate,
    m_to_mm,
    read_tum_trajectory,
    write_tum_trajectory,
)
from fslam.geom import Sim3, exp_se3
from fslam.geom.trajectory import TrajectoryError
from tests.conftest import shared_data


def _trajectory(n: int, seed: int, t0_ns: int = 1_341_841_278_842_700_000) -> Trajectory:
    rng = np.random.default_rng(seed)
    T = [np.eye(4)]
    for _ in range(n - 1):
        T.append(T[-1] @ exp_se3(np.concatenate([rng.normal(0, 0.05, 3), rng.normal(0, 0.2, 3)])))
    stamps = t0_ns + np.arange(n, dtype=np.int64) * 33_333_333
    return Trajectory.from_poses(stamps, np.stack(T))


def _noisy_copy(gt: Trajectory, S: Sim3, noise_m: float, seed: int) -> Trajectory:
    rng = np.random.default_rng(seed)
    inv = S.inverse()
    T = np.stack([inv.apply_to_pose(P) for P in gt.T_world_cam])
    T[:, :3, 3] += rng.normal(0, noise_m, (len(T), 3))
    return Trajectory.from_poses(gt.stamp_ns, T)


@pytest.mark.parametrize("seed", range(5))
def test_sim3_ate_agrees_with_gtsam_align(seed: int) -> None:
    """The Sim(3) alignment and RMSE equal those of gtsam.Similarity3.Align to 1e-9."""
    gt = _trajectory(200, seed)
    rng = np.random.default_rng(100 + seed)
    S = Sim3.from_T(exp_se3(rng.normal(0, 1.0, 6)), scale=float(rng.uniform(0.3, 3.0)))
    est = _noisy_copy(gt, S, noise_m=0.05, seed=seed)
    res = compute_ate(est, gt)
    G, P = gt.positions_m, est.positions_m
    ref = gtsam.Similarity3.Align(list(zip(G, P, strict=True)))
    aligned = np.array([ref.transformFrom(p) for p in P])
    ref_err = np.linalg.norm(aligned - G, axis=1)
    assert res.rmse_m == pytest.approx(float(np.sqrt(np.mean(ref_err**2))), abs=1e-9)
    np.testing.assert_allclose(res.errors_m, ref_err, atol=1e-9)
    assert res.alignment.scale == pytest.approx(ref.scale(), abs=1e-9)
    np.testing.assert_allclose(res.alignment.R, ref.rotation().matrix(), atol=1e-9)


def test_known_sim3_is_recovered_exactly() -> None:
    """A noiseless estimate in another frame and scale aligns to zero error with the exact transform."""
    gt = _trajectory(50, 7)
    S = Sim3.from_T(exp_se3(np.array([0.4, -2.0, 1.0, 3.0, -1.0, 2.0])), scale=0.37)
    res = compute_ate(_noisy_copy(gt, S, 0.0, 0), gt)
    assert res.rmse_m < 1e-12 and res.max_m < 1e-12
    np.testing.assert_allclose(res.alignment.R, S.R, atol=1e-12)
    np.testing.assert_allclose(res.alignment.t, S.t, atol=1e-10)
    assert res.alignment.scale == pytest.approx(0.37, abs=1e-12)
    assert res.n_pairs == 50 and res.align is AlignMode.SIM3


def test_se3_and_no_alignment() -> None:
    """SE(3) alignment removes a rigid offset but not a scale; 'none' keeps every offset."""
    gt = _trajectory(80, 8)
    rigid = Sim3.from_T(exp_se3(np.array([0.1, 0.2, -0.3, 1.0, 2.0, 3.0])))
    est = _noisy_copy(gt, rigid, 0.0, 0)
    assert compute_ate(est, gt, AteConfig(align=AlignMode.SE3)).rmse_m < 1e-10
    assert compute_ate(est, gt, AteConfig(align=AlignMode.NONE)).rmse_m > 1.0
    scaled = _noisy_copy(gt, Sim3.from_T(np.eye(4), 2.0), 0.0, 0)
    se3 = compute_ate(scaled, gt, AteConfig(align=AlignMode.SE3))
    assert se3.rmse_m > 0.1 and se3.alignment.scale == 1.0
    assert compute_ate(scaled, gt).rmse_m < 1e-10


def test_statistics_and_units() -> None:
    """RMSE, mean, median, max, min and std are the usual statistics of the residuals; mm helper."""
    gt = _trajectory(100, 9)
    res = compute_ate(_noisy_copy(gt, Sim3.identity(), 0.01, 3), gt)
    e = res.errors_m
    assert res.rmse_m == pytest.approx(np.sqrt(np.mean(e**2)))
    assert (res.mean_m, res.median_m, res.max_m, res.min_m, res.std_m) == pytest.approx(
        (e.mean(), np.median(e), e.max(), e.min(), e.std())
    )
    assert res.rmse_mm == pytest.approx(1000.0 * res.rmse_m) and m_to_mm(0.0123) == pytest.approx(12.3)


def test_association_tolerance_offset_and_uniqueness() -> None:
    """Nearest stamps within the tolerance pair up one to one; an offset shifts the estimate."""
    gt = np.array([0, 100, 200, 300], dtype=np.int64) * 1_000_000  # 0.1 s apart
    est = np.array([5, 104, 106, 290, 450], dtype=np.int64) * 1_000_000
    ie, ig = associate(est, gt, max_diff_s=0.01)
    assert list(zip(ie.tolist(), ig.tolist(), strict=True)) == [(0, 0), (1, 1), (3, 3)]
    ie, ig = associate(est, gt, max_diff_s=0.0061)
    assert list(zip(ie.tolist(), ig.tolist(), strict=True)) == [(0, 0), (1, 1)]
    ie, ig = associate(est - 50_000_000, gt, max_diff_s=0.01, offset_s=0.05)
    assert len(ie) == 3
    assert associate(est, gt, max_diff_s=0.001)[0].size == 0


def test_no_association_and_non_finite_pose_raise() -> None:
    """No pose pair within the tolerance raises AteError; a non-finite pose, TrajectoryError."""
    gt = _trajectory(10, 10)
    late = Trajectory.from_poses(gt.stamp_ns + 5_000_000_000, gt.T_world_cam)
    with pytest.raises(AteError, match=r"no estimated pose has a ground-truth stamp within 0.01 s"):
        compute_ate(late, gt)
    bad = gt.T_world_cam.copy()
    bad[3, 0, 3] = np.inf
    with pytest.raises(TrajectoryError, match=r"pose 3 .* not finite"):
        Trajectory.from_poses(gt.stamp_ns, bad)


def test_tum_round_trip(tmp_path: Path) -> None:
    """Writing and reading a TUM file keeps stamps exactly and poses to machine precision."""
    traj = _trajectory(30, 11)
    path = tmp_path / "est.txt"
    write_tum_trajectory(path, traj, header="fslam test")
    text = path.read_text().splitlines()
    assert text[0] == "# fslam test" and text[2].startswith("1341841278.842700000 ")
    back = read_tum_trajectory(path)
    np.testing.assert_array_equal(back.stamp_ns, traj.stamp_ns)
    np.testing.assert_allclose(back.T_world_cam, traj.T_world_cam, atol=1e-12)
    assert compute_ate(back, traj).rmse_m < 1e-12


def test_tum_reader_names_bad_lines(tmp_path: Path) -> None:
    """Malformed, non-finite or non-unit lines raise TrajectoryError naming the file and line."""
    cases = {
        "cols.txt": "1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 1\n",
        "nan.txt": "# header\n1.0 0 0 0 0 0 0 1\n2.0 nan 0 0 0 0 0 1\n",
        "quat.txt": "1.0 0 0 0 0 0 0 2\n",
        "stamp.txt": "abc 0 0 0 0 0 0 1\n",
    }
    expect = {"cols.txt": r"cols.txt:2: expected 8", "nan.txt": r"nan.txt:3: pose is not finite",
              "quat.txt": r"quat.txt:1: quaternion norm", "stamp.txt": r"stamp.txt:1: timestamp 'abc'"}  # fmt: skip
    for name, content in cases.items():
        (tmp_path / name).write_text(content)
        with pytest.raises(TrajectoryError, match=expect[name]):
            read_tum_trajectory(tmp_path / name)
    with pytest.raises(TrajectoryError, match=r"missing.txt: cannot read"):
        read_tum_trajectory(tmp_path / "missing.txt")


def test_reads_the_cabinet_ground_truth() -> None:
    """The real TUM ground-truth file parses: 58 unit-quaternion poses."""
    gt = read_tum_trajectory(shared_data("tum_fr3_cabinet") / "groundtruth.txt")
    assert len(gt) == 58 and gt.stamp_ns[0] == 1_341_841_278_842_700_000
    assert compute_ate(gt, gt).rmse_m < 1e-12
