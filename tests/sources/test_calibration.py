"""Calibration files (YAML, .pincam, COLMAP cameras.txt / images.txt) and the resize / undistort geometry."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from fslam.errors import ConfigError
from fslam.geom.quat import quat_xyzw_from_R
from fslam.geom.se3 import exp_so3, inv_T, make_T
from fslam.msgs import CameraIntrinsics
from fslam.sources.calibration import (
    Calibration,
    ImageTransform,
    ResizeConfig,
    intrinsics_from_fov,
    plan_resize,
    read_calibration,
    read_calibration_yaml,
    read_colmap_cameras,
    read_colmap_images,
    read_pincam,
    read_simple_yaml,
)
from fslam.sources.errors import SourceError


def colmap_image_line(image_id: int, T_world_cam: np.ndarray, camera_id: int, name: str) -> str:
    """An images.txt header line (world-to-camera ``QW QX QY QZ TX TY TZ``) for a camera-to-world pose."""
    T_cw = inv_T(T_world_cam)
    qx, qy, qz, qw = quat_xyzw_from_R(T_cw[:3, :3]).tolist()
    tx, ty, tz = T_cw[:3, 3].tolist()
    return f"{image_id} {qw!r} {qx!r} {qy!r} {qz!r} {tx!r} {ty!r} {tz!r} {camera_id} {name}"


def k(cam: CameraIntrinsics) -> tuple[float, ...]:
    """The numbers of intrinsics (CameraIntrinsics compares by identity)."""
    return (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy)


def known_pose(seed: int) -> np.ndarray:
    """A camera-to-world pose that is not close to the identity."""
    rng = np.random.default_rng(seed)
    return make_T(exp_so3(rng.normal(size=3)), rng.normal(size=3) * 2.0)


def test_reads_the_reference_calibration_yaml(tmp_path: Path) -> None:
    """width, height and calibration [fx, fy, cx, cy] (the Functional-SLAM per-sequence file)."""
    p = tmp_path / "fungraph_0kitchen_video0_calib.yaml"
    p.write_text(
        "width: 1920\nheight: 1440\n# With distortion (fx, fy, cx, cy, k1, k2, p1, p2)\n"
        "calibration: [1583.25, 1585.08, 950.88, 721.19]  # pixels\n"
    )
    c = read_calibration_yaml(p)
    cam = c.camera
    assert (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy) == (
        1920,
        1440,
        1583.25,
        1585.08,
        950.88,
        721.19,
    )
    assert c.distortion == () and not c.is_distorted and c.source == str(p)
    assert k(read_calibration(p).camera) == k(cam)


def test_yaml_with_distortion_and_block_lists(tmp_path: Path) -> None:
    """Eight entries give k1 k2 p1 p2; block and multi-line flow lists and nested maps are read or skipped."""
    p = tmp_path / "calib.yml"
    p.write_text(
        "%YAML 1.2\n---\nwidth: 640\nheight: '480'\nextra:\n  nested: 1\ncalibration:\n"
        "  - 500\n  - 501\n  - 320\n  - 240\n  - 0.1\n  - -0.05\n  - 0.001\n  - 0.002\n"
    )
    c = read_calibration_yaml(p)
    assert c.camera.fx == 500.0 and c.distortion == (0.1, -0.05, 0.001, 0.002) and c.is_distorted
    q = tmp_path / "flow.yaml"
    q.write_text("width: 64\nheight: 48\ncalibration: [50.0, 51.0,\n   31.5, 23.5]\n")
    assert k(read_calibration_yaml(q).camera) == (64, 48, 50.0, 51.0, 31.5, 23.5)
    data = read_simple_yaml(p)
    assert data["extra"] is None and data["height"] == "480"


def test_yaml_missing_key_and_bad_values_are_named(tmp_path: Path) -> None:
    """A missing key, a non-number and a wrong entry count name the file and key."""
    p = tmp_path / "c.yaml"
    p.write_text("width: 64\nheight: 48\n")
    with pytest.raises(SourceError, match=r"c\.yaml: missing key 'calibration'"):
        read_calibration_yaml(p)
    p.write_text("width: 64\nheight: 48\ncalibration: [50, abc, 31.5, 23.5]\n")
    with pytest.raises(SourceError, match=r"c\.yaml: calibration\[1\] = 'abc' is not a number"):
        read_calibration_yaml(p)
    p.write_text("width: 64\nheight: 48\ncalibration: [50, 50, 31.5, 23.5, 0.1]\n")
    with pytest.raises(SourceError, match=r"'calibration' has 5 entries"):
        read_calibration_yaml(p)
    p.write_text("width: 64\nheight: 48\ncalibration: [50, 50, nan, 23.5]\n")
    with pytest.raises(SourceError, match=r"calibration\[2\] = 'nan' is not finite"):
        read_calibration_yaml(p)
    p.write_text("width 64\n")
    with pytest.raises(SourceError, match=r"c\.yaml:1: expected 'key: value'"):
        read_calibration_yaml(p)
    with pytest.raises(SourceError, match=r"nope\.yaml: calibration YAML not found"):
        read_calibration_yaml(tmp_path / "nope.yaml")


def test_pincam(tmp_path: Path) -> None:
    """One line 'width height fx fy cx cy'; anything else is refused."""
    p = tmp_path / "a.pincam"
    p.write_text("1920 1440 1592.0 1592.0 952.0 742.0\n")
    assert k(read_pincam(p).camera) == (1920, 1440, 1592.0, 1592.0, 952.0, 742.0)
    assert read_calibration(p).camera.cx == 952.0
    p.write_text("1920 1440 1592.0 1592.0 952.0\n")
    with pytest.raises(SourceError, match=r"a\.pincam: expected one line 'width height fx fy cx cy'"):
        read_pincam(p)


def test_colmap_cameras_models(tmp_path: Path) -> None:
    """SIMPLE_PINHOLE, PINHOLE and OPENCV are read; half_pixel moves the principal point by -0.5."""
    p = tmp_path / "cameras.txt"
    p.write_text(
        "# Camera list with one line of data per camera:\n"
        "1 SIMPLE_PINHOLE 64 48 50.0 32.0 24.0\n"
        "2 PINHOLE 64 48 50.0 52.0 31.0 23.0\n"
        "3 OPENCV 64 48 50.0 52.0 31.0 23.0 0.1 -0.02 0.001 0.0005\n"
    )
    cams = read_colmap_cameras(p)
    assert k(cams[1].camera) == (64, 48, 50.0, 50.0, 32.0, 24.0)
    assert k(cams[2].camera) == (64, 48, 50.0, 52.0, 31.0, 23.0) and cams[2].distortion == ()
    assert cams[3].distortion == (0.1, -0.02, 0.001, 0.0005)
    shifted = read_colmap_cameras(p, half_pixel=True)
    assert (shifted[2].camera.cx, shifted[2].camera.cy) == (30.5, 22.5)
    with pytest.raises(SourceError, match=r"3 different cameras"):
        read_calibration(p)


@pytest.mark.parametrize("model", ["SIMPLE_RADIAL", "OPENCV_FISHEYE", "FULL_OPENCV", "THIN_PRISM_FISHEYE"])
def test_unsupported_colmap_model_is_refused(tmp_path: Path, model: str) -> None:
    """Any model but the three pinhole ones is refused, naming the file, line, camera and model."""
    p = tmp_path / "cameras.txt"
    p.write_text(f"1 PINHOLE 64 48 50 50 32 24\n7 {model} 64 48 50 32 24 0.1\n")
    with pytest.raises(
        SourceError, match=rf"cameras\.txt:2: camera 7 uses the COLMAP model {model}, which is not supported"
    ):
        read_colmap_cameras(p)


def test_colmap_cameras_bad_lines(tmp_path: Path) -> None:
    """Wrong parameter counts and empty files are named."""
    p = tmp_path / "cameras.txt"
    p.write_text("1 PINHOLE 64 48 50 50 32\n")
    with pytest.raises(SourceError, match=r"cameras\.txt:1: the PINHOLE model has 4 parameters"):
        read_colmap_cameras(p)
    p.write_text("# nothing\n")
    with pytest.raises(SourceError, match=r"no cameras listed"):
        read_colmap_cameras(p)


def test_colmap_images_are_inverted_to_camera_to_world(tmp_path: Path) -> None:
    """The world-to-camera quaternion + translation become the known camera-to-world pose."""
    T_a, T_b = known_pose(1), known_pose(2)
    p = tmp_path / "images.txt"
    p.write_text(
        "# Image list with two lines of data per image:\n"
        f"{colmap_image_line(1, T_a, 1, 'rgb/frame_0.png')}\n"
        "10.5 20.25 -1 30.0 40.0 7\n"
        f"{colmap_image_line(2, T_b, 1, 'frame_3.png')}\n"
        "\n"
    )
    ims = read_colmap_images(p)
    assert [im.name for im in ims] == ["rgb/frame_0.png", "frame_3.png"]
    np.testing.assert_allclose(ims[0].T_world_cam, T_a, atol=1e-12)
    np.testing.assert_allclose(ims[1].T_world_cam, T_b, atol=1e-12)
    # Identity rotation and a translation: the camera centre is minus the translation.
    p.write_text("5 1 0 0 0 1 2 3 1 x.png\n6 1 0 0 0 0 0 0 1 y.png\n")  # no points lines at all
    ims = read_colmap_images(p)
    assert len(ims) == 2
    np.testing.assert_array_equal(ims[0].T_world_cam[:3, 3], [-1.0, -2.0, -3.0])


@pytest.mark.parametrize("bad", ["nan", "inf"])
def test_non_finite_images_line_is_named(tmp_path: Path, bad: str) -> None:
    """A non-finite pose value names the file, the line and the image."""
    p = tmp_path / "images.txt"
    p.write_text(f"# header\n1 1 0 0 0 0 0 0 1 a.png\n\n2 1 0 0 0 {bad} 0 0 1 b.png\n\n")
    with pytest.raises(SourceError, match=r"images\.txt:4: pose of image 'b.png' is not finite"):
        read_colmap_images(p)


def test_malformed_images_lines(tmp_path: Path) -> None:
    """A non-unit quaternion, a short line and a duplicate id name the line."""
    p = tmp_path / "images.txt"
    p.write_text("1 2 0 0 0 0 0 0 1 a.png\n\n")
    with pytest.raises(SourceError, match=r"images\.txt:1: quaternion norm"):
        read_colmap_images(p)
    p.write_text("1 1 0 0 0 0 0 1 a.png\n")
    with pytest.raises(SourceError, match=r"images\.txt:1: expected 'IMAGE_ID QW"):
        read_colmap_images(p)
    p.write_text("1 1 0 0 0 0 0 0 1 a.png\n\n1 1 0 0 0 0 0 0 1 b.png\n\n")
    with pytest.raises(SourceError, match=r"images\.txt:3: image id 1 appears twice"):
        read_colmap_images(p)


def test_reference_resize_sizes() -> None:
    """1920×1440 → 512×384 without crop; 640×480 → 512×384; square → 4:3; 1440×1920 → 384×512."""
    cfg = ResizeConfig(long_side=512)
    for (w, h), out in {
        (1920, 1440): (512, 384, 0, 0),
        (640, 480): (512, 384, 0, 0),
        (512, 512): (512, 384, 0, 64),
        (1440, 1920): (384, 512, 0, 0),
        (1280, 720): (512, 288, 0, 0),
        (1000, 700): (512, 352, 0, 3),
    }.items():
        plan = plan_resize(w, h, cfg)
        assert plan is not None
        assert (plan.out_width, plan.out_height, plan.crop_x, plan.crop_y) == out, (w, h)
    assert plan_resize(1920, 1440, ResizeConfig()) is None
    with pytest.raises(ConfigError, match="must be even"):
        ResizeConfig(long_side=512, multiple=15)


def test_resize_intrinsics_follow_the_pixels() -> None:
    """fx scales with the image; cx about pixel centres (or as the reference, c·s), minus the crop."""
    cam = CameraIntrinsics(64, 48, 50.0, 52.0, 31.5, 23.5)
    plan = plan_resize(64, 48, ResizeConfig(long_side=32))
    assert plan is not None and (plan.out_width, plan.out_height, plan.crop_x, plan.crop_y) == (32, 16, 0, 4)
    k = plan.intrinsics(cam)
    assert (k.width, k.height, k.fx, k.fy) == (32, 16, 25.0, 26.0)
    assert (k.cx, k.cy) == ((31.5 + 0.5) * 0.5 - 0.5, (23.5 + 0.5) * 0.5 - 0.5 - 4)
    ref = plan_resize(64, 48, ResizeConfig(long_side=32, reference_principal_point=True))
    assert ref is not None
    assert (ref.intrinsics(cam).cx, ref.intrinsics(cam).cy) == (31.5 * 0.5, 23.5 * 0.5 - 4)
    # A 2×2-pixel block at (u, v) = (40, 30)..(41, 31) lands at its scaled centre in the output.
    img = np.zeros((48, 64), np.uint16)
    img[30:32, 40:42] = 1000
    out = plan.apply(img, nearest=True)
    v, u = np.argwhere(out == 1000)[0]
    assert (u, v) == (20, 15 - 4)


def test_undistortion_moves_a_point_to_its_pinhole_position() -> None:
    """A dot drawn where the distorted camera sees a point ends up at the pinhole projection."""
    cam = CameraIntrinsics(160, 120, 100.0, 100.0, 79.5, 59.5)
    dist = (-0.3, 0.08, 0.0, 0.0)
    X = np.array([[0.45, 0.3, 1.0]])
    uv_d, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), cam.K(), np.array(dist))
    ud, vd = uv_d.reshape(2)
    img = np.zeros((120, 160, 3), np.uint8)
    cv2.circle(img, (round(ud), round(vd)), 2, (255, 255, 255), -1)
    t = ImageTransform(Calibration(cam, dist, "test"), ResizeConfig(), undistort=True)
    out, _ = t.apply(img, None)
    assert k(t.camera) == k(cam)
    v, u = np.unravel_index(np.argmax(out[..., 0].astype(float)), out.shape[:2])
    up, vp = cam.fx * 0.45 + cam.cx, cam.fy * 0.3 + cam.cy
    assert math.hypot(u - up, v - vp) < 1.5
    same, _ = ImageTransform(Calibration(cam, dist, "test"), ResizeConfig(), undistort=False).apply(img, None)
    np.testing.assert_array_equal(same, img)


def test_fov_guess() -> None:
    """90° horizontal field of view: f = W / 2, principal point at the centre."""
    cam = intrinsics_from_fov(64, 48, 90.0)
    assert cam.fx == pytest.approx(32.0) and cam.fy == cam.fx and (cam.cx, cam.cy) == (31.5, 23.5)


def test_unknown_calibration_kind(tmp_path: Path) -> None:
    """A file that is none of the known kinds is refused by name."""
    p = tmp_path / "calib.json"
    p.write_text("{}")
    with pytest.raises(SourceError, match=r"calib\.json: unknown calibration file kind"):
        read_calibration(p)
