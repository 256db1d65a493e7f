"""Axis-aligned boxes, the PCA oriented box, box transforms and axis-aligned 3D IoU.

Everything is in metres. A box is always stored axis-aligned (min / max corners in a named frame); an
oriented box exists only as an intermediate of :func:`obb_hull_aabb`, the OpenFunGraph ground-truth box
(evaluation.md §1.2: Open3D's default, PCA-based oriented box of the points, of which only the axis-aligned
min / max corners are used).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from fslam.graph.errors import GraphError

__all__ = [
    "AABB",
    "OrientedBox",
    "aabb_arrays",
    "check_transform",
    "iou_aabb",
    "iou_matrix",
    "obb_hull_aabb",
    "pca_obb",
    "tight_aabb",
    "transform_points",
]

Vec3 = tuple[float, float, float]

#: Hull coordinates closer than this (metres) to the tight box are snapped onto it, so that a flat or
#: axis-aligned point set keeps exactly zero extent instead of rounding noise from the eigenvectors.
SNAP_TOLERANCE_M = 1e-9

#: Off-diagonal covariance entries at most this fraction of the largest variance count as zero in the PCA.
COVARIANCE_TOLERANCE = 1e-9


def _vec3(value: object, what: str) -> Vec3:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (3,):
        raise GraphError(f"{what}: expected 3 numbers, got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise GraphError(f"{what}: coordinates must be finite, got {value!r}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


@dataclass(frozen=True)
class AABB:
    """An axis-aligned box in metres.

    Attributes:
        min_xyz: Minimum corner.
        max_xyz: Maximum corner (each coordinate ≥ the minimum; equal means zero extent).
        frame: Name of the frame the corners are expressed in.
    """

    min_xyz: Vec3
    max_xyz: Vec3
    frame: str = "world"

    def __post_init__(self) -> None:
        lo = _vec3(self.min_xyz, f"box in frame '{self.frame}' min_xyz")
        hi = _vec3(self.max_xyz, f"box in frame '{self.frame}' max_xyz")
        if any(b < a for a, b in zip(lo, hi, strict=True)):
            raise GraphError(f"box in frame '{self.frame}': max {hi} is below min {lo}")
        object.__setattr__(self, "min_xyz", lo)
        object.__setattr__(self, "max_xyz", hi)

    @staticmethod
    def from_points(points: np.ndarray, frame: str = "world") -> AABB:
        """The tight box of an N×3 point set (N ≥ 1)."""
        return tight_aabb(points, frame)

    @property
    def extent(self) -> Vec3:
        """Edge lengths along x, y, z."""
        return (
            self.max_xyz[0] - self.min_xyz[0],
            self.max_xyz[1] - self.min_xyz[1],
            self.max_xyz[2] - self.min_xyz[2],
        )

    @property
    def center(self) -> Vec3:
        """Centre point."""
        return (
            0.5 * (self.min_xyz[0] + self.max_xyz[0]),
            0.5 * (self.min_xyz[1] + self.max_xyz[1]),
            0.5 * (self.min_xyz[2] + self.max_xyz[2]),
        )

    @property
    def volume(self) -> float:
        """Volume in cubic metres (0 for a flat box)."""
        ex = self.extent
        return ex[0] * ex[1] * ex[2]

    def corners(self) -> np.ndarray:
        """The 8 corners as an 8×3 array (x varies slowest)."""
        lo, hi = self.min_xyz, self.max_xyz
        return np.array(
            [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])],
            dtype=np.float64,
        )

    def transformed(self, T: np.ndarray, scale: float = 1.0, frame: str | None = None) -> AABB:
        """The axis-aligned box of this box's 8 corners mapped by ``x' = scale * T[:3,:3] x + T[:3,3]``."""
        pts = transform_points(self.corners(), T, scale)
        return AABB(
            tuple(pts.min(axis=0).tolist()),  # type: ignore[arg-type]
            tuple(pts.max(axis=0).tolist()),  # type: ignore[arg-type]
            self.frame if frame is None else frame,
        )

    def to_json(self) -> dict[str, list[float]]:
        """``{"min": [x, y, z], "max": [x, y, z]}``."""
        return {"min": list(self.min_xyz), "max": list(self.max_xyz)}


@dataclass(frozen=True, eq=False)
class OrientedBox:
    """An oriented box: ``center + R @ (u * half_extent)`` for ``u`` in the unit cube ``[-1, 1]^3``.

    Attributes:
        center: Centre, 3 floats.
        R: 3×3 rotation whose columns are the box axes.
        half_extent: Half edge lengths along the box axes.
    """

    center: np.ndarray
    R: np.ndarray
    half_extent: np.ndarray

    def corners(self) -> np.ndarray:
        """The 8 corners as an 8×3 array."""
        signs = np.array(
            [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64
        )
        return self.center + (signs * self.half_extent) @ self.R.T


def _as_points(points: np.ndarray, what: str = "points") -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise GraphError(f"{what}: expected an N×3 array, got shape {pts.shape}")
    if pts.shape[0] == 0:
        raise GraphError(f"{what}: no points")
    if not np.all(np.isfinite(pts)):
        raise GraphError(f"{what}: coordinates must be finite")
    return pts


def tight_aabb(points: np.ndarray, frame: str = "world") -> AABB:
    """Per-axis min and max of an N×3 point set: the HH ground-truth box (evaluation.md §1.2)."""
    pts = _as_points(points)
    return AABB(tuple(pts.min(axis=0).tolist()), tuple(pts.max(axis=0).tolist()), frame)  # type: ignore[arg-type]


def pca_obb(points: np.ndarray, *, use_hull: bool = True) -> OrientedBox:
    """The PCA oriented box of a point set, as Open3D's default (non-robust) oriented box builds it.

    The axes are the eigenvectors of the covariance of the convex-hull vertices (``use_hull``; Open3D
    computes the hull with qhull first) or of all points; the extent is the range of the points projected
    onto those axes. Off-diagonal covariance entries below :data:`COVARIANCE_TOLERANCE` of the largest
    variance are zeroed first, so an axis-aligned set with two equal spreads keeps its axes instead of
    turning on rounding noise (Open3D has no such guard; evaluation.md §7.8). When the hull cannot be built
    (fewer than 4 points, or all points coplanar or collinear, where Open3D raises) the covariance of all
    points is used instead.

    Args:
        points: N×3 points, N ≥ 1.
        use_hull: PCA over the convex-hull vertices (Open3D) instead of over all points.
    """
    pts = _as_points(points)
    basis = pts
    if use_hull and pts.shape[0] >= 4:
        try:
            hull = ConvexHull(pts)
        except (QhullError, ValueError):
            hull = None
        if hull is not None:
            basis = pts[hull.vertices]
    mean = basis.mean(axis=0)
    centered = basis - mean
    cov = centered.T @ centered / basis.shape[0]
    # Off-diagonal rounding noise would rotate the axes of a set with equal spreads (a square section)
    # by up to 45 degrees; entries this small relative to the largest variance are taken as zero.
    scale = float(np.max(np.abs(np.diag(cov)))) if cov.size else 0.0
    off = ~np.eye(3, dtype=bool)
    cov[off & (np.abs(cov) <= COVARIANCE_TOLERANCE * scale)] = 0.0
    _, vecs = np.linalg.eigh(cov)
    R = vecs[:, ::-1].copy()
    if np.linalg.det(R) < 0:
        R[:, 2] = -R[:, 2]
    proj = pts @ R
    lo = proj.min(axis=0)
    hi = proj.max(axis=0)
    center = R @ (0.5 * (lo + hi))
    return OrientedBox(center=center, R=R, half_extent=0.5 * (hi - lo))


def obb_hull_aabb(points: np.ndarray, frame: str = "world", *, use_hull: bool = True) -> AABB:
    """The OpenFunGraph ground-truth box: the axis-aligned hull of the PCA oriented box of ``points``.

    It contains the tight box; coordinates within :data:`SNAP_TOLERANCE_M` of the tight box are snapped
    onto it (a flat, single-point or axis-aligned set keeps its exact extent).
    """
    pts = _as_points(points)
    obb = pca_obb(pts, use_hull=use_hull)
    corners = obb.corners()
    lo = np.minimum(corners.min(axis=0), pts.min(axis=0))
    hi = np.maximum(corners.max(axis=0), pts.max(axis=0))
    t_lo = pts.min(axis=0)
    t_hi = pts.max(axis=0)
    lo = np.where(t_lo - lo < SNAP_TOLERANCE_M, t_lo, lo)
    hi = np.where(hi - t_hi < SNAP_TOLERANCE_M, t_hi, hi)
    return AABB(tuple(lo.tolist()), tuple(hi.tolist()), frame)  # type: ignore[arg-type]


def check_transform(T: np.ndarray, scale: float = 1.0, what: str = "transform") -> np.ndarray:
    """Validate a 4×4 transform (finite, last row ``0 0 0 1``) and a positive finite scale."""
    M = np.asarray(T, dtype=np.float64)
    if M.shape != (4, 4):
        raise GraphError(f"{what}: expected a 4×4 matrix, got shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise GraphError(f"{what}: matrix entries must be finite")
    if not np.allclose(M[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise GraphError(f"{what}: last row must be [0, 0, 0, 1], got {M[3].tolist()}")
    if not (math.isfinite(scale) and scale > 0):
        raise GraphError(f"{what}: scale must be positive and finite, got {scale!r}")
    return M


def transform_points(points: np.ndarray, T: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """Map N×3 points by ``x' = scale * T[:3,:3] @ x + T[:3,3]``.

    For a Sim(3) ``(s, R, t)`` from Umeyama alignment pass ``T = [[R, t], [0, 1]]`` and ``scale = s``, or
    ``T = [[s R, t], [0, 1]]`` and ``scale = 1``.
    """
    M = check_transform(T, scale)
    pts = np.asarray(points, dtype=np.float64)
    return scale * (pts @ M[:3, :3].T) + M[:3, 3]


def aabb_arrays(boxes: list[AABB] | tuple[AABB, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Stack boxes into (N×3 minima, N×3 maxima)."""
    if not boxes:
        return np.zeros((0, 3)), np.zeros((0, 3))
    return (
        np.array([b.min_xyz for b in boxes], dtype=np.float64),
        np.array([b.max_xyz for b in boxes], dtype=np.float64),
    )


def iou_matrix(a_min: np.ndarray, a_max: np.ndarray, b_min: np.ndarray, b_max: np.ndarray) -> np.ndarray:
    """Axis-aligned 3D IoU of every box of A with every box of B (evaluation.md §1.4).

    Intersection volume from the per-axis overlap clamped at 0, over ``vol A + vol B − intersection``.
    A pair whose union is 0 (two zero-volume boxes) gets IoU 0, never NaN. Returns an N×M array.
    """
    a_min = np.asarray(a_min, dtype=np.float64).reshape(-1, 3)
    a_max = np.asarray(a_max, dtype=np.float64).reshape(-1, 3)
    b_min = np.asarray(b_min, dtype=np.float64).reshape(-1, 3)
    b_max = np.asarray(b_max, dtype=np.float64).reshape(-1, 3)
    lo = np.maximum(a_min[:, None, :], b_min[None, :, :])
    hi = np.minimum(a_max[:, None, :], b_max[None, :, :])
    inter = np.prod(np.clip(hi - lo, 0.0, None), axis=2)
    vol_a = np.prod(a_max - a_min, axis=1)
    vol_b = np.prod(b_max - b_min, axis=1)
    union = vol_a[:, None] + vol_b[None, :] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        iou = np.where(union > 0.0, inter / np.where(union > 0.0, union, 1.0), 0.0)
    return iou


def iou_aabb(a: AABB, b: AABB) -> float:
    """Axis-aligned 3D IoU of two boxes (0 for a zero union)."""
    am, aM = aabb_arrays([a])
    bm, bM = aabb_arrays([b])
    return float(iou_matrix(am, aM, bm, bM)[0, 0])
