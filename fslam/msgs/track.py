"""Track-stage messages: tracking result, per-frame pointmap, keyframe features."""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from fslam.msgs.base import CameraIntrinsics, Value, message

__all__ = [
    "KeyframeFeatures",
    "PointMap",
    "PointMapSource",
    "TrackStatus",
    "TrackingResult",
    "depth_confidence",
    "pointmap_from_depth",
]


class TrackStatus(enum.StrEnum):
    """Outcome of tracking one frame."""

    INIT = "init"
    OK = "ok"
    LOST = "lost"
    RELOCALIZED = "relocalized"


@message(version=2)
@dataclass(frozen=True, eq=False)
class TrackingResult(Value):
    """Pose of a frame relative to its reference keyframe, and the keyframe decision.

    Attributes:
        kf_id: Keyframe that ``T_kf_cam`` is measured against (the reference keyframe, or the one the
            frame relocalised against). When ``is_keyframe``, ``T_kf_cam`` is also the odometry
            constraint between ``kf_id`` and ``new_kf_id``.
        new_kf_id: Id of the keyframe this frame became (-1 when it is not a keyframe); the first
            frame is keyframe 0 with ``kf_id`` 0 and an identity ``T_kf_cam``.
        is_keyframe: ``new_kf_id >= 0``.
        T_kf_cam: 4×4 float64 pose of the camera in the ``kf_id`` camera frame.
        T_world_cam: 4×4 float64 tracking-time world pose (``kf_id``'s pose at tracking time composed
            with ``T_kf_cam``); world quantities downstream are recomposed from the latest optimised
            keyframe poses instead.
        status: Tracking outcome; ``relocalized`` records a relocalisation event.
        n_matches: Feature matches against the reference keyframe.
        n_inliers: Inliers of the pose estimate.
        match_frac: Fraction of the keyframe's features still matched (the keyframe trigger).
        reloc_kf_id: Keyframe the frame relocalised against (-1 when none).
        note: Short human-readable reason for the decision.
        odom_information: 6×6 float64 information matrix of ``T_kf_cam`` (v2), tangent order
            [rotation rad, translation m], for a right perturbation ``T_kf_cam · Exp(ε)`` (gtsam's
            ``BetweenFactorPose3`` convention): the backbone's own uncertainty of the keyframe's
            odometry. Set on keyframes only; ``None`` otherwise and in v1 logs (the optimiser then
            uses its configured sigmas).
    """

    frame: int
    stamp_ns: int
    kf_id: int
    new_kf_id: int
    is_keyframe: bool
    T_kf_cam: np.ndarray
    T_world_cam: np.ndarray
    status: TrackStatus
    n_matches: int
    n_inliers: int
    match_frac: float
    reloc_kf_id: int
    note: str
    odom_information: np.ndarray | None = None


class PointMapSource(enum.StrEnum):
    """Where a pointmap's points come from."""

    DEPTH = "depth"  # back-projection of /sensor/depth with the camera intrinsics (no data stored)
    DENSE = "dense"  # stored per pixel (neural backbones)


@message(version=1)
@dataclass(frozen=True, eq=False)
class PointMap(Value):
    """Per-frame pointmap and confidence in the camera frame.

    For RGB-D backbones the pointmap is exactly the back-projection of the recorded depth image, so
    only the rule is stored (``source = depth``) and :meth:`resolve` rebuilds points and confidence bit
    for bit; neural backbones store ``xyz_cam`` and ``confidence``.

    Attributes:
        source: How to obtain the points.
        xyz_cam: H×W×3 float32 points in the camera frame (``dense`` only).
        confidence: H×W float32 confidence (``dense`` only).
        min_depth_m: Depth below which a pixel is invalid (``depth`` source).
        max_depth_m: Depth above which a pixel is invalid (``depth`` source).
        depth_sigma_m: Constant term of the depth standard deviation σ(z) = a + b z² (metres).
        depth_sigma_quad: Quadratic term b of σ(z) (1/metre); 0 makes the confidence the validity.
        conf_ref_depth_m: Depth whose confidence is 1; deeper points get (σ(ref) / σ(z))², clipped to 1.
    """

    frame: int
    stamp_ns: int
    source: PointMapSource
    xyz_cam: np.ndarray | None
    confidence: np.ndarray | None
    min_depth_m: float
    max_depth_m: float
    depth_sigma_m: float
    depth_sigma_quad: float
    conf_ref_depth_m: float

    def resolve(self, depth_m: np.ndarray | None, camera: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
        """Points (H×W×3 float32, NaN invalid) and confidence (H×W float32) of the frame."""
        if self.source is PointMapSource.DENSE:
            if self.xyz_cam is None or self.confidence is None:
                raise ValueError(f"frame {self.frame}: a dense pointmap without data")
            return self.xyz_cam, self.confidence
        if depth_m is None:
            raise ValueError(f"frame {self.frame}: a depth pointmap needs the frame's depth image")
        xyz, valid = pointmap_from_depth(
            depth_m, camera, min_depth_m=self.min_depth_m, max_depth_m=self.max_depth_m
        )
        return xyz, depth_confidence(
            depth_m,
            valid,
            depth_sigma_m=self.depth_sigma_m,
            depth_sigma_quad=self.depth_sigma_quad,
            conf_ref_depth_m=self.conf_ref_depth_m,
        )


@message(version=1)
@dataclass(frozen=True, eq=False)
class KeyframeFeatures(Value):
    """Features of a keyframe, enough to verify a loop pair at replay time without images.

    Attributes:
        kf_id: Keyframe id.
        keypoints_px: N×2 float32 pixel positions.
        descriptors: N×D uint8 binary descriptors (ORB: D = 32).
        points_kf: N×3 float32 points in the keyframe camera frame (NaN where depth is invalid).
        camera: Intrinsics the keypoints refer to.
        kind: Descriptor kind (e.g. ``orb``).
    """

    frame: int
    stamp_ns: int
    kf_id: int
    keypoints_px: np.ndarray
    descriptors: np.ndarray
    points_kf: np.ndarray
    camera: CameraIntrinsics
    kind: str


def pointmap_from_depth(
    depth_m: np.ndarray, camera: CameraIntrinsics, *, min_depth_m: float, max_depth_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Back-project an H×W metric depth image to camera-frame points and a validity confidence.

    Returns:
        ``(xyz_cam, confidence)``: H×W×3 float32 points (NaN where invalid) and H×W float32
        confidence (1 where ``min_depth_m <= z <= max_depth_m``, else 0).
    """
    h, w = depth_m.shape
    z = depth_m.astype(np.float32)
    u = np.arange(w, dtype=np.float32)[None, :]
    v = np.arange(h, dtype=np.float32)[:, None]
    valid = (z >= np.float32(min_depth_m)) & (z <= np.float32(max_depth_m))
    x = (u - np.float32(camera.cx)) / np.float32(camera.fx) * z
    y = (v - np.float32(camera.cy)) / np.float32(camera.fy) * z
    xyz = np.stack([x, y, z], axis=-1)
    xyz[~valid] = np.nan
    return xyz, valid.astype(np.float32)


def depth_confidence(
    depth_m: np.ndarray,
    valid: np.ndarray,
    *,
    depth_sigma_m: float,
    depth_sigma_quad: float,
    conf_ref_depth_m: float,
) -> np.ndarray:
    """Validity times the inverse depth variance relative to ``conf_ref_depth_m``, clipped to 1.

    ``conf = min((σ(z_ref) / σ(z))², 1) · valid`` with ``σ(z) = depth_sigma_m + depth_sigma_quad z²``.
    """
    z = np.where(valid > 0, depth_m.astype(np.float32), np.float32(1.0))
    a = np.float32(depth_sigma_m)
    b = np.float32(depth_sigma_quad)
    ref = a + b * np.float32(conf_ref_depth_m) ** 2
    conf = np.minimum((ref / (a + b * z * z)) ** 2, np.float32(1.0)) * valid
    return conf.astype(np.float32)
