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


_INDEX = np.int32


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
    # Pairs (i < j) within eps; the point itself completes the count.
    # int32 indices: what scipy's sparse graphs store, so no conversion copies further on.
    pairs = np.ascontiguousarray(cKDTree(points).query_pairs(eps, output_type="ndarray").T, dtype=_INDEX)
    a, b = pairs[0], pairs[1]
    counts = np.bincount(a, minlength=n)
    counts += np.bincount(b, minlength=n)
    core = counts >= min_samples - 1
    if not core.any():
        return labels
    core_a, core_b = core[a], core[b]
    both = core_a & core_b
    comp = _components(n, a[both], b[both])
    core_idx = np.flatnonzero(core)
    core_comp = comp[core_idx]
    labels[core_idx] = _rank_by_first(core_comp, int(comp.max()) + 1)
    n_clusters = int(labels.max()) + 1
    to_b = core_a & ~core_b
    to_a = core_b & ~core_a
    border = np.concatenate([b[to_b], a[to_a]])
    if border.size:
        m = n_clusters + 1
        packed = np.sort(border.astype(np.int64) * m + np.concatenate([labels[a[to_b]], labels[b[to_a]]]))
        pb = packed // m
        first_of = np.empty(pb.size, dtype=bool)
        first_of[0] = True
        np.not_equal(pb[1:], pb[:-1], out=first_of[1:])
        labels[pb[first_of]] = packed[first_of] % m
    return labels


def _components(n: int, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Connected-component id of each of n nodes under the undirected edges (rows[k], cols[k])."""
    # CSR rows need only be grouped, not sorted within: a stable radix sort of 16-bit row ids when n
    # allows it, else numpy's default sort.
    order = np.argsort(rows.astype(np.uint16), kind="stable") if n <= 1 << 16 else np.argsort(rows)
    indptr = np.zeros(n + 1, dtype=_INDEX)
    np.cumsum(np.bincount(rows, minlength=n), out=indptr[1:])
    graph = csr_matrix((np.ones(rows.size, np.float64), cols[order], indptr), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def _rank_by_first(ids: np.ndarray, n_ids: int) -> np.ndarray:
    """Renumber ``ids`` 0, 1, … in the order of their first occurrence."""
    seen = np.zeros(n_ids, dtype=bool)
    seen[ids] = True
    dense = np.cumsum(seen) - 1
    out = dense[ids]
    # Component ids that already appear in first-occurrence order (as scipy numbers them, by lowest
    # node) renumber densely as above; anything else takes the general, sorting route.
    running = np.maximum.accumulate(out)
    if out[0] == 0 and bool((out[1:] <= running[:-1] + 1).all()):
        return out
    uniq, first = np.unique(ids, return_index=True)
    rank = np.empty(n_ids, dtype=np.int64)
    rank[uniq[np.argsort(first)]] = np.arange(uniq.size)
    return rank[ids]
