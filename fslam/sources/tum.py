"""TUM RGB-D sequences: the standard layout (``rgb.txt`` / ``depth.txt`` / ``groundtruth.txt``) and the
``frames.txt`` keyframe layout (e.g. CubeSLAM's ``tum_fr3_cabinet`` sample).

Standard layout: colour and depth images are associated by nearest timestamp within ``max_diff_s``
(0.02 s, as TUM's ``associate.py``), one to one, closest first. ``frames.txt`` layout: each row is
``index timestamp rgb_path depth_path [...]``. In both, ground truth (TUM format,
``timestamp tx ty tz qx qy qz qw``, camera-to-world) is associated to frames by nearest timestamp
within ``gt_max_diff_s``.

Depth images are 16-bit PNG with ``depth_units_per_m`` units per metre (5000 for TUM; 0 = invalid).
Intrinsics are the published constants of the freiburg1/2/3 cameras, picked by ``camera`` or from
the folder name; fr1/fr2 colour images are distorted and are undistorted on read by default (depth
with nearest-neighbour remapping), after which the reported intrinsics have zero distortion.

Every problem is found as early as possible and named: the index file and line, the frame and the
image path.
"""

from __future__ import annotations

import enum
import re
from collections.abc import Iterator
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation
from pathlib import Path

import cv2
import numpy as np

from fslam.config import check_range, setting
from fslam.geom.errors import GeomError
from fslam.geom.quat import T_from_quat_xyzw
from fslam.msgs import CameraIntrinsics, Frame
from fslam.sources.errors import SourceError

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


@dataclass(frozen=True)
class TumConfig:
    """Settings of the TUM RGB-D reader (section ``source.tum``)."""

    camera: TumCamera = setting(TumCamera.AUTO, "Camera: fr1, fr2, fr3, or auto (from the folder name).")
    width: int = setting(640, "Image width in pixels (checked on read).")
    height: int = setting(480, "Image height in pixels (checked on read).")
    depth_units_per_m: float = setting(5000.0, "Depth PNG units per metre (TUM: 5000).")
    max_diff_s: float = setting(0.02, "Largest rgb/depth stamp difference when associating (seconds).")
    gt_max_diff_s: float = setting(0.02, "Largest frame/ground-truth stamp difference (seconds).")
    max_unassociated_frac: float = setting(
        0.1, "Standard layout: error when more than this fraction of rgb.txt entries find no depth."
    )
    undistort: bool = setting(True, "Undistort fr1/fr2 images on read (fr3 is already undistorted).")
    stride: int = setting(1, "Use every n-th frame.")
    max_frames: int = setting(0, "Stop after this many frames (0 = all).")

    def __post_init__(self) -> None:
        check_range("source.tum.depth_units_per_m", self.depth_units_per_m, lo=1e-9)
        check_range("source.tum.max_diff_s", self.max_diff_s, lo=0.0)
        check_range("source.tum.gt_max_diff_s", self.gt_max_diff_s, lo=0.0)
        check_range("source.tum.max_unassociated_frac", self.max_unassociated_frac, lo=0.0, hi=1.0)
        check_range("source.tum.stride", self.stride, lo=1)
        check_range("source.tum.max_frames", self.max_frames, lo=0)


@dataclass(frozen=True, eq=False)
class TumFrame:
    """One RGB-D frame of a TUM sequence.

    Attributes:
        index: Frame index in the sequence (after stride).
        stamp_ns: Colour-image stamp in nanoseconds.
        rgb: H×W×3 uint8 image in RGB order.
        depth: H×W uint16 raw depth (0 = invalid).
        depth_units_per_m: Raw units per metre (metres = depth / depth_units_per_m).
        camera: Intrinsics (of the undistorted image when undistortion is on).
        T_world_cam_gt: 4×4 float64 ground-truth camera-to-world pose, or None.
        rgb_path: The colour image file.
        depth_path: The depth image file.
    """

    index: int
    stamp_ns: int
    rgb: np.ndarray
    depth: np.ndarray
    depth_units_per_m: float
    camera: CameraIntrinsics
    T_world_cam_gt: np.ndarray | None
    rgb_path: Path
    depth_path: Path

    def depth_m(self) -> np.ndarray:
        """Depth in metres, float32 (0 where invalid)."""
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
        )


@dataclass(frozen=True)
class _Entry:
    stamp_ns: int
    rgb: Path
    depth: Path
    where: str  # index file and line, for errors


def _stamp_ns(token: str, where: str) -> int:
    try:
        value = Decimal(token)
    except InvalidOperation:
        raise SourceError(f"{where}: timestamp {token!r} is not a number") from None
    if not value.is_finite():
        raise SourceError(f"{where}: timestamp {token!r} is not finite")
    return int((value * 1_000_000_000).to_integral_value())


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
        out.append((_stamp_ns(tok[0], where), tok[1], where))
    return out


def _associate(a: np.ndarray, b: np.ndarray, tol_ns: int) -> list[tuple[int, int]]:
    """One-to-one nearest-stamp pairs within ``tol_ns``, closest first; sorted by index into ``a``."""
    order = np.argsort(b, kind="stable")
    bs = b[order]
    lo = np.searchsorted(bs, a - tol_ns, side="left")
    hi = np.searchsorted(bs, a + tol_ns, side="right")
    cand = [
        (abs(int(a[i]) - int(bs[j])), i, int(order[j]))
        for i in range(len(a))
        for j in range(int(lo[i]), int(hi[i]))
    ]
    cand.sort()
    ua: set[int] = set()
    ub: set[int] = set()
    pairs = []
    for _, i, j in cand:
        if i not in ua and j not in ub:
            ua.add(i)
            ub.add(j)
            pairs.append((i, j))
    pairs.sort()
    return pairs


_CAMERA_RE = re.compile(r"(?:freiburg|fr)[_-]?([123])(?![0-9])")


def _camera_from_name(root: Path) -> TumCamera | None:
    for part in reversed(root.resolve().parts):
        m = _CAMERA_RE.search(part.lower())
        if m:
            return TumCamera(f"fr{m.group(1)}")
    return None


class TumSequence:
    """An opened TUM RGB-D sequence; images are read lazily, the index is validated on open.

    Args:
        root: The sequence folder.
        config: Reader settings.

    Raises:
        SourceError: No index file, a malformed line, a missing image, inconsistent counts, an
            unknown camera, or a non-finite / non-unit ground-truth pose.
    """

    def __init__(self, root: str | Path, config: TumConfig | None = None) -> None:
        self.root = Path(root)
        self.config = cfg = config if config is not None else TumConfig()
        if not self.root.is_dir():
            raise SourceError(f"{self.root}: not a folder (expected a TUM RGB-D sequence)")
        cam_kind = cfg.camera
        if cam_kind is TumCamera.AUTO:
            found = _camera_from_name(self.root)
            if found is None:
                raise SourceError(
                    f"{self.root}: cannot tell the TUM camera (fr1 / fr2 / fr3) from the folder name; "
                    "set source.tum.camera"
                )
            cam_kind = found
        self.camera_kind = cam_kind
        intr = TUM_CAMERAS[cam_kind]
        self.distortion = np.array(intr.distortion, dtype=np.float64)
        self._K_raw = np.array([[intr.fx, 0.0, intr.cx], [0.0, intr.fy, intr.cy], [0.0, 0.0, 1.0]])
        self.camera = CameraIntrinsics(cfg.width, cfg.height, intr.fx, intr.fy, intr.cx, intr.cy)
        self._maps: tuple[np.ndarray, np.ndarray] | None = None
        if cfg.undistort and np.any(self.distortion != 0.0):
            self._maps = cv2.initUndistortRectifyMap(
                self._K_raw, self.distortion, None, self._K_raw, (cfg.width, cfg.height), cv2.CV_32FC1
            )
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
        self._n_listed = len(entries)
        entries = entries[:: cfg.stride]
        if cfg.max_frames:
            entries = entries[: cfg.max_frames]
        self._entries = entries
        self._gt = self._groundtruth()

    # ------------------------------------------------------------------ index

    def _frames_layout(self) -> list[_Entry]:
        path = self.root / "frames.txt"
        entries = []
        for lineno, tok in _read_lines(path):
            where = f"{path}:{lineno}"
            if len(tok) < 4:
                raise SourceError(f"{where}: expected 'index timestamp rgb depth ...', got {' '.join(tok)!r}")
            entries.append(_Entry(_stamp_ns(tok[1], where), self.root / tok[2], self.root / tok[3], where))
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
        tol = round(self.config.max_diff_s * 1e9)
        pairs = _associate(np.array([r[0] for r in rgb]), np.array([d[0] for d in depth]), tol)
        missing = len(rgb) - len(pairs)
        if missing > self.config.max_unassociated_frac * len(rgb):
            raise SourceError(
                f"{self.root}: rgb.txt has {len(rgb)} images and depth.txt {len(depth)}, but only {len(pairs)} "
                f"pairs are within {self.config.max_diff_s} s ({missing} rgb images without depth)"
            )
        return [
            _Entry(rgb[i][0], self.root / rgb[i][1], self.root / depth[j][1], rgb[i][2]) for i, j in pairs
        ]

    def _groundtruth(self) -> list[np.ndarray | None]:
        path = self.root / "groundtruth.txt"
        none: list[np.ndarray | None] = [None] * len(self._entries)
        if not path.is_file():
            return none
        stamps = []
        poses = []
        for lineno, tok in _read_lines(path):
            where = f"{path}:{lineno}"
            if len(tok) != 8:
                raise SourceError(
                    f"{where}: expected 'timestamp tx ty tz qx qy qz qw', got {len(tok)} values"
                )
            stamps.append(_stamp_ns(tok[0], where))
            try:
                vals = np.array([float(t) for t in tok[1:]])
            except ValueError:
                raise SourceError(f"{where}: non-numeric pose value") from None
            if not np.all(np.isfinite(vals)):
                raise SourceError(f"{where}: ground-truth pose is not finite ({' '.join(tok[1:])})")
            try:
                poses.append(T_from_quat_xyzw(vals[:3], vals[3:], what=where))
            except GeomError as exc:
                raise SourceError(str(exc)) from None
        if not stamps:
            return none
        if self.layout == "frames" and len(stamps) != self._n_listed:
            raise SourceError(
                f"{path}: {len(stamps)} poses but frames.txt lists {self._n_listed} frames "
                "(this layout has one pose per frame)"
            )
        tol = round(self.config.gt_max_diff_s * 1e9)
        pairs = _associate(np.array([e.stamp_ns for e in self._entries]), np.array(stamps), tol)
        for i, j in pairs:
            none[i] = poses[j]
        return none

    # ------------------------------------------------------------------ frames

    def __len__(self) -> int:
        return len(self._entries)

    def __iter__(self) -> Iterator[TumFrame]:
        for i in range(len(self._entries)):
            yield self.frame(i)

    @property
    def stamps_ns(self) -> np.ndarray:
        """Stamps of all frames (int64 ns)."""
        return np.array([e.stamp_ns for e in self._entries], dtype=np.int64)

    def groundtruth(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Stamps and N×4×4 ground-truth poses of the frames that have one (None without ground truth)."""
        idx = [i for i, T in enumerate(self._gt) if T is not None]
        if not idx:
            return None
        stamps = np.array([self._entries[i].stamp_ns for i in idx], dtype=np.int64)
        return stamps, np.stack([self._gt[i] for i in idx])  # type: ignore[misc]

    def frame(self, i: int) -> TumFrame:
        """Read frame ``i``.

        Raises:
            SourceError: An image cannot be decoded or has the wrong size or type.
        """
        if not 0 <= i < len(self._entries):
            raise SourceError(f"{self.root}: frame {i} out of range (0..{len(self._entries) - 1})")
        e = self._entries[i]
        cfg = self.config
        bgr = cv2.imread(str(e.rgb), cv2.IMREAD_COLOR)
        if bgr is None:
            raise SourceError(f"frame {i}: cannot decode rgb image {e.rgb}")
        depth = cv2.imread(str(e.depth), cv2.IMREAD_UNCHANGED)
        if depth is None:
            raise SourceError(f"frame {i}: cannot decode depth image {e.depth}")
        if bgr.shape[:2] != (cfg.height, cfg.width):
            raise SourceError(
                f"frame {i}: rgb image {e.rgb} is {bgr.shape[1]}×{bgr.shape[0]}, expected {cfg.width}×{cfg.height}"
            )
        if depth.ndim != 2 or depth.dtype != np.uint16:
            raise SourceError(
                f"frame {i}: depth image {e.depth} must be single-channel 16-bit, got {depth.dtype} {depth.shape}"
            )
        if depth.shape != (cfg.height, cfg.width):
            raise SourceError(
                f"frame {i}: depth image {e.depth} is {depth.shape[1]}×{depth.shape[0]}, expected {cfg.width}×{cfg.height}"
            )
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        if self._maps is not None:
            rgb = cv2.remap(rgb, self._maps[0], self._maps[1], cv2.INTER_LINEAR)
            depth = cv2.remap(depth, self._maps[0], self._maps[1], cv2.INTER_NEAREST)
        T = self._gt[i]
        return TumFrame(
            index=i,
            stamp_ns=e.stamp_ns,
            rgb=rgb,
            depth=depth,
            depth_units_per_m=cfg.depth_units_per_m,
            camera=self.camera,
            T_world_cam_gt=None if T is None else T.copy(),
            rgb_path=e.rgb,
            depth_path=e.depth,
        )


def open_tum(root: str | Path, config: TumConfig | None = None) -> TumSequence:
    """Open a TUM RGB-D folder (standard or ``frames.txt`` layout); see :class:`TumSequence`."""
    return TumSequence(root, config)
