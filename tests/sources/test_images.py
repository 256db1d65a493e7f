"""Image folders (natural order, stamps, depth, intrinsics, TUM ground truth), video files, require_depth."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from fslam.msgs import Frame
from fslam.sources.calibration import ResizeConfig
from fslam.sources.errors import SourceError
from fslam.sources.images import (
    ImageFolderConfig,
    StampSource,
    VideoConfig,
    VideoStamps,
    natural_key,
    open_image_folder,
    open_video,
    require_depth,
)
from tests.sources.test_calibration import k
from tests.sources.test_fungraph3d import write_rgb

W, H = 64, 48


def make_folder(root: Path, names: tuple[str, ...] = ("frame_10", "frame_2", "frame_1")) -> Path:
    """A folder of PNGs with the given stems (written in the given order)."""
    for n, name in enumerate(names):
        write_rgb(root / f"{name}.png", n)
    return root


def test_natural_sort_and_index_stamps(tmp_path: Path) -> None:
    """frame_1, frame_2, frame_10 in that order; index / 30 stamps; the 60° intrinsics guess."""
    folder = open_image_folder(make_folder(tmp_path / "imgs"))
    assert [f.rgb_path.name for f in folder if f.rgb_path] == ["frame_1.png", "frame_2.png", "frame_10.png"]
    assert folder.stamps_ns.tolist() == [0, round(1e9 / 30), round(2e9 / 30)]
    np.testing.assert_array_equal(folder.frame(2).rgb, write_rgb(tmp_path / "x.png", 0))
    f = W / 2 / math.tan(math.radians(30.0))
    assert k(folder.intrinsics) == pytest.approx((W, H, f, f, 31.5, 23.5))
    info = folder.describe()
    assert json.loads(json.dumps(info)) == info
    assert info["intrinsics"]["source"] == "fov_guess 60 deg" and info["has_depth"] is False
    assert folder.groundtruth() is None and not folder.has_depth
    msgs = list(folder.frames())
    assert isinstance(msgs[0], Frame) and msgs[0].depth is None and [m.frame for m in msgs] == [0, 1, 2]
    assert sorted(["b10", "b9", "a", "b09"], key=natural_key) == ["a", "b09", "b9", "b10"]


def test_stamps_from_file_names(tmp_path: Path) -> None:
    """frame_number: last integer / fps minus the first; seconds: the last number as seconds."""
    root = make_folder(tmp_path / "a", ("frame_0005", "frame_0011"))
    s = open_image_folder(root, ImageFolderConfig(stamps=StampSource.FRAME_NUMBER, fps=10.0))
    assert s.stamps_ns.tolist() == [0, 600_000_000]
    root = make_folder(tmp_path / "b", ("1305031102.175304", "1305031102.211214"))
    s = open_image_folder(root, ImageFolderConfig(stamps=StampSource.SECONDS))
    assert s.stamps_ns.tolist() == [1305031102175304000, 1305031102211214000]
    root = make_folder(tmp_path / "c", ("a", "b"))
    with pytest.raises(SourceError, match=r"frame_number stamps, but the file name a\.png has no number"):
        open_image_folder(root, ImageFolderConfig(stamps=StampSource.FRAME_NUMBER))
    root = make_folder(tmp_path / "d", ("x_2", "y_1"))
    with pytest.raises(SourceError, match=r"stamps are not increasing: x_2\.png .* then y_1\.png"):
        open_image_folder(root, ImageFolderConfig(stamps=StampSource.FRAME_NUMBER))


def test_depth_folder_calibration_and_resize(tmp_path: Path) -> None:
    """Depth PNGs by stem with a configured scale; pincam intrinsics scaled under resize."""
    root = make_folder(tmp_path / "rgb", ("0", "1"))
    (tmp_path / "depth").mkdir()
    for n in (0, 1):
        assert cv2.imwrite(str(tmp_path / "depth" / f"{n}.png"), np.full((H, W), 5000 * (n + 1), np.uint16))
    (tmp_path / "cam.pincam").write_text(f"{W} {H} 50 50 31.5 23.5\n")
    cfg = ImageFolderConfig(
        depth_dir=str(tmp_path / "depth"), depth_units_per_m=5000.0, calibration=str(tmp_path / "cam.pincam")
    )
    s = open_image_folder(root, cfg)
    assert s.has_depth and k(s.intrinsics) == (W, H, 50.0, 50.0, 31.5, 23.5)
    d = s.frame(1).depth_m()
    assert d is not None and float(d.mean()) == pytest.approx(2.0)
    assert s.frame(1).to_msg().depth_units_per_m == 5000.0
    require_depth(s, "rgbd")
    r = open_image_folder(
        root, ImageFolderConfig(calibration=str(tmp_path / "cam.pincam"), resize=ResizeConfig(long_side=32))
    )
    assert r.frame(0).rgb.shape == (16, 32, 3) and k(r.intrinsics)[2] == 25.0
    (tmp_path / "depth" / "1.png").unlink()
    with pytest.raises(SourceError, match=r"frame 1 \(1\.png\) has no depth image"):
        open_image_folder(root, cfg)


def test_tum_groundtruth_by_nearest_stamp(tmp_path: Path) -> None:
    """A TUM trajectory gives the frames within gt_max_diff_s their pose."""
    root = make_folder(tmp_path / "imgs", ("0", "1", "2"))
    gt = tmp_path / "gt.txt"
    gt.write_text("# t tx ty tz qx qy qz qw\n0.001 1 2 3 0 0 0 1\n0.0333 4 5 6 0 0 0 1\n")
    s = open_image_folder(root, ImageFolderConfig(groundtruth=str(gt)))
    assert s.frame(0).T_world_cam_gt is not None and s.frame(2).T_world_cam_gt is None
    np.testing.assert_array_equal(s.frame(1).T_world_cam_gt[:3, 3], [4.0, 5.0, 6.0])  # type: ignore[index]
    traj = s.groundtruth()
    assert traj is not None and traj.stamp_ns.tolist() == [0, round(1e9 / 30)]
    with pytest.raises(
        SourceError,
        match=r"source image folder .* is RGB-only, but the rgbd backbone needs depth; "
        r"use track.backbone = ground_truth",
    ):
        require_depth(s, "rgbd")
    gt.write_text("0.0 1 2 3 0 0 0\n")
    with pytest.raises(SourceError, match=r"gt\.txt:1: expected 8 values"):
        open_image_folder(root, ImageFolderConfig(groundtruth=str(gt)))


def test_require_depth_without_any_backbone(tmp_path: Path) -> None:
    """No poses: the message says that no backbone of this build tracks an RGB-only source."""
    s = open_image_folder(make_folder(tmp_path / "imgs", ("0",)))
    with pytest.raises(
        SourceError,
        match=r"is RGB-only, but the rgbd backbone needs depth; no backbone of this build can track it",
    ):
        require_depth(s, "rgbd")


def test_bad_folders_and_images(tmp_path: Path) -> None:
    """A missing folder, an empty folder, an unreadable image and a duplicate stem are named."""
    with pytest.raises(SourceError, match=r"nope: not found \(expected image folder\)"):
        open_image_folder(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "notes.txt").write_text("x")
    with pytest.raises(SourceError, match=r"empty: no png/jpg/jpeg images"):
        open_image_folder(tmp_path / "empty")
    root = make_folder(tmp_path / "bad", ("0", "1"))
    (root / "1.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    with pytest.raises(SourceError, match=r"bad: frame 1: cannot decode rgb image .*1\.png"):
        open_image_folder(root).frame(1)
    write_rgb(root / "0.jpg", 0)
    with pytest.raises(SourceError, match=r"0\.jpg and 0\.png have the same stem"):
        open_image_folder(root)
    (root / "0.jpg").unlink()
    (root / "0.png").write_bytes(b"")
    with pytest.raises(SourceError, match=r"bad: frame 0: cannot decode rgb image .*0\.png"):
        open_image_folder(root)  # the first image is read on open for the intrinsics guess


def write_video(path: Path, n: int, fps: float = 10.0, fourcc: str = "MJPG") -> None:
    """A tiny video of n frames, each a flat colour with a moving square."""
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (W, H))
    assert w.isOpened()
    for i in range(n):
        img = np.full((H, W, 3), 20 * i, np.uint8)
        img[10:20, 2 * i : 2 * i + 10] = 255
        w.write(img)
    w.release()


@pytest.mark.parametrize(("suffix", "fourcc"), [(".avi", "MJPG"), (".mp4", "mp4v")])
def test_video_round_trip(tmp_path: Path, suffix: str, fourcc: str) -> None:
    """Written with VideoWriter, read back: frame count, shapes, container stamps increasing at 1 / fps."""
    path = tmp_path / f"clip{suffix}"
    write_video(path, 8, fourcc=fourcc)
    v = open_video(path)
    assert len(v) == 8 and not v.has_depth and v.groundtruth() is None
    stamps = v.stamps_ns
    assert np.all(np.diff(stamps) > 0)
    np.testing.assert_allclose(stamps, np.arange(8) * 100_000_000, atol=1_000_000)
    frames = list(v)
    assert all(f.rgb.shape == (H, W, 3) and f.depth is None for f in frames)
    # Frame content follows the index (mean brightness grows), and random access matches iteration.
    means = [float(f.rgb.mean()) for f in frames]
    assert means == sorted(means)
    np.testing.assert_array_equal(v.frame(3).rgb, frames[3].rgb)
    np.testing.assert_array_equal(v.frame(1).rgb, frames[1].rgb)  # backwards: reopens
    assert [m.frame for m in v.frames()] == list(range(8))
    v.close()
    info = v.describe()
    assert info["name"] == "video" and info["frames"] == 8 and info["container_fps"] == pytest.approx(10.0)


def test_video_fps_stamps_stride_and_resize(tmp_path: Path) -> None:
    """index / fps stamps, stride over raw frames, resize of every frame."""
    path = tmp_path / "clip.avi"
    write_video(path, 9)
    v = open_video(path, VideoConfig(stamps=VideoStamps.FPS, fps=30.0, stride=3))
    assert len(v) == 3 and v.stamps_ns.tolist() == [0, 100_000_000, 200_000_000]
    full = list(open_video(path))
    np.testing.assert_array_equal(v.frame(1).rgb, full[3].rgb)
    r = open_video(path, VideoConfig(resize=ResizeConfig(long_side=32), max_frames=2))
    assert len(r) == 2 and r.frame(0).rgb.shape == (16, 32, 3) and r.intrinsics.width == 32


def test_bad_video_files(tmp_path: Path) -> None:
    """A missing file and a file that is not a video are named."""
    with pytest.raises(SourceError, match=r"nope\.mp4: video file not found"):
        open_video(tmp_path / "nope.mp4")
    bad = tmp_path / "bad.avi"
    bad.write_bytes(b"RIFF not really a video")
    with pytest.raises(
        SourceError, match=r"bad\.avi: (cannot open the video|the video holds no decodable frame)"
    ):
        open_video(bad)


def test_log_groundtruth_by_frame_index(tmp_path: Path) -> None:
    """An ICL-NUIM / Open3D .log gives frame k (the k-th image, before stride) the k-th block's pose."""
    from tests.geom.test_trajectory import POSES, write_log

    root = make_folder(tmp_path / "imgs", ("0", "1", "2", "3"))
    log = write_log(tmp_path / "traj.log")
    s = open_image_folder(root, ImageFolderConfig(groundtruth=str(log)))
    for i in range(3):
        np.testing.assert_array_equal(s.frame(i).T_world_cam_gt, POSES[i])
    assert s.frame(3).T_world_cam_gt is None
    strided = open_image_folder(root, ImageFolderConfig(groundtruth=str(log), stride=2))
    np.testing.assert_array_equal(strided.frame(1).T_world_cam_gt, POSES[2])
    as_txt = tmp_path / "traj.txt"
    as_txt.write_text(log.read_text())
    with pytest.raises(SourceError, match=r"traj\.txt:1: expected 8 values"):
        open_image_folder(root, ImageFolderConfig(groundtruth=str(as_txt)))
    explicit = open_image_folder(root, ImageFolderConfig(groundtruth=str(as_txt), groundtruth_format="log"))
    np.testing.assert_array_equal(explicit.frame(1).T_world_cam_gt, POSES[1])


def test_frames_carry_their_files_only_when_unchanged(tmp_path: Path) -> None:
    """A frame carries its PNG / JPEG bytes when its pixels are the decoded file, not after a resize."""
    root = make_folder(tmp_path / "imgs", ("0", "1"))
    cv2.imwrite(str(root / "1.jpg"), cv2.imread(str(root / "1.png")))
    (root / "1.png").unlink()
    s = open_image_folder(root)
    png, jpg = s.frame(0), s.frame(1)
    assert png.rgb_file is not None and png.rgb_file.format == "png"
    assert png.rgb_file.data == (root / "0.png").read_bytes()
    assert jpg.rgb_file is not None and jpg.rgb_file.format == "jpeg"
    np.testing.assert_array_equal(jpg.rgb, cv2.imread(str(root / "1.jpg"))[..., ::-1])
    np.testing.assert_array_equal(jpg.rgb_file.decode_rgb(), jpg.rgb)
    assert png.to_msg().rgb_file is png.rgb_file
    resized = open_image_folder(root, ImageFolderConfig(resize=ResizeConfig(long_side=32)))
    assert resized.frame(0).rgb_file is None
