"""CPU RGB-D feature tracker: frame-to-reference-keyframe tracking with ORB, depth, PnP and ICP.

Per frame:

1. ORB keypoints and descriptors on the grey image; keypoints with a valid depth reading are
   back-projected to camera-frame 3D points.
2. Pose against the reference keyframe from two hypotheses, each refined and scored by inliers:
   the *motion prior* (constant velocity, then projection-guided matching) is tried first and kept
   when it is clearly good (``prior_accept_*``); otherwise the *appearance* hypothesis
   (brute-force ratio-test matching, seeded ``cv2.solvePnPRansac``, then guided matching) is
   computed too and the one with more inliers wins. Refinement is a robust Gauss-Newton over the
   pixel + depth residuals of the matches (:mod:`fslam.geom.pnp`). Keypoints whose depth window
   straddles a discontinuity keep their 2D position but lose their 3D point.
3. Optionally, a joint refinement that adds dense projective point-to-plane ICP residuals between
   the keyframe's depth (subsampled, with normals) and the current depth, kept only when it does not
   cost feature inliers.
4. Keyframe decision, as in the reference backbone: a new keyframe when the fraction of the
   keyframe's (depth-valid) features still matched as inliers drops below ``match_frac_thresh``, or
   when the inlier count drops below ``kf_min_inliers``. Tracking is lost below ``min_inliers`` or
   ``min_match_frac``; then relocalisation tries earlier keyframes (from an injected
   :class:`RelocCandidateSource`, e.g. the visual retrieval index, then the most recent keyframes),
   one at a time; the first success wins and the frame becomes a keyframe.

The tracker is deterministic: it reads no clock, seeds OpenCV's RNG from ``seed`` before every
RANSAC call and breaks all ties by index.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np

from fslam.config import check_range, setting
from fslam.geom.camera import project_points, sample_depth
from fslam.geom.features import (
    FeatureSet,
    PoseSolverParams,
    RelativePose,
    appearance_pose,
    guided_pose,
    inlier_mask,
    refine_pose,
)
from fslam.geom.pnp import (
    FeatureResidualModel,
    LinearBlock,
    PnpSolver,
    cross3,
    feature_block,
    pose_information,
)
from fslam.geom.se3 import inv_T, project_to_rotation, transform_points
from fslam.msgs import CameraIntrinsics, KeyframeFeatures, TrackStatus, depth_confidence, pointmap_from_depth
from fslam.track.errors import TrackError

__all__ = [
    "RelocCandidateSource",
    "RelocEvent",
    "RgbdTracker",
    "RgbdTrackerConfig",
    "TrackResult",
    "extract_features",
    "rgbd_pointmap",
]


@dataclass(frozen=True)
class RgbdTrackerConfig:
    """Settings of the CPU RGB-D feature tracker (section ``track.rgbd``)."""

    n_features: int = setting(2000, "ORB keypoints per frame.")
    fast_threshold: int = setting(5, "ORB FAST corner threshold (grey levels); low for weak texture.")
    orb_scale_factor: float = setting(1.2, "ORB pyramid scale factor.")
    orb_levels: int = setting(8, "ORB pyramid levels.")
    min_depth_m: float = setting(0.1, "Depth readings below this are invalid (metres).")
    max_depth_m: float = setting(4.0, "Depth readings above this are invalid (metres).")
    depth_edge_window: int = setting(
        2, "Half-size of the window checked for depth discontinuities at a keypoint (pixels; 0 = off)."
    )
    depth_edge_m: float = setting(0.02, "A keypoint's depth is dropped if its window spans more than this...")
    depth_edge_rel: float = setting(0.02, "...plus this fraction of its depth (metres per metre).")
    ratio: float = setting(0.8, "Lowe ratio for brute-force descriptor matching.")
    max_hamming: int = setting(64, "Largest accepted descriptor distance (bits of 256).")
    ransac_iterations: int = setting(300, "PnP RANSAC iterations.")
    ransac_reproj_px: float = setting(4.0, "PnP RANSAC inlier threshold (pixels).")
    ransac_confidence: float = setting(0.999, "PnP RANSAC confidence.")
    ransac_solver: PnpSolver = setting(PnpSolver.AP3P, "Minimal solver inside PnP RANSAC.")
    guided_radius_px: tuple[float, ...] = setting(
        (12.0, 6.0), "Search radius of each projection-guided matching round (pixels)."
    )
    guided_ratio: float = setting(
        1.0, "Best / second-best descriptor ratio in a guided search window (1 = off: ORB repeats corners)."
    )
    prior_accept_inliers: int = setting(
        100, "Keep the constant-velocity hypothesis without appearance matching from this many inliers..."
    )
    prior_accept_frac: float = setting(0.3, "...and this fraction of the keyframe's 3D features.")
    sigma_px: float = setting(2.0, "Keypoint standard deviation (pixels; JPEG and motion blur).")
    depth_sigma_m: float = setting(0.003, "Constant term of the depth standard deviation (metres).")
    depth_sigma_quad: float = setting(0.002, "Quadratic term of the depth standard deviation (1/metre).")
    huber_k: float = setting(1.345, "Huber threshold on whitened residual norms.")
    refine_iterations: int = setting(5, "Gauss-Newton iterations per refinement.")
    refine_pnp: bool = setting(
        True, "Refine the RANSAC pose with pixel + depth residuals before guided matching."
    )
    icp: bool = setting(True, "Add dense point-to-plane ICP residuals in a final joint refinement.")
    icp_stride: int = setting(8, "Pixel stride of the keyframe depth samples used by ICP.")
    icp_iterations: int = setting(6, "Gauss-Newton iterations of the joint feature + ICP refinement.")
    icp_max_dist_m: float = setting(0.08, "ICP correspondences farther apart than this are dropped (metres).")
    icp_sigma_scale: float = setting(
        3.0, "Inflation of the ICP depth sigma (neighbouring samples are correlated)."
    )
    icp_max_inlier_loss: float = setting(
        0.5, "Reject the ICP refinement when it loses more than this fraction of feature inliers."
    )
    match_frac_thresh: float = setting(
        0.4, "New keyframe when the fraction of the keyframe's features still matched drops below this."
    )
    kf_min_inliers: int = setting(60, "New keyframe when the pose has fewer inliers than this.")
    min_match_frac: float = setting(0.02, "Tracking is lost below this match fraction.")
    min_inliers: int = setting(15, "Tracking is lost with fewer inliers than this.")
    reloc_max_candidates: int = setting(5, "Keyframes tried (one at a time) when relocalising.")
    reloc_recent_keyframes: int = setting(3, "Most recent keyframes added to the relocalisation candidates.")
    reloc_min_inliers: int = setting(25, "Inliers needed to accept a relocalisation.")
    reloc_min_match_frac: float = setting(0.05, "Match fraction needed to accept a relocalisation.")
    dense_keyframes_kept: int = setting(16, "Most recent keyframes whose depth samples are kept for ICP.")
    conf_ref_depth_m: float = setting(1.0, "Depth of confidence 1; deeper points get (σ(ref)/σ(z))².")
    seed: int = setting(0, "Seed of OpenCV's RNG before every RANSAC call.")

    def __post_init__(self) -> None:
        check_range("track.rgbd.n_features", self.n_features, lo=16)
        check_range("track.rgbd.min_depth_m", self.min_depth_m, lo=0.0)
        check_range("track.rgbd.max_depth_m", self.max_depth_m, lo=self.min_depth_m)
        check_range("track.rgbd.ratio", self.ratio, lo=0.0, hi=1.0)
        check_range("track.rgbd.guided_ratio", self.guided_ratio, lo=0.0, hi=1.0)
        check_range("track.rgbd.match_frac_thresh", self.match_frac_thresh, lo=0.0, hi=1.0)
        check_range("track.rgbd.min_match_frac", self.min_match_frac, lo=0.0, hi=1.0)
        check_range("track.rgbd.icp_stride", self.icp_stride, lo=1)
        check_range("track.rgbd.min_inliers", self.min_inliers, lo=4)
        if not self.guided_radius_px:
            check_range("track.rgbd.guided_radius_px (rounds)", 0, lo=1)


class RelocCandidateSource(Protocol):
    """Proposes keyframes to relocalise against (e.g. :class:`fslam.loop.BowIndex`)."""

    def reloc_candidates(self, descriptors: np.ndarray, k: int) -> Sequence[int]:
        """Up to ``k`` keyframe ids, best first, for a frame with these binary descriptors."""
        ...


@dataclass(frozen=True, eq=False)
class RelocEvent:
    """A relocalisation attempt (tracking against the reference keyframe failed).

    Attributes:
        tried_kf_ids: Keyframes tried, in order.
        n_inliers: Inliers against each tried keyframe.
        accepted_kf_id: The keyframe the frame relocalised against, or -1 when all failed.
    """

    tried_kf_ids: tuple[int, ...]
    n_inliers: tuple[int, ...]
    accepted_kf_id: int


@dataclass(frozen=True, eq=False)
class TrackResult:
    """Tracking outcome of one frame.

    Attributes:
        frame_index: Source frame index.
        stamp_ns: Source stamp.
        status: ``init`` (first keyframe), ``ok``, ``relocalized`` or ``lost``.
        kf_id: Keyframe that ``T_kf_cam`` is measured against (the reference keyframe, or the
            relocalisation keyframe). When ``is_keyframe``, this pose is the odometry constraint
            ``T_kf_newkf`` between ``kf_id`` and ``new_kf_id``.
        T_kf_cam: 4×4 float64 camera pose in the ``kf_id`` camera frame (last known pose when lost).
        T_world_cam: 4×4 float64 tracking-time world pose (the tracker's ``kf_id`` pose composed
            with ``T_kf_cam``).
        is_keyframe: The frame became a new keyframe.
        new_kf_id: Id of the new keyframe (-1 when not a keyframe).
        n_features: ORB keypoints in this frame.
        n_matches: Correspondences with the keyframe after guided matching.
        n_inliers: Correspondences consistent with the final pose (χ² test, 95 %).
        match_frac: ``n_inliers`` / depth-valid features of keyframe ``kf_id``.
        reproj_rmse_px: RMS reprojection error of the inliers (pixels).
        icp_rmse_m: RMS point-to-plane residual of the ICP correspondences (metres; NaN if unused).
        n_icp_points: ICP correspondences in the final refinement (0 if unused).
        pointmap: H×W×3 float32 camera-frame points (NaN where depth is invalid).
        confidence: H×W float32 confidence (0 invalid, 1 at ``conf_ref_depth_m``, lower farther).
        features: This frame's keyframe features when ``is_keyframe`` (else None).
        reloc: The relocalisation event, if one was attempted.
        note: Short reason for the decision.
        information: 6×6 float64 information of ``T_kf_cam`` (tangent [rotation, translation], right
            perturbation ``T_kf_cam · Exp(ε)``): the Gauss-Newton normal matrix ``JᵀWJ`` of the final
            alignment (feature pixel + depth residuals over the inliers with their Huber weights, plus
            the ICP block when the joint refinement was kept), see :func:`fslam.geom.pnp.pose_information`.
            None when the frame is lost.
    """

    frame_index: int
    stamp_ns: int
    status: TrackStatus
    kf_id: int
    T_kf_cam: np.ndarray
    T_world_cam: np.ndarray
    is_keyframe: bool
    new_kf_id: int
    n_features: int
    n_matches: int
    n_inliers: int
    match_frac: float
    reproj_rmse_px: float
    icp_rmse_m: float
    n_icp_points: int
    pointmap: np.ndarray
    confidence: np.ndarray
    features: KeyframeFeatures | None
    reloc: RelocEvent | None
    note: str
    information: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class _Dense:
    points: np.ndarray  # M×3 float64, keyframe camera frame
    normals: np.ndarray  # M×3 float64, pointing to the camera


@dataclass(eq=False)
class _Keyframe:
    kf_id: int
    feats: FeatureSet
    n_depth: int
    dense: _Dense | None
    T_world_kf: np.ndarray
    message: KeyframeFeatures


@dataclass(frozen=True, eq=False)
class _Estimate:
    ok: bool
    T_cam_ref: np.ndarray
    n_matches: int
    n_inliers: int
    match_frac: float
    reproj_rmse_px: float
    icp_rmse_m: float
    n_icp_points: int
    information: np.ndarray | None = None


_FAILED = _Estimate(False, np.eye(4), 0, 0, 0.0, float("nan"), float("nan"), 0)


def _rigid(T: np.ndarray) -> np.ndarray:
    """``T`` with its rotation block projected onto SO(3)."""
    out = np.array(T, dtype=np.float64)
    out[:3, :3] = project_to_rotation(out[:3, :3])
    return out


def _rays(camera: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Per-column ``(u - cx) / fx`` and per-row ``(v - cy) / fy`` in float32, as pointmap_from_depth."""
    u = np.arange(camera.width, dtype=np.float32)[None, :]
    v = np.arange(camera.height, dtype=np.float32)[:, None]
    return (u - np.float32(camera.cx)) / np.float32(camera.fx), (v - np.float32(camera.cy)) / np.float32(
        camera.fy
    )


def _pointmap_with_rays(
    depth_m: np.ndarray, rays: tuple[np.ndarray, np.ndarray], config: RgbdTrackerConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Bit-identical to :func:`fslam.msgs.pointmap_from_depth`, with the ray factors precomputed."""
    z = depth_m.astype(np.float32)
    valid = (z >= np.float32(config.min_depth_m)) & (z <= np.float32(config.max_depth_m))
    zn = np.where(valid, z, np.float32(np.nan))
    xyz = np.empty((*z.shape, 3), dtype=np.float32)
    np.multiply(rays[0], zn, out=xyz[..., 0])
    np.multiply(rays[1], zn, out=xyz[..., 1])
    xyz[..., 2] = zn
    return xyz, valid.astype(np.float32)


def rgbd_pointmap(
    depth_m: np.ndarray,
    camera: CameraIntrinsics,
    config: RgbdTrackerConfig,
    *,
    rays: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Pointmap and confidence of a metric depth image, as the tracker reports them.

    The points are :func:`fslam.msgs.pointmap_from_depth` (NaN where invalid). The confidence is the
    validity times the inverse depth variance relative to ``conf_ref_depth_m``:
    ``(σ(z_ref) / σ(z))²`` clipped to 1, with ``σ(z) = depth_sigma_m + depth_sigma_quad z²``.
    """
    if rays is None:
        xyz, valid = pointmap_from_depth(
            depth_m, camera, min_depth_m=config.min_depth_m, max_depth_m=config.max_depth_m
        )
    else:
        xyz, valid = _pointmap_with_rays(depth_m, rays, config)
    conf = depth_confidence(
        depth_m,
        valid,
        depth_sigma_m=config.depth_sigma_m,
        depth_sigma_quad=config.depth_sigma_quad,
        conf_ref_depth_m=config.conf_ref_depth_m,
    )
    return xyz, conf


def _orb(config: RgbdTrackerConfig) -> cv2.ORB:
    return cv2.ORB_create(
        nfeatures=config.n_features,
        scaleFactor=config.orb_scale_factor,
        nlevels=config.orb_levels,
        fastThreshold=config.fast_threshold,
    )


def extract_features(
    rgb: np.ndarray,
    depth_m: np.ndarray,
    camera: CameraIntrinsics,
    config: RgbdTrackerConfig,
    *,
    detector: cv2.ORB | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ORB keypoints, descriptors and back-projected points of an RGB-D frame.

    Returns:
        ``(keypoints_px, descriptors, points_cam)``: N×2 float32 pixels, N×32 uint8 descriptors and
        N×3 float32 camera-frame points (NaN where the depth at the keypoint is invalid).
    """
    orb = detector if detector is not None else _orb(config)
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    kps, desc = orb.detectAndCompute(gray, None)
    if desc is None or len(kps) == 0:
        return (np.zeros((0, 2), np.float32), np.zeros((0, 32), np.uint8), np.zeros((0, 3), np.float32))
    uv = np.array([k.pt for k in kps], dtype=np.float32)
    z = sample_depth(depth_m, uv)
    valid = (z >= config.min_depth_m) & (z <= config.max_depth_m)
    if config.depth_edge_window > 0:
        valid &= ~_near_depth_edge(depth_m, uv, z, config)
    x = (uv[:, 0] - camera.cx) / camera.fx * z
    y = (uv[:, 1] - camera.cy) / camera.fy * z
    pts = np.stack([x, y, z], axis=1).astype(np.float32)
    pts[~valid] = np.nan
    return uv, np.ascontiguousarray(desc, dtype=np.uint8), pts


def _near_depth_edge(
    depth_m: np.ndarray, uv: np.ndarray, z: np.ndarray, config: RgbdTrackerConfig
) -> np.ndarray:
    """Keypoints whose depth window straddles a discontinuity (or has holes): their depth is unreliable.

    Corners on silhouettes are common ORB keypoints, and the nearest depth pixel may belong to either
    side; such points would pull the pose, so they keep their 2D keypoint but lose their 3D point.
    """
    r = config.depth_edge_window
    h, w = depth_m.shape
    u = np.clip(np.floor(uv[:, 0] + 0.5).astype(np.int64), 0, w - 1)
    v = np.clip(np.floor(uv[:, 1] + 0.5).astype(np.int64), 0, h - 1)
    offs = np.arange(-r, r + 1)
    vv = np.clip(v[:, None, None] + offs[None, :, None], 0, h - 1)
    uu = np.clip(u[:, None, None] + offs[None, None, :], 0, w - 1)
    win = depth_m[vv, uu].reshape(len(uv), -1).astype(np.float64)
    holes = (win < config.min_depth_m) | (win > config.max_depth_m)
    spread = np.abs(win - z[:, None]).max(axis=1)
    return (spread > config.depth_edge_m + config.depth_edge_rel * z) | holes.any(axis=1)


def _dense_samples(depth_m: np.ndarray, camera: CameraIntrinsics, config: RgbdTrackerConfig) -> _Dense:
    """Subsampled keyframe points with normals (from neighbouring samples) for point-to-plane ICP."""
    s = config.icp_stride
    d = depth_m[::s, ::s].astype(np.float64)
    h, w = d.shape
    v, u = np.mgrid[0:h, 0:w]
    u = u * s
    v = v * s
    valid = (d >= config.min_depth_m) & (d <= config.max_depth_m)
    P = np.stack([(u - camera.cx) / camera.fx * d, (v - camera.cy) / camera.fy * d, d], axis=-1)
    P[~valid] = np.nan
    dx = np.full_like(P, np.nan)
    dy = np.full_like(P, np.nan)
    dx[:, 1:-1] = P[:, 2:] - P[:, :-2]
    dy[1:-1] = P[2:] - P[:-2]
    n = np.cross(dx, dy)
    nn = np.linalg.norm(n, axis=-1)
    jump = 0.05 + 0.05 * np.nan_to_num(d)
    ok = (
        valid
        & np.isfinite(nn)
        & (nn > 0)
        & (np.linalg.norm(np.nan_to_num(dx, nan=1e9), axis=-1) < jump)
        & (np.linalg.norm(np.nan_to_num(dy, nan=1e9), axis=-1) < jump)
    )
    pts = P[ok]
    nrm = n[ok] / nn[ok][:, None]
    flip = np.einsum("ij,ij->i", nrm, pts) > 0.0
    nrm[flip] = -nrm[flip]
    return _Dense(pts, nrm)


class RgbdTracker:
    """Frame-to-reference-keyframe RGB-D tracker (see the module docstring for the algorithm).

    Args:
        camera: Intrinsics of the (undistorted) RGB image, to which depth is registered.
        config: Tracker settings.
        reloc_source: Proposes keyframes when relocalising (optional; recent keyframes are always
            tried after its proposals).
    """

    def __init__(
        self,
        camera: CameraIntrinsics,
        config: RgbdTrackerConfig | None = None,
        *,
        reloc_source: RelocCandidateSource | None = None,
    ) -> None:
        self.camera = camera
        self.config = config if config is not None else RgbdTrackerConfig()
        self.reloc_source = reloc_source
        cfg = self.config
        self._orb = _orb(cfg)
        self._params = PoseSolverParams(
            ratio=cfg.ratio,
            max_hamming=cfg.max_hamming,
            ransac_iterations=cfg.ransac_iterations,
            ransac_reproj_px=cfg.ransac_reproj_px,
            ransac_confidence=cfg.ransac_confidence,
            ransac_solver=cfg.ransac_solver,
            min_pnp_inliers=max(6, cfg.min_inliers // 2),
            guided_radius_px=tuple(cfg.guided_radius_px),
            guided_ratio=cfg.guided_ratio,
            refine_iterations=cfg.refine_iterations,
            model=FeatureResidualModel(
                sigma_px=cfg.sigma_px,
                depth_sigma_m=cfg.depth_sigma_m,
                depth_sigma_quad=cfg.depth_sigma_quad,
                huber_k=cfg.huber_k,
            ),
            refine_pnp=cfg.refine_pnp,
            seed=cfg.seed,
        )
        self._rays = _rays(camera)
        self._kfs: list[_Keyframe] = []
        self._ref: int = -1
        self._T_ref_last = np.eye(4)
        self._velocity = np.eye(4)

    @property
    def keyframes(self) -> tuple[KeyframeFeatures, ...]:
        """Features of every keyframe so far, by keyframe id."""
        return tuple(k.message for k in self._kfs)

    @property
    def reference_kf_id(self) -> int:
        """The current reference keyframe (-1 before the first frame)."""
        return self._ref

    def keyframe_pose(self, kf_id: int) -> np.ndarray:
        """The tracker's current world pose of a keyframe (odometry, or the last applied update)."""
        return self._kfs[kf_id].T_world_kf.copy()

    def update_keyframe_poses(self, kf_ids: Sequence[int], T_world_kf: np.ndarray) -> None:
        """Apply optimised keyframe poses (e.g. after a loop closure) to later ``T_world_cam`` values."""
        for kf, T in zip(kf_ids, T_world_kf, strict=True):
            self._kfs[int(kf)].T_world_kf = np.array(T, dtype=np.float64)

    # ------------------------------------------------------------------ per frame

    def track(self, frame_index: int, stamp_ns: int, rgb: np.ndarray, depth_m: np.ndarray) -> TrackResult:
        """Track one RGB-D frame.

        Args:
            frame_index: Source frame index.
            stamp_ns: Source stamp in nanoseconds.
            rgb: H×W×3 uint8 image in RGB order.
            depth_m: H×W float32 metric depth registered to ``rgb`` (0 = invalid).

        Raises:
            TrackError: The images do not match the intrinsics or have the wrong dtype.
        """
        self._check_inputs(frame_index, rgb, depth_m)
        cfg = self.config
        uv, desc, pts = extract_features(rgb, depth_m, self.camera, cfg, detector=self._orb)
        cur = FeatureSet.from_arrays(uv, desc, pts)
        pointmap, conf = rgbd_pointmap(depth_m, self.camera, cfg, rays=self._rays)

        if not self._kfs:
            kf = self._add_keyframe(frame_index, stamp_ns, uv, desc, pts, cur, depth_m, np.eye(4))
            self._ref = kf.kf_id
            self._T_ref_last = np.eye(4)
            self._velocity = np.eye(4)
            return TrackResult(
                frame_index, stamp_ns, TrackStatus.INIT, kf.kf_id, np.eye(4), np.eye(4), True, kf.kf_id,
                len(uv), 0, 0, 1.0, 0.0, float("nan"), 0, pointmap, conf, kf.message, None,
                "first frame: keyframe 0",
            )  # fmt: skip

        ref = self._kfs[self._ref]
        prior_T_ref_cam = self._T_ref_last @ self._velocity
        est = self._estimate(ref, cur, depth_m, prior_T_ref_cam)
        tracked = self._tracking_ok(est)
        reloc: RelocEvent | None = None
        status = TrackStatus.OK
        base = ref
        if not tracked:
            ref_est = est
            reloc, base, est = self._relocalise(cur, depth_m)
            if reloc.accepted_kf_id < 0:
                # Reported against the reference keyframe, at its last known pose.
                T_ref_cam = self._T_ref_last.copy()
                T_world_cam = ref.T_world_kf @ T_ref_cam
                self._velocity = np.eye(4)
                return TrackResult(
                    frame_index, stamp_ns, TrackStatus.LOST, ref.kf_id, T_ref_cam, T_world_cam, False, -1,
                    len(uv), ref_est.n_matches, ref_est.n_inliers, ref_est.match_frac, ref_est.reproj_rmse_px,
                    ref_est.icp_rmse_m, ref_est.n_icp_points, pointmap, conf, None, reloc,
                    f"lost: {ref_est.n_inliers} inliers against keyframe {ref.kf_id}, "
                    f"{len(reloc.tried_kf_ids)} relocalisation candidates failed",
                )  # fmt: skip
            status = TrackStatus.RELOCALIZED

        # Re-orthonormalise: the constant-velocity prior compounds poses frame after frame, and
        # rounding left in a rotation block grows geometrically through that recursion.
        T_base_cam = inv_T(_rigid(est.T_cam_ref))
        T_world_cam = _rigid(base.T_world_kf @ T_base_cam)
        if status is TrackStatus.RELOCALIZED:
            make_kf, note = True, f"relocalised against keyframe {base.kf_id}"
        elif est.match_frac < cfg.match_frac_thresh:
            make_kf, note = True, f"match fraction {est.match_frac:.3f} < {cfg.match_frac_thresh}"
        elif est.n_inliers < cfg.kf_min_inliers:
            make_kf, note = True, f"inliers {est.n_inliers} < kf_min_inliers {cfg.kf_min_inliers}"
        else:
            make_kf, note = False, f"tracked: match fraction {est.match_frac:.3f}"

        prev_T_base_last = self._T_ref_last if base.kf_id == self._ref else None
        new_kf: _Keyframe | None = None
        if make_kf:
            new_kf = self._add_keyframe(frame_index, stamp_ns, uv, desc, pts, cur, depth_m, T_world_cam)
            self._ref = new_kf.kf_id
            self._T_ref_last = np.eye(4)
        else:
            self._ref = base.kf_id
            self._T_ref_last = T_base_cam
        self._velocity = inv_T(prev_T_base_last) @ T_base_cam if prev_T_base_last is not None else np.eye(4)
        return TrackResult(
            frame_index, stamp_ns, status, base.kf_id, T_base_cam, T_world_cam, make_kf,
            new_kf.kf_id if new_kf else -1, len(uv), est.n_matches, est.n_inliers, est.match_frac,
            est.reproj_rmse_px, est.icp_rmse_m, est.n_icp_points, pointmap, conf,
            new_kf.message if new_kf else None, reloc, note, est.information,
        )  # fmt: skip

    # ------------------------------------------------------------------ internals

    def _check_inputs(self, frame_index: int, rgb: np.ndarray, depth_m: np.ndarray) -> None:
        h, w = self.camera.height, self.camera.width
        if rgb.dtype != np.uint8 or rgb.shape != (h, w, 3):
            raise TrackError(f"frame {frame_index}: rgb must be {h}×{w}×3 uint8, got {rgb.shape} {rgb.dtype}")
        if depth_m.shape != (h, w) or depth_m.dtype.kind != "f":
            raise TrackError(
                f"frame {frame_index}: depth must be {h}×{w} float metres, got {depth_m.shape} {depth_m.dtype}"
            )

    def _tracking_ok(self, est: _Estimate) -> bool:
        cfg = self.config
        return est.ok and est.n_inliers >= cfg.min_inliers and est.match_frac >= cfg.min_match_frac

    def _add_keyframe(
        self,
        frame_index: int,
        stamp_ns: int,
        uv: np.ndarray,
        desc: np.ndarray,
        pts: np.ndarray,
        feats: FeatureSet,
        depth_m: np.ndarray,
        T_world_kf: np.ndarray,
    ) -> _Keyframe:
        kf_id = len(self._kfs)
        msg = KeyframeFeatures(
            frame=frame_index,
            stamp_ns=stamp_ns,
            kf_id=kf_id,
            keypoints_px=uv,
            descriptors=desc,
            points_kf=pts,
            camera=self.camera,
            kind="orb",
        )
        dense = _dense_samples(depth_m, self.camera, self.config) if self.config.icp else None
        kf = _Keyframe(kf_id, feats, int(feats.has_depth.sum()), dense, np.array(T_world_kf), msg)
        self._kfs.append(kf)
        keep = self.config.dense_keyframes_kept
        if len(self._kfs) > keep:
            self._kfs[-keep - 1].dense = None
        return kf

    def _estimate(
        self, ref: _Keyframe, cur: FeatureSet, depth_m: np.ndarray, prior_T_ref_cam: np.ndarray | None
    ) -> _Estimate:
        """Motion prior first (kept when clearly good), else the better of it and the appearance
        hypothesis, then the optional ICP refinement."""
        if ref.n_depth == 0 or len(cur.keypoints_px) == 0:
            return _FAILED
        cfg = self.config
        p = self._params
        hyps: list[RelativePose] = []
        if prior_T_ref_cam is not None:
            prior = guided_pose(ref.feats, cur, self.camera, inv_T(prior_T_ref_cam), p)
            if prior.n_inliers >= max(cfg.prior_accept_inliers, cfg.prior_accept_frac * ref.n_depth):
                return self._finish(ref, cur, depth_m, prior)
            hyps.append(prior)
        T_app, _ = appearance_pose(ref.feats, cur, self.camera, p)
        if T_app is not None:
            hyps.append(guided_pose(ref.feats, cur, self.camera, T_app, p))
        if not hyps:
            return _FAILED
        best = max(hyps, key=lambda h: h.n_inliers)  # ties: the prior (tried first)
        if best.n_inliers < 4:
            return _FAILED
        return self._finish(ref, cur, depth_m, best)

    def _icp_block(
        self, T_cam_ref: np.ndarray, dense: _Dense, depth_m: np.ndarray
    ) -> tuple[LinearBlock, float]:
        """Projective point-to-plane residuals (whitened) of keyframe samples against the current depth."""
        cfg = self.config
        cam = self.camera
        P = transform_points(T_cam_ref, dense.points)
        N = dense.normals @ T_cam_ref[:3, :3].T
        uv, front = project_points(P, cam)
        z = sample_depth(depth_m, uv)
        ok = front & (z >= cfg.min_depth_m) & (z <= cfg.max_depth_m)
        ui = np.floor(uv[ok, 0] + 0.5)
        vi = np.floor(uv[ok, 1] + 0.5)
        zo = z[ok]
        Q = np.stack([(ui - cam.cx) / cam.fx * zo, (vi - cam.cy) / cam.fy * zo, zo], axis=1)
        Po = P[ok]
        No = N[ok]
        diff = Po - Q
        close = np.einsum("ij,ij->i", diff, diff) < cfg.icp_max_dist_m**2
        Po, No, diff, zo = Po[close], No[close], diff[close], zo[close]
        r = np.einsum("ij,ij->i", No, diff)
        sd = cfg.icp_sigma_scale * np.sqrt(2.0) * (cfg.depth_sigma_m + cfg.depth_sigma_quad * zo * zo)
        # d(n'·(p' - q))/dξ with n' = R n, p' = T p: rotation part n' × (p' - q) + p' × n', translation n'.
        J = np.concatenate([cross3(No, diff) + cross3(Po, No), No], axis=1) / sd[:, None]
        rms = float(np.sqrt(np.mean(r * r))) if len(r) else float("nan")
        return LinearBlock((r / sd)[:, None], J[:, None, :]), rms

    def _finish(self, ref: _Keyframe, cur: FeatureSet, depth_m: np.ndarray, est: RelativePose) -> _Estimate:
        """Optional joint feature + ICP refinement (kept unless it costs feature inliers), then stats."""
        cfg = self.config
        p = self._params
        T, m, inl = est.T_cam_ref, est.matches, est.inliers
        n_in = est.n_inliers
        icp_rms = float("nan")
        n_icp = 0
        dense = ref.dense
        if cfg.icp and dense is not None and len(dense.points) > 0:

            def icp(T_: np.ndarray) -> list[tuple[LinearBlock, float]]:
                return [(self._icp_block(T_, dense, depth_m)[0], cfg.huber_k)]

            T_icp = refine_pose(
                T, ref.feats, cur, m.subset(inl), self.camera, p, extra=icp, iterations=cfg.icp_iterations
            )
            inl_icp = inlier_mask(T_icp, ref.feats, cur, m, self.camera, p.model)
            if inl_icp.sum() >= (1.0 - cfg.icp_max_inlier_loss) * n_in:
                T, inl, n_in = T_icp, inl_icp, int(inl_icp.sum())
                blk, icp_rms = self._icp_block(T, dense, depth_m)
                n_icp = len(blk.r)
        mi = m.subset(inl)
        if len(mi):
            uvp, _ = project_points(transform_points(T, ref.feats.points_cam[mi.idx_a]), self.camera)
            rmse = float(np.sqrt(np.mean(np.sum((uvp - cur.keypoints_px[mi.idx_b]) ** 2, axis=1))))
        else:
            rmse = float("nan")
        frac = n_in / max(ref.n_depth, 1)
        blocks = [
            (
                feature_block(
                    T,
                    ref.feats.points_cam[mi.idx_a],
                    cur.keypoints_px[mi.idx_b],
                    cur.depth_m[mi.idx_b],
                    self.camera,
                    p.model,
                ),
                p.model.huber_k,
            )
        ]
        if n_icp and dense is not None:
            blocks.append((self._icp_block(T, dense, depth_m)[0], cfg.huber_k))
        info = pose_information(blocks)
        return _Estimate(True, T, len(m), n_in, frac, rmse, icp_rms, n_icp, info)

    def _relocalise(self, cur: FeatureSet, depth_m: np.ndarray) -> tuple[RelocEvent, _Keyframe, _Estimate]:
        """Try keyframes one at a time (retrieval proposals, then the most recent); first success wins."""
        cfg = self.config
        order: list[int] = []
        if self.reloc_source is not None:
            for kf in self.reloc_source.reloc_candidates(cur.descriptors, cfg.reloc_max_candidates):
                if 0 <= int(kf) < len(self._kfs) and int(kf) not in order:
                    order.append(int(kf))
        for kf in range(len(self._kfs) - 1, max(-1, len(self._kfs) - 1 - cfg.reloc_recent_keyframes), -1):
            if kf not in order:
                order.append(kf)
        # The reference keyframe was just tried with both hypotheses.
        order = [kf for kf in order if kf != self._ref]
        order = order[: cfg.reloc_max_candidates + cfg.reloc_recent_keyframes]
        tried: list[int] = []
        counts: list[int] = []
        last = _FAILED
        for kf_id in order:
            kf = self._kfs[kf_id]
            est = self._estimate(kf, cur, depth_m, None)
            tried.append(kf_id)
            counts.append(est.n_inliers)
            last = est
            if (
                est.ok
                and est.n_inliers >= cfg.reloc_min_inliers
                and est.match_frac >= cfg.reloc_min_match_frac
            ):
                return RelocEvent(tuple(tried), tuple(counts), kf_id), kf, est
        return RelocEvent(tuple(tried), tuple(counts), -1), self._kfs[self._ref], last
