"""Unit quaternions in ``xyzw`` order (the TUM / ROS / scipy order, not gtsam's or evo's ``wxyz``)."""

from __future__ import annotations

import numpy as np

from fslam.geom.errors import GeomError

__all__ = ["R_from_quat_xyzw", "T_from_quat_xyzw", "quat_xyzw_from_R", "quat_xyzw_from_T"]


def R_from_quat_xyzw(quat_xyzw: np.ndarray, *, what: str = "quaternion", tol: float = 1e-3) -> np.ndarray:
    """Rotation matrix of a quaternion ``[x, y, z, w]``.

    The quaternion is normalised first; one whose norm is off by more than ``tol`` (or non-finite)
    is rejected because it is almost certainly a parsing or ordering error.

    Raises:
        GeomError: Non-finite, zero or clearly non-unit quaternion (``what`` names it).
    """
    q = np.asarray(quat_xyzw, dtype=np.float64).reshape(4)
    if not np.all(np.isfinite(q)):
        raise GeomError(f"{what}: quaternion has non-finite entries {q.tolist()}")
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > tol:
        raise GeomError(f"{what}: quaternion norm is {n:.6f}, expected 1 (order is x y z w)")
    x, y, z, w = q / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_xyzw_from_R(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``[x, y, z, w]`` of a rotation matrix, with ``w >= 0`` (Shepperd's method)."""
    m = np.asarray(R, dtype=np.float64)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0.0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s])
    q /= np.linalg.norm(q)
    if q[3] < 0.0:
        q = -q
    return q


def T_from_quat_xyzw(t_m: np.ndarray, quat_xyzw: np.ndarray, *, what: str = "pose") -> np.ndarray:
    """4×4 float64 transform from a translation in metres and a quaternion ``[x, y, z, w]``."""
    t = np.asarray(t_m, dtype=np.float64).reshape(3)
    if not np.all(np.isfinite(t)):
        raise GeomError(f"{what}: translation has non-finite entries {t.tolist()}")
    T = np.eye(4)
    T[:3, :3] = R_from_quat_xyzw(quat_xyzw, what=what)
    T[:3, 3] = t
    return T


def quat_xyzw_from_T(T: np.ndarray) -> np.ndarray:
    """Quaternion ``[x, y, z, w]`` (``w >= 0``) of the rotation block of a 4×4 transform."""
    return quat_xyzw_from_R(T[:3, :3])
