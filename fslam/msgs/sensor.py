"""Source-stage messages: the sensor frame, and the encoded image files a dataset source read it from."""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from fslam.msgs.base import CameraIntrinsics, Value, message
from fslam.msgs.noise import NoiseRecipe

__all__ = ["EncodedImage", "Frame", "GroundTruthMasks", "GroundTruthScene", "ImageEncoding"]


class ImageEncoding(enum.StrEnum):
    """Encoding of an image file (the ``format`` strings of ``foxglove.CompressedImage``)."""

    PNG = "png"
    JPEG = "jpeg"
    WEBP = "webp"  # lossless WebP: the noise-free images of synthetic frames (fslam.msgs.noise)


_MAGIC = ((b"\x89PNG\r\n\x1a\n", ImageEncoding.PNG), (b"\xff\xd8\xff", ImageEncoding.JPEG))


@dataclass(frozen=True, eq=False)
class EncodedImage:
    """The bytes of a PNG or JPEG image file, as a dataset source read them (or a lossless WebP fslam wrote).

    A source attaches them to a :class:`Frame` only when the frame's pixels are exactly the decoded
    file (no undistortion, rotation or resize), so the log can store the file instead of the pixels and
    lose nothing. :meth:`decode_rgb` and :meth:`decode_depth` are the one way to decode them, for the
    sources and for every reader of ``/sensor/rgb`` and ``/sensor/depth``.

    Attributes:
        format: PNG or JPEG.
        data: The file's bytes.
    """

    format: ImageEncoding
    data: bytes

    @staticmethod
    def sniff(data: bytes) -> ImageEncoding | None:
        """The encoding of file bytes by their signature (PNG or JPEG), or None."""
        for magic, enc in _MAGIC:
            if data.startswith(magic):
                return enc
        return None

    def decode_rgb(self) -> np.ndarray | None:
        """H×W×3 uint8 RGB pixels (as ``cv2.imread(path, IMREAD_COLOR)`` then BGR→RGB), or None when undecodable."""
        import cv2

        bgr = self._decode(cv2.IMREAD_COLOR)
        return None if bgr is None else cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def decode_depth(self) -> np.ndarray | None:
        """The stored pixels unchanged (a depth PNG: H×W uint16), or None when undecodable."""
        import cv2

        return self._decode(cv2.IMREAD_UNCHANGED)

    def _decode(self, flags: int) -> np.ndarray | None:
        import cv2

        if not self.data:
            return None
        try:
            return cv2.imdecode(np.frombuffer(self.data, dtype=np.uint8), flags)
        except cv2.error:
            return None


@message(version=2)  # v2: the noise-free form of synthetic frames (/sensor/noise); other forms stay v1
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
        rgb_file: The image file ``rgb`` was decoded from, when ``rgb`` is exactly that file's pixels
            (dataset sources); the log then stores the file (``foxglove.CompressedImage``).
        depth_file: Likewise for ``depth`` (a 16-bit PNG).
        noise: For a synthetic frame, its noise-free images and the state of the generator that drew its
            sensor noise (:mod:`fslam.msgs.noise`); the log then stores those instead of the noisy
            pixels, which decode bit for bit.
    """

    frame: int
    stamp_ns: int
    rgb: np.ndarray
    depth: np.ndarray | None
    depth_units_per_m: float
    camera: CameraIntrinsics
    T_world_cam_gt: np.ndarray | None
    rgb_file: EncodedImage | None = None
    depth_file: EncodedImage | None = None
    noise: NoiseRecipe | None = None

    def depth_m(self) -> np.ndarray | None:
        """Depth in metres as float32 (0 where invalid)."""
        if self.depth is None:
            return None
        return self.depth.astype(np.float32) / np.float32(self.depth_units_per_m)


@message(version=2)
@dataclass(frozen=True, eq=False)
class GroundTruthMasks(Value):
    """Ground-truth instance and role masks of a frame (synthetic sources; on ``/gt/masks``).

    Only simulated perception back ends read them (as an external service would see the image); the
    mapper and everything after it never do. Both are stored as ``fslam.CompactArray`` (v2: the
    smallest unsigned dtype that holds the ids, zstd-compressed; v1 stored raw ``fslam.Array``s) and
    decode to exactly the arrays written, dtype included.

    Attributes:
        instance: H×W int32 ground-truth node id per pixel (0 = background).
        role: H×W uint8 role code per pixel (0 background, 1 O, 2 C, 3 U).
    """

    frame: int
    stamp_ns: int
    instance: np.ndarray
    role: np.ndarray

    compact_fields = ("instance", "role")  # not a field: the codec's ``fslam.CompactArray`` fields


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
