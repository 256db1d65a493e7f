"""Track-stage messages: tracking result, per-frame pointmap, keyframe features."""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from fslam.msgs.base import CameraIntrinsics, message

__all__ = ["KeyframeFeatures", "PointMap", "PointMapSource", "TrackStatus", "TrackingResult"]


class TrackStatus(enum.StrEnum):
    """Outcome of tracking one frame."""

    INIT = "init"
    OK = "ok"
    LOST = "lost"
    RELOCALIZED = "relocalized"


@message(version=1)
@dataclass(frozen=True, eq=False)
class TrackingResult:
    """Pose of a frame relative to its reference keyframe, and the keyframe decision.

    Attributes:
        kf_id: Reference keyframe id (the new keyframe's own id when ``is_keyframe``).
        is_keyframe: This frame became a new keyframe.
        T_kf_cam: 4×4 float64 pose of the camera in the reference keyframe's camera frame.
        T_world_cam: 4×4 float64 tracking-time world pose (reference keyframe pose at tracking time
            composed with ``T_kf_cam``); world quantities downstream are recomposed from the latest
            optimised keyframe poses instead.
        status: Tracking outcome; ``relocalized`` records a relocalisation event.
        n_matches: Feature matches against the reference keyframe.
        n_inliers: RANSAC inliers of the pose estimate.
        match_frac: Fraction of the keyframe's features still matched (the keyframe trigger).
        reloc_kf_id: Keyframe the frame relocalised against (-1 when none).
        note: Short human-readable reason for the decision.
    """

    frame: int
    stamp_ns: int
    kf_id: int
    is_keyframe: bool
    T_kf_cam: np.ndarray
    T_world_cam: np.ndarray
    status: TrackStatus
    n_matches: int
    n_inliers: int
    match_frac: float
    reloc_kf_id: int
    note: str


class PointMapSource(enum.StrEnum):
    """Where a pointmap's points come from."""

    DEPTH = "depth"  # back-projection of /sensor/depth with the camera intrinsics (no data stored)
    DENSE = "dense"  # stored per pixel (neural backbones)


@message(version=1)
@dataclass(frozen=True, eq=False)
class PointMap:
    """Per-frame pointmap and confidence in the camera frame.

    For RGB-D backbones the pointmap is exactly the back-projection of the recorded depth image, so
    only the rule is stored (``source = depth``) and :func:`fslam.msgs.pointmap_from_depth` rebuilds it
    bit for bit; neural backbones store ``xyz_cam`` and ``confidence``.

    Attributes:
        source: How to obtain the points.
        xyz_cam: H×W×3 float32 points in the camera frame (``dense`` only).
        confidence: H×W float32 confidence (``dense`` only).
        min_depth_m: Depth below which a pixel is invalid (``depth`` source).
        max_depth_m: Depth above which a pixel is invalid (``depth`` source).
    """

    frame: int
    stamp_ns: int
    source: PointMapSource
    xyz_cam: np.ndarray | None
    confidence: np.ndarray | None
    min_depth_m: float
    max_depth_m: float


@message(version=1)
@dataclass(frozen=True, eq=False)
class KeyframeFeatures:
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
