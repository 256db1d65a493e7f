"""TUM RGB-D sequences: the standard layout (``rgb.txt`` / ``depth.txt`` / ``groundtruth.txt``) and the
``frames.txt`` keyframe layout (e.g. CubeSLAM's ``tum_fr3_cabinet`` sample).

Standard layout: colour and depth images are associated by nearest timestamp within ``max_diff_s``
(0.02 s, as TUM's ``associate.py``), one to one, closest first. ``frames.txt`` layout: each row is
``index timestamp rgb_path depth_path [...]``. In both, ground truth (``groundtruth.txt``, or the file
``groundtruth`` names: TUM format ``timestamp tx ty tz qx qy qz qw``, or an ICL-NUIM / Open3D ``.log``
whose frame ``k`` is the ``k``-th associated frame; camera-to-world) is associated to frames by nearest
timestamp within ``gt_max_diff_s``.

Depth images are 16-bit PNG with ``depth_units_per_m`` units per metre (5000 for TUM; 0 = invalid).
Intrinsics are, in this order: ``calibration`` (a calibration file: YAML, ``.pincam`` or COLMAP
``cameras.txt``; its size is the image size), ``intrinsics`` (``[fx, fy, cx, cy]`` and optionally OpenCV
distortion ``k1 k2 p1 p2 [k3 ...]``, for ``width`` × ``height`` images), or the published constants of
the freiburg1/2/3 cameras, picked by ``camera`` or from the folder name. Distorted images (fr1/fr2, or a
calibration with distortion) are undistorted on read by default (depth with nearest-neighbour
remapping), after which the reported intrinsics have zero distortion.

Every problem is found as early as possible and named: the index file and line, the frame and the
image path, the config key.
"""

from __future__ import annotations

import enum
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fslam.config import check_range, setting
from fslam.errors import ConfigError
from fslam.geom.trajectory import TrajectoryFormat, associate, parse_stamp_ns
from fslam.msgs import CameraIntrinsics
from fslam.sources.calibration import Calibration, ImageTransform, ResizeConfig
from fslam.sources.errors import SourceError
from fslam.sources.images import (
    FileSequence,
    ImageFrame,
    load_calibration,
    load_groundtruth,
    match_groundtruth,
)

__all__ = ["TUM_CAMERAS", "TumCamera", "TumConfig", "TumFrame", "TumSequence", "open_tum"]


class TumCamera(enum.StrEnum):
    """Which TUM RGB-D camera recorded the sequence (``auto``: from the folder name)."""

    AUTO = "auto"
    FR1 = "fr1"
    FR2 = "fr2"
    FR3 = "fr3"


@dataclass(frozen=True)
class _TumIntrinsics:
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, float, float, float, float]  # k1 k2 p1 p2 k3 (OpenCV order)


#: Published colour-camera calibrations (TUM RGB-D benchmark, "file formats / intrinsic parameters").
TUM_CAMERAS: dict[TumCamera, _TumIntrinsics] = {
    TumCamera.FR1: _TumIntrinsics(517.3, 516.5, 318.6, 255.3, (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)),
    TumCamera.FR2: _TumIntrinsics(520.9, 521.0, 325.1, 249.7, (0.2312, -0.7849, -0.0033, -0.0001, 0.9172)),
    TumCamera.FR3: _TumIntrinsics(535.4, 539.2, 320.1, 247.6, (0.0, 0.0, 0.0, 0.0, 0.0)),
}

#: Counts of ``source.tum.intrinsics``: fx fy cx cy, then 0, 4, 5, 8, 12 or 14 OpenCV coefficients.
_INTRINSICS_COUNTS = (4, 8, 9, 12, 16, 18)


@dataclass(frozen=True)
class TumConfig:
    """Settings of the TUM RGB-D reader (section ``source.tum``)."""

    camera: TumCamera = setting(TumCamera.AUTO, "Camera: fr1, fr2, fr3, or auto (from the folder name).")
    intrinsics: tuple[float, ...] = setting(
        (),
        "Custom intrinsics [fx, fy, cx, cy] (pixels of width x height images), optionally followed by OpenCV "
        "distortion k1 k2 p1 p2 [k3 ...]; empty = the camera's published ones.",
    )
    calibration: str = setting(
        "",
        "Calibration file (.yaml, .pincam or COLMAP cameras.txt) instead of intrinsics; its size is the image size.",
    )
    width: int = setting(640, "Image width in pixels (checked on read).")
    height: int = setting(480, "Image height in pixels (checked on read).")
    depth_units_per_m: float = setting(5000.0, "Depth PNG units per metre (TUM: 5000).")
    groundtruth: str = setting(
        "",
        "Ground-truth file (TUM, or ICL-NUIM / Open3D .log: frame k = the k-th frame), relative to the "
        "folder; empty = groundtruth.txt when present.",
    )
    groundtruth_format: TrajectoryFormat = setting(
        TrajectoryFormat.AUTO, "Format of the ground truth: tum, log, or auto (.log by extension, else tum)."
    )
    max_diff_s: float = setting(0.02, "Largest rgb/depth stamp difference when associating (seconds).")
    gt_max_diff_s: float = setting(0.02, "Largest frame/ground-truth stamp difference (seconds).")
    max_unassociated_frac: float = setting(
        0.1, "Standard layout: error when more than this fraction of rgb.txt entries find no depth."
    )
    undistort: bool = setting(
        True, "Undistort distorted images on read (fr1/fr2; fr3 is already undistorted)."
    )
    stride: int = setting(1, "Use every n-th frame.")
    max_frames: int = setting(0, "Stop after this many frames (0 = all).")

    def __post_init__(self) -> None:
        if self.intrinsics:
            if len(self.intrinsics) not in _INTRINSICS_COUNTS:
                raise ConfigError(
                    f"'source.tum.intrinsics' has {len(self.intrinsics)} values; expected fx, fy, cx, cy and "
                    "0, 4, 5, 8, 12 or 14 distortion coefficients"
                )
            if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in self.intrinsics):
                raise ConfigError(
                    f"'source.tum.intrinsics' must be finite numbers, got {list(self.intrinsics)}"
                )
            check_range("source.tum.intrinsics[0] (fx)", self.intrinsics[0], lo=1e-9)
            check_range("source.tum.intrinsics[1] (fy)", self.intrinsics[1], lo=1e-9)
            if self.calibration:
                raise ConfigError(
                    "'source.tum.intrinsics' and 'source.tum.calibration' are both set; set one"
                )
        check_range("source.tum.width", self.width, lo=1)
        check_range("source.tum.height", self.height, lo=1)
        check_range("source.tum.depth_units_per_m", self.depth_units_per_m, lo=1e-9)
        check_range("source.tum.max_diff_s", self.max_diff_s, lo=0.0)
        check_range("source.tum.gt_max_diff_s", self.gt_max_diff_s, lo=0.0)
        check_range("source.tum.max_unassociated_frac", self.max_unassociated_frac, lo=0.0, hi=1.0)
        check_range("source.tum.stride", self.stride, lo=1)
        check_range("source.tum.max_frames", self.max_frames, lo=0)


#: One RGB-D frame of a TUM sequence (the frame type every image-based reader yields).
TumFrame = ImageFrame


@dataclass(frozen=True)
class _Entry:
    stamp_ns: int
    rgb: Path
    depth: Path
    where: str  # index file and line, for errors


def _read_lines(path: Path) -> list[tuple[int, list[str]]]:
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise SourceError(f"{path}: file not found") from None
    except OSError as exc:
        raise SourceError(f"{path}: cannot read ({exc.strerror or exc})") from None
    out = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if line and not line.startswith("#"):
            out.append((lineno, line.replace(",", " ").split()))
    return out


def _stamped_list(path: Path) -> list[tuple[int, str, str]]:
    """``timestamp filename`` lines of rgb.txt / depth.txt → (stamp_ns, filename, where)."""
    out = []
    for lineno, tok in _read_lines(path):
        where = f"{path}:{lineno}"
        if len(tok) < 2:
            raise SourceError(f"{where}: expected 'timestamp filename', got {' '.join(tok)!r}")
        out.append((parse_stamp_ns(tok[0], where, error=SourceError), tok[1], where))
    return out


_CAMERA_RE = re.compile(r"(?:freiburg|fr)[_-]?([123])(?![0-9])")


def _camera_from_name(root: Path) -> TumCamera | None:
    for part in reversed(root.resolve().parts):
        m = _CAMERA_RE.search(part.lower())
        if m:
            return TumCamera(f"fr{m.group(1)}")
    return None


class TumSequence(FileSequence):
    """An opened TUM RGB-D sequence; images are read lazily, the index is validated on open.

    Args:
        root: The sequence folder.
        config: Reader settings.

    Raises:
        SourceError: No index file, a malformed line, a missing image, inconsistent counts, an
            unknown camera, a bad calibration file, or a non-finite / non-unit ground-truth pose.
    """

    def __init__(self, root: str | Path, config: TumConfig | None = None) -> None:
        self.root = self.image_dir = Path(root)
        self.config = cfg = config if config is not None else TumConfig()
        if not self.root.is_dir():
            raise SourceError(f"{self.root}: not a folder (expected a TUM RGB-D sequence)")
        self.calibration = calib = self._calibration()
        self.distortion = np.array(calib.distortion, dtype=np.float64)
        self._transform = ImageTransform(calib, ResizeConfig(), undistort=cfg.undistort)
        self.camera = self._transform.camera
        if (self.root / "frames.txt").is_file():
            self.layout = "frames"
            entries = self._frames_layout()
        elif (self.root / "rgb.txt").is_file():
            self.layout = "tum"
            entries = self._tum_layout()
        else:
            raise SourceError(f"{self.root}: neither frames.txt nor rgb.txt found (not a TUM RGB-D folder)")
        for e in entries:
            if not e.rgb.is_file():
                raise SourceError(f"{e.where}: rgb image {e.rgb} is missing")
            if not e.depth.is_file():
                raise SourceError(f"{e.where}: depth image {e.depth} is missing")
        if self.layout == "frames":
            self._check_counts(entries)
        listed = [e.stamp_ns for e in entries]
        entries = entries[:: cfg.stride]
        if cfg.max_frames:
            entries = entries[: cfg.max_frames]
        self._files = [e.rgb for e in entries]
        self._depth = [e.depth for e in entries]
        self._stamps = [e.stamp_ns for e in entries]
        self._calibs = [calib] * len(entries)
        self.groundtruth_file = self._groundtruth_file()
        self._gt = self._groundtruth(listed)

    def _calibration(self) -> Calibration:
        """The calibration file, the configured intrinsics, or the published camera's."""
        cfg = self.config
        self.camera_kind: TumCamera | None = None
        if cfg.calibration:
            return load_calibration(cfg.calibration, "source.tum.calibration")
        if cfg.intrinsics:
            fx, fy, cx, cy, *dist = (float(v) for v in cfg.intrinsics)
            cam = CameraIntrinsics(cfg.width, cfg.height, fx, fy, cx, cy)
            return Calibration(cam, tuple(dist), "source.tum.intrinsics")
        kind = cfg.camera
        if kind is TumCamera.AUTO:
            found = _camera_from_name(self.root)
            if found is None:
                raise SourceError(
                    f"{self.root}: cannot tell the TUM camera (fr1 / fr2 / fr3) from the folder name; "
                    "set source.tum.camera, source.tum.intrinsics or source.tum.calibration"
                )
            kind = found
        self.camera_kind = kind
        intr = TUM_CAMERAS[kind]
        cam = CameraIntrinsics(cfg.width, cfg.height, intr.fx, intr.fy, intr.cx, intr.cy)
        return Calibration(cam, intr.distortion, f"TUM {kind.value} (published)")

    # ------------------------------------------------------------------ index

    def _frames_layout(self) -> list[_Entry]:
        path = self.root / "frames.txt"
        entries = []
        for lineno, tok in _read_lines(path):
            where = f"{path}:{lineno}"
            if len(tok) < 4:
                raise SourceError(f"{where}: expected 'index timestamp rgb depth ...', got {' '.join(tok)!r}")
            stamp = parse_stamp_ns(tok[1], where, error=SourceError)
            entries.append(_Entry(stamp, self.root / tok[2], self.root / tok[3], where))
        if not entries:
            raise SourceError(f"{path}: no frames listed")
        return entries

    def _check_counts(self, entries: list[_Entry]) -> None:
        """frames.txt layout: the rgb and depth folders must hold one image per listed frame."""
        n_rgb = self._count_images({e.rgb.parent for e in entries})
        n_depth = self._count_images({e.depth.parent for e in entries})
        if n_rgb is not None and n_depth is not None and n_rgb != n_depth:
            raise SourceError(
                f"{self.root}: {n_rgb} rgb images but {n_depth} depth images; frames.txt lists {len(entries)} frames"
            )

    @staticmethod
    def _count_images(folders: set[Path]) -> int | None:
        if len(folders) != 1:
            return None
        folder = next(iter(folders))
        if not folder.is_dir():
            return None
        return sum(1 for p in folder.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))

    def _tum_layout(self) -> list[_Entry]:
        rgb_path = self.root / "rgb.txt"
        depth_path = self.root / "depth.txt"
        rgb = _stamped_list(rgb_path)
        depth = _stamped_list(depth_path)
        if not rgb:
            raise SourceError(f"{rgb_path}: no images listed")
        if not depth:
            raise SourceError(f"{depth_path}: no images listed")
        ri, di = associate(
            np.array([r[0] for r in rgb]), np.array([d[0] for d in depth]), max_diff_s=self.config.max_diff_s
        )
        pairs = list(zip(ri.tolist(), di.tolist(), strict=True))
        missing = len(rgb) - len(pairs)
        if missing > self.config.max_unassociated_frac * len(rgb):
            raise SourceError(
                f"{self.root}: rgb.txt has {len(rgb)} images and depth.txt {len(depth)}, but only {len(pairs)} "
                f"pairs are within {self.config.max_diff_s} s ({missing} rgb images without depth)"
            )
        return [
            _Entry(rgb[i][0], self.root / rgb[i][1], self.root / depth[j][1], rgb[i][2]) for i, j in pairs
        ]

    def _groundtruth_file(self) -> Path | None:
        name = self.config.groundtruth
        if not name:
            path = self.root / "groundtruth.txt"
            return path if path.is_file() else None
        path = self.root / name
        if not path.is_file():
            raise SourceError(f"{path}: ground-truth file not found (source.tum.groundtruth)")
        return path

    def _groundtruth(self, listed: list[int]) -> list[np.ndarray | None]:
        none: list[np.ndarray | None] = [None] * len(self._stamps)
        path = self.groundtruth_file
        if path is None:
            return none
        traj = load_groundtruth(path, self.config.groundtruth_format, listed)
        if not len(traj):
            return none
        if self.layout == "frames" and len(traj) != len(listed):
            raise SourceError(
                f"{path}: {len(traj)} poses but frames.txt lists {len(listed)} frames "
                "(this layout has one pose per frame)"
            )
        return match_groundtruth(traj, self._stamps, self.config.gt_max_diff_s)

    # ------------------------------------------------------------------ frames

    def describe(self) -> dict[str, Any]:
        """Source description for the log."""
        return {
            "name": f"TUM RGB-D {self.root.name}",
            "path": str(self.root.resolve()),
            "camera": self.calibration.source if self.camera_kind is None else str(self.camera_kind.value),
            "frames": len(self),
        }


def open_tum(root: str | Path, config: TumConfig | None = None) -> TumSequence:
    """Open a TUM RGB-D folder (standard or ``frames.txt`` layout); see :class:`TumSequence`."""
    return TumSequence(root, config)
