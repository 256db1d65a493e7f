"""Boxes: IoU, the PCA oriented box and its axis-aligned hull (evaluation.md §1.2, §1.4)."""

from __future__ import annotations

import numpy as np
import pytest

from fslam.graph.boxes import AABB, aabb_arrays, iou_aabb, iou_matrix, obb_hull_aabb, pca_obb, tight_aabb
from fslam.graph.errors import GraphError


def test_iou_values() -> None:
    """Overlap over union; touching faces and disjoint boxes give 0; identical boxes give 1."""
    a = AABB((0, 0, 0), (1, 1, 1))
    assert iou_aabb(a, a) == 1.0
    assert iou_aabb(a, AABB((0.5, 0, 0), (1.5, 1, 1))) == pytest.approx(0.5 / 1.5)
    assert iou_aabb(a, AABB((1, 0, 0), (2, 1, 1))) == 0.0
    assert iou_aabb(a, AABB((3, 3, 3), (4, 4, 4))) == 0.0


def test_zero_volume_boxes_give_zero_not_nan() -> None:
    """A flat or point box has IoU 0 with anything, including itself (union 0 → 0, never NaN)."""
    flat = AABB((0, 0, 0.5), (1, 1, 0.5))
    point = AABB((0.5, 0.5, 0.5), (0.5, 0.5, 0.5))
    big = AABB((0, 0, 0), (1, 1, 1))
    m = iou_matrix(*aabb_arrays([flat, point]), *aabb_arrays([flat, point, big]))
    assert np.all(m == 0.0) and not np.isnan(m).any()
    assert flat.volume == 0.0


def test_iou_matrix_shapes() -> None:
    """Empty inputs give empty matrices."""
    lo, hi = aabb_arrays([])
    assert iou_matrix(lo, hi, *aabb_arrays([AABB((0, 0, 0), (1, 1, 1))])).shape == (0, 1)


def test_obb_hull_of_a_rotated_ellipse_matches_the_analytic_box() -> None:
    """Ellipse points (a=2, b=1) rotated 30°: the OBB is the ellipse box; its AABB exceeds the tight box."""
    t = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    th = np.deg2rad(30)
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    xy = (R @ np.stack([2 * np.cos(t), np.sin(t)])).T
    pts = np.vstack([np.c_[xy, np.zeros(len(t))], np.c_[xy, np.full(len(t), 0.5)]])
    obb = pca_obb(pts)
    assert np.allclose(sorted(obb.half_extent), [0.25, 1.0, 2.0], atol=1e-6)
    hull = obb_hull_aabb(pts)
    hx = 2 * np.cos(th) + 1 * np.sin(th)
    hy = 2 * np.sin(th) + 1 * np.cos(th)
    assert np.allclose(hull.min_xyz, [-hx, -hy, 0.0], atol=1e-6)
    assert np.allclose(hull.max_xyz, [hx, hy, 0.5], atol=1e-6)
    tight = tight_aabb(pts)
    assert tight.max_xyz[0] == pytest.approx(np.sqrt(4 * np.cos(th) ** 2 + np.sin(th) ** 2), abs=1e-4)
    assert hull.volume > tight.volume
    # The hull always contains the tight box.
    assert all(h <= t for h, t in zip(hull.min_xyz, tight.min_xyz, strict=True))


def test_axis_aligned_sets_keep_their_exact_box() -> None:
    """Box-aligned points (even with two equal spreads) give the tight box, not a rounding-rotated one."""
    lo, hi = (0.40, -0.05, 0.70), (0.60, 0.0, 0.75)
    pts = AABB(lo, hi).corners()
    assert obb_hull_aabb(pts) == tight_aabb(pts) == AABB(lo, hi)


@pytest.mark.parametrize(
    "pts",
    [
        np.array([[1.0, 2.0, 3.0]]),
        np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]),
        np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.5, 0.5, 0.0]]),
    ],
    ids=["single point", "two points", "coplanar"],
)
def test_degenerate_point_sets_do_not_raise(pts: np.ndarray) -> None:
    """Where Open3D would raise (too few / coplanar points), the PCA falls back to all points."""
    box = obb_hull_aabb(pts)
    assert np.all(np.isfinite(box.min_xyz)) and np.all(np.isfinite(box.max_xyz))
    tight = tight_aabb(pts)
    assert all(b <= t + 1e-12 for b, t in zip(box.min_xyz, tight.min_xyz, strict=True))
    if len(pts) == 1:
        assert box.volume == 0.0
    if len(pts) == 5:
        assert box.extent[2] == 0.0  # a flat set stays flat: zero volume, IoU 0


def test_pca_on_hull_or_all_points() -> None:
    """Interior points change the covariance of all points but not that of the hull vertices."""
    rng = np.random.default_rng(0)
    corners = AABB((0, 0, 0), (3, 2, 1)).corners()
    th = 0.3
    Rz = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    inner = rng.random((500, 3)) * [0.2, 1.5, 0.8] + [0.1, 0.2, 0.1]
    pts = np.vstack([corners, inner]) @ Rz.T
    hull_box = pca_obb(pts, use_hull=True)
    assert np.allclose(sorted(hull_box.half_extent), [0.5, 1.0, 1.5], atol=1e-9)
    assert not np.allclose(sorted(pca_obb(pts, use_hull=False).half_extent), [0.5, 1.0, 1.5], atol=1e-3)


def test_bad_point_sets_are_errors() -> None:
    """Empty, non-finite or wrongly shaped point sets are GraphErrors."""
    with pytest.raises(GraphError, match="no points"):
        tight_aabb(np.zeros((0, 3)))
    with pytest.raises(GraphError, match="finite"):
        obb_hull_aabb(np.array([[np.nan, 0, 0]]))
    with pytest.raises(GraphError, match="N×3"):
        obb_hull_aabb(np.zeros((3, 2)))
