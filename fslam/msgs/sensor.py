"""Source-stage messages: the sensor frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fslam.msgs.base import CameraIntrinsics, Value, message

__all__ = ["Frame", "GroundTruthMasks", "GroundTruthScene"]


@message(version=1)
@dataclass(frozen=True, eq=False)
class Frame(Value):
    """One sensor frame as a source yields it.

    In the log it is split over Foxglove channels (``/sensor/rgb``, ``/sensor/depth``,
    ``/sensor/camera_info``, ``/gt/T_world_cam``) so that Foxglove and ``rerun mcap convert`` show it.

    Attributes:
        rgb: H×W×3 uint8 image in RGB order.
        depth: H×W uint16 depth (0 = invalid) in units of ``1 / depth_units_per_m`` metres, or None
            for RGB-only sources.
        depth_units_per_m: Depth units per metre (1000 for millimetres, 5000 for TUM).
        camera: Intrinsics of ``rgb`` (and of ``depth``, which is registered to it).
        T_world_cam_gt: 4×4 float64 ground-truth camera-to-world pose, when the source knows it.
    """

    frame: int
    stamp_ns: int
    rgb: np.ndarray
    depth: np.ndarray | None
    depth_units_per_m: float
    camera: CameraIntrinsics
    T_world_cam_gt: np.ndarray | None

    def depth_m(self) -> np.ndarray | None:
        """Depth in metres as float32 (0 where invalid)."""
        if self.depth is None:
            return None
        return self.depth.astype(np.float32) / np.float32(self.depth_units_per_m)


@message(version=1)
@dataclass(frozen=True, eq=False)
class GroundTruthMasks(Value):
    """Ground-truth instance and role masks of a frame (synthetic sources; on ``/gt/masks``).

    Only simulated perception back ends read them (as an external service would see the image); the
    mapper and everything after it never do.

    Attributes:
        instance: H×W int32 ground-truth node id per pixel (0 = background).
        role: H×W uint8 role code per pixel (0 background, 1 O, 2 C, 3 U).
    """

    frame: int
    stamp_ns: int
    instance: np.ndarray
    role: np.ndarray


@message(version=1)
@dataclass(frozen=True, eq=False)
class GroundTruthScene(Value):
    """The ground-truth scene of a synthetic source, once at frame 0 on ``/gt/scene``.

    Like ``/gt/masks`` it is read only by simulated perception back ends.

    Attributes:
        schema: Schema of ``scene_json`` (e.g. ``fslam.synthetic.Scene/1``).
        scene_json: The scene as canonical JSON.
    """

    frame: int
    stamp_ns: int
    schema: str
    scene_json: str
