"""The KD-tree DBSCAN labels equal scikit-learn's, border points and cluster numbering included."""

from __future__ import annotations

import numpy as np
import pytest

from fslam.lift import DbscanBackend, DbscanParams, LiftConfig, dbscan_clean, dbscan_labels


def _clouds(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    blobs = [
        rng.normal(c, s, size=(k, 3)) for c, s, k in ((0.0, 0.02, 300), (0.2, 0.03, 150), (0.6, 0.1, 60))
    ]
    grid = np.stack(np.meshgrid(np.arange(15), np.arange(15)), -1).reshape(-1, 2) * 0.008
    plane = np.c_[grid, np.full(len(grid), 1.0) + rng.normal(0, 0.002, len(grid))]
    pts = np.concatenate([*blobs, plane, rng.uniform(-0.5, 1.5, size=(40, 3))])
    return pts[rng.permutation(len(pts))]


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize(("eps", "min_samples"), [(0.025, 10), (0.03, 8), (0.05, 4), (0.01, 3)])
def test_kdtree_labels_equal_sklearn(seed: int, eps: float, min_samples: int) -> None:
    """Same labels, number for number, as sklearn.cluster.DBSCAN on blobs, a plane and noise."""
    pts = _clouds(seed)
    ours = dbscan_labels(pts, eps, min_samples, DbscanBackend.KDTREE)
    ref = dbscan_labels(pts, eps, min_samples, DbscanBackend.SKLEARN)
    np.testing.assert_array_equal(ours, ref)
    assert (ours >= 0).any()


def test_border_point_takes_the_first_cluster() -> None:
    """A non-core point between two clusters joins the one discovered first (lowest core index)."""
    left = np.c_[np.linspace(0.0, 0.04, 5), np.zeros(5), np.zeros(5)]
    right = np.c_[np.linspace(0.2, 0.24, 5), np.zeros(5), np.zeros(5)]
    bridge = np.array([[0.12, 0.0, 0.0]])  # 0.08 from both ends: a neighbour of each, core of none
    for first, second in ((left, right), (right, left)):
        for pts, at in (
            (np.concatenate([first, second, bridge]), 10),
            (np.concatenate([bridge, second, first]), 0),
        ):
            ours = dbscan_labels(pts, 0.081, 4, DbscanBackend.KDTREE)
            np.testing.assert_array_equal(ours, dbscan_labels(pts, 0.081, 4, DbscanBackend.SKLEARN))
            assert sorted(set(ours.tolist())) == [0, 1]
            nearest_first = 1 if at == 0 else 0  # a point of the cluster with the lowest core index
            assert ours[at] == ours[nearest_first] == 0


def test_clean_is_the_same_with_either_backend() -> None:
    """dbscan_clean keeps the same points whichever back end labels the voxels."""
    pts = _clouds(5).astype(np.float32)
    a = DbscanParams.keyframe(LiftConfig(kf_dbscan_keep=0.2))
    b = DbscanParams.keyframe(LiftConfig(kf_dbscan_keep=0.2, dbscan_backend=DbscanBackend.SKLEARN))
    ka, kb = dbscan_clean(pts, a), dbscan_clean(pts, b)
    assert ka is not None and kb is not None
    np.testing.assert_array_equal(ka, kb)


def test_rank_by_first_occurrence() -> None:
    """Ids renumber in the order they first occur, whether or not they already come in that order."""
    from fslam.lift.dbscan import _rank_by_first

    np.testing.assert_array_equal(_rank_by_first(np.array([0, 0, 1, 3, 1, 3]), 4), [0, 0, 1, 2, 1, 2])
    np.testing.assert_array_equal(_rank_by_first(np.array([2, 0, 2, 1]), 3), [0, 1, 0, 2])
