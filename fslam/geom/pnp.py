"""Camera pose from 3D-2D(-depth) correspondences: seeded PnP RANSAC and a robust Gauss-Newton refinement.

The refinement minimises, over ``T_cam_ref``, the reprojection error of reference-frame 3D points in
the camera image (pixels, σ = ``sigma_px``) plus, where the camera has a depth reading at the matched
keypoint, the depth error (metres, σ(z) = ``depth_sigma_m + depth_sigma_quad * z²``, the Kinect noise
model of Khoshelham & Elberink 2012), both under a Huber kernel. This is the calibrated "pixel + depth"
residual of the reference's tracker applied to sparse features. Extra residual blocks (e.g. dense ICP)
can be added through :func:`gauss_newton_pose`.
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from fslam.geom.se3 import exp_se3, make_T, transform_points
from fslam.msgs import CameraIntrinsics

__all__ = [
    "CHI2_2DOF",
    "CHI2_3DOF",
    "FeatureResidualModel",
    "LinearBlock",
    "PnpRansacResult",
    "PnpSolver",
    "cross3",
    "feature_block",
    "feature_chi2",
    "gauss_newton_pose",
    "pnp_ransac",
    "pose_information",
]

#: 95 % chi-square quantiles for 2 (pixel) and 3 (pixel + depth) degrees of freedom.
CHI2_2DOF = 5.991
CHI2_3DOF = 7.815


class PnpSolver(enum.StrEnum):
    """Minimal solver inside ``cv2.solvePnPRansac``."""

    AP3P = "ap3p"
    P3P = "p3p"
    EPNP = "epnp"


_PNP_FLAGS = {
    PnpSolver.AP3P: cv2.SOLVEPNP_AP3P,
    PnpSolver.P3P: cv2.SOLVEPNP_P3P,
    PnpSolver.EPNP: cv2.SOLVEPNP_EPNP,
}


@dataclass(frozen=True, eq=False)
class PnpRansacResult:
    """Outcome of :func:`pnp_ransac`.

    Attributes:
        ok: A pose with at least ``min_inliers`` inliers was found.
        T_cam_ref: 4×4 float64 pose mapping reference-frame points into the camera frame.
        inliers: Boolean mask over the correspondences.
    """

    ok: bool
    T_cam_ref: np.ndarray
    inliers: np.ndarray


def pnp_ransac(
    points_ref: np.ndarray,
    uv_px: np.ndarray,
    camera: CameraIntrinsics,
    *,
    iterations: int,
    reproj_px: float,
    confidence: float,
    min_inliers: int,
    seed: int,
    solver: PnpSolver = PnpSolver.AP3P,
) -> PnpRansacResult:
    """Seeded ``cv2.solvePnPRansac`` (minimal ``solver`` per sample, re-estimated on the inliers).

    The OpenCV RNG is seeded with ``seed`` right before the call, so the result is a pure function of
    the inputs.
    """
    n = len(points_ref)
    none = PnpRansacResult(False, np.eye(4), np.zeros(n, dtype=bool))
    if n < max(4, min_inliers):
        return none
    cv2.setRNGSeed(int(seed))
    ok, rvec, tvec, inl = cv2.solvePnPRansac(
        np.ascontiguousarray(points_ref, dtype=np.float64),
        np.ascontiguousarray(uv_px, dtype=np.float64),
        camera.K(),
        None,
        iterationsCount=int(iterations),
        reprojectionError=float(reproj_px),
        confidence=float(confidence),
        flags=_PNP_FLAGS[PnpSolver(solver)],
    )
    if not ok or inl is None or len(inl) < min_inliers:
        return none
    if not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))):
        return none
    mask = np.zeros(n, dtype=bool)
    mask[inl.ravel()] = True
    R, _ = cv2.Rodrigues(rvec)
    return PnpRansacResult(True, make_T(R, tvec.ravel()), mask)


@dataclass(frozen=True)
class FeatureResidualModel:
    """Noise model of the sparse feature residuals.

    Attributes:
        sigma_px: Keypoint standard deviation in pixels.
        depth_sigma_m: Constant term of the depth standard deviation in metres.
        depth_sigma_quad: Quadratic term (per metre) of the depth standard deviation.
        huber_k: Huber threshold on the whitened residual norm.
        use_depth: Add the depth residual where the camera has depth at the keypoint.
    """

    sigma_px: float = 1.0
    depth_sigma_m: float = 0.003
    depth_sigma_quad: float = 0.002
    huber_k: float = 1.345
    use_depth: bool = True


@dataclass(frozen=True, eq=False)
class LinearBlock:
    """A linearised residual block: whitened residuals ``r`` (M×d) and Jacobians ``J`` (M×d×6)."""

    r: np.ndarray
    J: np.ndarray


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of two N×3 arrays (faster than ``np.cross`` for this shape)."""
    out = np.empty(a.shape)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def feature_block(
    T_cam_ref: np.ndarray,
    points_ref: np.ndarray,
    uv_px: np.ndarray,
    depth_obs_m: np.ndarray,
    camera: CameraIntrinsics,
    model: FeatureResidualModel,
) -> LinearBlock:
    """Whitened residuals ``[du, dv, dz]`` and their Jacobians for N correspondences.

    ``depth_obs_m`` is the camera's depth at each keypoint (0 = none); rows without depth (or with
    ``use_depth`` off) have a zero depth residual and Jacobian.
    """
    P = transform_points(T_cam_ref, points_ref)
    x, y = P[:, 0], P[:, 1]
    z = np.maximum(P[:, 2], 1e-6)
    iz = 1.0 / z
    inv_s = 1.0 / model.sigma_px
    fxs = camera.fx * inv_s
    fys = camera.fy * inv_s
    xn = x * iz
    yn = y * iz
    n = len(P)
    r = np.zeros((n, 3))
    r[:, 0] = (camera.fx * xn + camera.cx - uv_px[:, 0]) * inv_s
    r[:, 1] = (camera.fy * yn + camera.cy - uv_px[:, 1]) * inv_s
    # Rows [P × a, a] with a_u = fxs/z [1, 0, -x/z] and a_v = fys/z [0, 1, -y/z].
    J = np.zeros((n, 3, 6))
    au = fxs * iz
    av = fys * iz
    J[:, 0, 0] = -au * xn * y
    J[:, 0, 1] = au * (z + x * xn)
    J[:, 0, 2] = -au * y
    J[:, 0, 3] = au
    J[:, 0, 5] = -au * xn
    J[:, 1, 0] = -av * (z + y * yn)
    J[:, 1, 1] = av * x * yn
    J[:, 1, 2] = av * x
    J[:, 1, 4] = av
    J[:, 1, 5] = -av * yn
    if model.use_depth:
        has = depth_obs_m > 0.0
        zo = np.where(has, depth_obs_m, 1.0)
        # The residual compares two noisy depths (reference point and observation): √2 σ(z).
        inv_sd = np.where(
            has, 1.0 / (np.sqrt(2.0) * (model.depth_sigma_m + model.depth_sigma_quad * zo * zo)), 0.0
        )
        r[:, 2] = (P[:, 2] - depth_obs_m) * inv_sd
        J[:, 2, 0] = y * inv_sd
        J[:, 2, 1] = -x * inv_sd
        J[:, 2, 5] = inv_sd
    return LinearBlock(r, J)


def feature_chi2(block: LinearBlock) -> np.ndarray:
    """Squared whitened residual norm per correspondence."""
    return np.einsum("ij,ij->i", block.r, block.r)


def gauss_newton_pose(
    T0: np.ndarray,
    linearise: Callable[[np.ndarray], Sequence[tuple[LinearBlock, float]]],
    *,
    iterations: int,
    tol: float = 1e-7,
    damping: float = 1e-6,
) -> tuple[np.ndarray, int]:
    """Robust Gauss-Newton over a 6-dof pose with left updates ``T ← exp(δ) T``.

    Args:
        T0: Initial 4×4 pose.
        linearise: Returns, at a pose, the residual blocks with their Huber threshold each.
        iterations: Maximum iterations.
        tol: Stop when the update norm falls below this.
        damping: Levenberg damping added to the normal equations' diagonal (relative).

    Returns:
        The refined pose and the number of iterations run.
    """
    T = np.array(T0, dtype=np.float64)
    done = 0
    for it in range(1, iterations + 1):
        done = it
        H = np.zeros((6, 6))
        g = np.zeros(6)
        for block, huber_k in linearise(T):
            m, d = block.r.shape[:2]
            if m == 0:
                continue
            norm = np.sqrt(np.einsum("ij,ij->i", block.r, block.r))
            w = np.where(norm <= huber_k, 1.0, huber_k / np.maximum(norm, 1e-12))
            Jf = block.J.reshape(m * d, 6)
            rf = block.r.reshape(m * d)
            wf = np.repeat(w, d)
            Jw = Jf * wf[:, None]
            H += Jw.T @ Jf
            g += Jw.T @ rf
        if not np.any(H):
            break
        H[np.diag_indices(6)] *= 1.0 + damping
        try:
            delta = -np.linalg.solve(H, g)
        except np.linalg.LinAlgError:
            break
        T = exp_se3(delta) @ T
        if float(np.linalg.norm(delta)) < tol:
            break
    return T, done


def pose_information(blocks: Sequence[tuple[LinearBlock, float]]) -> np.ndarray:
    """Information ``JᵀWJ`` of a pose from whitened residual blocks at the solution.

    ``W`` holds each residual's Huber weight (``min(1, k / ‖r‖)``, as in the Gauss-Newton that found
    the pose), so down-weighted correspondences count as little as they did in the fit. The
    Jacobians are those of a left perturbation ``Exp(δ) · T_cam_ref``; the same matrix is the
    information of ``T_ref_cam = T_cam_ref⁻¹`` under a right perturbation (``ε = -δ``), the
    convention of a gtsam between-factor on ``T_ref_cam``. Tangent order [rotation, translation].
    """
    H = np.zeros((6, 6))
    for block, huber_k in blocks:
        m, d = block.r.shape[:2]
        if m == 0:
            continue
        norm = np.sqrt(np.einsum("ij,ij->i", block.r, block.r))
        w = np.where(norm <= huber_k, 1.0, huber_k / np.maximum(norm, 1e-12))
        Jf = block.J.reshape(m * d, 6)
        H += (Jf * np.repeat(w, d)[:, None]).T @ Jf
    return 0.5 * (H + H.T)
