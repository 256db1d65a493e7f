"""``fslam ate GT EST`` on hand-made TUM files: alignment modes, a known offset, both associations, bad lines."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from fslam.geom.quat import quat_xyzw_from_R
from tests.conftest import CliResult


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    a = axis / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _write_tum(path: Path, stamps_s: list[float], positions: np.ndarray, rotations: list[np.ndarray]) -> Path:
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for t, p, R in zip(stamps_s, positions, rotations, strict=True):
        q = quat_xyzw_from_R(R)
        lines.append(" ".join([f"{t:.6f}", *(repr(float(v)) for v in (*p, *q))]))
    path.write_text("\n".join(lines) + "\n")
    return path


def _gt(n: int = 30) -> tuple[list[float], np.ndarray, list[np.ndarray]]:
    rng = np.random.default_rng(7)
    stamps = [0.1 * i for i in range(n)]
    pos = np.cumsum(rng.normal(0.0, 0.2, (n, 3)), axis=0)
    rots = [_rot(rng.normal(size=3), float(rng.uniform(0, np.pi))) for _ in range(n)]
    return stamps, pos, rots


def _ate(cli: Callable[..., CliResult], gt: Path, est: Path, *args: str) -> dict:
    r = cli("ate", gt, est, "--json", *args)
    assert r.exit_code == 0, r.stderr
    return json.loads(r.stdout)


def test_known_similarity_gives_zero_under_matching_alignment(
    tmp_path: Path, cli: Callable[..., CliResult]
) -> None:
    """A rigid copy is ATE 0 under se3 and sim3; a scaled copy is 0 under sim3 only; none is > 0."""
    stamps, pos, rots = _gt()
    gt = _write_tum(tmp_path / "gt.txt", stamps, pos, rots)
    R = _rot(np.array([1.0, 2.0, 0.5]), 0.7)
    t = np.array([3.0, -1.0, 2.0])
    # est = S⁻¹ · gt, so aligning est to gt recovers S = (s, R, t)
    for s, name in ((1.0, "rigid"), (0.4, "similar")):
        est_pos = ((pos - t) @ R) / s
        est = _write_tum(tmp_path / f"{name}.txt", stamps, est_pos, [R.T @ Q for Q in rots])
        sim3 = _ate(cli, gt, est, "--align", "sim3")
        assert sim3["rmse_m"] < 1e-9 and sim3["n_pairs"] == len(stamps)
        assert abs(sim3["scale"] - s) < 1e-9
        assert _ate(cli, gt, est, "--align", "none")["rmse_m"] > 0.1
        se3 = _ate(cli, gt, est, "--align", "se3")["rmse_m"]
        assert (se3 < 1e-9) if s == 1.0 else (se3 > 0.1)


def test_known_offset_gives_known_rmse(tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    """Unaligned, a constant 3-4-0 cm offset is an RMSE (and every statistic) of exactly 0.05 m."""
    stamps, pos, rots = _gt()
    gt = _write_tum(tmp_path / "gt.txt", stamps, pos, rots)
    est = _write_tum(tmp_path / "est.txt", stamps, pos + np.array([0.03, 0.04, 0.0]), rots)
    r = _ate(cli, gt, est, "--align", "none")
    for key in ("rmse_m", "mean_m", "median_m", "max_m", "min_m"):
        assert abs(r[key] - 0.05) < 1e-9, key
    assert abs(r["rmse_mm"] - 50.0) < 1e-6 and r["std_m"] < 1e-9
    text = cli("ate", gt, est, "--align", "none")
    assert text.exit_code == 0 and "0.050000" in text.stdout


def test_associations_differ_as_documented(tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    """Two estimates 4 ms apart near one GT stamp: nearest pairs both with it, one_to_one only the closer.

    GT stamps 0, 1, 2, 3, 4, 10, 11 s; estimate stamps 0, 0.004, 1, 2, 3, 4 s (the estimate is the
    shorter trajectory, so it drives evo's matching). ``one_to_one``: GT 0 s goes to the estimate at 0 s,
    the one at 0.004 s finds no free GT stamp within 0.01 s → 5 pairs. ``nearest``: the 0.004 s estimate
    also takes GT 0 s → 6 pairs, one of them 0.1 m off.
    """
    gt_stamps = [0.0, 1.0, 2.0, 3.0, 4.0, 10.0, 11.0]
    gt_pos = np.array([[float(i), 0.0, 0.0] for i in range(len(gt_stamps))])
    eye = [np.eye(3)] * len(gt_stamps)
    gt = _write_tum(tmp_path / "gt.txt", gt_stamps, gt_pos, eye)
    est_stamps = [0.0, 0.004, 1.0, 2.0, 3.0, 4.0]
    est_pos = np.array([[0.0, 0, 0], [0.1, 0, 0], [1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0], [4.0, 0, 0]])
    est = _write_tum(tmp_path / "est.txt", est_stamps, est_pos, [np.eye(3)] * 6)
    one = _ate(cli, gt, est, "--align", "none", "--association", "one_to_one")
    near = _ate(cli, gt, est, "--align", "none", "--association", "nearest")
    assert one["n_pairs"] == 5 and one["rmse_m"] == 0.0
    # nearest: the 0.004 s estimate (x = 0.1) also pairs with GT 0 (x = 0): one error of 0.1 m in 6 pairs
    assert near["n_pairs"] == 6 and near["association"] == "nearest"
    assert abs(near["rmse_m"] - np.sqrt(0.01 / 6)) < 1e-12 and abs(near["max_m"] - 0.1) < 1e-12
    # the tolerance is inclusive and applies to both
    tight = _ate(cli, gt, est, "--align", "none", "--association", "nearest", "--t-max-diff", "0.003")
    assert tight["n_pairs"] == 5


def test_nearest_driven_by_shorter_trajectory() -> None:
    """When the estimate is longer, evo's matching runs over the GT stamps (each GT stamp used once)."""
    from fslam.eval.ate import associate_nearest

    gt = np.array([0, 1_000_000_000], dtype=np.int64)
    est = np.array([0, 4_000_000, 1_000_000_000, 5_000_000_000], dtype=np.int64)
    ie, ig = associate_nearest(est, gt, max_diff_s=0.01)
    assert ie.tolist() == [0, 2] and ig.tolist() == [0, 1]
    # equal lengths: the estimate drives it, so one GT stamp may be taken twice
    ie, ig = associate_nearest(est[:2], np.array([0, 9_000_000_000]), max_diff_s=0.01)
    assert ie.tolist() == [0, 1] and ig.tolist() == [0, 0]
    # a tie goes to the earlier (lower-index) stamp, as numpy's argmin in evo
    ie, ig = associate_nearest(np.array([5_000_000]), np.array([10_000_000, 0]), max_diff_s=0.01)
    assert ig.tolist() == [0]


def test_malformed_line_names_file_and_line(tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    """A line with 7 values is exit 1 with file:line in the message; a bad option value is a usage error."""
    stamps, pos, rots = _gt(5)
    gt = _write_tum(tmp_path / "gt.txt", stamps, pos, rots)
    bad = tmp_path / "bad.txt"
    lines = gt.read_text().splitlines()
    lines[3] = " ".join(lines[3].split()[:7])
    bad.write_text("\n".join(lines) + "\n")
    r = cli("ate", gt, bad)
    assert r.exit_code == 1 and f"{bad}:4" in r.stderr and "expected 8 values" in r.stderr
    nan = tmp_path / "nan.txt"
    nan.write_text("0.0 nan 0 0 0 0 0 1\n")
    r = cli("ate", nan, gt)
    assert r.exit_code == 1 and f"{nan}:1" in r.stderr
    assert cli("ate", gt, gt, "--align", "affine").exit_code == 2
    assert cli("ate", gt, gt, "--association", "greedy").exit_code == 2
