"""DBSCAN labels, exactly as scikit-learn's ``DBSCAN(eps, min_samples).fit(X).labels_`` (Euclidean).

scikit-learn builds one Python neighbour array per point, which costs about as much as the keyframe
lift itself on dense supports. :func:`dbscan_labels` with the ``kdtree`` back end computes the same
labels from one ``cKDTree.query_pairs`` call and a connected-components pass:

* a point is *core* when at least ``min_samples`` points, itself included, lie within ``eps``;
* clusters are the connected components of the core points under the ``eps`` relation, numbered in
  the order of their lowest core index (the order scikit-learn's expansion discovers them);
* a non-core point within ``eps`` of a core point takes the lowest-numbered such cluster (the first
  expansion that reaches it); every other point is noise (-1).

The ``sklearn`` back end calls scikit-learn itself; the test suite checks that both agree.
"""

from __future__ import annotations

import enum

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

__all__ = ["DbscanBackend", "dbscan_labels"]


class DbscanBackend(enum.StrEnum):
    """Implementation of the DBSCAN labels (both give the same labels)."""

    KDTREE = "kdtree"
    SKLEARN = "sklearn"


def dbscan_labels(
    points: np.ndarray, eps: float, min_samples: int, backend: DbscanBackend = DbscanBackend.KDTREE
) -> np.ndarray:
    """Cluster labels of N×3 points (-1 for noise), scikit-learn's numbering.

    Args:
        points: N×3 float coordinates.
        eps: Neighbourhood radius (inclusive).
        min_samples: Neighbours (the point itself included) a core point needs.
        backend: ``kdtree`` (default, fast) or ``sklearn``.
    """
    n = len(points)
    if backend == DbscanBackend.SKLEARN:
        from sklearn.cluster import DBSCAN

        return np.asarray(DBSCAN(eps=eps, min_samples=min_samples).fit(points).labels_, dtype=np.int64)
    labels = np.full(n, -1, dtype=np.int64)
    if n == 0:
        return labels
    pairs = cKDTree(points).query_pairs(eps, output_type="ndarray").astype(np.int64)
    a, b = pairs[:, 0], pairs[:, 1]
    counts = 1 + np.bincount(a, minlength=n) + np.bincount(b, minlength=n)
    core = counts >= min_samples
    if not core.any():
        return labels
    both = core[a] & core[b]
    # Core-core edges as a CSR matrix with sorted indices (one sort of packed keys, no COO pass).
    key = np.sort(np.minimum(a[both], b[both]) * n + np.maximum(a[both], b[both]))
    rows, cols = key // n, key % n
    indptr = np.concatenate(([0], np.cumsum(np.bincount(rows, minlength=n))))
    graph = csr_matrix((np.ones(key.size, np.int8), cols, indptr), shape=(n, n))
    graph.has_sorted_indices = True
    _, comp = connected_components(graph, directed=False)
    core_idx = np.flatnonzero(core)
    core_comp = comp[core_idx]
    uniq, first = np.unique(core_comp, return_index=True)
    rank = np.empty(int(comp.max()) + 1, dtype=np.int64)
    rank[uniq[np.argsort(first)]] = np.arange(uniq.size)
    labels[core_idx] = rank[core_comp]
    to_b = core[a] & ~core[b]
    to_a = core[b] & ~core[a]
    border = np.concatenate([b[to_b], a[to_a]])
    if border.size:
        m = uniq.size + 1
        packed = np.sort(border * m + np.concatenate([labels[a[to_b]], labels[b[to_a]]]))
        pb = packed // m
        first_of = np.concatenate(([True], pb[1:] != pb[:-1]))
        labels[pb[first_of]] = packed[first_of] % m
    return labels
