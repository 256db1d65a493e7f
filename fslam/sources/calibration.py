"""Camera calibration files and the image geometry shared by the dataset readers.

Readers for the three calibration formats the datasets use:

* **calibration YAML** (Functional-SLAM / MASt3R-SLAM, one per sequence): ``width``, ``height`` and
  ``calibration: [fx, fy, cx, cy]`` in pixels of the original images, optionally followed by OpenCV
  distortion coefficients ``k1 k2 p1 p2 [k3 ...]``. Read with a small parser for flat ``key: value``
  files (scalars and ``[...]`` or ``- item`` lists); nested mappings are skipped.
* **.pincam** (SceneFun3D / ARKitScenes): one line ``width height fx fy cx cy``.
* **COLMAP text model**: ``cameras.txt`` (models ``SIMPLE_PINHOLE``, ``PINHOLE`` and ``OPENCV``; any
  other model is refused) and ``images.txt`` (world-to-camera quaternion ``QW QX QY QZ`` and translation
  per image, returned inverted as camera-to-world ``T_world_cam``).

:class:`ImageTransform` turns raw images into the images a reader yields: optional undistortion (to
the same camera matrix, as the TUM reader does), then the optional resize of the long side and centre
crop to multiples of 16 of the reference (1920×1440 → 512×384), with the intrinsics moved along.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from fslam.config import check_range, setting
from fslam.errors import ConfigError
from fslam.geom.errors import GeomError
from fslam.geom.quat import T_from_quat_xyzw
from fslam.geom.se3 import inv_T
from fslam.msgs import CameraIntrinsics
from fslam.sources.errors import SourceError

__all__ = [
    "COLMAP_MODELS",
    "Calibration",
    "ColmapImage",
    "ImageTransform",
    "ResizeConfig",
    "ResizeCrop",
    "intrinsics_from_fov",
    "plan_resize",
    "read_calibration",
    "read_calibration_yaml",
    "read_colmap_cameras",
    "read_colmap_images",
    "read_pincam",
    "read_simple_yaml",
]

#: COLMAP camera models that are read, and their parameter names (``cameras.txt`` order).
COLMAP_MODELS: dict[str, tuple[str, ...]] = {
    "SIMPLE_PINHOLE": ("f", "cx", "cy"),
    "PINHOLE": ("fx", "fy", "cx", "cy"),
    "OPENCV": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"),
}

# OpenCV accepts 4, 5, 8, 12 or 14 distortion coefficients.
_DISTORTION_COUNTS = (0, 4, 5, 8, 12, 14)


@dataclass(frozen=True)
class Calibration:
    """Pinhole intrinsics of the raw images, with optional OpenCV distortion.

    Attributes:
        camera: Intrinsics in pixels of the raw ``width`` × ``height`` image.
        distortion: OpenCV coefficients ``k1 k2 p1 p2 [k3 ...]``; empty when there are none.
        source: Where it was read (file, and line or camera id), for the log description.
    """

    camera: CameraIntrinsics
    distortion: tuple[float, ...] = ()
    source: str = ""

    @property
    def is_distorted(self) -> bool:
        """True when any distortion coefficient is non-zero."""
        return any(d != 0.0 for d in self.distortion)

    def key(self) -> tuple[float, ...]:
        """The numbers of the calibration (for caching undistortion maps per calibration)."""
        c = self.camera
        return (c.width, c.height, c.fx, c.fy, c.cx, c.cy, *self.distortion)

    def describe(self) -> dict[str, object]:
        """The calibration for the log description."""
        c = self.camera
        return {
            "source": self.source,
            "size": [c.width, c.height],
            "fx": c.fx,
            "fy": c.fy,
            "cx": c.cx,
            "cy": c.cy,
            "distortion": list(self.distortion),
        }


def _read_text(path: Path, what: str) -> str:
    try:
        return path.read_text()
    except FileNotFoundError:
        raise SourceError(f"{path}: {what} not found") from None
    except IsADirectoryError:
        raise SourceError(f"{path}: is a folder, expected a {what}") from None
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise SourceError(f"{path}: cannot read {what} ({reason})") from None


def _number(token: str, where: str, name: str) -> float:
    try:
        value = float(token)
    except ValueError:
        raise SourceError(f"{where}: {name} = {token!r} is not a number") from None
    if not math.isfinite(value):
        raise SourceError(f"{where}: {name} = {token!r} is not finite")
    return value


def _size(token: str, where: str, name: str) -> int:
    value = _number(token, where, name)
    if value != int(value) or value < 1:
        raise SourceError(f"{where}: {name} = {token!r} must be a positive whole number of pixels")
    return int(value)


def _pinhole(
    width: int, height: int, fx: float, fy: float, cx: float, cy: float, where: str
) -> CameraIntrinsics:
    if fx <= 0.0 or fy <= 0.0:
        raise SourceError(f"{where}: focal lengths must be positive, got fx = {fx}, fy = {fy}")
    return CameraIntrinsics(width, height, fx, fy, cx, cy)


# ---------------------------------------------------------------------------------------------- YAML

_YAML_KEY = re.compile(r"^([A-Za-z_][\w.\-]*)\s*:(?:\s+(.*)|)$")


def _strip_comment(line: str) -> str:
    quote = ""
    for i, ch in enumerate(line):
        if quote:
            if ch == quote:
                quote = ""
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1] in " \t"):
            return line[:i].rstrip()
    return line.rstrip()


def _scalar(token: str) -> str:
    token = token.strip()
    if len(token) >= 2 and token[0] == token[-1] and token[0] in "'\"":
        return token[1:-1]
    return token


def read_simple_yaml(path: str | Path) -> dict[str, str | list[str] | None]:
    """Read a flat YAML file: top-level ``key: value`` pairs with scalar or list values.

    Lists may be flow style (``[a, b, c]``, also over several lines) or block style (``- a`` lines).
    Values stay strings (quotes removed); a key with a nested mapping maps to None. Comments,
    ``---`` / ``...`` markers and ``%`` directives are skipped.

    Raises:
        SourceError: The file cannot be read, or a line is not ``key: value`` (names file and line).
    """
    p = Path(path)
    lines = _read_text(p, "calibration YAML").splitlines()
    out: dict[str, str | list[str] | None] = {}
    i = 0
    while i < len(lines):
        lineno = i + 1
        raw = _strip_comment(lines[i])
        i += 1
        if not raw.strip() or raw.startswith(("---", "...", "%")):
            continue
        if raw[0] in " \t":
            raise SourceError(f"{p}:{lineno}: unexpected indented line {raw.strip()!r}")
        m = _YAML_KEY.match(raw)
        if m is None:
            raise SourceError(f"{p}:{lineno}: expected 'key: value', got {raw.strip()!r}")
        key, value = m.group(1), (m.group(2) or "").strip()
        if key in out:
            raise SourceError(f"{p}:{lineno}: key '{key}' appears twice")
        if value.startswith("["):
            text = value
            while "]" not in text and i < len(lines):
                text += " " + _strip_comment(lines[i]).strip()
                i += 1
            if not text.endswith("]"):
                raise SourceError(f"{p}:{lineno}: list of '{key}' is not closed with ']'")
            inner = text[1:-1].strip()
            out[key] = [_scalar(t) for t in inner.split(",")] if inner else []
        elif value:
            out[key] = _scalar(value)
        else:
            items: list[str] = []
            nested = False
            while i < len(lines):
                nxt = _strip_comment(lines[i])
                if nxt.strip() and nxt[0] not in " \t-":
                    break
                i += 1
                s = nxt.strip()
                if s.startswith("- ") or s == "-":
                    items.append(_scalar(s[1:]))
                elif s:
                    nested = True
            out[key] = None if nested or not items else items
    return out


def read_calibration_yaml(path: str | Path) -> Calibration:
    """Read a calibration YAML: ``width``, ``height``, ``calibration: [fx, fy, cx, cy, k1 ...]``.

    Raises:
        SourceError: A missing key, a value that is not a finite number, a wrong number of
            calibration entries, or non-positive focal lengths (names the file and key).
    """
    p = Path(path)
    data = read_simple_yaml(p)
    for key in ("width", "height", "calibration"):
        if key not in data:
            raise SourceError(
                f"{p}: missing key '{key}' (a calibration YAML has width, height and "
                "calibration: [fx, fy, cx, cy])"
            )
    w, h, calib = data["width"], data["height"], data["calibration"]
    if not isinstance(w, str) or not isinstance(h, str):
        raise SourceError(f"{p}: 'width' and 'height' must be numbers")
    if not isinstance(calib, list):
        raise SourceError(f"{p}: 'calibration' must be a list [fx, fy, cx, cy, (k1, k2, p1, p2, ...)]")
    values = [_number(t, str(p), f"calibration[{k}]") for k, t in enumerate(calib)]
    if len(values) < 4 or len(values) - 4 not in _DISTORTION_COUNTS:
        raise SourceError(
            f"{p}: 'calibration' has {len(values)} entries; expected fx, fy, cx, cy and 0, 4, 5, 8, 12 or "
            "14 OpenCV distortion coefficients"
        )
    cam = _pinhole(_size(w, str(p), "width"), _size(h, str(p), "height"), *values[:4], where=str(p))
    return Calibration(cam, tuple(values[4:]), str(p))


def read_pincam(path: str | Path) -> Calibration:
    """Read a ``.pincam`` file: one line ``width height fx fy cx cy``.

    Raises:
        SourceError: Not six finite numbers, or non-positive sizes or focal lengths.
    """
    p = Path(path)
    rows = [ln.replace(",", " ").split() for ln in _read_text(p, ".pincam file").splitlines() if ln.strip()]
    if len(rows) != 1 or len(rows[0]) != 6:
        raise SourceError(f"{p}: expected one line 'width height fx fy cx cy'")
    tok = rows[0]
    names = ("width", "height", "fx", "fy", "cx", "cy")
    w, h = _size(tok[0], str(p), "width"), _size(tok[1], str(p), "height")
    fx, fy, cx, cy = (_number(t, str(p), n) for t, n in zip(tok[2:], names[2:], strict=True))
    return Calibration(_pinhole(w, h, fx, fy, cx, cy, str(p)), (), str(p))


# -------------------------------------------------------------------------------------------- COLMAP


def _colmap_lines(path: Path, what: str) -> list[tuple[int, str]]:
    return [
        (n, ln.strip())
        for n, ln in enumerate(_read_text(path, what).splitlines(), start=1)
        if not ln.strip().startswith("#")
    ]


def read_colmap_cameras(path: str | Path, *, half_pixel: bool = False) -> dict[int, Calibration]:
    """Read a COLMAP ``cameras.txt``: ``CAMERA_ID MODEL WIDTH HEIGHT PARAMS...`` per line.

    Args:
        path: The file.
        half_pixel: Subtract 0.5 px from ``cx``, ``cy``: COLMAP puts the centre of the top-left pixel
            at (0.5, 0.5), fslam (like OpenCV) at (0, 0). The dataset loaders of the reference use
            the values as written (the default).

    Raises:
        SourceError: A model other than SIMPLE_PINHOLE, PINHOLE or OPENCV, a wrong parameter count, a
            non-finite value, a duplicate id, or no camera at all (names the file and line).
    """
    p = Path(path)
    out: dict[int, Calibration] = {}
    for lineno, line in _colmap_lines(p, "COLMAP cameras.txt"):
        if not line:
            continue
        where = f"{p}:{lineno}"
        tok = line.split()
        if len(tok) < 4:
            raise SourceError(f"{where}: expected 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS...', got {line!r}")
        try:
            cam_id = int(tok[0])
        except ValueError:
            raise SourceError(f"{where}: camera id {tok[0]!r} is not an integer") from None
        model = tok[1]
        names = COLMAP_MODELS.get(model)
        if names is None:
            raise SourceError(
                f"{where}: camera {cam_id} uses the COLMAP model {model}, which is not supported "
                f"(supported: {', '.join(COLMAP_MODELS)}); undistort the model with COLMAP first"
            )
        params = tok[4:]
        if len(params) != len(names):
            raise SourceError(
                f"{where}: the {model} model has {len(names)} parameters ({' '.join(names)}), got {len(params)}"
            )
        v = [_number(t, where, n) for t, n in zip(params, names, strict=True)]
        w, h = _size(tok[2], where, "width"), _size(tok[3], where, "height")
        if model == "SIMPLE_PINHOLE":
            fx = fy = v[0]
            cx, cy = v[1], v[2]
        else:
            fx, fy, cx, cy = v[:4]
        if half_pixel:
            cx, cy = cx - 0.5, cy - 0.5
        if cam_id in out:
            raise SourceError(f"{where}: camera id {cam_id} appears twice")
        dist = tuple(v[4:]) if model == "OPENCV" else ()
        out[cam_id] = Calibration(_pinhole(w, h, fx, fy, cx, cy, where), dist, f"{p} camera {cam_id}")
    if not out:
        raise SourceError(f"{p}: no cameras listed")
    return out


@dataclass(frozen=True, eq=False)
class ColmapImage:
    """One registered image of a COLMAP ``images.txt``.

    Attributes:
        image_id: COLMAP image id.
        name: Image file name as written (may contain a sub-folder).
        camera_id: Id of its camera in ``cameras.txt``.
        T_world_cam: 4×4 float64 camera-to-world pose (the inverse of the stored world-to-camera).
        where: File and line of the image, for errors.
    """

    image_id: int
    name: str
    camera_id: int
    T_world_cam: np.ndarray
    where: str


def _is_points_line(tok: list[str]) -> bool:
    if len(tok) % 3:
        return False
    try:
        [float(t) for t in tok]
        [int(t) for t in tok[2::3]]
    except ValueError:
        return False
    return True


def read_colmap_images(path: str | Path) -> list[ColmapImage]:
    """Read a COLMAP ``images.txt``.

    Each image is a line ``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`` (world-to-camera), usually
    followed by a line of 2D points (``X Y POINT3D_ID`` triples, possibly empty) that is skipped. A
    file without the points lines is read too.

    Raises:
        SourceError: A malformed line, a non-finite or non-unit pose, or a duplicate image id (names
            the file and line).
    """
    p = Path(path)
    out: list[ColmapImage] = []
    ids: set[int] = set()
    expect_points = False
    for lineno, line in _colmap_lines(p, "COLMAP images.txt"):
        where = f"{p}:{lineno}"
        tok = line.split()
        if expect_points and len(tok) != 10:
            expect_points = False
            if not _is_points_line(tok):
                raise SourceError(
                    f"{where}: expected a line of 2D points 'X Y POINT3D_ID ...', got {line[:80]!r}"
                )
            continue
        if not tok:
            continue
        if len(tok) != 10:
            raise SourceError(
                f"{where}: expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME', got {len(tok)} values"
            )
        try:
            image_id, camera_id = int(tok[0]), int(tok[8])
        except ValueError:
            raise SourceError(
                f"{where}: IMAGE_ID and CAMERA_ID must be integers, got {tok[0]!r}, {tok[8]!r}"
            ) from None
        try:
            vals = np.array([float(t) for t in tok[1:8]])
        except ValueError:
            raise SourceError(f"{where}: non-numeric pose value in {' '.join(tok[1:8])!r}") from None
        if not np.all(np.isfinite(vals)):
            raise SourceError(f"{where}: pose of image {tok[9]!r} is not finite ({' '.join(tok[1:8])})")
        qw, qx, qy, qz = vals[:4]
        try:
            T_cam_world = T_from_quat_xyzw(vals[4:7], np.array([qx, qy, qz, qw]), what=where)
        except GeomError as exc:
            raise SourceError(str(exc)) from None
        if image_id in ids:
            raise SourceError(f"{where}: image id {image_id} appears twice")
        ids.add(image_id)
        out.append(ColmapImage(image_id, tok[9], camera_id, inv_T(T_cam_world), where))
        expect_points = True
    return out


def read_calibration(path: str | Path, *, half_pixel: bool = False) -> Calibration:
    """Read a calibration file by its kind: ``.yaml`` / ``.yml``, ``.pincam``, or a COLMAP ``cameras.txt``.

    A ``cameras.txt`` must hold one camera (or several identical ones).

    Raises:
        SourceError: An unknown file kind, or any error of the format's reader.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix in (".yaml", ".yml"):
        return read_calibration_yaml(p)
    if suffix == ".pincam":
        return read_pincam(p)
    if suffix == ".txt":
        cams = read_colmap_cameras(p, half_pixel=half_pixel)
        distinct = {c.key() for c in cams.values()}
        if len(distinct) != 1:
            raise SourceError(
                f"{p}: {len(cams)} different cameras; a single calibration is needed here (per-image "
                "cameras are read from the sequence folder's cameras.txt + images.txt)"
            )
        return cams[min(cams)]
    raise SourceError(f"{p}: unknown calibration file kind (expected .yaml, .yml, .pincam or cameras.txt)")


def intrinsics_from_fov(width: int, height: int, fov_deg: float) -> CameraIntrinsics:
    """Square-pixel intrinsics from a horizontal field of view, principal point at the image centre."""
    f = width / (2.0 * math.tan(math.radians(fov_deg) / 2.0))
    return CameraIntrinsics(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0)


# ------------------------------------------------------------------------------------- resize / crop


@dataclass(frozen=True)
class ResizeConfig:
    """Resize of the long side and centre crop (section ``resize`` of each image source)."""

    long_side: int = setting(
        0, "Resize the long image side to this many pixels (0 = keep; the reference: 512)."
    )
    multiple: int = setting(16, "After resizing, centre-crop both sides to a multiple of this (pixels).")
    reference_principal_point: bool = setting(
        False,
        "Scale cx, cy as the reference does (c·s − crop) instead of about pixel centres ((c + 0.5)·s − 0.5 − crop).",
    )

    def __post_init__(self) -> None:
        check_range("resize.long_side", self.long_side, lo=0, hi=16384)
        check_range("resize.multiple", self.multiple, lo=2, hi=256)
        if self.multiple % 2:
            raise ConfigError(f"'resize.multiple' must be even, got {self.multiple}")


@dataclass(frozen=True)
class ResizeCrop:
    """A resize of ``src`` to ``resized`` followed by a crop of ``out`` pixels at ``(crop_x, crop_y)``."""

    src_width: int
    src_height: int
    resized_width: int
    resized_height: int
    crop_x: int
    crop_y: int
    out_width: int
    out_height: int
    reference_principal_point: bool = False

    def apply(self, img: np.ndarray, *, nearest: bool = False) -> np.ndarray:
        """Resize (Lanczos, or nearest neighbour for depth) and crop an image."""
        if (self.resized_width, self.resized_height) == (self.src_width, self.src_height):
            resized = img
        else:
            interp = cv2.INTER_NEAREST if nearest else cv2.INTER_LANCZOS4
            resized = cv2.resize(img, (self.resized_width, self.resized_height), interpolation=interp)
        y, x = self.crop_y, self.crop_x
        return np.ascontiguousarray(resized[y : y + self.out_height, x : x + self.out_width])

    def intrinsics(self, cam: CameraIntrinsics) -> CameraIntrinsics:
        """Intrinsics of the output image, given those of the source image."""
        sx = self.resized_width / self.src_width
        sy = self.resized_height / self.src_height
        if self.reference_principal_point:
            cx, cy = cam.cx * sx, cam.cy * sy
        else:
            cx, cy = (cam.cx + 0.5) * sx - 0.5, (cam.cy + 0.5) * sy - 0.5
        return CameraIntrinsics(
            self.out_width, self.out_height, cam.fx * sx, cam.fy * sy, cx - self.crop_x, cy - self.crop_y
        )


def plan_resize(width: int, height: int, cfg: ResizeConfig) -> ResizeCrop | None:
    """The reference's resize and crop of a ``width`` × ``height`` image (None when ``long_side`` is 0).

    The long side is scaled to ``long_side`` (sizes rounded), then the image is cropped about its centre
    to multiples of ``multiple``; a square image is further cropped to 4:3 as the reference does
    (1920×1440 → 512×384; 640×480 → 512×384).
    """
    if cfg.long_side == 0:
        return None
    s = cfg.long_side / max(width, height)
    rw, rh = round(width * s), round(height * s)
    cx, cy = rw // 2, rh // 2
    half = cfg.multiple // 2
    halfw = ((2 * cx) // cfg.multiple) * half
    halfh = ((2 * cy) // cfg.multiple) * half
    if rw == rh:
        halfh = 3 * halfw // 4
    if halfw < 1 or halfh < 1:
        raise SourceError(
            f"resize: a {width}×{height} image resized to a long side of {cfg.long_side} leaves nothing after "
            f"cropping to multiples of {cfg.multiple}"
        )
    return ResizeCrop(
        width, height, rw, rh, cx - halfw, cy - halfh, 2 * halfw, 2 * halfh, cfg.reference_principal_point
    )


class ImageTransform:
    """Maps raw images of one calibration to output images: undistortion, then resize and crop.

    Args:
        calibration: Intrinsics (and distortion) of the raw images.
        resize: The resize and crop settings.
        undistort: Undistort when the calibration has distortion (to the same camera matrix, with
            nearest-neighbour remapping for depth). When off, the distortion is ignored.

    Attributes:
        camera: Intrinsics of the output images.
        plan: The resize and crop, or None.
    """

    def __init__(self, calibration: Calibration, resize: ResizeConfig, *, undistort: bool) -> None:
        cam = calibration.camera
        self.calibration = calibration
        self._maps: tuple[np.ndarray, np.ndarray] | None = None
        if undistort and calibration.is_distorted:
            self._maps = cv2.initUndistortRectifyMap(
                cam.K(),
                np.array(calibration.distortion),
                None,
                cam.K(),
                (cam.width, cam.height),
                cv2.CV_32FC1,
            )
        self.plan = plan_resize(cam.width, cam.height, resize)
        self.camera = cam if self.plan is None else self.plan.intrinsics(cam)

    @property
    def is_identity(self) -> bool:
        """True when :meth:`apply` returns its images unchanged (no undistortion, no resize or crop)."""
        return self._maps is None and self.plan is None

    def apply(self, rgb: np.ndarray, depth: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
        """Transform an RGB image and its registered depth (of the calibration's size)."""
        if self._maps is not None:
            rgb = cv2.remap(rgb, self._maps[0], self._maps[1], cv2.INTER_LINEAR)
            if depth is not None:
                depth = cv2.remap(depth, self._maps[0], self._maps[1], cv2.INTER_NEAREST)
        if self.plan is not None:
            rgb = self.plan.apply(rgb)
            if depth is not None:
                depth = self.plan.apply(depth, nearest=True)
        return rgb, depth
