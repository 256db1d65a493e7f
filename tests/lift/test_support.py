"""Mask → 3D support: confidence threshold, depth box-plot filter, DBSCAN, voxel cap."""

from __future__ import annotations

import numpy as np
import pytest

from fslam.lift import (
    DbscanParams,
    FramePoints,
    LiftConfig,
    dbscan_clean,
    depth_box_filter,
    voxel_downsample,
)
from fslam.msgs import Role
from tests.lift.helpers import H, W, det, detections, frame_result, plane, present, run


def _pts(z: list[float]) -> np.ndarray:
    return np.stack([np.zeros(len(z)), np.zeros(len(z)), np.asarray(z)], axis=1).astype(np.float32)


def test_confidence_threshold_is_strict() -> None:
    """A pixel whose confidence equals point_conf_thr is not a point; NaN points never are."""
    xyz, _ = plane()
    conf = np.zeros((H, W), np.float32)
    box = (10, 10, 13, 13)  # 16 pixels
    conf[10:12, 10:14] = np.float32(0.3)  # 8 pixels exactly at the threshold
    conf[12:14, 10:14] = np.float32(0.31)  # 8 above it
    d = detections([det(0, "drawer", Role.C, box)])
    fr = frame_result(present({"cabinet": {"drawer": ["handle"]}}))
    obs = run(d, fr, xyz, conf)
    (o,) = obs.observations
    assert o.n_points_valid == 8 and o.n_points == 8
    xyz2 = xyz.copy()
    xyz2[12, 10] = np.nan  # one of the valid ones becomes invalid: 7 < min_points
    obs = run(d, fr, xyz2, conf)
    assert not obs.observations
    assert obs.dropped[0].reason.startswith("few_points: 7 valid")
    fp = FramePoints.build(xyz2, conf, 0.3)
    assert int(fp.valid.sum()) == 7


def test_depth_filter_removes_outliers() -> None:
    """Far z outliers of a box plot are removed."""
    cfg = LiftConfig()
    keep = depth_box_filter(_pts([1.0, 1.01, 0.99, 1.02, 1.0, 0.98, 1.01, 1.0, 3.0, 0.2]), cfg)
    assert keep.tolist() == [True] * 8 + [False, False]


def test_depth_filter_keep_all_rules() -> None:
    """Fewer than 4 points: untouched; less than iqr_min_keep would remain: everything is kept."""
    cfg = LiftConfig()
    assert depth_box_filter(_pts([1.0, 1.0, 9.0]), cfg).all()
    pts = _pts([1.0] * 8 + [5.0, 6.0])
    assert depth_box_filter(pts, cfg).sum() == 8
    strict = LiftConfig(iqr_min_keep=0.9)  # 8 of 10 would remain < 90 %
    assert depth_box_filter(pts, strict).all()
    assert depth_box_filter(_pts([1.0] * 9 + [5.0]), strict).sum() == 9


def test_depth_filter_drops_when_too_few_remain() -> None:
    """9 valid points of which the filter keeps 7 < min_points: the detection is dropped."""
    xyz, conf = plane()
    box = (20, 20, 22, 22)  # 9 pixels
    xyz = xyz.copy()
    xyz[22, 21, 2], xyz[22, 22, 2] = 5.0, 6.0
    obs = run(detections([det(0, "drawer", Role.C, box)]), frame_result(present({})), xyz, conf)
    assert not obs.observations
    assert obs.dropped[0].reason.startswith("few_points_after_depth_filter: 7")


def _two_clusters() -> tuple[np.ndarray, np.ndarray, tuple[int, int, int, int]]:
    """A pointmap whose mask region holds a 20×20 patch (5 mm grid) and a small patch 0.5 m to the side."""
    xyz = np.full((H, W, 3), np.nan, np.float32)
    conf = np.ones((H, W), np.float32)
    ys, xs = np.mgrid[0:20, 0:20]
    xyz[5:25, 5:25] = np.stack([xs * 0.005, ys * 0.005, np.ones_like(xs, float)], axis=-1)
    ys, xs = np.mgrid[0:6, 0:10]
    xyz[30:36, 5:15] = np.stack([0.5 + xs * 0.005, ys * 0.005, np.ones_like(xs, float)], axis=-1)
    return xyz, conf, (5, 5, 24, 35)


def test_dbscan_runs_on_keyframes_only() -> None:
    """The far cluster is removed on keyframes (or every frame with dbscan_every_frame), kept otherwise."""
    xyz, conf, box = _two_clusters()
    d = detections([det(0, "cabinet", Role.O, box)])
    fr = frame_result(present({"cabinet": {"drawer": ["handle"]}}))
    plain = run(d, fr, xyz, conf, is_keyframe=False).observations[0]
    assert plain.n_points == 460 and not plain.dbscan_applied
    kf = run(d, fr, xyz, conf, is_keyframe=True).observations[0]
    assert kf.n_points == 400 and kf.dbscan_applied
    assert kf.box_max_cam[0] < 0.1 <= plain.box_max_cam[0]
    every = run(d, fr, xyz, conf, is_keyframe=False, dbscan_every_frame=True).observations[0]
    assert every.n_points == 400 and every.dbscan_applied
    off = run(d, fr, xyz, conf, is_keyframe=True, dbscan_keyframes=False).observations[0]
    assert off.n_points == 460


def test_dbscan_keeps_everything_when_the_largest_cluster_is_small() -> None:
    """Two equal clusters: the largest holds 50 % < keep ratio 0.6, so nothing changes."""
    a = np.stack(np.meshgrid(np.arange(10), np.arange(10)), -1).reshape(-1, 2) * 0.005
    pts = np.concatenate([np.c_[a, np.ones(100)], np.c_[a + np.array([1.0, 0.0]), np.ones(100)]]).astype(
        np.float32
    )
    params = DbscanParams(0.008, 0.025, 10, 0.6, 1.5, 8)
    assert dbscan_clean(pts, params) is None
    keep = dbscan_clean(pts, DbscanParams(0.008, 0.025, 10, 0.4, 1.5, 8))
    assert keep is not None and keep.sum() == 100 and keep[:100].all()


def _reference_downsample(points: np.ndarray, voxel: float, cap: int) -> np.ndarray:
    """mapper.md §6.6 written the slow, obvious way."""
    if len(points) <= cap:
        return points
    order = np.lexsort((points[:, 2], points[:, 1], points[:, 0]))
    seen: set[tuple[int, int, int]] = set()
    kept = []
    for p in points[order]:
        key = tuple(int(v) for v in np.rint(p.astype(np.float64) / voxel))
        if key not in seen:
            seen.add(key)
            kept.append(p)
    out = np.array(kept)
    if len(out) > cap:
        out = out[np.arange(cap) * (len(out) - 1) // (cap - 1)]
    return out


@pytest.mark.parametrize("n", [100, 3000])
def test_voxel_cap_is_bounded_and_deterministic(n: int) -> None:
    """At most max_points, equal to the obvious implementation, independent of the input order."""
    rng = np.random.default_rng(n)
    pts = (rng.random((n, 3)) * [0.3, 0.2, 0.1] + [0, 0, 1]).astype(np.float32)
    pts[: n // 10] = pts[n // 10 : 2 * (n // 10)]  # exact duplicates and ties in x and y
    out = voxel_downsample(pts, 0.005, 512)
    assert len(out) <= 512
    np.testing.assert_array_equal(out, _reference_downsample(pts, 0.005, 512))
    perm = voxel_downsample(pts[rng.permutation(n)], 0.005, 512)
    if n <= 512:
        assert out is pts  # at or below the cap the support is kept as it is
    else:
        np.testing.assert_array_equal(out, perm)
    small = voxel_downsample(pts, 0.05, n - 1)  # few voxels: no linspace step
    assert len(small) < 512 and len({tuple(np.rint(p / 0.05).astype(int)) for p in small}) == len(small)


def test_observation_centroid_uses_all_points() -> None:
    """points_cam is capped, the centroid and box are those of every filtered point."""
    xyz, conf = plane()
    xyz = xyz.copy()
    xyz[..., 2] += np.linspace(0.0, 0.05, W, dtype=np.float32)[None, :]  # distinct points
    box = (0, 0, W - 1, H - 1)
    d = detections([det(0, "cabinet", Role.O, box)])
    obs = run(d, frame_result(present({})), xyz, conf, keep_border_no_link=True, max_points=100)
    (o,) = obs.observations
    assert o.n_points == W * H and len(o.points_cam) <= 100
    every = xyz.reshape(-1, 3).astype(np.float64)
    np.testing.assert_allclose(o.centroid_cam, every.mean(axis=0), atol=1e-9)
    np.testing.assert_allclose(o.box_min_cam, every.min(axis=0), atol=1e-7)
    assert o.points_cam.dtype == np.float32 and o.points_cam.shape[1] == 3
    again = run(d, frame_result(present({})), xyz, conf, keep_border_no_link=True, max_points=100)
    np.testing.assert_array_equal(again.observations[0].points_cam, o.points_cam)


def _reference_keep(z: np.ndarray, scale: float, min_points: int, min_keep: float) -> np.ndarray:
    """The box-plot rule over Python floats: linear quartiles of the sorted values, float64 bounds."""
    s = sorted(float(v) for v in z)
    n = len(s)

    def quartile(q: float) -> float:
        pos = q * (n - 1)
        lo = int(pos)
        hi = min(lo + 1, n - 1)
        return s[lo] + (s[hi] - s[lo]) * (pos - lo)

    q1, q3 = quartile(0.25), quartile(0.75)
    iqr = q3 - q1
    keep = np.array([q1 - scale * iqr <= float(v) <= q3 + scale * iqr for v in z])
    if keep.sum() < min_points or keep.sum() < min_keep * n:
        return np.ones(n, dtype=bool)
    return keep


def test_depth_filter_matches_the_rule_at_its_bounds() -> None:
    """float32 depths exactly at (or one float32 step beyond) a bound are kept (dropped) as the
    float64 rule says, over random and heavily tied depths."""
    cfg = LiftConfig()
    rng = np.random.default_rng(5)
    for trial in range(300):
        n = int(rng.integers(cfg.iqr_min_points, 200))
        z = rng.normal(1.0, rng.choice([0.001, 0.05, 1.0]), n)
        if trial % 2:
            z = np.round(z, int(rng.integers(0, 3)))  # ties: bounds fall on sample values
        z = z.astype(np.float32)
        if trial % 5 == 0:
            z[: n // 2] = z[0]
        got = depth_box_filter(_pts(list(z)), cfg)
        want = _reference_keep(z, cfg.iqr_scale, cfg.iqr_min_points, cfg.iqr_min_keep)
        np.testing.assert_array_equal(got, want)


def test_voxel_cap_on_the_lift_layout_and_signed_zero() -> None:
    """The cap is the obvious implementation also on the lift's column-contiguous points, with
    negative coordinates and -0.0 (which sorts as +0.0)."""
    rng = np.random.default_rng(11)
    rows = (rng.random((3, 2000)) * 0.4 - 0.2).astype(np.float32)
    rows[:, :50] = 0.0
    rows[0, 25:50] = -0.0
    pts = rows.T  # K×3 view of x, y, z rows, as mask_points returns them
    np.testing.assert_array_equal(voxel_downsample(pts, 0.005, 512), _reference_downsample(pts, 0.005, 512))


def test_dense_ids_equal_numpy_unique() -> None:
    """The packed-sort inverse and counts equal numpy.unique's, on small and on wide keys."""
    from fslam.lift.support import _dense_ids

    rng = np.random.default_rng(3)
    for keys in (
        rng.integers(0, 50, 1000),
        rng.integers(0, 2**60, 300),
        np.array([7]),
        np.array([], np.int64),
    ):
        keys = keys.astype(np.int64)
        _, inv, counts = np.unique(keys, return_inverse=True, return_counts=True)
        got_inv, got_counts = _dense_ids(keys)
        np.testing.assert_array_equal(got_inv, inv.reshape(-1))
        np.testing.assert_array_equal(got_counts, counts)
