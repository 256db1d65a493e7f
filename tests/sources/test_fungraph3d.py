"""FunGraph3D reader: the OpenFunGraph rgb/ + depth/ + COLMAP layout and the Functional-SLAM rgb_SLAM/ layout."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from fslam.msgs import Frame
from fslam.sources.calibration import ResizeConfig
from fslam.sources.errors import SourceError
from fslam.sources.fungraph3d import FunGraph3DConfig, FunGraph3DImages, open_fungraph3d
from fslam.sources.images import require_depth
from tests.sources.test_calibration import colmap_image_line, k, known_pose

W, H = 64, 48


def write_rgb(path: Path, seed: int, size: tuple[int, int] = (W, H)) -> np.ndarray:
    """A random RGB image written as PNG (returned in RGB order)."""
    rgb = np.random.default_rng(seed).integers(0, 256, size=(size[1], size[0], 3), dtype=np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), rgb[..., ::-1])
    return rgb


def make_video(
    root: Path, *, names: tuple[str, ...] = ("frame_0", "frame_3", "frame_6"), posed: int = 2
) -> Path:
    """FunGraph3D/<scene>/<video>/ with rgb/, depth/ (mm), cameras.txt and images.txt for the first ``posed``."""
    video = root / "FunGraph3D" / "0kitchen" / "video0"
    for n, name in enumerate(names):
        write_rgb(video / "rgb" / f"{name}.png", n)
        depth = np.full((H, W), 1000 + 250 * n, np.uint16)
        depth[0, 0] = 0
        (video / "depth").mkdir(parents=True, exist_ok=True)
        assert cv2.imwrite(str(video / "depth" / f"{name}.png"), depth)
    (video / "cameras.txt").write_text("# Camera list\n1 PINHOLE 64 48 50.0 52.0 31.5 23.5\n")
    lines = ["# Image list with two lines of data per image:"]
    for n, name in enumerate(names[:posed]):
        lines += [colmap_image_line(n + 1, known_pose(n), 1, f"{name}.png"), "1.0 2.0 -1"]
    (video / "images.txt").write_text("\n".join(lines) + "\n")
    return video


def test_reads_the_openfungraph_layout(tmp_path: Path) -> None:
    """Three RGB-D frames: frame_<n>/30 stamps, COLMAP intrinsics, depth in metres, inverted COLMAP poses."""
    video = make_video(tmp_path)
    seq = open_fungraph3d(video)
    assert len(seq) == 3 and seq.layout == "rgb" and seq.has_depth
    assert seq.stamps_ns.tolist() == [0, 100_000_000, 200_000_000]
    assert k(seq.intrinsics) == (64, 48, 50.0, 52.0, 31.5, 23.5)
    f = seq.frame(1)
    np.testing.assert_array_equal(f.rgb, write_rgb(tmp_path / "again.png", 1))
    d = f.depth_m()
    assert d is not None and d[0, 0] == 0.0 and d[5, 5] == pytest.approx(1.25)
    assert f.T_world_cam_gt is not None
    np.testing.assert_allclose(f.T_world_cam_gt, known_pose(1), atol=1e-12)
    assert seq.frame(2).T_world_cam_gt is None  # not in images.txt
    gt = seq.groundtruth()
    assert gt is not None and gt.stamp_ns.tolist() == [0, 100_000_000]
    np.testing.assert_allclose(gt.T_world_cam[0], known_pose(0), atol=1e-12)
    msg = f.to_msg()
    assert isinstance(msg, Frame) and msg.frame == 1 and msg.depth_units_per_m == 1000.0
    info = seq.describe()
    assert json.loads(json.dumps(info)) == info
    assert info["name"] == "fungraph3d" and info["frames_with_gt"] == 2 and info["stamps"] == "frame_number"
    assert [m.frame for m in seq.frames()] == [0, 1, 2]
    require_depth(seq, "rgbd")  # has depth: no error


def test_drop_frames_without_pose_stride_and_max_frames(tmp_path: Path) -> None:
    """Dropping unposed frames keeps true stamps; stride and max_frames apply after."""
    video = make_video(tmp_path, names=("frame_0", "frame_1", "frame_2", "frame_3"), posed=3)
    seq = open_fungraph3d(video, FunGraph3DConfig(drop_frames_without_pose=True))
    assert len(seq) == 3 and all(f.T_world_cam_gt is not None for f in seq)
    s = open_fungraph3d(video, FunGraph3DConfig(stride=2, max_frames=1))
    assert s.stamps_ns.tolist() == [0] and len(s) == 1
    assert open_fungraph3d(video, FunGraph3DConfig(use_depth=False)).has_depth is False


def test_resize_scales_intrinsics_and_keeps_depth_metres(tmp_path: Path) -> None:
    """Long side 32 with 16-pixel crops: 32×16 images, intrinsics halved and shifted by the crop."""
    video = make_video(tmp_path)
    seq = open_fungraph3d(video, FunGraph3DConfig(resize=ResizeConfig(long_side=32)))
    f = seq.frame(0)
    assert f.rgb.shape == (16, 32, 3) and f.depth is not None and f.depth.shape == (16, 32)
    assert k(f.camera) == (32, 16, 25.0, 26.0, (31.5 + 0.5) / 2 - 0.5, (23.5 + 0.5) / 2 - 0.5 - 4)
    d = f.depth_m()
    assert d is not None and float(np.median(d)) == pytest.approx(1.0)


def test_rgb_slam_layout(tmp_path: Path) -> None:
    """rgb_SLAM/: natural order, (n − first)/30 stamps, calibration YAML, RGB only, GT by file name."""
    video = tmp_path / "FunGraph3D" / "0kitchen" / "video0"
    for n in (10, 2, 4):
        write_rgb(video / "rgb_SLAM" / f"frame_{n}.jpg", n)
    (video / "fungraph_0kitchen_video0_calib.yaml").write_text(
        "width: 64\nheight: 48\ncalibration: [50.0, 50.0, 32.0, 24.0]\n"
    )
    (video / "images.txt").write_text(f"{colmap_image_line(1, known_pose(4), 1, 'rgb/frame_4.png')}\n\n")
    for root in (video, video / "rgb_SLAM"):
        seq = open_fungraph3d(root)
        assert seq.layout == "rgb_SLAM" and not seq.has_depth
        assert [p.name for p in seq._files] == ["frame_2.jpg", "frame_4.jpg", "frame_10.jpg"]
        assert seq.stamps_ns.tolist() == [0, round(2e9 / 30), round(8e9 / 30)]
        assert k(seq.intrinsics) == (64, 48, 50.0, 50.0, 32.0, 24.0)
        f = seq.frame(1)
        assert f.depth is None and f.depth_m() is None and f.T_world_cam_gt is not None
        np.testing.assert_allclose(f.T_world_cam_gt, known_pose(4), atol=1e-12)
        assert seq.frame(0).T_world_cam_gt is None
    # Frames with poses: the ground-truth backbone can track it.
    with pytest.raises(
        SourceError,
        match=r"source fungraph3d .* is RGB-only, but the rgbd backbone needs depth; "
        r"use track.backbone = ground_truth",
    ):
        require_depth(seq, "rgbd")


def test_explicit_image_folder_choice(tmp_path: Path) -> None:
    """images = rgb_SLAM picks rgb_SLAM/ even when rgb/ is there; images = rgb refuses a folder without it."""
    video = make_video(tmp_path)
    write_rgb(video / "rgb_SLAM" / "frame_0.png", 0)
    assert open_fungraph3d(video).layout == "rgb"
    seq = open_fungraph3d(video, FunGraph3DConfig(images=FunGraph3DImages.RGB_SLAM))
    assert seq.layout == "rgb_SLAM" and len(seq) == 1 and k(seq.intrinsics)[2] == 50.0  # cameras.txt used
    other = tmp_path / "other"
    write_rgb(other / "rgb_SLAM" / "frame_0.png", 0)
    with pytest.raises(SourceError, match=r"no rgb/ folder"):
        open_fungraph3d(other, FunGraph3DConfig(images=FunGraph3DImages.RGB))


def test_per_image_cameras_and_opencv_model(tmp_path: Path) -> None:
    """Each image takes its images.txt camera; an OPENCV camera is undistorted with K unchanged."""
    video = make_video(tmp_path, posed=3)
    (video / "cameras.txt").write_text(
        "1 PINHOLE 64 48 50.0 52.0 31.5 23.5\n2 SIMPLE_PINHOLE 64 48 40.0 32.0 24.0\n"
        "3 OPENCV 64 48 50.0 50.0 31.5 23.5 -0.2 0.05 0.0 0.0\n"
    )
    lines = []
    for n, name in enumerate(("frame_0", "frame_3", "frame_6")):
        lines += [colmap_image_line(n + 1, known_pose(n), n + 1, f"{name}.png"), ""]
    (video / "images.txt").write_text("\n".join(lines) + "\n")
    seq = open_fungraph3d(video)
    assert seq.per_frame_intrinsics and seq.describe()["per_frame_intrinsics"]
    assert k(seq.frame(1).camera) == (64, 48, 40.0, 40.0, 32.0, 24.0)
    f2 = seq.frame(2)
    assert k(f2.camera) == (64, 48, 50.0, 50.0, 31.5, 23.5)
    assert not np.array_equal(f2.rgb, write_rgb(tmp_path / "raw.png", 2))  # undistorted
    raw = open_fungraph3d(video, FunGraph3DConfig(undistort=False)).frame(2)
    np.testing.assert_array_equal(raw.rgb, write_rgb(tmp_path / "raw.png", 2))


def test_unsupported_camera_model_is_refused(tmp_path: Path) -> None:
    """A SIMPLE_RADIAL camera in cameras.txt is refused on open, naming the file and line."""
    video = make_video(tmp_path)
    (video / "cameras.txt").write_text("1 SIMPLE_RADIAL 64 48 50.0 32.0 24.0 0.01\n")
    with pytest.raises(SourceError, match=r"cameras\.txt:1: camera 1 uses the COLMAP model SIMPLE_RADIAL"):
        open_fungraph3d(video)


def test_missing_and_empty_folders(tmp_path: Path) -> None:
    """A missing folder, a folder that is not a sequence, and an empty rgb/ are named."""
    with pytest.raises(SourceError, match=r"nope: not found \(expected a FunGraph3D video folder\)"):
        open_fungraph3d(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(SourceError, match=r"empty: not a FunGraph3D sequence"):
        open_fungraph3d(tmp_path / "empty")
    (tmp_path / "v" / "rgb").mkdir(parents=True)
    with pytest.raises(SourceError, match=r"rgb: no png/jpg/jpeg images"):
        open_fungraph3d(tmp_path / "v")


def test_bad_files_are_named(tmp_path: Path) -> None:
    """An unreadable image, a missing depth image, a non-finite images.txt line, a bad YAML, no intrinsics."""
    video = make_video(tmp_path)
    (video / "rgb" / "frame_3.png").write_bytes(b"not a png")
    seq = open_fungraph3d(video)
    with pytest.raises(SourceError, match=r"rgb: frame 1: cannot decode rgb image .*frame_3\.png"):
        seq.frame(1)
    with pytest.raises(SourceError, match=r"frame 5 out of range"):
        seq.frame(5)

    video = make_video(tmp_path / "b")
    (video / "depth" / "frame_6.png").unlink()
    with pytest.raises(
        SourceError, match=r"frame 2 \(frame_6\.png\) has no depth image .*depth/frame_6\.png"
    ):
        open_fungraph3d(video)

    video = make_video(tmp_path / "c")
    text = (video / "images.txt").read_text().splitlines()
    tok = text[1].split()
    tok[5] = "nan"
    text[1] = " ".join(tok)
    (video / "images.txt").write_text("\n".join(text) + "\n")
    with pytest.raises(SourceError, match=r"images\.txt:2: pose of image 'frame_0.png' is not finite"):
        open_fungraph3d(video)

    video = make_video(tmp_path / "d")
    bad = tmp_path / "bad_calib.yaml"
    bad.write_text("width: 64\ncalibration: [50, 50, 32, 24]\n")
    with pytest.raises(SourceError, match=r"bad_calib\.yaml: missing key 'height'"):
        open_fungraph3d(video, FunGraph3DConfig(calibration=str(bad)))

    (video / "cameras.txt").unlink()
    with pytest.raises(SourceError, match=r"video0: no intrinsics: no cameras.txt"):
        open_fungraph3d(video)


def test_image_of_another_size_is_refused(tmp_path: Path) -> None:
    """An image that does not match the calibrated size is refused on read, naming frame and file."""
    video = make_video(tmp_path)
    write_rgb(video / "rgb" / "frame_6.png", 9, size=(32, 24))
    with pytest.raises(
        SourceError, match=r"frame 2: rgb image .*frame_6\.png is 32×24, but the calibration is for 64×48"
    ):
        open_fungraph3d(video).frame(2)
