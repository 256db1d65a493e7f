"""Similarity transforms and Umeyama alignment.

A :class:`Sim3` ``S_a_b`` maps points of frame ``b`` to frame ``a`` as ``p_a = s * R @ p_b + t``; its
4×4 matrix is ``[[s R, t], [0, 1]]``. (gtsam's ``Similarity3`` stores the same group element but its
``matrix()`` is ``[[R, t'], [0, 1/s]]`` with ``t = s t'``; :mod:`fslam.optimize` converts.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fslam.geom.errors import GeomError
from fslam.geom.se3 import make_T

__all__ = ["Sim3", "umeyama"]


@dataclass(frozen=True, eq=False)
class Sim3:
    """A similarity transform ``p_a = scale * R @ p_b + t``.

    Attributes:
        R: 3×3 float64 rotation.
        t: 3 float64 translation in metres (of frame ``a``).
        scale: Positive scale factor (1 for a rigid transform).
    """

    R: np.ndarray
    t: np.ndarray
    scale: float = 1.0

    @staticmethod
    def identity() -> Sim3:
        """The identity similarity."""
        return Sim3(np.eye(3), np.zeros(3), 1.0)

    @staticmethod
    def from_T(T: np.ndarray, scale: float = 1.0) -> Sim3:
        """A similarity with the rotation and translation of a rigid 4×4 transform and a scale."""
        return Sim3(np.array(T[:3, :3], dtype=np.float64), np.array(T[:3, 3], dtype=np.float64), float(scale))

    def matrix(self) -> np.ndarray:
        """The 4×4 matrix ``[[s R, t], [0, 1]]``."""
        M = np.eye(4)
        M[:3, :3] = self.scale * self.R
        M[:3, 3] = self.t
        return M

    def rigid(self) -> np.ndarray:
        """The 4×4 rigid part ``[[R, t], [0, 1]]`` (scale dropped, as when saving a Sim3 trajectory)."""
        return make_T(self.R, self.t)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map N×3 points (or one 3-vector) from frame ``b`` to frame ``a``."""
        return self.scale * (np.asarray(points) @ self.R.T) + self.t

    def apply_to_pose(self, T_b_c: np.ndarray) -> np.ndarray:
        """Map a rigid pose ``T_b_c`` into frame ``a`` (rotation composed, position mapped, unit scale)."""
        out = np.eye(4)
        out[:3, :3] = self.R @ T_b_c[:3, :3]
        out[:3, 3] = self.apply(T_b_c[:3, 3])
        return out

    def inverse(self) -> Sim3:
        """``S_b_a`` for ``S_a_b``."""
        Rt = self.R.T
        return Sim3(Rt, -(Rt @ self.t) / self.scale, 1.0 / self.scale)

    def compose(self, other: Sim3) -> Sim3:
        """``S_a_c = S_a_b.compose(S_b_c)``."""
        return Sim3(self.R @ other.R, self.scale * (self.R @ other.t) + self.t, self.scale * other.scale)


def umeyama(src: np.ndarray, dst: np.ndarray, *, with_scale: bool) -> Sim3:
    """Least-squares similarity (or rigid) transform mapping ``src`` points onto ``dst`` points.

    Umeyama (1991), "Least-squares estimation of transformation parameters between two point
    patterns": minimises ``sum ||dst_i - (s R src_i + t)||^2``. The SVD solution is corrected for
    reflections (``det(R) = +1`` always).

    Args:
        src: N×3 points in frame ``b``.
        dst: N×3 corresponding points in frame ``a``.
        with_scale: Estimate the scale (Sim3); otherwise scale is fixed to 1 (SE3).

    Returns:
        ``S_a_b`` with ``dst ≈ S_a_b.apply(src)``.

    Raises:
        GeomError: Shapes differ, fewer than 3 points, non-finite input, or degenerate (all points equal).
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.ndim != 2 or src.shape[1] != 3 or src.shape != dst.shape:
        raise GeomError(f"umeyama: expected two N×3 arrays of equal shape, got {src.shape} and {dst.shape}")
    n = src.shape[0]
    if n < 3:
        raise GeomError(f"umeyama: need at least 3 point pairs, got {n}")
    if not (np.all(np.isfinite(src)) and np.all(np.isfinite(dst))):
        raise GeomError("umeyama: non-finite points")
    mu_s = src.mean(axis=0)
    mu_d = dst.mean(axis=0)
    xs = src - mu_s
    xd = dst - mu_d
    var_s = float((xs * xs).sum() / n)
    if var_s <= 0.0:
        raise GeomError("umeyama: source points are all identical")
    cov = xd.T @ xs / n
    U, d, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0.0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    scale = float(np.trace(np.diag(d) @ S) / var_s) if with_scale else 1.0
    t = mu_d - scale * (R @ mu_s)
    return Sim3(R, t, scale)
