"""Image folders and video files as sources, and what every image-based reader shares.

**Image folder**: the ``.png`` / ``.jpg`` / ``.jpeg`` files of one folder in natural sort order
(``frame_2`` before ``frame_10``). Stamps are ``index / fps`` (``stamps = "index"``, the reference's
``RGBFiles``), the last integer of the file name ``/ fps`` minus the first (``"frame_number"``, the
reference's ``frame_<n>`` rule), or the last number of the name read as seconds (``"seconds"``). An
optional folder of 16-bit depth PNGs is matched by file stem. An optional TUM trajectory gives ground
truth by nearest stamp.

**Video file** (``.mp4``, ``.avi``, ``.mkv``, ``.mov``, anything OpenCV's FFmpeg back end reads):
decoded with ``cv2.VideoCapture``. The file is indexed on open (one pass of ``grab()``), so the frame
count is exact; stamps are the container's presentation times (``CAP_PROP_POS_MSEC``) or
``index / fps``. RGB only.

**Intrinsics** come from a calibration file (YAML, ``.pincam`` or COLMAP ``cameras.txt``). Without one,
they are a guess from ``fov_deg`` (horizontal field of view, 60° by default): square pixels, principal
point at the image centre. No warning is emitted; the guess is stated in :meth:`describe` under
``intrinsics.source`` so it is in the log.

The finite readers share :class:`IndexedReader`: ``len()``, ``frame(i)``, iteration over
:class:`ImageFrame` objects, ``frames()`` over :class:`fslam.msgs.Frame` messages, ``stamps_ns``,
``groundtruth()``, ``describe()``, ``intrinsics`` and ``has_depth``. :func:`require_depth` checks that a
source can feed an RGB-D backbone.
"""

from __future__ import annotations

import contextlib
import enum
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, TypeVar

import cv2
import numpy as np

from fslam.config import check_range, setting
from fslam.errors import FslamError
from fslam.geom.trajectory import (
    Trajectory,
    TrajectoryFormat,
    associate,
    parse_stamp_ns,
    read_trajectory,
)
from fslam.msgs import CameraIntrinsics, Frame
from fslam.msgs.sensor import EncodedImage, ImageEncoding
from fslam.sources.calibration import (
    Calibration,
    ImageTransform,
    ResizeConfig,
    intrinsics_from_fov,
    read_calibration,
)
from fslam.sources.errors import SourceError

__all__ = [
    "IMAGE_SUFFIXES",
    "RGB_ONLY_DEPTH_UNITS_PER_M",
    "VIDEO_SUFFIXES",
    "FileSequence",
    "ImageFolder",
    "ImageFolderConfig",
    "ImageFrame",
    "IndexedReader",
    "SourceReader",
    "StampSource",
    "VideoConfig",
    "VideoFile",
    "VideoStamps",
    "check_increasing",
    "check_size",
    "frame_depth_units",
    "list_images",
    "load_calibration",
    "load_groundtruth",
    "match_depth",
    "match_groundtruth",
    "natural_key",
    "open_image_folder",
    "open_video",
    "quiet_opencv",
    "read_depth_file",
    "read_depth_image",
    "read_rgb_file",
    "read_rgb_image",
    "require_depth",
]

#: Image file suffixes a folder reader picks up (case-insensitive).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
#: Video suffixes recognised as video files (others may still open through OpenCV).
VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov")
#: ``depth_units_per_m`` of RGB-only frames (no depth; the log's default depth channel scale).
RGB_ONLY_DEPTH_UNITS_PER_M = 1000.0
#: Calibrations whose undistortion maps a reader keeps.
_TRANSFORM_CACHE = 8

_T = TypeVar("_T")


# ------------------------------------------------------------------------------------------ frames


@dataclass(frozen=True, eq=False)
class ImageFrame:
    """One frame of an image-based source.

    Attributes:
        index: Frame index in the source (after stride).
        stamp_ns: Stamp in nanoseconds.
        rgb: H×W×3 uint8 image in RGB order.
        depth: H×W uint16 depth registered to ``rgb`` (0 = invalid), or None for RGB-only sources.
        depth_units_per_m: Raw depth units per metre.
        camera: Intrinsics of ``rgb`` (after undistortion, rotation and resize).
        T_world_cam_gt: 4×4 float64 ground-truth camera-to-world pose, or None.
        rgb_path: The colour image file (None for video and camera frames).
        depth_path: The depth image file, or None.
        rgb_file: The bytes of ``rgb_path`` when ``rgb`` is exactly its decoded pixels, else None.
        depth_file: Likewise for ``depth_path``.
    """

    index: int
    stamp_ns: int
    rgb: np.ndarray
    depth: np.ndarray | None
    depth_units_per_m: float
    camera: CameraIntrinsics
    T_world_cam_gt: np.ndarray | None
    rgb_path: Path | None = None
    depth_path: Path | None = None
    rgb_file: EncodedImage | None = None
    depth_file: EncodedImage | None = None

    def depth_m(self) -> np.ndarray | None:
        """Depth in metres, float32 (0 where invalid), or None."""
        if self.depth is None:
            return None
        return self.depth.astype(np.float32) / np.float32(self.depth_units_per_m)

    def to_msg(self) -> Frame:
        """The frame as a :class:`fslam.msgs.Frame` message."""
        return Frame(
            frame=self.index,
            stamp_ns=self.stamp_ns,
            rgb=self.rgb,
            depth=self.depth,
            depth_units_per_m=self.depth_units_per_m,
            camera=self.camera,
            T_world_cam_gt=self.T_world_cam_gt,
            rgb_file=self.rgb_file,
            depth_file=self.depth_file,
        )


class SourceReader(Protocol):
    """The interface every reader of this package offers (finite readers also have ``len()``)."""

    @property
    def has_depth(self) -> bool:
        """True when frames carry depth."""
        ...

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """Intrinsics of the frames (of frame 0 when they vary per frame)."""
        ...

    def num_frames(self) -> int | None:
        """Frame count, or None for a live source."""
        ...

    def describe(self) -> dict[str, Any]:
        """A JSON-serialisable description for the log."""
        ...

    def groundtruth(self) -> Trajectory | None:
        """Ground-truth poses of the frames that have one, or None."""
        ...

    def frames(self) -> Iterator[Frame]:
        """The frames as messages, in order."""
        ...


class IndexedReader:
    """Behaviour shared by the finite readers; subclasses fill ``_stamps`` and ``_gt`` and read frames."""

    _stamps: list[int]
    _gt: list[np.ndarray | None]

    def __len__(self) -> int:
        return len(self._stamps)

    def __iter__(self) -> Iterator[ImageFrame]:
        for i in range(len(self)):
            yield self.frame(i)

    def frame(self, i: int) -> ImageFrame:  # pragma: no cover - overridden
        """Read frame ``i``."""
        raise NotImplementedError

    def frames(self) -> Iterator[Frame]:
        """The frames as :class:`fslam.msgs.Frame` messages, in order."""
        for f in self:
            yield f.to_msg()

    def num_frames(self) -> int:
        """Frames this reader yields."""
        return len(self)

    @property
    def stamps_ns(self) -> np.ndarray:
        """Stamps of all frames (int64 ns)."""
        return np.array(self._stamps, dtype=np.int64)

    def groundtruth(self) -> Trajectory | None:
        """Stamps and poses of the frames with a ground-truth pose (None when no frame has one)."""
        idx = [i for i, T in enumerate(self._gt) if T is not None]
        if not idx:
            return None
        return Trajectory.from_poses(
            np.array([self._stamps[i] for i in idx]),
            np.stack([self._gt[i] for i in idx]),  # type: ignore[misc]
        )

    def attachments(self) -> list[tuple[str, str, bytes]]:
        """No files are attached beyond the per-frame poses."""
        return []

    def close(self) -> None:
        """Release open files (nothing for folder readers)."""

    def _check_index(self, i: int, what: str) -> None:
        if not 0 <= i < len(self._stamps):
            raise SourceError(f"{what}: frame {i} out of range (0..{len(self._stamps) - 1})")


class FileSequence(IndexedReader):
    """A finite reader of image files with optional depth files and a calibration per frame.

    Subclasses set ``root`` (the folder opened), ``image_dir`` (named in errors), ``config`` (with
    ``depth_units_per_m``), ``_files``, ``_depth`` (None for RGB only), ``_calibs``, ``_stamps`` and ``_gt``,
    and say how a raw image of a calibration becomes an output image (:meth:`_camera_of`, :meth:`_apply`;
    by default through one ``_transform`` for every frame). A frame whose output pixels are the files'
    decoded pixels carries the files' bytes (``rgb_file`` / ``depth_file``).
    """

    root: Path
    image_dir: Path
    config: Any
    _files: list[Path]
    _depth: list[Path] | None
    _calibs: list[Calibration]

    _transform: Any  # the ImageTransform of readers with one calibration

    def _camera_of(self, calib: Calibration) -> CameraIntrinsics:
        """Intrinsics of the output images of a calibration."""
        return self._transform.camera

    def _apply(
        self, calib: Calibration, rgb: np.ndarray, depth: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray | None, bool]:
        """Output images of raw images of ``calib``, and whether they are the raw pixels unchanged."""
        rgb, depth = self._transform.apply(rgb, depth)
        return rgb, depth, self._transform.is_identity

    def _cached(self, calib: Calibration, make: Callable[[], _T]) -> _T:
        """A per-calibration object (undistortion maps), the last few kept."""
        cache: dict[tuple[float, ...], Any] = self.__dict__.setdefault("_transform_cache", {})
        key = calib.key()
        if key not in cache:
            if len(cache) >= _TRANSFORM_CACHE:
                cache.pop(next(iter(cache)))
            cache[key] = make()
        return cache[key]

    @property
    def has_depth(self) -> bool:
        """True when frames carry depth."""
        return self._depth is not None

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """Intrinsics of frame 0 (after undistortion, rotation and resize); see ``per_frame_intrinsics``."""
        return self._camera_of(self._calibs[0])

    @property
    def per_frame_intrinsics(self) -> bool:
        """True when frames have different calibrations."""
        return len({c.key() for c in self._calibs}) > 1

    def _describe_sequence(
        self,
        name: str,
        layout: str,
        stamps: str,
        groundtruth: Path | None,
        middle: dict[str, Any] | None = None,
        tail: dict[str, Any] | None = None,
    ) -> dict[str, Any]:
        """The description of a dataset sequence (``middle`` before the ground truth, ``tail`` after)."""
        cam = self.intrinsics
        out: dict[str, Any] = {
            "name": name,
            "path": str(self.root),
            "layout": layout,
            "frames": len(self),
            "size": [cam.width, cam.height],
            "has_depth": self.has_depth,
            "stamps": stamps,
            "intrinsics": self._calibs[0].describe(),
            "per_frame_intrinsics": self.per_frame_intrinsics,
        }
        out.update(middle or {})
        out["groundtruth"] = None if groundtruth is None else str(groundtruth)
        out["frames_with_gt"] = sum(T is not None for T in self._gt)
        out.update(tail or {})
        return out

    def frame(self, i: int) -> ImageFrame:
        """Read frame ``i``.

        Raises:
            SourceError: An image cannot be decoded or has the wrong size or type.
        """
        self._check_index(i, str(self.image_dir))
        where = f"{self.image_dir}: frame {i}"
        path = self._files[i]
        calib = self._calibs[i]
        rgb, rgb_file = read_rgb_file(path, where)
        check_size(rgb, calib.camera, where, "rgb image", path)
        depth = dpath = depth_file = None
        if self._depth is not None:
            dpath = self._depth[i]
            depth, depth_file = read_depth_file(dpath, where)
            check_size(depth, calib.camera, where, "depth image", dpath)
        rgb, depth, unchanged = self._apply(calib, rgb, depth)
        T = self._gt[i]
        return ImageFrame(
            index=i,
            stamp_ns=self._stamps[i],
            rgb=rgb,
            depth=depth,
            depth_units_per_m=frame_depth_units(depth, self.config.depth_units_per_m),
            camera=self._camera_of(calib),
            T_world_cam_gt=None if T is None else np.array(T, dtype=np.float64, copy=True),
            rgb_path=path,
            depth_path=dpath,
            rgb_file=rgb_file if unchanged else None,
            depth_file=depth_file if unchanged else None,
        )


def require_depth(reader: SourceReader, backbone_name: str) -> None:
    """Refuse an RGB-only source for a backbone that needs depth, naming what can track it instead.

    Args:
        reader: The opened source.
        backbone_name: The backbone that needs depth (e.g. ``"rgbd"``).

    Raises:
        SourceError: The source has no depth. The message names the source and the backbones that can
            use it: ``ground_truth`` when it has ground-truth poses (an RGB-only backbone is not
            implemented in this build).
    """
    if reader.has_depth:
        return
    info = reader.describe()
    name = str(info.get("name", type(reader).__name__))
    path = info.get("path")
    what = f"{name} {path}" if path else name
    options = []
    if reader.groundtruth() is not None:
        options.append("track.backbone = ground_truth (this source has ground-truth poses)")
    if options:
        hint = "use " + " or ".join(options)
    else:
        hint = (
            "no backbone of this build can track it: it has no ground-truth poses, and an RGB-only backbone "
            "(mast3r) is not implemented; give a source with depth (TUM, FunGraph3D rgb/ + depth/, SceneFun3D "
            "with depth, or an image folder with depth_dir)"
        )
    raise SourceError(f"source {what} is RGB-only, but the {backbone_name} backbone needs depth; {hint}")


# ----------------------------------------------------------------------------------- shared helpers

_DIGITS = re.compile(r"(\d+)")


def natural_key(name: str) -> tuple[tuple[str | int, ...], str]:
    """Sort key in natural order: digit runs compare as numbers (``frame_2`` < ``frame_10``).

    Ties (``frame_01`` and ``frame_1``) are broken by the name itself, so the order is total.
    """
    parts = _DIGITS.split(name)
    return tuple(int(p) if k % 2 else p.lower() for k, p in enumerate(parts)), name


def list_images(folder: Path, what: str = "image folder") -> list[Path]:
    """The image files of a folder in natural order.

    Raises:
        SourceError: The folder is missing, holds no image, or two images share a stem.
    """
    if not folder.is_dir():
        raise SourceError(
            f"{folder}: {'not found' if not folder.exists() else 'not a folder'} (expected {what})"
        )
    files = [p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".")]
    if not files:
        raise SourceError(f"{folder}: no {'/'.join(s[1:] for s in IMAGE_SUFFIXES)} images ({what})")
    files.sort(key=lambda p: natural_key(p.name))
    seen: dict[str, Path] = {}
    for p in files:
        if p.stem in seen:
            raise SourceError(f"{folder}: {seen[p.stem].name} and {p.name} have the same stem")
        seen[p.stem] = p
    return files


def _read_image_file(path: Path, where: str, what: str) -> tuple[EncodedImage, bool]:
    """The file's bytes, and whether they are PNG or JPEG (only those are kept for the log)."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SourceError(f"{where}: cannot read {what} {path} ({exc.strerror or exc})") from None
    enc = EncodedImage.sniff(data)
    # the decoder reads the format from the bytes; the label only matters for a file that is kept
    return EncodedImage(enc or ImageEncoding.PNG, data), enc is not None


def read_rgb_file(path: Path, where: str) -> tuple[np.ndarray, EncodedImage | None]:
    """Read a colour image as H×W×3 uint8 RGB, with the file's bytes when it is a PNG or JPEG.

    The pixels are what ``cv2.imread(path, IMREAD_COLOR)`` gives (in RGB order), decoded from the
    returned bytes by :meth:`EncodedImage.decode_rgb`, so a log that stores the bytes loses nothing.

    Raises:
        SourceError: The file cannot be read or decoded (names ``where`` and the file).
    """
    f, keep = _read_image_file(path, where, "rgb image")
    rgb = f.decode_rgb()
    if rgb is None:
        raise SourceError(f"{where}: cannot decode rgb image {path}")
    return rgb, f if keep else None


def read_rgb_image(path: Path, where: str) -> np.ndarray:
    """Read a colour image as H×W×3 uint8 RGB (see :func:`read_rgb_file`)."""
    return read_rgb_file(path, where)[0]


def read_depth_file(path: Path, where: str) -> tuple[np.ndarray, EncodedImage | None]:
    """Read a single-channel 16-bit depth image, with the file's bytes when it is a PNG.

    Raises:
        SourceError: The file cannot be read or decoded, or is not single-channel 16-bit.
    """
    f, keep = _read_image_file(path, where, "depth image")
    depth = f.decode_depth()
    if depth is None:
        raise SourceError(f"{where}: cannot decode depth image {path}")
    if depth.ndim != 2 or depth.dtype != np.uint16:
        raise SourceError(
            f"{where}: depth image {path} must be single-channel 16-bit, got {depth.dtype} {depth.shape}"
        )
    return depth, f if keep and f.format is ImageEncoding.PNG else None


def read_depth_image(path: Path, where: str) -> np.ndarray:
    """Read a single-channel 16-bit depth image (see :func:`read_depth_file`)."""
    return read_depth_file(path, where)[0]


def match_depth(files: list[Path], depth_dir: Path, where: str, hint: str = "") -> list[Path]:
    """The depth PNG of every image, matched by file stem.

    Raises:
        SourceError: The folder is missing, or an image has no depth PNG (names the frame, the image and
            the expected depth file; ``hint`` is appended).
    """
    if not depth_dir.is_dir():
        raise SourceError(f"{depth_dir}: depth folder not found ({where})")
    by_stem = {p.stem: p for p in depth_dir.iterdir() if p.suffix.lower() == ".png"}
    out = []
    for k, p in enumerate(files):
        d = by_stem.get(p.stem)
        if d is None:
            raise SourceError(
                f"{where}: frame {k} ({p.name}) has no depth image {depth_dir / (p.stem + '.png')}{hint}"
            )
        out.append(d)
    return out


def load_groundtruth(path: str | Path, fmt: TrajectoryFormat, frame_stamps_ns: list[int]) -> Trajectory:
    """Read a ground-truth trajectory file: TUM, or an ICL-NUIM / Open3D ``.log``.

    A ``.log`` holds frame indices: index ``k`` takes ``frame_stamps_ns[k]``, the stamp of the ``k``-th
    frame the source lists (before stride and ``max_frames``), so its poses match their frames exactly.

    Raises:
        SourceError: The file cannot be read or is malformed (names the file and line).
    """
    try:
        return read_trajectory(path, fmt, frame_stamps_ns=frame_stamps_ns)
    except FslamError as exc:
        raise SourceError(str(exc)) from None


def match_groundtruth(traj: Trajectory, stamps_ns: list[int], max_diff_s: float) -> list[np.ndarray | None]:
    """The pose of every frame stamp: one to one by nearest stamp within ``max_diff_s``, else None."""
    out: list[np.ndarray | None] = [None] * len(stamps_ns)
    ei, gi = associate(np.array(stamps_ns, dtype=np.int64), traj.stamp_ns, max_diff_s=max_diff_s)
    for i, j in zip(ei.tolist(), gi.tolist(), strict=True):
        out[i] = traj.T_world_cam[j].copy()
    return out


def frame_depth_units(depth: np.ndarray | None, units_per_m: float) -> float:
    """``depth_units_per_m`` of a frame: the source's scale, or the RGB-only placeholder without depth."""
    return units_per_m if depth is not None else RGB_ONLY_DEPTH_UNITS_PER_M


def check_size(img: np.ndarray, cam: CameraIntrinsics, where: str, what: str, path: Path | None) -> None:
    """Raise when an image is not of the calibrated size."""
    h, w = img.shape[:2]
    if (w, h) != (cam.width, cam.height):
        name = f" {path}" if path is not None else ""
        raise SourceError(
            f"{where}: {what}{name} is {w}×{h}, but the calibration is for {cam.width}×{cam.height}"
        )


@contextlib.contextmanager
def quiet_opencv() -> Iterator[None]:
    """Silence OpenCV's own log lines (e.g. while probing a device) and restore the level after."""
    old = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        yield
    finally:
        cv2.utils.logging.setLogLevel(old)


def load_calibration(path: str, what: str) -> Calibration:
    """Read the calibration file named by a config field (``what`` names the field)."""
    p = Path(path)
    if not p.is_file():
        raise SourceError(f"{p}: calibration file not found ({what})")
    return read_calibration(p)


def _fov_calibration(width: int, height: int, fov_deg: float) -> Calibration:
    return Calibration(intrinsics_from_fov(width, height, fov_deg), (), f"fov_guess {fov_deg:g} deg")


_LAST_INT = re.compile(r"(\d+)(?!.*\d)")
_LAST_NUMBER = re.compile(r"(\d+(?:\.\d+)?)(?!.*\d)")


def check_increasing(stamps: list[int], names: list[str], where: str) -> None:
    """Raise when stamps are not strictly increasing (names the two files)."""
    for k in range(1, len(stamps)):
        if stamps[k] <= stamps[k - 1]:
            raise SourceError(
                f"{where}: stamps are not increasing: {names[k - 1]} ({stamps[k - 1]} ns) then "
                f"{names[k]} ({stamps[k]} ns)"
            )


# ------------------------------------------------------------------------------------- image folder


class StampSource(enum.StrEnum):
    """Where an image folder's stamps come from."""

    INDEX = "index"
    FRAME_NUMBER = "frame_number"
    SECONDS = "seconds"


@dataclass(frozen=True)
class ImageFolderConfig:
    """Settings of the image folder reader (section ``source.images``)."""

    stamps: StampSource = setting(
        StampSource.INDEX,
        "Stamps: index (index / fps), frame_number (last integer of the name / fps, minus the first), "
        "or seconds (last number of the name, in seconds).",
    )
    fps: float = setting(30.0, "Frame rate for index and frame_number stamps (frames per second).")
    depth_dir: str = setting(
        "", "Folder of 16-bit depth PNGs matched to the images by file stem (empty = RGB only)."
    )
    depth_units_per_m: float = setting(1000.0, "Depth PNG units per metre (1000 = millimetres).")
    calibration: str = setting(
        "", "Calibration file (.yaml, .pincam or COLMAP cameras.txt); empty = guess from fov_deg."
    )
    fov_deg: float = setting(
        60.0, "Horizontal field of view of the intrinsics guess without calibration (degrees)."
    )
    undistort: bool = setting(True, "Undistort images when the calibration has distortion coefficients.")
    groundtruth: str = setting(
        "",
        "Ground-truth trajectory: TUM (timestamp tx ty tz qx qy qz qw, camera-to-world) or ICL-NUIM / "
        "Open3D .log (frame k = the k-th image).",
    )
    groundtruth_format: TrajectoryFormat = setting(
        TrajectoryFormat.AUTO, "Format of groundtruth: tum, log, or auto (.log by extension, else tum)."
    )
    gt_max_diff_s: float = setting(0.02, "Largest frame / ground-truth stamp difference (seconds).")
    resize: ResizeConfig = field(default_factory=ResizeConfig)
    stride: int = setting(1, "Use every n-th image.")
    max_frames: int = setting(0, "Stop after this many frames (0 = all).")

    def __post_init__(self) -> None:
        check_range("source.images.fps", self.fps, lo=1e-6)
        check_range("source.images.depth_units_per_m", self.depth_units_per_m, lo=1e-9)
        check_range("source.images.fov_deg", self.fov_deg, lo=1.0, hi=179.0)
        check_range("source.images.gt_max_diff_s", self.gt_max_diff_s, lo=0.0)
        check_range("source.images.stride", self.stride, lo=1)
        check_range("source.images.max_frames", self.max_frames, lo=0)


def _number_stamps(files: list[Path], mode: StampSource, fps: float, where: str) -> list[int]:
    if mode is StampSource.INDEX:
        return [round(k * 1e9 / fps) for k in range(len(files))]
    pattern = _LAST_INT if mode is StampSource.FRAME_NUMBER else _LAST_NUMBER
    tokens = []
    for p in files:
        m = pattern.search(p.stem)
        if m is None:
            raise SourceError(f"{where}: {mode.value} stamps, but the file name {p.name} has no number")
        tokens.append(m.group(1))
    if mode is StampSource.FRAME_NUMBER:
        first = int(tokens[0])
        return [round((int(t) - first) * 1e9 / fps) for t in tokens]
    return [
        parse_stamp_ns(t, f"{where}/{p.name}", error=SourceError) for t, p in zip(tokens, files, strict=True)
    ]


class ImageFolder(FileSequence):
    """A folder of colour images (optionally with a depth folder); images are read lazily.

    Args:
        root: The image folder.
        config: Reader settings.

    Raises:
        SourceError: A missing or empty folder, a name without the number the stamp mode needs,
            non-increasing stamps, an image without depth, or a bad calibration or trajectory file.
    """

    def __init__(self, root: str | Path, config: ImageFolderConfig | None = None) -> None:
        self.root = self.image_dir = Path(root)
        self.config = cfg = config if config is not None else ImageFolderConfig()
        files = list_images(self.root)
        stamps = _number_stamps(files, cfg.stamps, cfg.fps, str(self.root))
        check_increasing(stamps, [p.name for p in files], str(self.root))
        depth = match_depth(files, Path(cfg.depth_dir), str(self.root)) if cfg.depth_dir else None
        if cfg.calibration:
            calib = load_calibration(cfg.calibration, "source.images.calibration")
        else:
            first = read_rgb_image(files[0], f"{self.root}: frame 0")
            calib = _fov_calibration(first.shape[1], first.shape[0], cfg.fov_deg)
        self.calibration = calib
        self._transform = ImageTransform(calib, cfg.resize, undistort=cfg.undistort)
        keep = list(range(0, len(files), cfg.stride))
        if cfg.max_frames:
            keep = keep[: cfg.max_frames]
        self._files = [files[k] for k in keep]
        self._depth = None if depth is None else [depth[k] for k in keep]
        self._stamps = [stamps[k] for k in keep]
        self._calibs = [calib] * len(keep)
        self._gt = (
            match_groundtruth(
                load_groundtruth(cfg.groundtruth, cfg.groundtruth_format, stamps),
                self._stamps,
                cfg.gt_max_diff_s,
            )
            if cfg.groundtruth
            else [None] * len(self._stamps)
        )

    def describe(self) -> dict[str, Any]:
        """Source description for the log."""
        cam = self.intrinsics
        return {
            "name": "image folder",
            "path": str(self.root),
            "frames": len(self),
            "size": [cam.width, cam.height],
            "has_depth": self.has_depth,
            "depth_dir": self.config.depth_dir or None,
            "stamps": self.config.stamps.value,
            "intrinsics": self.calibration.describe(),
            "groundtruth": self.config.groundtruth or None,
            "frames_with_gt": sum(T is not None for T in self._gt),
        }


def open_image_folder(root: str | Path, config: ImageFolderConfig | None = None) -> ImageFolder:
    """Open a folder of images; see :class:`ImageFolder`."""
    return ImageFolder(root, config)


# -------------------------------------------------------------------------------------------- video


class VideoStamps(enum.StrEnum):
    """Where a video's stamps come from."""

    CONTAINER = "container"
    FPS = "fps"


@dataclass(frozen=True)
class VideoConfig:
    """Settings of the video file reader (section ``source.video``)."""

    stamps: VideoStamps = setting(
        VideoStamps.CONTAINER,
        "Stamps: container (presentation times, CAP_PROP_POS_MSEC) or fps (index / fps).",
    )
    fps: float = setting(0.0, "Frame rate for fps stamps (0 = the container's frame rate).")
    calibration: str = setting(
        "", "Calibration file (.yaml, .pincam or COLMAP cameras.txt); empty = guess from fov_deg."
    )
    fov_deg: float = setting(
        60.0, "Horizontal field of view of the intrinsics guess without calibration (degrees)."
    )
    undistort: bool = setting(True, "Undistort frames when the calibration has distortion coefficients.")
    resize: ResizeConfig = field(default_factory=ResizeConfig)
    stride: int = setting(1, "Use every n-th frame.")
    max_frames: int = setting(0, "Stop after this many frames (0 = all).")

    def __post_init__(self) -> None:
        check_range("source.video.fps", self.fps, lo=0.0)
        check_range("source.video.fov_deg", self.fov_deg, lo=1.0, hi=179.0)
        check_range("source.video.stride", self.stride, lo=1)
        check_range("source.video.max_frames", self.max_frames, lo=0)


class VideoFile(IndexedReader):
    """A video file decoded with OpenCV; indexed on open, frames decoded sequentially on demand.

    ``frame(i)`` after ``frame(j)`` with ``i > j`` decodes forward; going back reopens the file, so
    iteration in order decodes every frame once.

    Args:
        path: The video file.
        config: Reader settings.

    Raises:
        SourceError: The file is missing or cannot be opened, holds no frame, or its container stamps
            do not increase (use ``stamps = "fps"`` then).
    """

    def __init__(self, path: str | Path, config: VideoConfig | None = None) -> None:
        self.path = Path(path)
        self.config = cfg = config if config is not None else VideoConfig()
        if not self.path.is_file():
            raise SourceError(f"{self.path}: video file not found")
        cap = self._open()
        try:
            width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
            height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
            container_fps = float(cap.get(cv2.CAP_PROP_FPS))
            msec: list[float] = []
            while cap.grab():
                msec.append(float(cap.get(cv2.CAP_PROP_POS_MSEC)))
        finally:
            cap.release()
        if not msec:
            raise SourceError(f"{self.path}: the video holds no decodable frame")
        if width <= 0 or height <= 0:
            raise SourceError(f"{self.path}: the container does not state the frame size")
        if cfg.stamps is VideoStamps.CONTAINER:
            stamps = [round(m * 1e6) for m in msec]
            for k in range(1, len(stamps)):
                if stamps[k] <= stamps[k - 1]:
                    raise SourceError(
                        f"{self.path}: container stamp of frame {k} ({msec[k]} ms) is not after frame {k - 1} "
                        f"({msec[k - 1]} ms); set source.video.stamps = fps"
                    )
        else:
            fps = cfg.fps or container_fps
            if not fps > 0.0 or not np.isfinite(fps):
                raise SourceError(f"{self.path}: the container states no frame rate; set source.video.fps")
            stamps = [round(k * 1e9 / fps) for k in range(len(msec))]
        self.container_fps = container_fps
        if cfg.calibration:
            self.calibration = load_calibration(cfg.calibration, "source.video.calibration")
        else:
            self.calibration = _fov_calibration(width, height, cfg.fov_deg)
        self._transform = ImageTransform(self.calibration, cfg.resize, undistort=cfg.undistort)
        keep = list(range(0, len(stamps), cfg.stride))
        if cfg.max_frames:
            keep = keep[: cfg.max_frames]
        self._raw_index = keep
        self._stamps = [stamps[k] for k in keep]
        self._gt = [None] * len(keep)
        self._cap: Any = None
        self._next_raw = 0

    def _open(self) -> Any:
        with quiet_opencv():
            cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            cap.release()
            raise SourceError(
                f"{self.path}: cannot open the video (not a video OpenCV's FFmpeg back end reads)"
            )
        return cap

    @property
    def has_depth(self) -> bool:
        """Videos are RGB only."""
        return False

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """Intrinsics of the frames (after undistortion and resize)."""
        return self._transform.camera

    def describe(self) -> dict[str, Any]:
        """Source description for the log."""
        cam = self.intrinsics
        return {
            "name": "video",
            "path": str(self.path),
            "frames": len(self),
            "size": [cam.width, cam.height],
            "has_depth": False,
            "stamps": self.config.stamps.value,
            "container_fps": self.container_fps,
            "intrinsics": self.calibration.describe(),
        }

    def close(self) -> None:
        """Release the decoder."""
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def frame(self, i: int) -> ImageFrame:
        """Decode frame ``i``.

        Raises:
            SourceError: The frame cannot be decoded or has another size than the container states.
        """
        self._check_index(i, str(self.path))
        raw = self._raw_index[i]
        if self._cap is None or raw < self._next_raw:
            self.close()
            self._cap = self._open()
            self._next_raw = 0
        while self._next_raw < raw:
            if not self._cap.grab():
                raise SourceError(f"{self.path}: frame {i}: decoding stopped at raw frame {self._next_raw}")
            self._next_raw += 1
        ok, bgr = self._cap.read()
        where = f"{self.path}: frame {i}"
        if not ok or bgr is None:
            raise SourceError(f"{where}: cannot decode raw frame {raw}")
        self._next_raw = raw + 1
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        check_size(rgb, self.calibration.camera, where, "frame", None)
        rgb, _ = self._transform.apply(rgb, None)
        return ImageFrame(
            index=i,
            stamp_ns=self._stamps[i],
            rgb=rgb,
            depth=None,
            depth_units_per_m=RGB_ONLY_DEPTH_UNITS_PER_M,
            camera=self._transform.camera,
            T_world_cam_gt=None,
        )


def open_video(path: str | Path, config: VideoConfig | None = None) -> VideoFile:
    """Open a video file; see :class:`VideoFile`."""
    return VideoFile(path, config)
