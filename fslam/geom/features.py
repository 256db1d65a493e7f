"""Relative pose between two RGB-D feature sets: appearance (ratio matches + PnP RANSAC) and
projection-guided refinement.

Shared by the tracker (frame against keyframe) and loop verification (keyframe against keyframe).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from fslam.geom.camera import project_points
from fslam.geom.matching import Matches, guided_matches, ratio_matches
from fslam.geom.pnp import (
    CHI2_2DOF,
    CHI2_3DOF,
    FeatureResidualModel,
    LinearBlock,
    PnpSolver,
    feature_block,
    feature_chi2,
    gauss_newton_pose,
    pnp_ransac,
)
from fslam.geom.se3 import transform_points
from fslam.msgs import CameraIntrinsics

__all__ = [
    "FeatureSet",
    "PoseSolverParams",
    "RelativePose",
    "appearance_pose",
    "guided_pose",
    "inlier_mask",
    "refine_pose",
]


@dataclass(frozen=True, eq=False)
class FeatureSet:
    """Keypoints of one RGB-D view.

    Attributes:
        keypoints_px: N×2 float64 pixels.
        descriptors: N×32 uint8 binary descriptors.
        points_cam: N×3 float64 camera-frame points (NaN without depth).
        has_depth: N boolean.
        depth_m: N float64 depth at the keypoint (0 without depth).
        tree: KD-tree over ``keypoints_px`` (None when empty).
    """

    keypoints_px: np.ndarray
    descriptors: np.ndarray
    points_cam: np.ndarray
    has_depth: np.ndarray
    depth_m: np.ndarray
    tree: cKDTree | None

    @staticmethod
    def from_arrays(keypoints_px: np.ndarray, descriptors: np.ndarray, points_cam: np.ndarray) -> FeatureSet:
        """Build from keypoints, descriptors and (NaN-marked) 3D points."""
        pts = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
        has = np.all(np.isfinite(pts), axis=1)
        uv = np.asarray(keypoints_px, dtype=np.float64).reshape(-1, 2)
        z = np.where(has, np.nan_to_num(pts[:, 2]), 0.0)
        tree = cKDTree(uv) if len(uv) else None
        return FeatureSet(uv, np.ascontiguousarray(descriptors, dtype=np.uint8), pts, has, z, tree)

    @property
    def n_depth(self) -> int:
        """Keypoints with a 3D point."""
        return int(self.has_depth.sum())


@dataclass(frozen=True)
class PoseSolverParams:
    """Parameters of :func:`appearance_pose` and :func:`guided_pose`.

    Attributes:
        ratio: Lowe ratio of the brute-force matching.
        max_hamming: Largest accepted descriptor distance (bits).
        ransac_iterations: PnP RANSAC iterations.
        ransac_reproj_px: PnP RANSAC inlier threshold (pixels).
        ransac_confidence: PnP RANSAC confidence.
        ransac_solver: Minimal solver.
        min_pnp_inliers: RANSAC consensus needed to return a pose.
        guided_radius_px: Search radius of each guided matching round (pixels).
        guided_ratio: Best / second-best ratio inside a guided window (1 = off).
        refine_iterations: Gauss-Newton iterations per refinement.
        model: Residual noise model (pixels, depth, Huber).
        refine_pnp: Refine the RANSAC pose on its inliers before guided matching.
        seed: OpenCV RNG seed set before RANSAC.
    """

    ratio: float = 0.8
    max_hamming: int = 64
    ransac_iterations: int = 300
    ransac_reproj_px: float = 4.0
    ransac_confidence: float = 0.999
    ransac_solver: PnpSolver = PnpSolver.AP3P
    min_pnp_inliers: int = 7
    guided_radius_px: tuple[float, ...] = (12.0, 6.0)
    guided_ratio: float = 1.0
    refine_iterations: int = 5
    model: FeatureResidualModel = FeatureResidualModel()
    refine_pnp: bool = True
    seed: int = 0


@dataclass(frozen=True, eq=False)
class RelativePose:
    """A pose of ``cur`` relative to ``ref`` with its correspondences.

    Attributes:
        T_cam_ref: 4×4 pose mapping ``ref`` camera points into the ``cur`` camera.
        matches: Correspondences (``idx_a`` into ``ref``, ``idx_b`` into ``cur``).
        inliers: Boolean mask over ``matches`` (χ² test at 95 %).
        n_inliers: ``inliers.sum()``.
    """

    T_cam_ref: np.ndarray
    matches: Matches
    inliers: np.ndarray
    n_inliers: int

    @staticmethod
    def failed(T: np.ndarray | None = None) -> RelativePose:
        """No usable pose."""
        return RelativePose(np.eye(4) if T is None else T, Matches.empty(), np.zeros(0, dtype=bool), 0)


def refine_pose(
    T_cam_ref: np.ndarray,
    ref: FeatureSet,
    cur: FeatureSet,
    matches: Matches,
    camera: CameraIntrinsics,
    params: PoseSolverParams,
    *,
    extra: Callable[[np.ndarray], Sequence[tuple[LinearBlock, float]]] | None = None,
    iterations: int | None = None,
) -> np.ndarray:
    """Robust Gauss-Newton on the pixel + depth residuals of ``matches`` (plus optional extra blocks)."""
    X = ref.points_cam[matches.idx_a]
    uv = cur.keypoints_px[matches.idx_b]
    z = cur.depth_m[matches.idx_b]
    model = params.model

    def linearise(T: np.ndarray) -> list[tuple[LinearBlock, float]]:
        blocks = [(feature_block(T, X, uv, z, camera, model), model.huber_k)]
        if extra is not None:
            blocks.extend(extra(T))
        return blocks

    T, _ = gauss_newton_pose(
        T_cam_ref, linearise, iterations=params.refine_iterations if iterations is None else iterations
    )
    return T


def inlier_mask(
    T_cam_ref: np.ndarray,
    ref: FeatureSet,
    cur: FeatureSet,
    matches: Matches,
    camera: CameraIntrinsics,
    model: FeatureResidualModel,
) -> np.ndarray:
    """Correspondences whose whitened residual passes the 95 % χ² test (2 or 3 dof)."""
    if len(matches) == 0:
        return np.zeros(0, dtype=bool)
    z = cur.depth_m[matches.idx_b]
    blk = feature_block(
        T_cam_ref, ref.points_cam[matches.idx_a], cur.keypoints_px[matches.idx_b], z, camera, model
    )
    return feature_chi2(blk) < np.where(z > 0, CHI2_3DOF, CHI2_2DOF)


def appearance_pose(
    ref: FeatureSet, cur: FeatureSet, camera: CameraIntrinsics, params: PoseSolverParams
) -> tuple[np.ndarray | None, int]:
    """``T_cam_ref`` from brute-force ratio matches of ``ref``'s 3D features and seeded PnP RANSAC.

    Returns:
        The pose (None when RANSAC fails) and the number of ratio-test matches.
    """
    m = ratio_matches(
        ref.descriptors,
        cur.descriptors,
        ratio=params.ratio,
        max_distance=params.max_hamming,
        mask_a=ref.has_depth,
    )
    res = pnp_ransac(
        ref.points_cam[m.idx_a],
        cur.keypoints_px[m.idx_b],
        camera,
        iterations=params.ransac_iterations,
        reproj_px=params.ransac_reproj_px,
        confidence=params.ransac_confidence,
        min_inliers=params.min_pnp_inliers,
        seed=params.seed,
        solver=params.ransac_solver,
    )
    if not res.ok:
        return None, len(m)
    if not params.refine_pnp:
        return res.T_cam_ref, len(m)
    return refine_pose(res.T_cam_ref, ref, cur, m.subset(res.inliers), camera, params), len(m)


def guided_pose(
    ref: FeatureSet,
    cur: FeatureSet,
    camera: CameraIntrinsics,
    T_cam_ref: np.ndarray,
    params: PoseSolverParams,
) -> RelativePose:
    """Rounds of projection-guided matching and robust refinement from an initial pose, then a final
    refinement on the inliers."""
    T = T_cam_ref
    m = Matches.empty()
    for radius in params.guided_radius_px:
        P = transform_points(T, ref.points_cam)
        uvp, front = project_points(P, camera)
        m = guided_matches(
            uvp,
            ref.descriptors,
            cur.keypoints_px,
            cur.descriptors,
            radius_px=radius,
            max_distance=params.max_hamming,
            ratio=params.guided_ratio,
            valid_a=ref.has_depth & front,
            tree_b=cur.tree,
        )
        if len(m) < 4:
            return RelativePose.failed(T)
        T = refine_pose(T, ref, cur, m, camera, params)
    inl = inlier_mask(T, ref, cur, m, camera, params.model)
    if inl.sum() >= 4:
        T = refine_pose(T, ref, cur, m.subset(inl), camera, params)
        inl = inlier_mask(T, ref, cur, m, camera, params.model)
    return RelativePose(T, m, inl, int(inl.sum()))
