"""How message types map onto MCAP channels: schemas, encodings, lanes, and Foxglove views.

A *logical topic* (``/track/result``) is what a stage emits. A codec turns one message on a logical
topic into one or more *physical* MCAP channels: the primary channel(s) it is decoded from, and
optional *view* channels in Foxglove schemas so that Foxglove and ``rerun mcap convert`` show
images, cameras and poses without fslam. Each channel belongs to a chunk *lane*, and the writer keeps
the lanes in separate chunks: *bulk* (images, depth, masks, pointmaps, features), *mid* (stage data a
map-only replay reads: the lifted observations with their 3D support), *small* (everything else). A
replay from the mapper then reads the small and mid chunks and never decompresses image data.
"""

from __future__ import annotations

import enum
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import cv2
import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap_protobuf.schema import build_file_descriptor_set

from fslam import msgs
from fslam.geom.quat import quat_xyzw_from_R
from fslam.log.errors import IncompleteMessageError, LogError
from fslam.msgs import CameraIntrinsics, Frame, MessageError, NoiseRecipe, SensorNoise
from fslam.msgs.noise import encode_noise, rebuild_noisy
from fslam.msgs.sensor import EncodedImage, ImageEncoding

__all__ = [
    "ChannelDef",
    "Codec",
    "FrameCodec",
    "ImageFormat",
    "Lane",
    "ProtoCodec",
    "codec_for_topic",
    "lane_of",
]

META_TOPIC = "fslam.topic"
META_VERSION = "fslam.schema_version"
META_ROLE = "fslam.role"
META_PART = "fslam.part"
META_LANE = "fslam.lane"


class Lane(enum.StrEnum):
    """Chunk lane of a channel, lightest first (the writer's crash-safety order is heaviest first)."""

    SMALL = "small"  # decisions, poses, ticks, timings: what every replay reads
    MID = "mid"  # stage data read by map-only replays (observations with 3D support)
    BULK = "bulk"  # images, depth, masks, pointmaps, keyframe features, cassettes (masks, tensors)

    @property
    def weight(self) -> int:
        """0 for small, 1 for mid, 2 for bulk."""
        return _LANE_WEIGHT[self]


_LANE_WEIGHT = {Lane.SMALL: 0, Lane.MID: 1, Lane.BULK: 2}


class ImageFormat(enum.StrEnum):
    """How RGB images are stored on ``/sensor/rgb`` when the frames do not carry their source files."""

    PNG = "png"  # foxglove.CompressedImage, lossless
    RAW = "raw"  # foxglove.RawImage rgb8


#: ``fslam.image_format`` / ``fslam.depth_format`` of a channel that stores the source's own image files.
SOURCE_FILES = "source"
#: ``fslam.image_format`` / ``fslam.depth_format`` of a channel that stores synthetic frames' noise-free
#: images, whose noise is on ``/sensor/noise`` (:mod:`fslam.msgs.noise`).
NOISE_FREE = "noise-free"
#: Schema version of the ``/sensor`` channels in the other forms (v2 added the noise-free form).
_FRAME_V1 = 1


@dataclass(frozen=True)
class ChannelDef:
    """A physical MCAP channel: topic, schema and metadata."""

    topic: str
    schema_name: str
    schema_data: bytes
    lane: Lane
    metadata: Mapping[str, str]
    schema_encoding: str = "protobuf"
    message_encoding: str = "protobuf"


class Codec(Protocol):
    """Maps messages of one logical topic to physical channels and back."""

    topic: str
    message_type: type

    def channels(self) -> Sequence[ChannelDef]:
        """All physical channels this codec writes (primary first)."""
        ...

    def encode(self, msg: Any) -> list[tuple[str, bytes]]:
        """Encode one message into ``(physical topic, payload)`` pairs."""
        ...

    def primary_topics(self) -> Sequence[str]:
        """Physical topics needed to decode a message."""
        ...

    def decode(self, parts: Mapping[str, bytes], frame: int, stamp_ns: int) -> Any:
        """Rebuild the message from the payloads of its primary channels for one frame."""
        ...


#: Lanes of the message types that do not go to the small lane.
_TYPE_LANES: Mapping[type, Lane] = {
    msgs.PointMap: Lane.BULK,
    msgs.KeyframeFeatures: Lane.BULK,
    msgs.DetectionSet: Lane.BULK,
    msgs.GroundTruthMasks: Lane.BULK,
    msgs.CassetteRecord: Lane.BULK,  # segmenter and backbone responses carry masks and tensors
    msgs.ObservationSet: Lane.MID,  # point arrays, read by every replay from the mapper on
}


def lane_of(message_type: type) -> Lane:
    """The chunk lane of a message type's primary channel."""
    return _TYPE_LANES.get(message_type, Lane.SMALL)


class ProtoCodec:
    """One fslam protobuf channel per logical topic (plus an optional pose view)."""

    def __init__(self, topic: str, message_type: type, *, stage: str) -> None:
        self.topic = topic
        self.message_type = message_type
        self._codec = msgs.codec_for(message_type)
        self._stage = stage
        self._view: _PoseView | None = None
        if message_type is msgs.TrackingResult:
            self._view = _PoseView(f"{topic.rsplit('/', 1)[0]}/T_world_cam", "world", "camera", stage)

    def channels(self) -> list[ChannelDef]:
        primary = ChannelDef(
            topic=self.topic,
            schema_name=msgs.schema_name(self.message_type),
            schema_data=self._codec.schema_data(),
            lane=lane_of(self.message_type),
            metadata={
                META_TOPIC: self.topic,
                META_VERSION: str(msgs.schema_version(self.message_type)),
                META_ROLE: "primary",
                "fslam.stage": self._stage,
            },
        )
        return [primary] + ([self._view.channel(self.topic)] if self._view else [])

    def encode(self, msg: Any) -> list[tuple[str, bytes]]:
        out = [(self.topic, self._codec.encode(msg))]
        if self._view is not None:
            out.append(self._view.encode(msg.T_world_cam, msg.stamp_ns))
        return out

    def primary_topics(self) -> list[str]:
        return [self.topic]

    def decode(self, parts: Mapping[str, bytes], frame: int, stamp_ns: int) -> Any:
        return self._codec.decode(parts[self.topic])


def _stamp(pb_ts: Any, stamp_ns: int) -> None:
    pb_ts.seconds = stamp_ns // 1_000_000_000
    pb_ts.nanos = stamp_ns % 1_000_000_000


class _PoseView:
    """A foxglove.FrameTransform view of a 4×4 camera-to-world pose (for viewers only)."""

    def __init__(self, topic: str, parent: str, child: str, stage: str) -> None:
        self.topic = topic
        self.parent = parent
        self.child = child
        self.stage = stage

    def channel(self, of_topic: str) -> ChannelDef:
        return ChannelDef(
            topic=self.topic,
            schema_name="foxglove.FrameTransform",
            schema_data=build_file_descriptor_set(FrameTransform).SerializeToString(),
            lane=Lane.SMALL,
            metadata={META_TOPIC: of_topic, META_ROLE: "view", "fslam.stage": self.stage},
        )

    def encode(self, T: np.ndarray, stamp_ns: int) -> tuple[str, bytes]:
        if not isinstance(T, np.ndarray) or T.shape != (4, 4):
            shape = getattr(T, "shape", type(T).__name__)
            raise LogError(f"{self.topic}: the pose must be a 4×4 matrix, got {shape}")
        pb = FrameTransform(parent_frame_id=self.parent, child_frame_id=self.child)
        _stamp(pb.timestamp, stamp_ns)
        t = np.asarray(T, dtype=np.float64)
        pb.translation.x, pb.translation.y, pb.translation.z = (float(v) for v in t[:3, 3])
        q = quat_xyzw_from_R(t[:3, :3])
        pb.rotation.x, pb.rotation.y, pb.rotation.z, pb.rotation.w = (float(v) for v in q)
        return self.topic, pb.SerializeToString(deterministic=True)


@dataclass(frozen=True, eq=False)
class GtPose:
    frame: int
    stamp_ns: int
    T_world_cam: np.ndarray


class FrameCodec:
    """The sensor frame over Foxglove channels.

    ``/sensor/rgb`` (CompressedImage PNG or RawImage rgb8), ``/sensor/depth`` (RawImage 16UC1, the
    depth scale in the channel metadata), ``/sensor/camera_info`` (CameraCalibration), and, when the
    source knows it, ``/gt/pose`` (exact 4×4, fslam schema) with its ``/gt/T_world_cam`` view
    (FrameTransform world → camera_gt).

    With ``rgb_files`` (``depth_files``), decided by the first frame: ``/sensor/rgb`` (``/sensor/depth``)
    is a CompressedImage channel holding each frame's source file as read (``format`` "jpeg" or "png";
    16-bit PNG for depth), which is lossless with respect to the source; a frame without its file is
    stored as a lossless PNG of its pixels there. Either way the pixels are decoded by
    :class:`fslam.msgs.sensor.EncodedImage`, the decoder the sources use.

    With ``noise`` (the first frame carries a :class:`fslam.msgs.NoiseRecipe`: a synthetic source),
    ``/sensor/rgb`` holds the noise-free image as a lossless WebP, ``/sensor/depth`` the noise-free
    depth as a 16-bit PNG (0 where the sensor has no depth), and ``/sensor/noise`` the
    :class:`fslam.msgs.SensorNoise` that rebuilds the noisy pixels bit for bit (checked by SHA-256).
    A later frame without a recipe is stored there exactly (its pixels as the "noise-free" image, an
    empty residual).
    """

    def __init__(
        self,
        topic: str,
        *,
        depth_units_per_m: float,
        image_format: ImageFormat,
        stage: str = "source",
        rgb_files: bool = False,
        depth_files: bool = False,
        noise: bool = False,
    ) -> None:
        if topic != "/sensor":
            raise LogError(f"the frame codec writes under /sensor, not {topic!r}")
        self.topic = topic
        self.message_type = Frame
        self.depth_units_per_m = float(depth_units_per_m)
        self.image_format = image_format
        self.rgb_files = rgb_files
        self.depth_files = depth_files
        self.noise = noise
        self._stage = stage
        self._gt_codec = msgs.codec_for(GtPose)
        self._noise_codec = msgs.codec_for(SensorNoise)
        self._gt_view = _PoseView("/gt/T_world_cam", "world", "camera_gt", stage)

    def _meta(self, part: str, **extra: str) -> dict[str, str]:
        meta = {
            META_TOPIC: self.topic,
            META_VERSION: str(msgs.schema_version(Frame) if self.noise else _FRAME_V1),
            META_ROLE: "primary",
            META_PART: part,
            "fslam.stage": self._stage,
        }
        meta.update(extra)
        return meta

    def channels(self) -> list[ChannelDef]:
        compressed = self.rgb_files or self.noise or self.image_format is ImageFormat.PNG
        image_cls = CompressedImage if compressed else RawImage
        depth_cls = CompressedImage if self.depth_files or self.noise else RawImage
        depth_meta = {"fslam.depth_units_per_m": json.dumps(self.depth_units_per_m)}
        if self.depth_files or self.noise:
            depth_meta["fslam.depth_format"] = NOISE_FREE if self.noise else SOURCE_FILES
        image_format = (
            NOISE_FREE if self.noise else SOURCE_FILES if self.rgb_files else self.image_format.value
        )
        noise = [
            ChannelDef(
                "/sensor/noise",
                msgs.schema_name(SensorNoise),
                self._noise_codec.schema_data(),
                Lane.BULK,
                self._meta("noise"),
            )
        ]
        return [
            ChannelDef(
                "/sensor/rgb",
                image_cls.DESCRIPTOR.full_name,
                build_file_descriptor_set(image_cls).SerializeToString(),
                Lane.BULK,
                self._meta("rgb", **{"fslam.image_format": image_format}),
            ),
            ChannelDef(
                "/sensor/depth",
                depth_cls.DESCRIPTOR.full_name,
                build_file_descriptor_set(depth_cls).SerializeToString(),
                Lane.BULK,
                self._meta("depth", **depth_meta),
            ),
            *(noise if self.noise else []),
            ChannelDef(
                "/sensor/camera_info",
                "foxglove.CameraCalibration",
                build_file_descriptor_set(CameraCalibration).SerializeToString(),
                Lane.SMALL,
                self._meta("camera_info"),
            ),
            ChannelDef(
                "/gt/pose",
                "fslam.GtPose",
                self._gt_codec.schema_data(),
                Lane.SMALL,
                self._meta("gt_pose"),
            ),
            self._gt_view.channel(self.topic),
        ]

    def primary_topics(self) -> list[str]:
        noise = ["/sensor/noise"] if self.noise else []
        return ["/sensor/rgb", "/sensor/depth", *noise, "/sensor/camera_info", "/gt/pose"]

    def encode(self, msg: Frame) -> list[tuple[str, bytes]]:
        rgb = msg.rgb
        if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
            raise LogError(f"frame {msg.frame}: rgb must be H×W×3 uint8, got {rgb.dtype} {rgb.shape}")
        h, w = rgb.shape[:2]
        out: list[tuple[str, bytes]] = []
        img: CompressedImage | RawImage
        noise: NoiseRecipe | None = None
        if self.noise:
            noise = msg.noise if msg.noise is not None else NoiseRecipe.exact(rgb, msg.depth)
            fmt, data = _lossless_rgb(noise.rgb_clean, msg.frame)
            img = CompressedImage(frame_id="camera", format=fmt, data=data)
        elif self.rgb_files and msg.rgb_file is not None:
            img = CompressedImage(frame_id="camera", format=msg.rgb_file.format.value, data=msg.rgb_file.data)
        elif self.rgb_files or self.image_format is ImageFormat.PNG:
            ok, png = cv2.imencode(
                ".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 1]
            )
            if not ok:
                raise LogError(f"frame {msg.frame}: PNG encoding failed")
            img = CompressedImage(frame_id="camera", format="png", data=png.tobytes())
        else:
            img = RawImage(
                frame_id="camera", width=w, height=h, encoding="rgb8", step=3 * w, data=rgb.tobytes()
            )
        _stamp(img.timestamp, msg.stamp_ns)
        out.append(("/sensor/rgb", img.SerializeToString(deterministic=True)))
        if msg.depth is not None:
            d = msg.depth
            if d.dtype != np.uint16 or d.shape != (h, w):
                raise LogError(f"frame {msg.frame}: depth must be {h}×{w} uint16, got {d.dtype} {d.shape}")
            if msg.depth_units_per_m != self.depth_units_per_m:
                raise LogError(
                    f"frame {msg.frame}: depth scale {msg.depth_units_per_m} differs from the channel's "
                    f"{self.depth_units_per_m} units/m"
                )
            dimg: CompressedImage | RawImage
            if noise is not None:
                if noise.depth_clean is None:
                    raise LogError(f"frame {msg.frame}: the frame has depth but its noise recipe has none")
                dimg = CompressedImage(
                    frame_id="camera", format="png", data=_png16(noise.depth_clean, msg.frame)
                )
            elif self.depth_files:
                dimg = CompressedImage(frame_id="camera", format="png", data=_depth_png(msg))
            else:
                dimg = RawImage(
                    frame_id="camera",
                    width=w,
                    height=h,
                    encoding="16UC1",
                    step=2 * w,
                    data=np.ascontiguousarray(d, dtype="<u2").tobytes(),
                )
            _stamp(dimg.timestamp, msg.stamp_ns)
            out.append(("/sensor/depth", dimg.SerializeToString(deterministic=True)))
        if noise is not None:
            try:
                sn = encode_noise(msg.frame, msg.stamp_ns, rgb, msg.depth, noise, self.depth_units_per_m)
            except MessageError as exc:
                raise LogError(f"/sensor/noise: {exc}") from None
            out.append(("/sensor/noise", self._noise_codec.encode(sn)))
        cam = msg.camera
        cal = CameraCalibration(
            frame_id="camera", width=cam.width, height=cam.height, distortion_model="plumb_bob"
        )
        _stamp(cal.timestamp, msg.stamp_ns)
        cal.D.extend([0.0] * 5)
        cal.K.extend([cam.fx, 0.0, cam.cx, 0.0, cam.fy, cam.cy, 0.0, 0.0, 1.0])
        cal.R.extend([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])
        cal.P.extend([cam.fx, 0.0, cam.cx, 0.0, 0.0, cam.fy, cam.cy, 0.0, 0.0, 0.0, 1.0, 0.0])
        out.append(("/sensor/camera_info", cal.SerializeToString(deterministic=True)))
        if msg.T_world_cam_gt is not None:
            gt = GtPose(msg.frame, msg.stamp_ns, np.asarray(msg.T_world_cam_gt, dtype=np.float64))
            out.append(("/gt/pose", self._gt_codec.encode(gt)))
            out.append(self._gt_view.encode(gt.T_world_cam, msg.stamp_ns))
        return out

    def decode(self, parts: Mapping[str, bytes], frame: int, stamp_ns: int) -> Frame:
        if "/sensor/rgb" not in parts or "/sensor/camera_info" not in parts:
            missing = [t for t in ("/sensor/rgb", "/sensor/camera_info") if t not in parts]
            raise IncompleteMessageError(f"frame {frame}: missing {', '.join(missing)}")
        if self.noise:
            return self._decode_noise_free(parts, frame, stamp_ns)
        raw = parts["/sensor/rgb"]
        rgb_file = None
        if self.rgb_files or self.image_format is ImageFormat.PNG:
            encoded = _encoded(CompressedImage.FromString(raw), frame, "/sensor/rgb")
            rgb = encoded.decode_rgb()
            if rgb is None:
                raise LogError(
                    f"frame {frame}: /sensor/rgb holds an undecodable {encoded.format.value!r} image"
                )
            rgb_file = encoded if self.rgb_files else None
        else:
            rimg = RawImage.FromString(raw)
            rgb = np.frombuffer(rimg.data, dtype=np.uint8).reshape(rimg.height, rimg.width, 3)
        depth = None
        depth_file = None
        if "/sensor/depth" in parts and self.depth_files:
            depth_file = _encoded(CompressedImage.FromString(parts["/sensor/depth"]), frame, "/sensor/depth")
            depth = depth_file.decode_depth()
            if depth is None or depth.ndim != 2 or depth.dtype != np.uint16:
                raise LogError(f"frame {frame}: /sensor/depth holds no single-channel 16-bit PNG")
        elif "/sensor/depth" in parts:
            dimg = RawImage.FromString(parts["/sensor/depth"])
            if dimg.encoding != "16UC1":
                raise LogError(f"frame {frame}: /sensor/depth encoding {dimg.encoding!r}, expected 16UC1")
            depth = np.frombuffer(dimg.data, dtype="<u2").reshape(dimg.height, dimg.width).astype(np.uint16)
        camera, gt = self._camera_and_gt(parts)
        return Frame(frame, stamp_ns, rgb, depth, self.depth_units_per_m, camera, gt, rgb_file, depth_file)

    def _camera_and_gt(self, parts: Mapping[str, bytes]) -> tuple[CameraIntrinsics, np.ndarray | None]:
        cal = CameraCalibration.FromString(parts["/sensor/camera_info"])
        camera = CameraIntrinsics(int(cal.width), int(cal.height), cal.K[0], cal.K[4], cal.K[2], cal.K[5])
        gt = None
        if "/gt/pose" in parts:
            gt = self._gt_codec.decode(parts["/gt/pose"]).T_world_cam
        return camera, gt

    def _decode_noise_free(self, parts: Mapping[str, bytes], frame: int, stamp_ns: int) -> Frame:
        """A frame stored as noise-free images plus ``/sensor/noise``: the noisy pixels, bit for bit."""
        if "/sensor/noise" not in parts:
            raise IncompleteMessageError(f"frame {frame}: missing /sensor/noise")
        encoded = _encoded(CompressedImage.FromString(parts["/sensor/rgb"]), frame, "/sensor/rgb")
        rgb_clean = encoded.decode_rgb()
        if rgb_clean is None:
            raise LogError(f"frame {frame}: /sensor/rgb holds an undecodable {encoded.format.value!r} image")
        depth_clean = None
        if "/sensor/depth" in parts:
            depth_file = _encoded(CompressedImage.FromString(parts["/sensor/depth"]), frame, "/sensor/depth")
            depth_clean = depth_file.decode_depth()
            if depth_clean is None or depth_clean.ndim != 2 or depth_clean.dtype != np.uint16:
                raise LogError(f"frame {frame}: /sensor/depth holds no single-channel 16-bit PNG")
        where = f"frame {frame}: /sensor/rgb, /sensor/depth and /sensor/noise"
        try:
            sn: SensorNoise = self._noise_codec.decode(parts["/sensor/noise"])
            rgb, depth, recipe = rebuild_noisy(sn, rgb_clean, depth_clean, self.depth_units_per_m, where)
        except MessageError as exc:
            raise LogError(str(exc)) from None
        camera, gt = self._camera_and_gt(parts)
        return Frame(frame, stamp_ns, rgb, depth, self.depth_units_per_m, camera, gt, noise=recipe)


def _encoded(img: CompressedImage, frame: int, topic: str) -> EncodedImage:
    try:
        encoding = ImageEncoding(img.format)
    except ValueError:
        raise LogError(
            f"frame {frame}: {topic} holds a {img.format!r} image, expected png, jpeg or webp"
        ) from None
    return EncodedImage(encoding, img.data)


def _lossless_rgb(rgb: np.ndarray, frame: int) -> tuple[str, bytes]:
    """A lossless WebP of an RGB image (checked by decoding it), else a PNG: ``(format, bytes)``."""
    bgr = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
    ok, webp = cv2.imencode(".webp", bgr, [cv2.IMWRITE_WEBP_QUALITY, 101])  # quality > 100: lossless
    if ok and np.array_equal(EncodedImage(ImageEncoding.WEBP, webp.tobytes()).decode_rgb(), rgb):
        return ImageEncoding.WEBP.value, webp.tobytes()
    ok, png = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 6])
    if not ok:
        raise LogError(f"frame {frame}: PNG encoding failed")
    return ImageEncoding.PNG.value, png.tobytes()


def _png16(depth: np.ndarray, frame: int) -> bytes:
    ok, png = cv2.imencode(
        ".png", np.ascontiguousarray(depth, dtype=np.uint16), [cv2.IMWRITE_PNG_COMPRESSION, 9]
    )
    if not ok:
        raise LogError(f"frame {frame}: depth PNG encoding failed")
    return png.tobytes()


def _depth_png(msg: Frame) -> bytes:
    """The depth PNG of a frame: its source file, or a lossless 16-bit PNG of its pixels."""
    if msg.depth_file is not None:
        return msg.depth_file.data
    ok, png = cv2.imencode(".png", np.ascontiguousarray(msg.depth), [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise LogError(f"frame {msg.frame}: depth PNG encoding failed")
    return png.tobytes()


def codec_for_topic(
    topic: str,
    message_type: type,
    *,
    stage: str,
    channel_metadata: Mapping[str, Mapping[str, str]] | None = None,
    depth_units_per_m: float = 1000.0,
    image_format: ImageFormat = ImageFormat.PNG,
    rgb_files: bool = False,
    depth_files: bool = False,
    noise: bool = False,
) -> Codec:
    """The codec for a logical topic.

    Args:
        topic: Logical topic.
        message_type: Registered message type of the topic.
        stage: Stage that writes the topic.
        channel_metadata: When reading, the metadata of the physical channels by topic (restores the
            depth scale and image format the writer used).
        depth_units_per_m: Depth scale of frames (writing).
        image_format: RGB storage of frames without their source file (writing).
        rgb_files: Store the frames' source image files on ``/sensor/rgb`` (writing; see :class:`FrameCodec`).
        depth_files: Likewise for ``/sensor/depth``.
        noise: Store frames as noise-free images plus ``/sensor/noise`` (writing; see :class:`FrameCodec`).
    """
    if message_type is Frame:
        if channel_metadata is not None:
            rgb_meta = channel_metadata.get("/sensor/rgb", {})
            depth_meta = channel_metadata.get("/sensor/depth", {})
            stored = rgb_meta.get("fslam.image_format", image_format.value)
            rgb_files = stored == SOURCE_FILES
            noise = stored == NOISE_FREE
            try:
                image_format = ImageFormat.PNG if rgb_files or noise else ImageFormat(stored)
            except ValueError:
                raise LogError(f"/sensor/rgb: unknown fslam.image_format {stored!r}") from None
            depth_files = depth_meta.get("fslam.depth_format") == SOURCE_FILES
            if "fslam.depth_units_per_m" in depth_meta:
                depth_units_per_m = float(json.loads(depth_meta["fslam.depth_units_per_m"]))
        return FrameCodec(
            topic,
            depth_units_per_m=depth_units_per_m,
            image_format=image_format,
            stage=stage,
            rgb_files=rgb_files,
            depth_files=depth_files,
            noise=noise,
        )
    return ProtoCodec(topic, message_type, stage=stage)
