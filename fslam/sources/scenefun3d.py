"""SceneFun3D sequences: the OpenFunGraph ``SceneFun3D_Graph`` layout, the upstream toolkit layout, and
the Functional-SLAM ``rgb_SLAM/`` layout.

A sequence folder ``<split>/<visit>/<video>/`` (OpenFunGraph) or ``<visit>/<video>/`` (toolkit) holds one
of these image folders, tried in this order by ``images = "auto"`` (depth folders hold 16-bit PNGs in
millimetres; ``highres_depth`` and ``hires_depth`` stand in for each other):

* ``wide/`` with ``highres_depth/``, ``wide_intrinsics/``, and ``lowres_wide.traj`` or
  ``lowres_poses.traj`` (OpenFunGraph);
* ``hires_wide/`` with ``hires_depth/``, ``hires_wide_intrinsics/``, and ``hires_poses.traj`` (else the
  lowres trajectories) (toolkit);
* ``lowres_wide/`` with ``lowres_depth/``, ``lowres_wide_intrinsics/``, and ``lowres_poses.traj`` or
  ``lowres_wide.traj`` (toolkit);
* ``rgb_SLAM/``, RGB only, with ``lowres_wide.traj``, ``hires_poses.traj`` or ``lowres_poses.traj``
  (Functional-SLAM).

The image folder itself may be given; its parent is then the sequence folder.

* **Stamps**: image names are ``<video>_<seconds>.png``; ``stamps = "auto"`` uses those seconds when every
  name has them, else ``index / fps`` (the reference's ``RGBFiles``, fps 30).
* **Intrinsics**: ``calibration`` (YAML or ``.pincam``) when set; else the per-frame ``.pincam`` files
  (same stem as the image); else the one ``*.pincam`` or ``*calib*.yaml`` of the sequence folder.
* **Ground truth** from the ``.traj`` file: each line ``timestamp rx ry rz tx ty tz`` is a world-to-camera
  pose (axis-angle in radians, metres), inverted to camera-to-world. A frame takes the pose whose stamp
  equals its file-name stamp at ``pose_decimals`` (3) decimals; otherwise the two bracketing poses are
  interpolated (rotation by SLERP, camera position linearly, both on the camera-to-world poses) when
  both lie within ``interp_max_gap_s`` (0.2 s) of the frame. Other frames get ``T_world_cam_gt = None``,
  or are dropped with ``drop_frames_without_pose``. Frames whose names carry no stamp cannot be matched.
* **Sky direction** (ARKit captures held sideways): with ``sky_direction`` ``left`` / ``right`` / ``down``
  (or ``metadata``: the video's row of the split's ``metadata.csv``), images and depth are rotated so the
  sky is up, the intrinsics follow, and the pose becomes ``T_world_cam @ T_old_new`` (a rotation about
  the optical axis). ``up`` (the default) leaves frames as stored; the toolkit's ``hires_wide`` images
  are already sky-up.
"""

from __future__ import annotations

import bisect
import csv
import enum
import itertools
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from fslam.config import check_range, setting
from fslam.geom.se3 import exp_so3, inv_T, log_so3, make_T
from fslam.geom.trajectory import Trajectory, parse_stamp_ns
from fslam.msgs import CameraIntrinsics
from fslam.sources.calibration import (
    Calibration,
    ImageTransform,
    ResizeConfig,
    read_calibration_yaml,
    read_pincam,
)
from fslam.sources.errors import SourceError
from fslam.sources.images import (
    IMAGE_SUFFIXES,
    FileSequence,
    check_increasing,
    list_images,
    load_calibration,
    match_depth,
)

__all__ = [
    "SceneFun3DConfig",
    "SceneFun3DImages",
    "SceneFun3DSequence",
    "SceneFun3DStamps",
    "SceneFun3DTrajectory",
    "SkyDirection",
    "interpolate_pose",
    "open_scenefun3d",
    "read_traj",
    "sky_rotation",
]


class SceneFun3DImages(enum.StrEnum):
    """Which image folder of a SceneFun3D video to read."""

    AUTO = "auto"
    WIDE = "wide"
    HIRES_WIDE = "hires_wide"
    LOWRES_WIDE = "lowres_wide"
    RGB_SLAM = "rgb_SLAM"


class SceneFun3DTrajectory(enum.StrEnum):
    """Which ``.traj`` file gives the ground truth."""

    AUTO = "auto"
    LOWRES_WIDE = "lowres_wide.traj"
    LOWRES_POSES = "lowres_poses.traj"
    HIRES_POSES = "hires_poses.traj"
    NONE = "none"


class SceneFun3DStamps(enum.StrEnum):
    """Where the stamps come from."""

    AUTO = "auto"
    FILENAME = "filename"
    INDEX = "index"


class SkyDirection(enum.StrEnum):
    """Where the sky is in the stored images (``metadata``: look it up in ``metadata.csv``)."""

    UP = "up"
    DOWN = "down"
    LEFT = "left"
    RIGHT = "right"
    METADATA = "metadata"


@dataclass(frozen=True)
class _Layout:
    depth: tuple[str, ...]
    intrinsics: str | None
    trajectories: tuple[str, ...]


_LAYOUTS: dict[str, _Layout] = {
    "wide": _Layout(
        ("highres_depth", "hires_depth"), "wide_intrinsics", ("lowres_wide.traj", "lowres_poses.traj")
    ),
    "hires_wide": _Layout(
        ("hires_depth", "highres_depth"),
        "hires_wide_intrinsics",
        ("hires_poses.traj", "lowres_wide.traj", "lowres_poses.traj"),
    ),
    "lowres_wide": _Layout(
        ("lowres_depth",), "lowres_wide_intrinsics", ("lowres_poses.traj", "lowres_wide.traj")
    ),
    "rgb_SLAM": _Layout((), None, ("lowres_wide.traj", "hires_poses.traj", "lowres_poses.traj")),
}


@dataclass(frozen=True)
class SceneFun3DConfig:
    """Settings of the SceneFun3D reader (section ``source.scenefun3d``)."""

    images: SceneFun3DImages = setting(
        SceneFun3DImages.AUTO,
        "Image folder: wide, hires_wide, lowres_wide, rgb_SLAM, or auto (first present).",
    )
    trajectory: SceneFun3DTrajectory = setting(
        SceneFun3DTrajectory.AUTO,
        "Ground-truth .traj file, none, or auto (by image folder; see docs/sources.md).",
    )
    calibration: str = setting(
        "",
        "Calibration file (.yaml or .pincam); empty = per-frame .pincam, else the sequence's *.pincam / *calib*.yaml.",
    )
    stamps: SceneFun3DStamps = setting(
        SceneFun3DStamps.AUTO,
        "Stamps: filename (<video>_<seconds>), index (index / fps), or auto (filename if all have it).",
    )
    fps: float = setting(30.0, "Frame rate of index stamps (frames per second).")
    use_depth: bool = setting(True, "Read the depth folder of the image folder when it is there.")
    depth_units_per_m: float = setting(1000.0, "Depth PNG units per metre (SceneFun3D: millimetres).")
    pose_decimals: int = setting(3, "Decimals at which a frame stamp and a trajectory stamp count as equal.")
    interp_max_gap_s: float = setting(
        0.2, "Interpolate only between poses this close to the frame (seconds)."
    )
    drop_frames_without_pose: bool = setting(
        False, "Drop frames without a ground-truth pose (else GT is None)."
    )
    sky_direction: SkyDirection = setting(
        SkyDirection.UP, "Sky direction of the stored images: up (as stored), left, right, down, or metadata."
    )
    metadata_csv: str = setting(
        "", "metadata.csv for sky_direction = metadata (empty = search the split folder)."
    )
    undistort: bool = setting(True, "Undistort images when the calibration has distortion coefficients.")
    resize: ResizeConfig = field(default_factory=ResizeConfig)
    stride: int = setting(1, "Use every n-th frame.")
    max_frames: int = setting(0, "Stop after this many frames (0 = all).")

    def __post_init__(self) -> None:
        check_range("source.scenefun3d.fps", self.fps, lo=1e-6)
        check_range("source.scenefun3d.depth_units_per_m", self.depth_units_per_m, lo=1e-9)
        check_range("source.scenefun3d.pose_decimals", self.pose_decimals, lo=0, hi=9)
        check_range("source.scenefun3d.interp_max_gap_s", self.interp_max_gap_s, lo=0.0)
        check_range("source.scenefun3d.stride", self.stride, lo=1)
        check_range("source.scenefun3d.max_frames", self.max_frames, lo=0)


# ------------------------------------------------------------------------------------ trajectories


def read_traj(path: str | Path) -> Trajectory:
    """Read a SceneFun3D / ARKitScenes ``.traj`` file as camera-to-world poses, sorted by stamp.

    Each line is ``timestamp rx ry rz tx ty tz`` (whitespace- or comma-separated): a world-to-camera
    rotation as an axis-angle vector in radians and a translation in metres.

    Raises:
        SourceError: The file cannot be read, a line does not have 7 finite numbers, or two lines have
            the same stamp (names the file and line).
    """
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise SourceError(f"{p}: trajectory file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SourceError(f"{p}: cannot read trajectory ({exc})") from None
    rows: list[tuple[int, np.ndarray, str]] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        where = f"{p}:{lineno}"
        tok = line.replace(",", " ").split()
        if len(tok) != 7:
            raise SourceError(f"{where}: expected 'timestamp rx ry rz tx ty tz', got {len(tok)} values")
        stamp = parse_stamp_ns(tok[0], where, error=SourceError)
        try:
            vals = np.array([float(t) for t in tok[1:]])
        except ValueError:
            raise SourceError(f"{where}: non-numeric pose value in {line!r}") from None
        if not np.all(np.isfinite(vals)):
            raise SourceError(f"{where}: pose is not finite ({' '.join(tok[1:])})")
        T_cam_world = make_T(exp_so3(vals[:3]), vals[3:])
        rows.append((stamp, inv_T(T_cam_world), where))
    if not rows:
        raise SourceError(f"{p}: no poses listed")
    rows.sort(key=lambda r: r[0])
    for a, b in itertools.pairwise(rows):
        if a[0] == b[0]:
            raise SourceError(f"{b[2]}: stamp {b[0]} ns is also at {a[2]}")
    return Trajectory.from_poses(np.array([r[0] for r in rows]), np.stack([r[1] for r in rows]))


def interpolate_pose(T0: np.ndarray, T1: np.ndarray, alpha: float) -> np.ndarray:
    """Pose at fraction ``alpha`` from ``T0`` to ``T1``: rotation by SLERP, translation linearly."""
    R0, R1 = T0[:3, :3], T1[:3, :3]
    R = R0 @ exp_so3(alpha * log_so3(R0.T @ R1))
    return make_T(R, (1.0 - alpha) * T0[:3, 3] + alpha * T1[:3, 3])


def _round_key(stamp_ns: int, decimals: int) -> int:
    """``stamp_ns`` in units of 10^-decimals s, rounded half to even."""
    unit = 10 ** (9 - decimals)
    q, r = divmod(stamp_ns, unit)
    if 2 * r > unit or (2 * r == unit and q % 2):
        q += 1
    return q


class _PoseLookup:
    def __init__(self, traj: Trajectory, decimals: int, max_gap_s: float) -> None:
        self.stamps = traj.stamp_ns.tolist()
        self.poses = traj.T_world_cam
        self.decimals = decimals
        self.max_gap_ns = round(max_gap_s * 1e9)
        self.keys: dict[int, int] = {}
        for j, s in enumerate(self.stamps):
            self.keys.setdefault(_round_key(s, decimals), j)

    def pose(self, stamp_ns: int) -> tuple[np.ndarray | None, bool]:
        """(pose, interpolated) at a frame stamp; (None, False) without one."""
        j = self.keys.get(_round_key(stamp_ns, self.decimals))
        if j is not None:
            return self.poses[j].copy(), False
        k = bisect.bisect_left(self.stamps, stamp_ns)
        if k == 0 or k == len(self.stamps):
            return None, False
        t0, t1 = self.stamps[k - 1], self.stamps[k]
        if stamp_ns - t0 > self.max_gap_ns or t1 - stamp_ns > self.max_gap_ns:
            return None, False
        alpha = (stamp_ns - t0) / (t1 - t0)
        return interpolate_pose(self.poses[k - 1], self.poses[k], alpha), True


# ------------------------------------------------------------------------------------ sky direction

# rotation flag, and R_new_old of the camera frame (x right, y down, z forward).
_SKY: dict[SkyDirection, tuple[int, np.ndarray]] = {
    SkyDirection.LEFT: (
        cv2.ROTATE_90_CLOCKWISE,
        np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
    ),
    SkyDirection.RIGHT: (
        cv2.ROTATE_90_COUNTERCLOCKWISE,
        np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
    ),
    SkyDirection.DOWN: (cv2.ROTATE_180, np.diag([-1.0, -1.0, 1.0])),
}


def sky_rotation(sky: SkyDirection, camera: CameraIntrinsics) -> tuple[CameraIntrinsics, np.ndarray]:
    """Intrinsics of the sky-up image and ``T_old_new`` (pose of the rotated camera in the stored one).

    Pixel centres are at integer coordinates; ``T_world_new = T_world_old @ T_old_new``.
    """
    c = camera
    if sky is SkyDirection.UP:
        return c, np.eye(4)
    if sky is SkyDirection.LEFT:  # (u, v) -> (H - 1 - v, u)
        cam = CameraIntrinsics(c.height, c.width, c.fy, c.fx, c.height - 1 - c.cy, c.cx)
    elif sky is SkyDirection.RIGHT:  # (u, v) -> (v, W - 1 - u)
        cam = CameraIntrinsics(c.height, c.width, c.fy, c.fx, c.cy, c.width - 1 - c.cx)
    elif sky is SkyDirection.DOWN:  # (u, v) -> (W - 1 - u, H - 1 - v)
        cam = CameraIntrinsics(c.width, c.height, c.fx, c.fy, c.width - 1 - c.cx, c.height - 1 - c.cy)
    else:
        raise SourceError(f"sky direction {sky.value!r} must be resolved before rotating")
    return cam, make_T(_SKY[sky][1].T, np.zeros(3))


def _sky_from_metadata(path: Path, video_id: str) -> SkyDirection:
    try:
        with path.open(newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise SourceError(f"{path}: cannot read metadata ({exc.strerror or exc})") from None
    if not rows:
        raise SourceError(f"{path}: empty metadata file")
    col = 2
    header = [h.strip().lower() for h in rows[0]]
    if "sky_direction" in header:
        col = header.index("sky_direction")
    for lineno, row in enumerate(rows, start=1):
        if row and row[0].strip() == video_id:
            if len(row) <= col:
                raise SourceError(f"{path}:{lineno}: no sky direction column for video {video_id}")
            value = row[col].strip().lower()
            try:
                sky = SkyDirection(value)
            except ValueError:
                raise SourceError(
                    f"{path}:{lineno}: sky direction {row[col]!r} is not Up, Down, Left or Right"
                ) from None
            if sky is SkyDirection.METADATA:
                raise SourceError(
                    f"{path}:{lineno}: sky direction {row[col]!r} is not Up, Down, Left or Right"
                )
            return sky
    raise SourceError(f"{path}: video {video_id} is not listed")


# ------------------------------------------------------------------------------------------ reader

_NAME_STAMP = re.compile(r"_(\d+\.\d+)$")


def _resolve(root: Path, choice: SceneFun3DImages) -> tuple[str, Path, Path]:
    """(layout, image folder, sequence folder)."""
    if not root.is_dir():
        raise SourceError(
            f"{root}: {'not found' if not root.exists() else 'not a folder'} (expected a SceneFun3D video folder)"
        )
    names = list(_LAYOUTS) if choice is SceneFun3DImages.AUTO else [choice.value]
    for name in names:
        if (root / name).is_dir():
            return name, root / name, root
    if root.name in names:
        return root.name, root, root.parent
    if choice in (SceneFun3DImages.AUTO, SceneFun3DImages.RGB_SLAM) and any(
        p.suffix.lower() in IMAGE_SUFFIXES for p in root.iterdir()
    ):
        return "rgb_SLAM", root, root.parent
    want = ", ".join(f"{n}/" for n in names)
    raise SourceError(f"{root}: not a SceneFun3D sequence (no {want} image folder)")


class SceneFun3DSequence(FileSequence):
    """An opened SceneFun3D sequence; images are read lazily, files are indexed and checked on open.

    Args:
        root: The video folder, or its image folder.
        config: Reader settings.

    Raises:
        SourceError: A missing or empty folder, a name without the stamp the config asks for, no
            intrinsics, a bad calibration or trajectory file, an image without depth, or a sky
            direction that cannot be found.
    """

    def __init__(self, root: str | Path, config: SceneFun3DConfig | None = None) -> None:
        self.root = Path(root)
        self.config = cfg = config if config is not None else SceneFun3DConfig()
        self.layout, self.image_dir, self.sequence_dir = _resolve(self.root, cfg.images)
        spec = _LAYOUTS[self.layout]
        files = list_images(self.image_dir, f"SceneFun3D {self.layout} images")
        name_stamps: list[int | None] = []
        for p in files:
            m = _NAME_STAMP.search(p.stem)
            name_stamps.append(
                None
                if m is None
                else parse_stamp_ns(m.group(1), f"{self.image_dir}/{p.name}", error=SourceError)
            )
        self.stamp_source = self._stamp_source(files, name_stamps)
        if self.stamp_source == "filename":
            stamps = [s for s in name_stamps if s is not None]
        else:
            stamps = [round(k * 1e9 / cfg.fps) for k in range(len(files))]
        check_increasing(stamps, [p.name for p in files], str(self.image_dir))

        self.sky = self._sky_direction(files)
        calibs = self._calibrations(files, spec)
        depth = self._depth_files(files, spec)

        self.trajectory_file = self._trajectory_file(spec)
        gt: list[np.ndarray | None] = [None] * len(files)
        interpolated = [False] * len(files)
        if self.trajectory_file is not None:
            lookup = _PoseLookup(read_traj(self.trajectory_file), cfg.pose_decimals, cfg.interp_max_gap_s)
            for k, s in enumerate(name_stamps):
                if s is not None:
                    gt[k], interpolated[k] = lookup.pose(s)

        keep = list(range(len(files)))
        if cfg.drop_frames_without_pose:
            keep = [k for k in keep if gt[k] is not None]
            if not keep:
                raise SourceError(f"{self.root}: no frame has a ground-truth pose (drop_frames_without_pose)")
        keep = keep[:: cfg.stride]
        if cfg.max_frames:
            keep = keep[: cfg.max_frames]
        self._files = [files[k] for k in keep]
        self._depth = None if depth is None else [depth[k] for k in keep]
        self._stamps = [stamps[k] for k in keep]
        self._calibs = [calibs[k] for k in keep]
        self._interpolated = [interpolated[k] for k in keep]
        _, T_old_new = sky_rotation(self.sky, self._calibs[0].camera)
        self._T_old_new = T_old_new
        self._gt = [None if gt[k] is None else gt[k] @ T_old_new for k in keep]  # type: ignore[operator]

    # -------------------------------------------------------------------------------------- open

    def _stamp_source(self, files: list[Path], name_stamps: list[int | None]) -> str:
        mode = self.config.stamps
        if mode is SceneFun3DStamps.INDEX:
            return "index"
        missing = [p.name for p, s in zip(files, name_stamps, strict=True) if s is None]
        if not missing:
            return "filename"
        if mode is SceneFun3DStamps.FILENAME:
            raise SourceError(
                f"{self.image_dir}: {missing[0]} has no '<video>_<seconds>' stamp in its name "
                "(source.scenefun3d.stamps = filename)"
            )
        return "index"

    def _sky_direction(self, files: list[Path]) -> SkyDirection:
        cfg = self.config
        if cfg.sky_direction is not SkyDirection.METADATA:
            return cfg.sky_direction
        if cfg.metadata_csv:
            path = Path(cfg.metadata_csv)
        else:
            candidates = [
                self.sequence_dir.parent.parent / "metadata.csv",
                self.sequence_dir.parent / "metadata.csv",
            ]
            found = [c for c in candidates if c.is_file()]
            if not found:
                raise SourceError(
                    f"{self.sequence_dir}: sky_direction = metadata, but no metadata.csv in "
                    f"{candidates[0].parent} or {candidates[1].parent}; set source.scenefun3d.metadata_csv"
                )
            path = found[0]
        m = re.match(r"(\d+)_", files[0].stem)
        video_id = m.group(1) if m else self.sequence_dir.name
        return _sky_from_metadata(path, video_id)

    def _calibrations(self, files: list[Path], spec: _Layout) -> list[Calibration]:
        cfg = self.config
        if cfg.calibration:
            return [load_calibration(cfg.calibration, "source.scenefun3d.calibration")] * len(files)
        if spec.intrinsics is not None and (self.sequence_dir / spec.intrinsics).is_dir():
            folder = self.sequence_dir / spec.intrinsics
            out = []
            for k, p in enumerate(files):
                pincam = folder / f"{p.stem}.pincam"
                if not pincam.is_file():
                    raise SourceError(
                        f"{self.image_dir}: frame {k} ({p.name}) has no intrinsics file {pincam}"
                    )
                out.append(read_pincam(pincam))
            return out
        pincams = sorted(p for p in self.sequence_dir.glob("*.pincam") if p.is_file())
        yamls = sorted(
            p
            for p in self.sequence_dir.glob("*calib*")
            if p.suffix.lower() in (".yaml", ".yml") and p.is_file()
        )
        if len(pincams) == 1:
            return [read_pincam(pincams[0])] * len(files)
        if not pincams and len(yamls) == 1:
            return [read_calibration_yaml(yamls[0])] * len(files)
        found = [p.name for p in pincams + yamls]
        raise SourceError(
            f"{self.sequence_dir}: no intrinsics: no {spec.intrinsics or 'per-frame .pincam'} folder and not exactly "
            f"one *.pincam or *calib*.yaml{f' (found {found})' if found else ''}; set source.scenefun3d.calibration"
        )

    def _depth_files(self, files: list[Path], spec: _Layout) -> list[Path] | None:
        if not self.config.use_depth:
            return None
        folders = [self.sequence_dir / d for d in spec.depth if (self.sequence_dir / d).is_dir()]
        if not folders:
            return None
        return match_depth(
            files,
            folders[0],
            str(self.image_dir),
            "; set source.scenefun3d.use_depth = false to read RGB only",
        )

    def _trajectory_file(self, spec: _Layout) -> Path | None:
        choice = self.config.trajectory
        if choice is SceneFun3DTrajectory.NONE:
            return None
        if choice is not SceneFun3DTrajectory.AUTO:
            path = self.sequence_dir / choice.value
            if not path.is_file():
                raise SourceError(f"{path}: trajectory file not found (source.scenefun3d.trajectory)")
            return path
        for name in spec.trajectories:
            if (self.sequence_dir / name).is_file():
                return self.sequence_dir / name
        return None

    # ------------------------------------------------------------------------------------- frames

    def _transform_for(self, calib: Calibration) -> tuple[ImageTransform, ImageTransform]:
        """(undistortion at the stored orientation, resize of the sky-up image) for a calibration."""

        def make() -> tuple[ImageTransform, ImageTransform]:
            first = ImageTransform(calib, ResizeConfig(), undistort=self.config.undistort)
            rotated, _ = sky_rotation(self.sky, calib.camera)
            second = ImageTransform(
                Calibration(rotated, (), calib.source), self.config.resize, undistort=False
            )
            return first, second

        return self._cached(calib, make)

    def _camera_of(self, calib: Calibration) -> CameraIntrinsics:
        return self._transform_for(calib)[1].camera

    def _apply(
        self, calib: Calibration, rgb: np.ndarray, depth: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray | None, bool]:
        first, second = self._transform_for(calib)
        rgb, depth = first.apply(rgb, depth)
        if self.sky is not SkyDirection.UP:
            flag = _SKY[self.sky][0]
            rgb = cv2.rotate(rgb, flag)
            depth = None if depth is None else cv2.rotate(depth, flag)
        rgb, depth = second.apply(rgb, depth)
        return rgb, depth, first.is_identity and second.is_identity and self.sky is SkyDirection.UP

    def describe(self) -> dict[str, Any]:
        """Source description for the log."""
        return self._describe_sequence(
            "scenefun3d",
            self.layout,
            self.stamp_source,
            self.trajectory_file,
            middle={"sky_direction": self.sky.value},
            tail={"frames_with_interpolated_gt": sum(self._interpolated)},
        )

    def gt_interpolated(self, i: int) -> bool:
        """True when frame ``i``'s ground-truth pose was interpolated between two trajectory poses."""
        self._check_index(i, str(self.image_dir))
        return self._interpolated[i]


def open_scenefun3d(root: str | Path, config: SceneFun3DConfig | None = None) -> SceneFun3DSequence:
    """Open a SceneFun3D video folder or image folder; see :class:`SceneFun3DSequence`."""
    return SceneFun3DSequence(root, config)
