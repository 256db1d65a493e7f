"""FunGraph3D sequences: the OpenFunGraph release layout and the Functional-SLAM ``rgb_SLAM/`` layout.

``FunGraph3D/<scene>/<video>/`` (OpenFunGraph release) holds ``rgb/`` (COLMAP-registered colour
images), ``depth/`` (16-bit PNG in millimetres, rendered from the laser scan, same stems as ``rgb/``),
``cameras.txt`` and ``images.txt`` (COLMAP text model, registered to the laser scan). The
Functional-SLAM release has ``FunGraph3D/<scene>/<video>/rgb_SLAM/`` with colour images only; the
folder may be given itself or through its video folder. With ``images = "auto"`` the ``rgb/`` folder
is used when present, else ``rgb_SLAM/``.

* **Order and stamps**: images in natural sort order; when every name holds ``frame_<n>``, the stamp is
  ``n / fps`` minus that of the first image (the reference's ``FunGraphDataset``, fps 30), otherwise
  ``index / fps``. Stamps are computed before ``stride`` and ``max_frames``, so they stay true times.
* **Intrinsics**: ``calibration`` (a YAML ``width, height, calibration: [fx, fy, cx, cy, ...]``, a
  ``.pincam`` or a ``cameras.txt``) when set; else the sequence's ``cameras.txt`` (the camera of each
  image as ``images.txt`` assigns it, so intrinsics may vary per frame; the OPENCV model's distortion is
  undone on read); else the one ``*calib*.yaml`` in the sequence folder. Images must have the
  calibrated size.
* **Ground truth**: ``images.txt`` poses (world-to-camera) inverted to camera-to-world and matched to
  images by file name (then by stem, for ``rgb_SLAM`` copies with another suffix). Frames without a
  pose get ``T_world_cam_gt = None``, or are dropped with ``drop_frames_without_pose``.
"""

from __future__ import annotations

import enum
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fslam.config import check_range, setting
from fslam.msgs import CameraIntrinsics
from fslam.sources.calibration import (
    Calibration,
    ColmapImage,
    ImageTransform,
    ResizeConfig,
    read_calibration_yaml,
    read_colmap_cameras,
    read_colmap_images,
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

__all__ = ["FunGraph3DConfig", "FunGraph3DImages", "FunGraph3DSequence", "open_fungraph3d"]

_FRAME_N = re.compile(r"frame_(\d+)")


class FunGraph3DImages(enum.StrEnum):
    """Which image folder of a FunGraph3D video to read."""

    AUTO = "auto"
    RGB = "rgb"
    RGB_SLAM = "rgb_SLAM"


@dataclass(frozen=True)
class FunGraph3DConfig:
    """Settings of the FunGraph3D reader (section ``source.fungraph3d``)."""

    images: FunGraph3DImages = setting(
        FunGraph3DImages.AUTO,
        "Image folder: rgb (with depth and COLMAP poses), rgb_SLAM, or auto (rgb when present).",
    )
    calibration: str = setting(
        "",
        "Calibration file (.yaml, .pincam, cameras.txt); empty = the sequence's cameras.txt, else its *calib*.yaml.",
    )
    colmap_half_pixel: bool = setting(
        False,
        "Subtract 0.5 px from COLMAP cx, cy (COLMAP's pixel centres are at +0.5; the reference uses them as is).",
    )
    fps: float = setting(30.0, "Frame rate of frame_<n> numbers and of index stamps (frames per second).")
    use_depth: bool = setting(True, "Read depth/ (16-bit PNG) with the rgb/ images when it is there.")
    depth_units_per_m: float = setting(1000.0, "Depth PNG units per metre (FunGraph3D: millimetres).")
    undistort: bool = setting(
        True, "Undistort images whose calibration has distortion (COLMAP OPENCV model)."
    )
    drop_frames_without_pose: bool = setting(
        False, "Drop frames that images.txt has no pose for (else GT is None)."
    )
    resize: ResizeConfig = field(default_factory=ResizeConfig)
    stride: int = setting(1, "Use every n-th frame.")
    max_frames: int = setting(0, "Stop after this many frames (0 = all).")

    def __post_init__(self) -> None:
        check_range("source.fungraph3d.fps", self.fps, lo=1e-6)
        check_range("source.fungraph3d.depth_units_per_m", self.depth_units_per_m, lo=1e-9)
        check_range("source.fungraph3d.stride", self.stride, lo=1)
        check_range("source.fungraph3d.max_frames", self.max_frames, lo=0)


def _has_images(folder: Path) -> bool:
    return any(p.suffix.lower() in IMAGE_SUFFIXES for p in folder.iterdir())


def _resolve(root: Path, choice: FunGraph3DImages) -> tuple[str, Path, Path]:
    """(layout, image folder, sequence folder) of a root folder."""
    if not root.is_dir():
        raise SourceError(
            f"{root}: {'not found' if not root.exists() else 'not a folder'} (expected a FunGraph3D video folder)"
        )
    rgb_ok = choice is not FunGraph3DImages.RGB_SLAM
    slam_ok = choice is not FunGraph3DImages.RGB
    if rgb_ok and (root / "rgb").is_dir():
        return "rgb", root / "rgb", root
    if rgb_ok and root.name == "rgb" and _has_images(root):
        return "rgb", root, root.parent
    if slam_ok and (root / "rgb_SLAM").is_dir():
        return "rgb_SLAM", root / "rgb_SLAM", root
    if slam_ok and (root.name == "rgb_SLAM" or _has_images(root)):
        return "rgb_SLAM", root, root.parent
    if choice is FunGraph3DImages.RGB:
        raise SourceError(f"{root}: no rgb/ folder (source.fungraph3d.images = rgb)")
    raise SourceError(
        f"{root}: not a FunGraph3D sequence (expected rgb/ with cameras.txt and images.txt, or rgb_SLAM/)"
    )


def _stamps(files: list[Path], fps: float) -> tuple[list[int], str]:
    numbers = [_FRAME_N.search(p.stem) for p in files]
    if all(m is not None for m in numbers):
        n = [int(m.group(1)) for m in numbers if m is not None]
        return [round((k - n[0]) * 1e9 / fps) for k in n], "frame_number"
    return [round(k * 1e9 / fps) for k in range(len(files))], "index"


def _match_poses(files: list[Path], images: list[ColmapImage]) -> list[ColmapImage | None]:
    by_name: dict[str, ColmapImage] = {}
    stems: dict[str, list[ColmapImage]] = {}
    for im in images:
        name = Path(im.name).name
        if name in by_name:
            raise SourceError(f"{im.where}: image name {name} is also at {by_name[name].where}")
        by_name[name] = im
        stems.setdefault(Path(name).stem, []).append(im)
    out: list[ColmapImage | None] = []
    for p in files:
        im = by_name.get(p.name)
        if im is None:
            same = stems.get(p.stem, [])
            im = same[0] if len(same) == 1 else None
        out.append(im)
    return out


class FunGraph3DSequence(FileSequence):
    """An opened FunGraph3D sequence; images are read lazily, files are indexed and checked on open.

    Args:
        root: The video folder (``.../<scene>/<video>``) or its ``rgb_SLAM`` folder.
        config: Reader settings.

    Raises:
        SourceError: A missing or empty folder, no intrinsics, a bad calibration or COLMAP file, an
            image without depth, or an image whose camera cannot be told.
    """

    def __init__(self, root: str | Path, config: FunGraph3DConfig | None = None) -> None:
        self.root = Path(root)
        self.config = cfg = config if config is not None else FunGraph3DConfig()
        self.layout, self.image_dir, self.sequence_dir = _resolve(self.root, cfg.images)
        files = list_images(self.image_dir, f"FunGraph3D {self.layout} images")
        stamps, self.stamp_source = _stamps(files, cfg.fps)
        check_increasing(stamps, [p.name for p in files], str(self.image_dir))

        images_txt = self.sequence_dir / "images.txt"
        self.groundtruth_file = images_txt if images_txt.is_file() else None
        registered = (
            _match_poses(files, read_colmap_images(images_txt))
            if self.groundtruth_file
            else [None] * len(files)
        )
        calibs = self._calibrations(files, registered)

        depth: list[Path] | None = None
        depth_dir = self.sequence_dir / "depth"
        if self.layout == "rgb" and cfg.use_depth and depth_dir.is_dir():
            depth = match_depth(files, depth_dir, str(self.image_dir))

        keep = list(range(len(files)))
        if cfg.drop_frames_without_pose:
            keep = [k for k in keep if registered[k] is not None]
            if not keep:
                raise SourceError(
                    f"{self.root}: no image has a pose in images.txt (drop_frames_without_pose)"
                )
        keep = keep[:: cfg.stride]
        if cfg.max_frames:
            keep = keep[: cfg.max_frames]
        self._files = [files[k] for k in keep]
        self._depth = None if depth is None else [depth[k] for k in keep]
        self._stamps = [stamps[k] for k in keep]
        self._calibs = [calibs[k] for k in keep]
        self._gt = [None if registered[k] is None else registered[k].T_world_cam for k in keep]  # type: ignore[union-attr]

    def _calibrations(self, files: list[Path], registered: list[ColmapImage | None]) -> list[Calibration]:
        cfg = self.config
        if cfg.calibration:
            return [load_calibration(cfg.calibration, "source.fungraph3d.calibration")] * len(files)
        cameras_txt = self.sequence_dir / "cameras.txt"
        if cameras_txt.is_file():
            cams = read_colmap_cameras(cameras_txt, half_pixel=cfg.colmap_half_pixel)
            distinct = {c.key(): c for c in cams.values()}
            only = next(iter(distinct.values())) if len(distinct) == 1 else None
            out = []
            for k, (p, im) in enumerate(zip(files, registered, strict=True)):
                if im is not None:
                    if im.camera_id not in cams:
                        raise SourceError(f"{im.where}: camera {im.camera_id} is not in {cameras_txt}")
                    out.append(cams[im.camera_id])
                elif only is not None:
                    out.append(only)
                else:
                    raise SourceError(
                        f"{self.image_dir}: frame {k} ({p.name}) is not in images.txt, and {cameras_txt} holds "
                        f"{len(distinct)} different cameras; set source.fungraph3d.calibration"
                    )
            return out
        yamls = sorted(
            p
            for p in self.sequence_dir.glob("*calib*")
            if p.suffix.lower() in (".yaml", ".yml") and p.is_file()
        )
        if len(yamls) == 1:
            return [read_calibration_yaml(yamls[0])] * len(files)
        found = f" (found {', '.join(p.name for p in yamls)})" if yamls else ""
        raise SourceError(
            f"{self.sequence_dir}: no intrinsics: no cameras.txt and not exactly one *calib*.yaml{found}; "
            "set source.fungraph3d.calibration"
        )

    def _transform_for(self, calib: Calibration) -> ImageTransform:
        return self._cached(
            calib, lambda: ImageTransform(calib, self.config.resize, undistort=self.config.undistort)
        )

    def _camera_of(self, calib: Calibration) -> CameraIntrinsics:
        return self._transform_for(calib).camera

    def _apply(
        self, calib: Calibration, rgb: np.ndarray, depth: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray | None, bool]:
        t = self._transform_for(calib)
        rgb, depth = t.apply(rgb, depth)
        return rgb, depth, t.is_identity

    def describe(self) -> dict[str, Any]:
        """Source description for the log."""
        return self._describe_sequence("fungraph3d", self.layout, self.stamp_source, self.groundtruth_file)


def open_fungraph3d(root: str | Path, config: FunGraph3DConfig | None = None) -> FunGraph3DSequence:
    """Open a FunGraph3D video folder or ``rgb_SLAM`` folder; see :class:`FunGraph3DSequence`."""
    return FunGraph3DSequence(root, config)
