"""Binary descriptor matching: brute-force with Lowe's ratio test, and guided search by projection."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

__all__ = ["Matches", "guided_matches", "hamming", "ratio_matches"]

_POPCOUNT = np.array([bin(i).count("1") for i in range(256)], dtype=np.uint16)


@dataclass(frozen=True, eq=False)
class Matches:
    """Correspondences between two descriptor sets.

    Attributes:
        idx_a: M int64 indices into set ``a``.
        idx_b: M int64 indices into set ``b``.
        distance: M int64 Hamming distances in bits.
    """

    idx_a: np.ndarray
    idx_b: np.ndarray
    distance: np.ndarray

    def __len__(self) -> int:
        return len(self.idx_a)

    @staticmethod
    def empty() -> Matches:
        """No correspondences."""
        z = np.zeros(0, dtype=np.int64)
        return Matches(z, z.copy(), z.copy())

    def subset(self, mask: np.ndarray) -> Matches:
        """The matches selected by a boolean mask or an index array."""
        return Matches(self.idx_a[mask], self.idx_b[mask], self.distance[mask])


def hamming(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Element-wise Hamming distance of two broadcastable uint8 descriptor arrays (last axis = bytes).

    32-byte descriptors (ORB) use ``np.bitwise_count`` on four 64-bit words; other lengths a lookup table.
    """
    if a.shape[-1] == 32 and b.shape[-1] == 32:
        a64 = np.ascontiguousarray(a).view(np.uint64)
        b64 = np.ascontiguousarray(b).view(np.uint64)
        x = np.bitwise_count(np.bitwise_xor(a64, b64))
        return (x[..., 0] + x[..., 1]).astype(np.int64) + (x[..., 2] + x[..., 3])
    return _POPCOUNT[np.bitwise_xor(a, b)].sum(axis=-1, dtype=np.int64)


def _one_to_one(idx_a: np.ndarray, idx_b: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Keep, for every ``b`` used more than once, the match with the smallest distance (ties: lowest ``a``)."""
    order = np.lexsort((idx_a, dist))
    _, first = np.unique(idx_b[order], return_index=True)
    keep = np.zeros(len(idx_a), dtype=bool)
    keep[order[first]] = True
    return keep


def ratio_matches(
    desc_a: np.ndarray,
    desc_b: np.ndarray,
    *,
    ratio: float,
    max_distance: int,
    mask_a: np.ndarray | None = None,
) -> Matches:
    """Brute-force Hamming matching from ``a`` to ``b`` with Lowe's ratio test, made one-to-one.

    Args:
        desc_a: Na×D uint8 descriptors.
        desc_b: Nb×D uint8 descriptors.
        ratio: Accept when best < ratio × second best.
        max_distance: Reject matches with a larger Hamming distance (bits).
        mask_a: Optional Na boolean mask of ``a`` descriptors to match (others are skipped).

    Returns:
        The accepted matches, ordered by ``idx_a``.
    """
    if len(desc_a) == 0 or len(desc_b) < 2:
        return Matches.empty()
    sel = np.arange(len(desc_a)) if mask_a is None else np.flatnonzero(mask_a)
    if len(sel) == 0:
        return Matches.empty()
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=False)
    knn = matcher.knnMatch(np.ascontiguousarray(desc_a[sel]), np.ascontiguousarray(desc_b), k=2)
    qa, qb, qd = [], [], []
    for pair in knn:
        if len(pair) < 2:
            continue
        m, n = pair
        if m.distance <= max_distance and m.distance < ratio * n.distance:
            qa.append(sel[m.queryIdx])
            qb.append(m.trainIdx)
            qd.append(int(m.distance))
    if not qa:
        return Matches.empty()
    ia = np.asarray(qa, dtype=np.int64)
    ib = np.asarray(qb, dtype=np.int64)
    d = np.asarray(qd, dtype=np.int64)
    keep = _one_to_one(ia, ib, d)
    return Matches(ia[keep], ib[keep], d[keep])


def guided_matches(
    uv_pred_px: np.ndarray,
    desc_a: np.ndarray,
    keypoints_b_px: np.ndarray,
    desc_b: np.ndarray,
    *,
    radius_px: float,
    max_distance: int,
    ratio: float,
    valid_a: np.ndarray | None = None,
    max_candidates: int = 8,
    tree_b: cKDTree | None = None,
) -> Matches:
    """Match features of ``a`` to keypoints of ``b`` near their predicted position (projection search).

    For each ``a`` feature, the ``b`` keypoints within ``radius_px`` of ``uv_pred_px`` are compared by
    Hamming distance; the best is accepted when it is within ``max_distance`` and passes the ratio test
    against the second best in the window. The result is made one-to-one.

    Args:
        uv_pred_px: Na×2 predicted pixel positions of the ``a`` features in image ``b``.
        desc_a: Na×D uint8 descriptors of ``a``.
        keypoints_b_px: Nb×2 keypoints of ``b``.
        desc_b: Nb×D uint8 descriptors of ``b``.
        radius_px: Search radius in pixels.
        max_distance: Largest accepted Hamming distance (bits).
        ratio: Best / second-best ratio bound within the window.
        valid_a: Na boolean mask of ``a`` features to search for (e.g. with depth and in front).
        max_candidates: Keypoints examined per feature (nearest first).
        tree_b: A prebuilt KD-tree over ``keypoints_b_px`` (built here when omitted).
    """
    if len(desc_a) == 0 or len(desc_b) == 0:
        return Matches.empty()
    sel = np.arange(len(desc_a)) if valid_a is None else np.flatnonzero(valid_a)
    if len(sel) == 0:
        return Matches.empty()
    tree = tree_b if tree_b is not None else cKDTree(keypoints_b_px)
    k = min(max_candidates, len(desc_b))
    dist_px, nb = tree.query(uv_pred_px[sel], k=k, distance_upper_bound=radius_px)
    dist_px = dist_px.reshape(len(sel), k)
    nb = nb.reshape(len(sel), k)
    present = np.isfinite(dist_px)
    nb_safe = np.where(present, nb, 0)
    ham = hamming(desc_a[sel][:, None, :], desc_b[nb_safe])
    big = np.iinfo(np.int64).max // 4
    ham = np.where(present, ham, big)
    order = np.argsort(ham, axis=1, kind="stable")
    best = np.take_along_axis(ham, order[:, :1], axis=1)[:, 0]
    second = np.take_along_axis(ham, order[:, 1:2], axis=1)[:, 0] if k > 1 else np.full(len(sel), big)
    best_b = np.take_along_axis(nb_safe, order[:, :1], axis=1)[:, 0]
    ok = (best <= max_distance) & (best < ratio * second)
    if not np.any(ok):
        return Matches.empty()
    ia = sel[ok].astype(np.int64)
    ib = best_b[ok].astype(np.int64)
    d = best[ok].astype(np.int64)
    keep = _one_to_one(ia, ib, d)
    return Matches(ia[keep], ib[keep], d[keep])
