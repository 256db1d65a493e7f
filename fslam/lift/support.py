"""Mask → 3D support in the camera frame (mapper.md §3 steps 4-7, §6.6).

Per detection: the mask pixels with a finite point and a confidence strictly above ``point_conf_thr``
(:func:`mask_points`), the depth box-plot filter on z (:func:`depth_box_filter`), optional DBSCAN
cleaning (:func:`dbscan_clean`), centroid and axis-aligned box from all the surviving points, and a
bounded, deterministic voxel subsample for the message (:func:`voxel_downsample`). All functions are
pure and vectorised; :func:`lift_support` runs them in order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from fslam.lift.config import LiftConfig
from fslam.lift.dbscan import DbscanBackend, dbscan_labels

__all__ = [
    "DbscanParams",
    "FramePoints",
    "Support",
    "dbscan_clean",
    "depth_box_filter",
    "downsample_index",
    "lex_order",
    "lift_support",
    "mask_points",
    "voxel_downsample",
]


@dataclass(frozen=True, eq=False)
class FramePoints:
    """The frame's resolved pointmap, flattened once per frame.

    Points are stored as three contiguous rows (x, y, z), so that per-detection gathers and reductions
    run over contiguous memory.

    Attributes:
        xyz: 3×(H·W) float32 camera-frame coordinates (NaN where invalid).
        confidence: (H·W,) float32 confidence.
        valid: (H·W,) bool: finite point and confidence strictly above the threshold.
        height: Pointmap height H.
        width: Pointmap width W.
    """

    xyz: np.ndarray
    confidence: np.ndarray
    valid: np.ndarray
    height: int
    width: int

    @staticmethod
    def build(xyz_cam: np.ndarray, confidence: np.ndarray, point_conf_thr: float) -> FramePoints:
        """Flatten an H×W×3 pointmap and its H×W confidence and mark the valid pixels."""
        h, w = confidence.shape
        xyz = np.ascontiguousarray(np.asarray(xyz_cam, dtype=np.float32).reshape(h * w, 3).T)
        conf = np.ascontiguousarray(confidence, dtype=np.float32).reshape(h * w)
        valid = np.isfinite(xyz[0]) & np.isfinite(xyz[1]) & np.isfinite(xyz[2])
        valid &= conf > np.float32(point_conf_thr)
        return FramePoints(xyz, conf, valid, h, w)


def mask_points(frame: FramePoints, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points and confidences of the valid pixels among ``pixels`` (flat indices into the pointmap).

    Returns:
        ``(points, confidence)``: K×3 float32 (a view of contiguous x, y, z rows) and (K,) float32, in
        pixel order.
    """
    sel = pixels[frame.valid[pixels]]
    return np.take(frame.xyz, sel, axis=1).T, frame.confidence[sel]


def _quartiles(z: np.ndarray) -> tuple[float, float]:
    """Q1 and Q3 with linear interpolation between order statistics (numpy's default ``linear``)."""
    n = z.size
    p1, p3 = 0.25 * (n - 1), 0.75 * (n - 1)
    a1, a3 = int(p1), int(p3)  # floor: both are non-negative
    b1, b3 = min(a1 + 1, n - 1), min(a3 + 1, n - 1)
    part = np.partition(z, sorted({a1, b1, a3, b3}))
    v1, w1, v3, w3 = part[[a1, b1, a3, b3]].tolist()
    return v1 + (w1 - v1) * (p1 - a1), v3 + (w3 - v3) * (p3 - a3)


def _f32_at_least(t: float) -> np.float32:
    """The smallest float32 ≥ t: for float32 z, ``z >= t`` exactly when ``z >= _f32_at_least(t)``."""
    r = np.float32(t)
    return r if float(r) >= t else np.nextafter(r, np.float32(np.inf))


def _f32_at_most(t: float) -> np.float32:
    """The largest float32 ≤ t: for float32 z, ``z <= t`` exactly when ``z <= _f32_at_most(t)``."""
    r = np.float32(t)
    return r if float(r) <= t else np.nextafter(r, np.float32(-np.inf))


def depth_box_filter(points: np.ndarray, cfg: LiftConfig) -> np.ndarray:
    """Box-plot outlier filter on z (mapper.md §3 step 5); returns the boolean keep mask.

    With fewer than ``iqr_min_points`` points nothing is filtered. Points with z in
    [Q1 − s_near·IQR, Q3 + s·IQR] are kept (linear-interpolated quartiles); if fewer than
    ``iqr_min_points`` or less than ``iqr_min_keep`` of them would remain, all are kept.
    """
    keep = _depth_keep(points, cfg)
    return np.ones(len(points), dtype=bool) if keep is None else keep


def _depth_keep(points: np.ndarray, cfg: LiftConfig) -> np.ndarray | None:
    """:func:`depth_box_filter`'s mask when it removes points, else None (nothing removed)."""
    n = len(points)
    if not cfg.depth_filter or n < cfg.iqr_min_points:
        return None
    z = points[:, 2]
    q1, q3 = _quartiles(z)
    iqr = q3 - q1
    near = cfg.iqr_scale if cfg.iqr_near_scale is None else cfg.iqr_near_scale
    lo, hi = q1 - near * iqr, q3 + cfg.iqr_scale * iqr
    if z.dtype == np.float32:  # the same test against float32 bounds, without a float64 cast
        keep = np.logical_and(z >= _f32_at_least(lo), z <= _f32_at_most(hi))
    else:
        keep = (z >= np.float64(lo)) & (z <= np.float64(hi))
    kept = int(np.count_nonzero(keep))
    if kept == n or kept < cfg.iqr_min_points or kept < cfg.iqr_min_keep * n:
        return None
    return keep


@dataclass(frozen=True)
class DbscanParams:
    """One DBSCAN parameter set of mapper.md §3 (per observation, or the keyframe re-clean)."""

    voxel_m: float
    eps_m: float
    min_samples: int
    keep_ratio: float
    radius_scale: float
    min_points: int
    backend: DbscanBackend = DbscanBackend.KDTREE

    @staticmethod
    def keyframe(cfg: LiftConfig) -> DbscanParams:
        """The keyframe re-clean parameters (0.8 cm voxel, eps 2.5 cm, min_samples 10, keep 0.4)."""
        return DbscanParams(
            cfg.kf_dbscan_voxel_m,
            cfg.kf_dbscan_eps_m,
            cfg.kf_dbscan_min_samples,
            cfg.kf_dbscan_keep,
            cfg.dbscan_radius_scale,
            cfg.min_points,
            cfg.dbscan_backend,
        )

    @staticmethod
    def per_observation(cfg: LiftConfig) -> DbscanParams:
        """The per-observation parameters (1 cm voxel, eps 3 cm, min_samples 8, keep 0.35)."""
        return DbscanParams(
            cfg.obs_dbscan_voxel_m,
            cfg.obs_dbscan_eps_m,
            cfg.obs_dbscan_min_samples,
            cfg.obs_dbscan_keep,
            cfg.dbscan_radius_scale,
            cfg.min_points,
            cfg.dbscan_backend,
        )


def _voxel_keys(points: np.ndarray, voxel_m: float, *, rounded: bool) -> np.ndarray:
    """One int64 key per point for its voxel (floor or rounded index), unique per voxel."""
    q = np.divide(points.T, np.float64(voxel_m), dtype=np.float64)
    idx = (np.rint(q, out=q) if rounded else np.floor(q, out=q)).astype(np.int64)
    idx -= idx.min(axis=1, keepdims=True)
    span = idx.max(axis=1) + 1
    if float(span[0]) * float(span[1]) * float(span[2]) < 2.0**62:
        return (idx[0] * span[1] + idx[1]) * span[2] + idx[2]
    _, inv = np.unique(idx.T, axis=0, return_inverse=True)
    return inv.reshape(-1).astype(np.int64)


def _dense_ids(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``numpy.unique(keys, return_inverse=True, return_counts=True)[1:]`` for non-negative int64 keys:
    each key's rank among the distinct keys, and how often each distinct key occurs."""
    n = keys.size
    bits = max(1, int(n - 1).bit_length())
    if not n or int(keys.max()) >= (1 << (63 - bits)):
        _, inv, counts = np.unique(keys, return_inverse=True, return_counts=True)
        return inv.reshape(-1), counts
    # One sort of (key, position) packed in an int64 instead of an argsort.
    packed = np.sort((keys << np.int64(bits)) | np.arange(n, dtype=np.int64))
    k = packed >> np.int64(bits)
    starts = np.empty(n, dtype=bool)
    starts[0] = True
    np.not_equal(k[1:], k[:-1], out=starts[1:])
    inv = np.empty(n, dtype=np.intp)
    inv[packed & np.int64((1 << bits) - 1)] = np.cumsum(starts) - 1
    counts = np.diff(np.append(np.flatnonzero(starts), n))
    return inv, counts


def _voxel_average(points: np.ndarray, voxel_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean point of every occupied voxel (floor index), in voxel-key order (float64), and each
    point's voxel."""
    keys = _voxel_keys(points, voxel_m, rounded=False)
    inv, counts = _dense_ids(keys)
    out = np.empty((len(counts), 3), dtype=np.float64)
    for k in range(3):
        out[:, k] = np.bincount(inv, weights=points[:, k].astype(np.float64), minlength=len(counts)) / counts
    return out, inv


def dbscan_clean(points: np.ndarray, params: DbscanParams) -> np.ndarray | None:
    """DBSCAN cleaning of a support (mapper.md §3 step 6); the keep mask, or None to keep everything.

    The points are averaged per voxel (floor index), clustered with DBSCAN (Euclidean, ``eps_m``,
    ``min_samples``; scikit-learn's labels, :func:`~fslam.lift.dbscan.dbscan_labels`), and the
    largest cluster is taken (ties: the lowest label). If it holds less than ``keep_ratio`` of the voxels, or no cluster exists, nothing changes. Otherwise the original points
    within ``radius_scale · eps_m`` of a voxel of the cluster (a KD-tree query) are kept, unless fewer
    than ``keep_ratio`` of the points or fewer than ``min_points`` would remain.
    """
    n = len(points)
    if n < params.min_points:
        return None
    vox, inv = _voxel_average(points, params.voxel_m)
    labels = dbscan_labels(vox, params.eps_m, params.min_samples, params.backend)
    clustered = labels[labels >= 0]
    if clustered.size == 0:
        return None
    counts = np.bincount(clustered)
    best = int(np.argmax(counts))
    if counts[best] < params.keep_ratio * len(vox):
        return None
    radius = params.radius_scale * params.eps_m
    member = labels == best
    # A point lies in the same voxel cube as its voxel's mean, so within one voxel diagonal of it:
    # when that is inside the radius, only points of other voxels need the KD-tree query.
    keep = member[inv] if params.voxel_m * np.sqrt(3.0) <= radius else np.zeros(n, dtype=bool)
    ask = np.flatnonzero(~keep)
    if ask.size:
        dist, _ = cKDTree(vox[member]).query(
            np.stack([points[ask, k].astype(np.float64) for k in range(3)], axis=1),
            k=1,
            distance_upper_bound=radius * (1.0 + 1e-9),
        )
        keep[ask] = dist <= radius
    kept = int(np.count_nonzero(keep))
    if kept < params.keep_ratio * n or kept < params.min_points:
        return None
    return keep


def _sortable(a: np.ndarray) -> np.ndarray:
    """float32 → uint32 keys with the same order (-0.0 counts as +0.0; no NaN).

    The usual bit trick: flip every bit of a negative value, only the sign bit of a positive one.
    """
    b = (a + np.float32(0.0)).view(np.int32)
    flip = (b >> np.int32(31)) | np.int32(-0x80000000)
    return (b ^ flip).view(np.uint32)


def lex_order(points: np.ndarray) -> np.ndarray:
    """Indices that sort K×3 points lexicographically (x, then y, then z); ties between equal points
    keep no particular order (they are the same point)."""
    x, y = points[:, 0], points[:, 1]
    if np.little_endian:
        # One uint64 per point with x's key in the high half: the (y, x) uint32 pairs, read as one.
        kxy = _sortable(np.stack((y, x), axis=1)).view(np.uint64).reshape(-1)
    else:
        kxy = (_sortable(x).astype(np.uint64) << np.uint64(32)) | _sortable(y).astype(np.uint64)
    order = np.argsort(kxy)
    ks = kxy[order]
    if ks.size > 1 and bool((ks[1:] == ks[:-1]).any()):
        order = np.lexsort((points[:, 2], y, x))
    return order


def _first_per_key(keys: np.ndarray) -> np.ndarray:
    """Sorted positions of the first occurrence of every distinct non-negative int64 key."""
    n = keys.size
    bits = max(1, int(n - 1).bit_length())
    if keys.size and int(keys.max()) < (1 << (63 - bits)):
        packed = np.sort((keys << np.int64(bits)) | np.arange(n, dtype=np.int64))
        k = packed >> np.int64(bits)
        starts = np.empty(n, dtype=bool)
        starts[0] = True
        np.not_equal(k[1:], k[:-1], out=starts[1:])
        first = np.zeros(n, dtype=bool)
        first[packed[starts] & np.int64((1 << bits) - 1)] = True
        return np.flatnonzero(first)
    _, first = np.unique(keys, return_index=True)
    return np.sort(first)


def downsample_index(points: np.ndarray, voxel_m: float, max_points: int) -> np.ndarray | None:
    """Indices of :func:`voxel_downsample`'s output points, in output order (None: keep all)."""
    n = len(points)
    if n <= max_points:
        return None
    order = lex_order(points)
    keys = _voxel_keys(points, voxel_m, rounded=True)[order]
    kept = order[_first_per_key(keys)]
    m = kept.size
    if m > max_points:
        kept = kept[np.arange(max_points, dtype=np.int64) * (m - 1) // max(max_points - 1, 1)]
    return kept


def voxel_downsample(points: np.ndarray, voxel_m: float, max_points: int) -> np.ndarray:
    """At most ``max_points`` points, deterministically (mapper.md §6.6).

    Only when there are more than ``max_points``: sort lexicographically (x, then y, then z), keep the
    first point of every voxel (rounded index), and if still too many, take ``max_points`` uniformly
    spaced ones (indices ⌊i·(m − 1)/(max_points − 1)⌋ over the m sorted survivors, the exact form of an
    integer ``linspace``). No averaging: the output points are input points.
    """
    idx = downsample_index(points, voxel_m, max_points)
    return points if idx is None else points[idx]


def _take(points: np.ndarray, sel: np.ndarray) -> np.ndarray:
    """``points[sel]`` keeping the column-contiguous (x, y, z rows) layout of :func:`mask_points`."""
    rows = points.T
    if sel.dtype == np.bool_:
        return np.compress(sel, rows, axis=1).T
    return np.take(rows, sel, axis=1).T


@dataclass(frozen=True, eq=False)
class Support:
    """The 3D support of one detection.

    Attributes:
        n_valid: Valid mask pixels (finite point, confidence above the threshold).
        mean_confidence: Mean confidence c̄ of those valid points (0 when there are none).
        points: The filtered points (all of them; float32, camera frame).
        iqr_filtered: The depth filter removed points.
        dbscan_applied: A DBSCAN cleaning result replaced the support.
        drop: Why the detection cannot become an observation (empty when it can).
    """

    n_valid: int
    mean_confidence: float
    points: np.ndarray
    iqr_filtered: bool
    dbscan_applied: bool
    drop: str


def lift_support(frame: FramePoints, pixels: np.ndarray, cfg: LiftConfig, *, is_keyframe: bool) -> Support:
    """Points of a mask, depth-filtered and (on keyframes, by default) DBSCAN-cleaned.

    Args:
        frame: The frame's pointmap.
        pixels: Flat pointmap indices of the mask's pixels.
        cfg: Lift settings.
        is_keyframe: The frame is a keyframe (the keyframe re-clean runs).
    """
    pts, conf = mask_points(frame, pixels)
    n_valid = len(pts)
    mean_conf = float(conf.mean(dtype=np.float64)) if n_valid else 0.0
    if n_valid < cfg.min_points:
        return Support(
            n_valid, mean_conf, pts, False, False, f"few_points: {n_valid} valid < {cfg.min_points}"
        )
    keep = _depth_keep(pts, cfg)
    iqr_filtered = keep is not None
    if keep is not None:
        pts = _take(pts, keep)
        if len(pts) < cfg.min_points:
            return Support(
                n_valid,
                mean_conf,
                pts,
                True,
                False,
                f"few_points_after_depth_filter: {len(pts)} < {cfg.min_points}",
            )
    applied = False
    passes: list[DbscanParams] = []
    if cfg.dbscan_every_frame:
        passes.append(DbscanParams.per_observation(cfg))
    if is_keyframe and cfg.dbscan_keyframes:
        passes.append(DbscanParams.keyframe(cfg))
    for params in passes:
        clean = dbscan_clean(pts, params)
        if clean is not None:
            pts = _take(pts, clean)
            applied = True
    return Support(n_valid, mean_conf, pts, iqr_filtered, applied, "")
