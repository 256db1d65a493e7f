"""TUM RGB-D reader: the frames.txt layout (fr3/cabinet), the standard layout, and clear errors."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from fslam.errors import ConfigError
from fslam.msgs import Frame
from fslam.sources.errors import SourceError
from fslam.sources.tum import TumCamera, TumConfig, open_tum
from tests.conftest import shared_data


@pytest.fixture(scope="module")
def data() -> Path:
    """The shared fr3/cabinet sequence ($FSLAM_SHARED_DATA or ../shared/data), or skip."""
    return shared_data("tum_fr3_cabinet")


def _small_copy(data: Path, dst: Path, n: int = 3) -> Path:
    """A frames.txt-layout folder with the first n cabinet frames and their ground truth."""
    (dst / "rgb").mkdir(parents=True)
    (dst / "depth").mkdir()
    rows = [ln for ln in (data / "frames.txt").read_text().splitlines() if ln and not ln.startswith("#")][:n]
    gt = [ln for ln in (data / "groundtruth.txt").read_text().splitlines() if ln and not ln.startswith("#")][
        :n
    ]
    for row in rows:
        _, _, rgb, depth, *_ = row.split()
        shutil.copy(data / rgb, dst / rgb)
        shutil.copy(data / depth, dst / depth)
    (dst / "frames.txt").write_text("# index timestamp rgb depth\n" + "\n".join(rows) + "\n")
    (dst / "groundtruth.txt").write_text("\n".join(gt) + "\n")
    return dst


def test_reads_the_cabinet_sequence(data: Path) -> None:
    """58 frames with fr3 intrinsics, RGB order, 16-bit depth in 1/5000 m and ground truth on every frame."""
    seq = open_tum(data)
    assert len(seq) == 58 and seq.layout == "frames" and seq.camera_kind is TumCamera.FR3
    cam = seq.camera
    assert (cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height) == (535.4, 539.2, 320.1, 247.6, 640, 480)
    f = seq.frame(30)
    assert f.index == 30 and f.stamp_ns == seq.stamps_ns[30]
    bgr = cv2.imread(str(f.rgb_path))
    np.testing.assert_array_equal(f.rgb, bgr[..., ::-1])
    assert f.depth.dtype == np.uint16 and f.depth_units_per_m == 5000.0
    d = f.depth_m()
    assert d.dtype == np.float32 and 0.3 < float(np.median(d[d > 0])) < 3.3
    assert f.T_world_cam_gt is not None
    row = [ln for ln in (data / "groundtruth.txt").read_text().splitlines() if not ln.startswith("#")][
        30
    ].split()
    assert round(float(row[0]) * 1e4) * 100_000 == f.stamp_ns
    np.testing.assert_allclose(f.T_world_cam_gt[:3, 3], [float(v) for v in row[1:4]], atol=1e-12)
    gt = seq.groundtruth()
    assert gt is not None and len(gt) == 58 and gt.stamp_ns.tolist() == seq.stamps_ns.tolist()
    msg = f.to_msg()
    assert isinstance(msg, Frame) and msg.frame == 30 and msg.depth_units_per_m == 5000.0
    assert (
        open_tum(data, TumConfig(stride=5, max_frames=4)).stamps_ns.tolist()
        == seq.stamps_ns[[0, 5, 10, 15]].tolist()
    )


def test_missing_depth_file_is_named(data: Path, tmp_path: Path) -> None:
    """A depth image listed in frames.txt but absent raises naming the index line and the file."""
    root = _small_copy(data, tmp_path / "fr3_cab")
    (root / "depth" / "0001_depth_raw.png").unlink()
    with pytest.raises(SourceError, match=r"frames.txt:3: depth image .*0001_depth_raw.png is missing"):
        open_tum(root)


def test_mismatched_counts_are_reported(data: Path, tmp_path: Path) -> None:
    """More depth than rgb images (or ground-truth rows than frames) raises with both counts."""
    root = _small_copy(data, tmp_path / "fr3_cab")
    shutil.copy(root / "depth" / "0000_depth_raw.png", root / "depth" / "0099_depth_raw.png")
    with pytest.raises(SourceError, match="3 rgb images but 4 depth images"):
        open_tum(root)
    (root / "depth" / "0099_depth_raw.png").unlink()
    with (root / "groundtruth.txt").open("a") as fh:
        fh.write("1341841290.0 0 0 0 0 0 0 1\n")
    with pytest.raises(SourceError, match=r"groundtruth.txt: 4 poses but frames.txt lists 3 frames"):
        open_tum(root)


def test_unreadable_image_is_named(data: Path, tmp_path: Path) -> None:
    """A corrupt colour image raises when its frame is read, naming the frame and the file."""
    root = _small_copy(data, tmp_path / "fr3_cab")
    (root / "rgb" / "0002_rgb_raw.jpg").write_bytes(b"not a jpeg")
    seq = open_tum(root)
    seq.frame(1)
    with pytest.raises(SourceError, match=r"frame 2: cannot decode rgb image .*0002_rgb_raw.jpg"):
        seq.frame(2)
    cv2.imwrite(str(root / "depth" / "0001_depth_raw.png"), np.zeros((480, 640), np.uint8))
    with pytest.raises(SourceError, match=r"frame 1: depth image .* 16-bit"):
        seq.frame(1)


def test_non_finite_pose_is_named(data: Path, tmp_path: Path) -> None:
    """A non-finite or non-unit ground-truth pose raises naming groundtruth.txt and the line."""
    root = _small_copy(data, tmp_path / "fr3_cab")
    lines = (root / "groundtruth.txt").read_text().splitlines()
    parts = lines[1].split()
    parts[2] = "nan"
    (root / "groundtruth.txt").write_text("\n".join([lines[0], " ".join(parts), lines[2]]) + "\n")
    with pytest.raises(SourceError, match=r"groundtruth.txt:2: pose is not finite"):
        open_tum(root)
    parts[2], parts[-1] = "0.0", "5.0"
    (root / "groundtruth.txt").write_text("\n".join([lines[0], " ".join(parts), lines[2]]) + "\n")
    with pytest.raises(SourceError, match=r"groundtruth.txt:2: quaternion norm"):
        open_tum(root)


def test_standard_layout_associates_by_timestamp(data: Path, tmp_path: Path) -> None:
    """rgb.txt / depth.txt are paired by nearest stamp within 0.02 s; too few pairs is an error."""
    root = tmp_path / "rgbd_dataset_freiburg3_small"
    src = _small_copy(data, tmp_path / "src", n=4)
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    rows = [ln.split() for ln in (src / "frames.txt").read_text().splitlines()[1:]]
    rgb_txt, depth_txt = ["# rgb"], ["# depth"]
    for i, (_, stamp, rgb, depth, *_) in enumerate(rows):
        shutil.copy(src / rgb, root / "rgb" / f"{stamp}.jpg")
        t_depth = f"{float(stamp) + 0.011:.4f}"
        shutil.copy(src / depth, root / "depth" / f"{t_depth}.png")
        rgb_txt.append(f"{stamp} rgb/{stamp}.jpg")
        if i != 2:  # one depth image is missing: that frame is dropped
            depth_txt.append(f"{t_depth} depth/{t_depth}.png")
    (root / "rgb.txt").write_text("\n".join(rgb_txt) + "\n")
    (root / "depth.txt").write_text("\n".join(depth_txt) + "\n")
    shutil.copy(src / "groundtruth.txt", root / "groundtruth.txt")
    seq = open_tum(root, TumConfig(max_unassociated_frac=0.5))
    assert seq.layout == "tum" and len(seq) == 3 and seq.camera_kind is TumCamera.FR3
    assert [f.T_world_cam_gt is not None for f in seq] == [True, True, True]
    with pytest.raises(SourceError, match=r"rgb.txt has 4 images and depth.txt 3, but only 3 pairs"):
        open_tum(root)
    with pytest.raises(SourceError, match="only 0 pairs"):
        open_tum(root, TumConfig(max_diff_s=0.005))


def test_camera_is_chosen_by_name_or_config(data: Path, tmp_path: Path) -> None:
    """An unnamed folder needs source.tum.camera; fr1 images are undistorted with the fr1 intrinsics."""
    root = _small_copy(data, tmp_path / "sequence")
    with pytest.raises(SourceError, match="cannot tell the TUM camera"):
        open_tum(root)
    seq = open_tum(root, TumConfig(camera=TumCamera.FR1))
    assert seq.camera.fx == 517.3 and seq.distortion[0] == pytest.approx(0.2624)
    raw = cv2.imread(str(root / "rgb" / "0000_rgb_raw.jpg"))[..., ::-1]
    assert not np.array_equal(seq.frame(0).rgb, raw)
    plain = open_tum(root, TumConfig(camera=TumCamera.FR1, undistort=False))
    np.testing.assert_array_equal(plain.frame(0).rgb, raw)
    with pytest.raises(SourceError, match="not a folder"):
        open_tum(tmp_path / "nope")


def test_frames_carry_the_original_files(data: Path) -> None:
    """fr3 frames carry their JPEG / 16-bit PNG bytes, and those decode to exactly the frame's pixels."""
    f = open_tum(data).frame(3)
    assert f.rgb_file is not None and f.rgb_file.format == "jpeg"
    assert f.depth_file is not None and f.depth_file.format == "png"
    assert f.rgb_file.data == f.rgb_path.read_bytes() and f.depth_file.data == f.depth_path.read_bytes()
    np.testing.assert_array_equal(f.rgb, cv2.imread(str(f.rgb_path), cv2.IMREAD_COLOR)[..., ::-1])
    np.testing.assert_array_equal(f.depth, cv2.imread(str(f.depth_path), cv2.IMREAD_UNCHANGED))
    np.testing.assert_array_equal(f.rgb_file.decode_rgb(), f.rgb)
    np.testing.assert_array_equal(f.depth_file.decode_depth(), f.depth)
    msg = f.to_msg()
    assert msg.rgb_file is f.rgb_file and msg.depth_file is f.depth_file


def test_custom_intrinsics_key(data: Path, tmp_path: Path) -> None:
    """source.tum.intrinsics replaces the published camera; with distortion the images are undistorted."""
    root = _small_copy(data, tmp_path / "sequence")
    seq = open_tum(root, TumConfig(intrinsics=(500.0, 501.0, 319.5, 239.5)))
    cam = seq.camera
    assert (cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height) == (500.0, 501.0, 319.5, 239.5, 640, 480)
    assert seq.camera_kind is None and seq.describe()["camera"] == "source.tum.intrinsics"
    raw = cv2.imread(str(root / "rgb" / "0000_rgb_raw.jpg"))[..., ::-1]
    f = seq.frame(0)
    np.testing.assert_array_equal(f.rgb, raw)
    assert f.camera == cam and f.rgb_file is not None
    dist = open_tum(root, TumConfig(intrinsics=(500.0, 501.0, 319.5, 239.5, 0.2, -0.5, 0.0, 0.0)))
    g = dist.frame(0)
    assert not np.array_equal(g.rgb, raw) and g.rgb_file is None and g.depth_file is None
    assert g.camera.fx == 500.0
    with pytest.raises(ConfigError, match=r"'source.tum.intrinsics' has 3 values"):
        TumConfig(intrinsics=(500.0, 501.0, 319.5))
    with pytest.raises(ConfigError, match=r"source.tum.intrinsics\[0\] \(fx\)"):
        TumConfig(intrinsics=(0.0, 501.0, 319.5, 239.5))
    with pytest.raises(
        ConfigError, match=r"'source.tum.intrinsics' and 'source.tum.calibration' are both set"
    ):
        TumConfig(intrinsics=(500.0, 501.0, 319.5, 239.5), calibration="c.yaml")


def test_calibration_file(data: Path, tmp_path: Path) -> None:
    """source.tum.calibration reads a calibration YAML; its size must be the images' size."""
    root = _small_copy(data, tmp_path / "sequence")
    calib = tmp_path / "cam.yaml"
    calib.write_text("width: 640\nheight: 480\ncalibration: [520.0, 521.0, 320.0, 240.0]\n")
    seq = open_tum(root, TumConfig(calibration=str(calib)))
    cam = seq.frame(1).camera
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (520.0, 521.0, 320.0, 240.0)
    assert seq.describe()["camera"] == str(calib)
    small = tmp_path / "small.yaml"
    small.write_text("width: 320\nheight: 240\ncalibration: [260.0, 260.0, 160.0, 120.0]\n")
    with pytest.raises(
        SourceError, match=r"frame 0: rgb image .* is 640×480, but the calibration is for 320×240"
    ):
        open_tum(root, TumConfig(calibration=str(small))).frame(0)
    with pytest.raises(
        SourceError, match=r"nope.yaml: calibration file not found \(source.tum.calibration\)"
    ):
        open_tum(root, TumConfig(calibration=str(tmp_path / "nope.yaml")))


def test_log_groundtruth(data: Path, tmp_path: Path) -> None:
    """source.tum.groundtruth names a .log; frame k of the association list gets the k-th block's pose."""
    from tests.geom.test_trajectory import POSES, write_log

    root = _small_copy(data, tmp_path / "fr3_cab")
    write_log(root / "traj.log")
    seq = open_tum(root, TumConfig(groundtruth="traj.log"))
    for i in range(3):
        np.testing.assert_array_equal(seq.frame(i).T_world_cam_gt, POSES[i])
    assert seq.groundtruth_file == root / "traj.log"
    strided = open_tum(root, TumConfig(groundtruth="traj.log", stride=2))
    np.testing.assert_array_equal(strided.frame(1).T_world_cam_gt, POSES[2])
    with pytest.raises(
        SourceError, match=r"other.log: ground-truth file not found \(source.tum.groundtruth\)"
    ):
        open_tum(root, TumConfig(groundtruth="other.log"))
