"""Geometric verification of a keyframe pair from recorded keyframe features only (no images).

Two methods:

- ``pnp`` (default): brute-force ratio matches from ``a``'s 3D points to ``b``'s keypoints, seeded PnP
  RANSAC, then projection-guided matching and robust refinement over pixel + depth residuals
  (:mod:`fslam.geom.features`), giving ``T_b_a``. With ``both_directions`` the same is done from
  ``b`` to ``a`` and the two estimates must agree, which rejects most accidental consensus.
- ``rigid3d``: 3D-3D RANSAC over matches where both keypoints have depth (3-point Umeyama
  hypotheses, seeded numpy generator), refit on the inliers.

Acceptance needs at least ``min_inliers`` inliers, an inlier fraction (inliers / matches) of at least
``min_inlier_frac`` and, for ``pnp``, a fraction of the smaller keyframe's 3D features of at least
``min_match_frac``. The result carries the relative pose ``T_a_b`` (pose of ``b`` in ``a``'s camera
frame, the loop-factor measurement), its information matrix from the inlier geometry of the fit
(the Gauss-Newton ``JᵀWJ`` of the pixel + depth residuals over the final inliers for ``pnp``, of the
3D point residuals for ``rigid3d``), and, when rejected, the reason.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from fslam.config import check_range, setting
from fslam.geom.features import FeatureSet, PoseSolverParams, RelativePose, appearance_pose, guided_pose
from fslam.geom.matching import ratio_matches
from fslam.geom.pnp import FeatureResidualModel, LinearBlock, PnpSolver, feature_block, pose_information
from fslam.geom.se3 import hat, inv_T, rotation_angle_rad
from fslam.geom.sim3 import umeyama
from fslam.loop.errors import LoopError
from fslam.msgs import CameraIntrinsics

__all__ = [
    "KeyframeFeatureSet",
    "PairVerification",
    "RejectReason",
    "VerifyConfig",
    "VerifyMethod",
    "verify_pair",
]


class KeyframeFeatureSet(Protocol):
    """What verification needs of a keyframe (satisfied by :class:`fslam.msgs.KeyframeFeatures`)."""

    @property
    def kf_id(self) -> int: ...
    @property
    def keypoints_px(self) -> np.ndarray: ...
    @property
    def descriptors(self) -> np.ndarray: ...
    @property
    def points_kf(self) -> np.ndarray: ...
    @property
    def camera(self) -> CameraIntrinsics: ...


class VerifyMethod(enum.StrEnum):
    """Geometric model of the verification."""

    PNP = "pnp"
    RIGID3D = "rigid3d"


class RejectReason(enum.StrEnum):
    """Why a pair was rejected (``accepted`` when it was not)."""

    ACCEPTED = "accepted"
    TOO_FEW_FEATURES = "too_few_features"
    TOO_FEW_MATCHES = "too_few_matches"
    NO_CONSENSUS = "no_consensus"
    TOO_FEW_INLIERS = "too_few_inliers"
    LOW_INLIER_FRACTION = "low_inlier_fraction"
    LOW_MATCH_FRACTION = "low_match_fraction"
    INCONSISTENT = "inconsistent_directions"


@dataclass(frozen=True)
class VerifyConfig:
    """Settings of loop-pair verification (section ``loop.verify``)."""

    method: VerifyMethod = setting(VerifyMethod.PNP, "Geometric model: pnp (3D-2D) or rigid3d (3D-3D).")
    ratio: float = setting(
        0.85, "Lowe ratio for descriptor matching (looser than tracking: wider baselines)."
    )
    max_hamming: int = setting(64, "Largest accepted descriptor distance (bits).")
    ransac_iterations: int = setting(
        1000, "RANSAC iterations (verification runs per keyframe, not per frame)."
    )
    ransac_reproj_px: float = setting(4.0, "PnP RANSAC inlier threshold (pixels).")
    ransac_solver: PnpSolver = setting(PnpSolver.AP3P, "Minimal PnP solver.")
    rigid_inlier_m: float = setting(0.03, "rigid3d: inlier distance plus 2 % of depth (metres).")
    guided_radius_px: tuple[float, ...] = setting((12.0, 6.0), "Guided matching radii after RANSAC (pixels).")
    sigma_px: float = setting(2.0, "Keypoint standard deviation (pixels).")
    depth_sigma_m: float = setting(0.003, "Constant term of the depth standard deviation (metres).")
    depth_sigma_quad: float = setting(0.002, "Quadratic term of the depth standard deviation (1/metre).")
    refine_iterations: int = setting(8, "Gauss-Newton iterations per refinement.")
    min_matches: int = setting(12, "Ratio-test matches needed to try a geometric fit.")
    min_inliers: int = setting(40, "Inliers needed to accept.")
    min_inlier_frac: float = setting(0.3, "Inliers / matches needed to accept.")
    min_match_frac: float = setting(0.04, "Inliers / 3D features of the smaller keyframe needed (pnp).")
    both_directions: bool = setting(True, "Also estimate b→a and require agreement (pnp).")
    max_direction_rot_rad: float = setting(0.05, "Largest rotation between the two directional estimates.")
    max_direction_trans_m: float = setting(0.05, "Largest translation between the two directional estimates.")
    seed: int = setting(0, "RANSAC seed.")

    def __post_init__(self) -> None:
        check_range("loop.verify.ratio", self.ratio, lo=0.0, hi=1.0)
        check_range("loop.verify.min_inliers", self.min_inliers, lo=4)
        check_range("loop.verify.min_inlier_frac", self.min_inlier_frac, lo=0.0, hi=1.0)
        check_range("loop.verify.min_match_frac", self.min_match_frac, lo=0.0, hi=1.0)


@dataclass(frozen=True, eq=False)
class PairVerification:
    """Outcome of verifying keyframes ``a`` and ``b``.

    Attributes:
        kf_a: First keyframe (the query in a loop search).
        kf_b: Second keyframe (the candidate).
        accepted: The pair passed every test.
        reason: ``accepted`` or the first failed test.
        detail: One line with the numbers behind the decision.
        n_matches: Correspondences of the final estimate.
        n_inliers: Inliers of the final estimate.
        inlier_frac: ``n_inliers / n_matches`` (0 without matches).
        match_frac: ``n_inliers`` / 3D features of the smaller keyframe.
        T_a_b: 4×4 float64 pose of ``b`` in ``a``'s camera frame (identity when no estimate).
        direction_rot_rad: Rotation between the a→b and b→a estimates (NaN when not checked).
        direction_trans_m: Translation between them (NaN when not checked).
        information_ab: 6×6 float64 information of ``T_a_b`` (tangent [rotation, translation], right
            perturbation ``T_a_b · Exp(ε)``, gtsam's between-factor convention) from the inliers of the
            estimate kept; None when there is no estimate.
    """

    kf_a: int
    kf_b: int
    accepted: bool
    reason: RejectReason
    detail: str
    n_matches: int
    n_inliers: int
    inlier_frac: float
    match_frac: float
    T_a_b: np.ndarray
    direction_rot_rad: float
    direction_trans_m: float
    information_ab: np.ndarray | None = None


def _adjoint(T: np.ndarray) -> np.ndarray:
    """SE(3) adjoint in the [rotation, translation] tangent order: ``Exp(Ad(T) ξ) = T Exp(ξ) T⁻¹``."""
    R, t = T[:3, :3], T[:3, 3]
    A = np.zeros((6, 6))
    A[:3, :3] = R
    A[3:, :3] = hat(t) @ R
    A[3:, 3:] = R
    return A


def _right_information(info_left: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Information of ``T`` under a right perturbation from the information under a left one.

    ``Exp(δ) T = T Exp(ε)`` with ``δ = Ad(T) ε``, so ``Λ_ε = Ad(T)ᵀ Λ_δ Ad(T)``.
    """
    A = _adjoint(T)
    out = A.T @ info_left @ A
    return 0.5 * (out + out.T)


def _pnp_information(
    ref: FeatureSet, cur: FeatureSet, camera: CameraIntrinsics, est: RelativePose, params: PoseSolverParams
) -> np.ndarray:
    """``JᵀWJ`` of ``est.T_cam_ref`` under a left perturbation, over the estimate's inliers."""
    mi = est.matches.subset(est.inliers)
    blk = feature_block(
        est.T_cam_ref,
        ref.points_cam[mi.idx_a],
        cur.keypoints_px[mi.idx_b],
        cur.depth_m[mi.idx_b],
        camera,
        params.model,
    )
    return pose_information([(blk, params.model.huber_k)])


def _features(kf: KeyframeFeatureSet, what: str) -> FeatureSet:
    kp = np.asarray(kf.keypoints_px)
    desc = np.asarray(kf.descriptors)
    pts = np.asarray(kf.points_kf)
    n = len(kp)
    if kp.shape != (n, 2) or desc.shape[0] != n or desc.dtype != np.uint8 or pts.shape != (n, 3):
        raise LoopError(
            f"verify: keyframe {kf.kf_id} ({what}) features are inconsistent: keypoints {kp.shape}, "
            f"descriptors {desc.shape} {desc.dtype}, points {pts.shape}"
        )
    return FeatureSet.from_arrays(kp, desc, pts)


def _params(cfg: VerifyConfig) -> PoseSolverParams:
    return PoseSolverParams(
        ratio=cfg.ratio,
        max_hamming=cfg.max_hamming,
        ransac_iterations=cfg.ransac_iterations,
        ransac_reproj_px=cfg.ransac_reproj_px,
        ransac_solver=cfg.ransac_solver,
        min_pnp_inliers=max(6, cfg.min_inliers // 4),
        guided_radius_px=tuple(cfg.guided_radius_px),
        refine_iterations=cfg.refine_iterations,
        model=FeatureResidualModel(
            sigma_px=cfg.sigma_px, depth_sigma_m=cfg.depth_sigma_m, depth_sigma_quad=cfg.depth_sigma_quad
        ),
        seed=cfg.seed,
    )


def _pnp_direction(
    ref: FeatureSet, cur: FeatureSet, camera: CameraIntrinsics, params: PoseSolverParams
) -> RelativePose | None:
    T0, _ = appearance_pose(ref, cur, camera, params)
    if T0 is None:
        return None
    return guided_pose(ref, cur, camera, T0, params)


def _result(
    a: KeyframeFeatureSet,
    b: KeyframeFeatureSet,
    reason: RejectReason,
    detail: str,
    n_matches: int = 0,
    n_inliers: int = 0,
    match_frac: float = 0.0,
    T_a_b: np.ndarray | None = None,
    d_rot: float = float("nan"),
    d_trans: float = float("nan"),
    information: np.ndarray | None = None,
) -> PairVerification:
    frac = n_inliers / n_matches if n_matches else 0.0
    return PairVerification(
        int(a.kf_id),
        int(b.kf_id),
        reason is RejectReason.ACCEPTED,
        reason,
        detail,
        n_matches,
        n_inliers,
        frac,
        match_frac,
        np.eye(4) if T_a_b is None else T_a_b,
        d_rot,
        d_trans,
        information,
    )


def _rigid3d(
    fa: FeatureSet, fb: FeatureSet, cfg: VerifyConfig
) -> tuple[np.ndarray | None, int, int, np.ndarray | None]:
    """3D-3D RANSAC: returns ``T_a_b``, matches with depth on both sides, inliers, and the information
    of ``T_a_b`` (right perturbation) from the inliers' 3D residuals."""
    m = ratio_matches(
        fb.descriptors, fa.descriptors, ratio=cfg.ratio, max_distance=cfg.max_hamming, mask_a=fb.has_depth
    )
    both = fa.has_depth[m.idx_b]
    m = m.subset(both)
    n = len(m)
    if n < max(3, cfg.min_matches):
        return None, n, 0, None
    Pb = fb.points_cam[m.idx_a]
    Pa = fa.points_cam[m.idx_b]
    thr = cfg.rigid_inlier_m + 0.02 * Pa[:, 2]
    rng = np.random.default_rng(cfg.seed)
    best_inl = np.zeros(n, dtype=bool)
    for _ in range(cfg.ransac_iterations):
        s = rng.choice(n, 3, replace=False)
        if np.linalg.matrix_rank(Pb[s] - Pb[s].mean(axis=0), tol=1e-3) < 2:
            continue
        S = umeyama(Pb[s], Pa[s], with_scale=False)
        inl = np.linalg.norm(S.apply(Pb) - Pa, axis=1) < thr
        if inl.sum() > best_inl.sum():
            best_inl = inl
    if best_inl.sum() < 3:
        return None, n, int(best_inl.sum()), None
    S = umeyama(Pb[best_inl], Pa[best_inl], with_scale=False)
    inl = np.linalg.norm(S.apply(Pb) - Pa, axis=1) < thr
    if inl.sum() >= 3:
        S = umeyama(Pb[inl], Pa[inl], with_scale=False)
    T_ab = S.rigid()
    # Residual T_a_b p_b - p_a under T_a_b Exp(ε): d/dε = R [-hat(p_b), I]; both points are noisy.
    P, Q = Pb[inl], Pa[inl]
    sd = np.sqrt(2.0) * (cfg.depth_sigma_m + cfg.depth_sigma_quad * Q[:, 2] ** 2)
    R = T_ab[:3, :3]
    J = np.zeros((len(P), 3, 6))
    J[:, :, :3] = -np.einsum("ij,njk->nik", R, np.stack([hat(p) for p in P]))
    J[:, :, 3:] = R
    J /= sd[:, None, None]
    r = (P @ R.T + T_ab[:3, 3] - Q) / sd[:, None]
    info = pose_information([(LinearBlock(r, J), float("inf"))])
    return T_ab, n, int(inl.sum()), info


def verify_pair(
    a: KeyframeFeatureSet, b: KeyframeFeatureSet, config: VerifyConfig | None = None
) -> PairVerification:
    """Verify a keyframe pair geometrically (see the module docstring).

    Args:
        a: Features of the first keyframe (the query).
        b: Features of the second keyframe (the candidate). Both must share intrinsics.
        config: Verification settings.

    Raises:
        LoopError: Malformed features or different cameras.
    """
    cfg = config if config is not None else VerifyConfig()
    fa = _features(a, "a")
    fb = _features(b, "b")
    ca, cb = a.camera, b.camera
    if (ca.width, ca.height, ca.fx, ca.fy, ca.cx, ca.cy) != (cb.width, cb.height, cb.fx, cb.fy, cb.cx, cb.cy):
        raise LoopError(f"verify: keyframes {a.kf_id} and {b.kf_id} have different intrinsics")
    n_small = min(fa.n_depth, fb.n_depth)
    if n_small < cfg.min_inliers:
        return _result(
            a,
            b,
            RejectReason.TOO_FEW_FEATURES,
            f"3D features {fa.n_depth} / {fb.n_depth} < {cfg.min_inliers}",
        )
    if cfg.method is VerifyMethod.RIGID3D:
        T_ab, n_m, n_in, info = _rigid3d(fa, fb, cfg)
        frac_small = n_in / n_small
        if T_ab is None:
            reason = RejectReason.TOO_FEW_MATCHES if n_m < cfg.min_matches else RejectReason.NO_CONSENSUS
            return _result(a, b, reason, f"{n_m} 3D-3D matches, {n_in} inliers", n_m, n_in, frac_small)
        return _decide(a, b, cfg, n_m, n_in, frac_small, T_ab, float("nan"), float("nan"), info)

    p = _params(cfg)
    m0 = ratio_matches(
        fa.descriptors, fb.descriptors, ratio=cfg.ratio, max_distance=cfg.max_hamming, mask_a=fa.has_depth
    )
    if len(m0) < cfg.min_matches:
        return _result(a, b, RejectReason.TOO_FEW_MATCHES, f"{len(m0)} matches < {cfg.min_matches}", len(m0))
    ab = _pnp_direction(fa, fb, ca, p)  # T_b_a
    if ab is None:
        return _result(
            a, b, RejectReason.NO_CONSENSUS, f"PnP RANSAC found no consensus in {len(m0)} matches", len(m0)
        )
    T_ab = inv_T(ab.T_cam_ref)
    n_m, n_in = len(ab.matches), ab.n_inliers
    # ab.T_cam_ref is T_b_a: a left perturbation of it is a right one of T_a_b (sign aside).
    info_ab = _pnp_information(fa, fb, ca, ab, p)
    d_rot = d_trans = float("nan")
    if cfg.both_directions:
        ba = _pnp_direction(fb, fa, ca, p)  # T_a_b directly
        if ba is None:
            return _result(
                a,
                b,
                RejectReason.INCONSISTENT,
                "no consensus in the b→a direction",
                n_m,
                n_in,
                n_in / n_small,
                T_ab,
            )
        D = inv_T(T_ab) @ ba.T_cam_ref
        d_rot = rotation_angle_rad(D[:3, :3])
        d_trans = float(np.linalg.norm(D[:3, 3]))
        if d_rot > cfg.max_direction_rot_rad or d_trans > cfg.max_direction_trans_m:
            return _result(
                a, b, RejectReason.INCONSISTENT,
                f"a→b and b→a disagree by {np.degrees(d_rot):.2f}° / {d_trans:.3f} m",
                n_m, n_in, n_in / n_small, T_ab, d_rot, d_trans,
            )  # fmt: skip
        # Both estimates are valid measurements of the same pose: keep the better supported one.
        if ba.n_inliers > ab.n_inliers:
            T_ab, n_m, n_in = ba.T_cam_ref, len(ba.matches), ba.n_inliers
            info_ab = _right_information(_pnp_information(fb, fa, ca, ba, p), T_ab)
    return _decide(a, b, cfg, n_m, n_in, n_in / n_small, T_ab, d_rot, d_trans, info_ab)


def _decide(
    a: KeyframeFeatureSet,
    b: KeyframeFeatureSet,
    cfg: VerifyConfig,
    n_m: int,
    n_in: int,
    match_frac: float,
    T_ab: np.ndarray,
    d_rot: float,
    d_trans: float,
    information: np.ndarray | None = None,
) -> PairVerification:
    frac = n_in / n_m if n_m else 0.0
    stats = f"{n_in} inliers of {n_m} matches ({frac:.2f}), {match_frac:.3f} of the 3D features"
    if n_in < cfg.min_inliers:
        reason = RejectReason.TOO_FEW_INLIERS
    elif frac < cfg.min_inlier_frac:
        reason = RejectReason.LOW_INLIER_FRACTION
    elif cfg.method is VerifyMethod.PNP and match_frac < cfg.min_match_frac:
        reason = RejectReason.LOW_MATCH_FRACTION
    else:
        reason = RejectReason.ACCEPTED
    return _result(a, b, reason, stats, n_m, n_in, match_frac, T_ab, d_rot, d_trans, information)
