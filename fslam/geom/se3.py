"""SE(3) helpers on 4×4 float64 homogeneous matrices.

Convention: ``T_a_b`` maps coordinates in frame ``b`` to frame ``a`` (``p_a = T_a_b @ p_b``), so
``T_world_cam`` is the camera-to-world pose and ``T_a_b @ T_b_c == T_a_c``. Tangent vectors follow
gtsam's order ``[rotation (3), translation (3)]`` in radians and metres, and perturbations are applied
on the left (``exp(xi) @ T``).
"""

from __future__ import annotations

import math

import numpy as np

from fslam.geom.errors import GeomError

__all__ = [
    "check_T",
    "exp_se3",
    "exp_so3",
    "hat",
    "inv_T",
    "log_se3",
    "log_so3",
    "make_T",
    "project_to_rotation",
    "rotation_angle_rad",
    "transform_points",
]

_SMALL = 1e-10


def hat(w: np.ndarray) -> np.ndarray:
    """The 3×3 skew-symmetric matrix of a 3-vector (``hat(w) @ v == cross(w, v)``)."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]], dtype=np.float64)


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Build a 4×4 float64 transform from a 3×3 rotation and a translation in metres."""
    T = np.eye(4, dtype=np.float64)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def inv_T(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4×4 transform (``inv_T(T_a_b) == T_b_a``)."""
    R = T[:3, :3]
    out = np.eye(4, dtype=np.float64)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


def transform_points(T_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Map N×3 points from frame ``b`` to frame ``a``."""
    return points_b @ T_a_b[:3, :3].T + T_a_b[:3, 3]


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: rotation matrix of an axis-angle vector in radians."""
    w = np.asarray(w, dtype=np.float64)
    th = float(np.linalg.norm(w))
    W = hat(w)
    if th < _SMALL:
        return np.eye(3) + W + 0.5 * W @ W
    return np.eye(3) + math.sin(th) / th * W + (1.0 - math.cos(th)) / th**2 * (W @ W)


def log_so3(R: np.ndarray) -> np.ndarray:
    """Axis-angle vector (radians) of a rotation matrix; stable near 0 and π."""
    cos_th = float(np.clip((np.trace(R) - 1.0) * 0.5, -1.0, 1.0))
    th = math.acos(cos_th)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-6:
        return 0.5 * v
    if math.pi - th < 1e-4:
        # Near π the antisymmetric part vanishes: take the axis from the symmetric part.
        # Symmetric part = cos(th) I + (1 - cos(th)) a a^T.
        B = (0.5 * (R + R.T) - cos_th * np.eye(3)) / (1.0 - cos_th)
        k = int(np.argmax(np.diag(B)))
        axis = B[k] / math.sqrt(max(B[k, k], 1e-300))
        axis /= np.linalg.norm(axis)
        if np.dot(axis, v) < 0.0:
            axis = -axis
        return th * axis
    return th / (2.0 * math.sin(th)) * v


def _left_jacobian(w: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(w))
    W = hat(w)
    if th < _SMALL:
        return np.eye(3) + 0.5 * W + (W @ W) / 6.0
    return np.eye(3) + (1.0 - math.cos(th)) / th**2 * W + (th - math.sin(th)) / th**3 * (W @ W)


def exp_se3(xi: np.ndarray) -> np.ndarray:
    """Exponential map of a twist ``[rot (3), trans (3)]`` to a 4×4 transform."""
    xi = np.asarray(xi, dtype=np.float64).reshape(6)
    w, v = xi[:3], xi[3:]
    return make_T(exp_so3(w), _left_jacobian(w) @ v)


def log_se3(T: np.ndarray) -> np.ndarray:
    """Logarithm of a 4×4 rigid transform as a twist ``[rot (3), trans (3)]``."""
    w = log_so3(T[:3, :3])
    v = np.linalg.solve(_left_jacobian(w), T[:3, 3])
    return np.concatenate([w, v])


def rotation_angle_rad(R: np.ndarray) -> float:
    """Rotation angle of a 3×3 rotation matrix in radians, in [0, π]."""
    return float(np.linalg.norm(log_so3(R)))


def project_to_rotation(M: np.ndarray) -> np.ndarray:
    """Nearest rotation matrix (Frobenius) to a 3×3 matrix, with the reflection removed."""
    U, _, Vt = np.linalg.svd(M)
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(U @ Vt)) or 1.0
    return U @ D @ Vt


def check_T(T: np.ndarray, what: str, *, tol: float = 1e-6) -> np.ndarray:
    """Validate a rigid 4×4 transform and return it as float64.

    Args:
        T: The candidate transform.
        what: Names the transform in the error (e.g. ``"groundtruth.txt line 3"``).
        tol: Allowed deviation of ``R.T @ R`` from identity and of the last row from ``[0 0 0 1]``.

    Raises:
        GeomError: Wrong shape, a non-finite entry, or a non-rigid matrix.
    """
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise GeomError(f"{what}: expected a 4×4 transform, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise GeomError(f"{what}: transform has non-finite entries")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > tol or abs(np.linalg.det(R) - 1.0) > tol:
        raise GeomError(f"{what}: rotation block is not orthonormal with determinant +1")
    if np.abs(T[3] - np.array([0.0, 0.0, 0.0, 1.0])).max() > tol:
        raise GeomError(f"{what}: last row is {T[3].tolist()}, expected [0, 0, 0, 1]")
    return T
