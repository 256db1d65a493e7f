"""SceneFun3D reader: OpenFunGraph and toolkit layouts, .traj ground truth with interpolation, sky direction."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from fslam.geom.se3 import exp_so3, inv_T, log_so3, make_T, rotation_angle_rad
from fslam.sources.calibration import ResizeConfig
from fslam.sources.errors import SourceError
from fslam.sources.images import require_depth
from fslam.sources.scenefun3d import (
    SceneFun3DConfig,
    SceneFun3DImages,
    SceneFun3DStamps,
    SceneFun3DTrajectory,
    SkyDirection,
    interpolate_pose,
    open_scenefun3d,
    read_traj,
    sky_rotation,
)
from tests.sources.test_calibration import k, known_pose
from tests.sources.test_fungraph3d import write_rgb

W, H = 64, 48
VIDEO = "42445132"

# Camera-to-world poses of the trajectory, at these stamps (seconds).
TRAJ_STAMPS = ("99.900", "100.000", "100.100", "100.200", "101.000")


def traj_pose(n: int) -> np.ndarray:
    """A camera-to-world pose: rotation growing about a tilted axis, camera moving along x."""
    axis = np.array([0.2, 0.3, 0.9]) / np.linalg.norm([0.2, 0.3, 0.9])
    return make_T(exp_so3(axis * 0.1 * n) @ exp_so3([0.3, 0.0, 0.0]), [0.5 * n, 1.0, -0.2 * n])


def traj_line(stamp: str, T_world_cam: np.ndarray) -> str:
    """A .traj line: stamp, world-to-camera axis-angle and translation."""
    T = inv_T(T_world_cam)
    r = log_so3(T[:3, :3]).tolist()
    t = T[:3, 3].tolist()
    return " ".join([stamp, *(repr(v) for v in r), *(repr(v) for v in t)])


def make_sequence(
    root: Path,
    *,
    images: str = "wide",
    depth: str = "highres_depth",
    traj: str = "lowres_wide.traj",
    stamps: tuple[str, ...] = ("100.000", "100.050", "100.100", "100.500"),
    pincam: str = "per_frame",
) -> Path:
    """<split>/<visit>/<video>/ with images, depth (mm), intrinsics and a trajectory."""
    seq = root / "dev" / "420683" / VIDEO
    for n, s in enumerate(stamps):
        name = f"{VIDEO}_{s}"
        write_rgb(seq / images / f"{name}.png", n)
        if depth:
            (seq / depth).mkdir(parents=True, exist_ok=True)
            assert cv2.imwrite(str(seq / depth / f"{name}.png"), np.full((H, W), 2000 + n, np.uint16))
        if pincam == "per_frame":
            intr = seq / f"{images}_intrinsics"
            intr.mkdir(parents=True, exist_ok=True)
            (intr / f"{name}.pincam").write_text(f"{W} {H} 50.0 50.0 {31.5 + n} 23.5\n")
    if pincam == "single":
        (seq / f"{VIDEO}.pincam").write_text(f"{W} {H} 50.0 50.0 31.5 23.5\n")
    if traj:
        (seq / traj).write_text(
            "\n".join(traj_line(s, traj_pose(n)) for n, s in enumerate(TRAJ_STAMPS)) + "\n"
        )
    return seq


def test_reads_the_openfungraph_layout(tmp_path: Path) -> None:
    """wide/ + highres_depth/ + per-frame pincams + lowres_wide.traj: stamps, intrinsics, depth, exact GT."""
    seq_dir = make_sequence(tmp_path)
    seq = open_scenefun3d(seq_dir)
    assert len(seq) == 4 and seq.layout == "wide" and seq.has_depth
    assert seq.stamps_ns.tolist() == [100_000_000_000, 100_050_000_000, 100_100_000_000, 100_500_000_000]
    assert seq.per_frame_intrinsics and k(seq.frame(2).camera) == (W, H, 50.0, 50.0, 33.5, 23.5)
    f0 = seq.frame(0)
    d = f0.depth_m()
    assert d is not None and d[3, 3] == pytest.approx(2.0)
    np.testing.assert_array_equal(f0.rgb, write_rgb(tmp_path / "x.png", 0))
    # 100.000 and 100.100 are trajectory stamps: the inverted poses, exactly.
    assert f0.T_world_cam_gt is not None and not seq.gt_interpolated(0)
    np.testing.assert_allclose(f0.T_world_cam_gt, traj_pose(1), atol=1e-12)
    np.testing.assert_allclose(seq.frame(2).T_world_cam_gt, traj_pose(2), atol=1e-12)
    # 100.500: its neighbours 100.2 and 101.0 are more than 0.2 s away -> no pose.
    assert seq.frame(3).T_world_cam_gt is None
    info = seq.describe()
    assert json.loads(json.dumps(info)) == info
    assert (
        info["frames_with_gt"] == 3
        and info["frames_with_interpolated_gt"] == 1
        and info["stamps"] == "filename"
    )
    gt = seq.groundtruth()
    assert gt is not None and len(gt) == 3


def test_midpoint_is_interpolated(tmp_path: Path) -> None:
    """100.050 lies halfway between 100.000 and 100.100: half the relative rotation, mid camera centre."""
    seq = open_scenefun3d(make_sequence(tmp_path))
    T = seq.frame(1).T_world_cam_gt
    assert T is not None and seq.gt_interpolated(1)
    T0, T1 = traj_pose(1), traj_pose(2)
    np.testing.assert_allclose(T[:3, 3], (T0[:3, 3] + T1[:3, 3]) / 2, atol=1e-12)
    half = rotation_angle_rad(T0[:3, :3].T @ T1[:3, :3]) / 2
    assert rotation_angle_rad(T0[:3, :3].T @ T[:3, :3]) == pytest.approx(half, abs=1e-12)
    assert rotation_angle_rad(T[:3, :3].T @ T1[:3, :3]) == pytest.approx(half, abs=1e-12)
    np.testing.assert_allclose(T, interpolate_pose(T0, T1, 0.5), atol=1e-12)


def test_three_decimal_match_and_drop_switch(tmp_path: Path) -> None:
    """100.0004 matches 100.000 exactly at 3 decimals; drop_frames_without_pose removes 100.500."""
    seq_dir = make_sequence(tmp_path, stamps=("100.0004", "100.500"))
    seq = open_scenefun3d(seq_dir)
    np.testing.assert_allclose(seq.frame(0).T_world_cam_gt, traj_pose(1), atol=1e-12)
    assert not seq.gt_interpolated(0)
    dropped = open_scenefun3d(seq_dir, SceneFun3DConfig(drop_frames_without_pose=True))
    assert len(dropped) == 1 and dropped.stamps_ns.tolist() == [100_000_400_000]
    loose = open_scenefun3d(seq_dir, SceneFun3DConfig(interp_max_gap_s=0.6))
    assert loose.frame(1).T_world_cam_gt is not None


def test_toolkit_layout_and_trajectory_choice(tmp_path: Path) -> None:
    """hires_wide/ + hires_depth/ + hires_poses.traj; index stamps; a single .pincam; trajectory = none."""
    seq_dir = make_sequence(
        tmp_path, images="hires_wide", depth="hires_depth", traj="hires_poses.traj", pincam="single"
    )
    seq = open_scenefun3d(seq_dir, SceneFun3DConfig(stamps=SceneFun3DStamps.INDEX))
    assert seq.layout == "hires_wide" and seq.trajectory_file == seq_dir / "hires_poses.traj"
    assert seq.stamps_ns.tolist() == [0, round(1e9 / 30), round(2e9 / 30), 100_000_000]
    assert not seq.per_frame_intrinsics and k(seq.intrinsics) == (W, H, 50.0, 50.0, 31.5, 23.5)
    np.testing.assert_allclose(seq.frame(0).T_world_cam_gt, traj_pose(1), atol=1e-12)  # matched by name stamp
    none = open_scenefun3d(seq_dir, SceneFun3DConfig(trajectory=SceneFun3DTrajectory.NONE))
    assert none.groundtruth() is None
    with pytest.raises(SourceError, match=r"lowres_poses\.traj: trajectory file not found"):
        open_scenefun3d(seq_dir, SceneFun3DConfig(trajectory=SceneFun3DTrajectory.LOWRES_POSES))


def test_rgb_slam_layout_with_calibration_yaml(tmp_path: Path) -> None:
    """rgb_SLAM/ (RGB only) with the sequence's calib YAML; stamps from the names, GT from the parent's traj."""
    seq_dir = make_sequence(tmp_path, images="rgb_SLAM", depth="", pincam="none")
    (seq_dir / "scenefun3d_dev_420683_42445132_rgb_SLAM_calib.yaml").write_text(
        "width: 64\nheight: 48\ncalibration: [49.0, 49.0, 31.0, 23.0]\n"
    )
    for root in (seq_dir, seq_dir / "rgb_SLAM"):
        seq = open_scenefun3d(root)
        assert seq.layout == "rgb_SLAM" and not seq.has_depth and seq.frame(0).depth is None
        assert k(seq.intrinsics) == (W, H, 49.0, 49.0, 31.0, 23.0)
        assert seq.describe()["frames_with_gt"] == 3
    with pytest.raises(SourceError, match=r"source scenefun3d .* is RGB-only.*track.backbone = ground_truth"):
        require_depth(seq, "rgbd")


def test_resize_with_per_frame_intrinsics(tmp_path: Path) -> None:
    """Resize applies to every frame's own intrinsics."""
    seq = open_scenefun3d(make_sequence(tmp_path), SceneFun3DConfig(resize=ResizeConfig(long_side=32)))
    f = seq.frame(2)
    assert f.rgb.shape == (16, 32, 3) and f.depth is not None and f.depth.shape == (16, 32)
    assert k(f.camera) == (32, 16, 25.0, 25.0, (33.5 + 0.5) / 2 - 0.5, (23.5 + 0.5) / 2 - 0.5 - 4)


@pytest.mark.parametrize("sky", [SkyDirection.LEFT, SkyDirection.RIGHT, SkyDirection.DOWN])
def test_sky_rotation_is_consistent(tmp_path: Path, sky: SkyDirection) -> None:
    """A world point projects to the same image content before and after the sky-up rotation."""
    seq_dir = make_sequence(tmp_path)
    plain = open_scenefun3d(seq_dir)
    rot = open_scenefun3d(seq_dir, SceneFun3DConfig(sky_direction=sky))
    a, b = plain.frame(0), rot.frame(0)
    assert a.T_world_cam_gt is not None and b.T_world_cam_gt is not None
    assert b.rgb.shape[:2] == (b.camera.height, b.camera.width)
    assert b.depth is not None and b.depth.shape == b.rgb.shape[:2]
    rng = np.random.default_rng(3)
    for _ in range(10):
        # A pixel of the stored image, lifted to a world point at 2 m.
        u, v = int(rng.integers(0, W)), int(rng.integers(0, H))
        ray = np.array([(u - a.camera.cx) / a.camera.fx, (v - a.camera.cy) / a.camera.fy, 1.0]) * 2.0
        Xw = a.T_world_cam_gt[:3, :3] @ ray + a.T_world_cam_gt[:3, 3]
        Xc = inv_T(b.T_world_cam_gt)[:3, :3] @ Xw + inv_T(b.T_world_cam_gt)[:3, 3]
        u2 = b.camera.fx * Xc[0] / Xc[2] + b.camera.cx
        v2 = b.camera.fy * Xc[1] / Xc[2] + b.camera.cy
        assert abs(u2 - round(u2)) < 1e-9 and abs(v2 - round(v2)) < 1e-9
        np.testing.assert_array_equal(b.rgb[round(v2), round(u2)], a.rgb[v, u])
    cam, T_old_new = sky_rotation(sky, a.camera)
    assert k(cam) == k(b.camera)
    np.testing.assert_allclose(b.T_world_cam_gt, a.T_world_cam_gt @ T_old_new, atol=1e-12)
    assert rot.describe()["sky_direction"] == sky.value


def test_sky_direction_from_metadata(tmp_path: Path) -> None:
    """sky_direction = metadata reads the video's row of the split's metadata.csv."""
    seq_dir = make_sequence(tmp_path)
    (tmp_path / "dev" / "metadata.csv").write_text(
        f"video_id,visit_id,sky_direction\n1,2,Up\n{VIDEO},420683,Left\n"
    )
    seq = open_scenefun3d(seq_dir, SceneFun3DConfig(sky_direction=SkyDirection.METADATA))
    assert seq.sky is SkyDirection.LEFT and seq.frame(0).rgb.shape == (W, H, 3)
    (tmp_path / "dev" / "metadata.csv").write_text("video_id,visit_id,sky_direction\n1,2,Up\n")
    with pytest.raises(SourceError, match=rf"metadata\.csv: video {VIDEO} is not listed"):
        open_scenefun3d(seq_dir, SceneFun3DConfig(sky_direction=SkyDirection.METADATA))


def test_read_traj_inverts_and_rejects_bad_lines(tmp_path: Path) -> None:
    """read_traj returns camera-to-world poses sorted by stamp; bad lines name file and line."""
    p = tmp_path / "lowres_wide.traj"
    p.write_text(f"{traj_line('2.5', known_pose(1))}\n{traj_line('1.0', known_pose(0))}\n")
    traj = read_traj(p)
    assert traj.stamp_ns.tolist() == [1_000_000_000, 2_500_000_000]
    np.testing.assert_allclose(traj.T_world_cam[1], known_pose(1), atol=1e-12)
    p.write_text("1.0 0 0 0 0 0 0\n2.0 0 nan 0 0 0 0\n")
    with pytest.raises(SourceError, match=r"lowres_wide\.traj:2: pose is not finite"):
        read_traj(p)
    p.write_text("1.0 0 0 0 0 0\n")
    with pytest.raises(SourceError, match=r"lowres_wide\.traj:1: expected 'timestamp rx ry rz tx ty tz'"):
        read_traj(p)
    p.write_text("1.0 0 0 0 0 0 0\n1.0 0 0 0 1 0 0\n")
    with pytest.raises(SourceError, match=r"lowres_wide\.traj:2: stamp 1000000000 ns is also at"):
        read_traj(p)


def test_bad_input_is_named(tmp_path: Path) -> None:
    """Missing and empty folders, a traj with NaN, missing depth, no intrinsics, names without stamps."""
    with pytest.raises(SourceError, match=r"nope: not found \(expected a SceneFun3D video folder\)"):
        open_scenefun3d(tmp_path / "nope")
    (tmp_path / "e" / "wide").mkdir(parents=True)
    with pytest.raises(SourceError, match=r"wide: no png/jpg/jpeg images"):
        open_scenefun3d(tmp_path / "e")
    with pytest.raises(SourceError, match=r"not a SceneFun3D sequence \(no hires_wide/ image folder\)"):
        open_scenefun3d(tmp_path / "e", SceneFun3DConfig(images=SceneFun3DImages.HIRES_WIDE))

    seq_dir = make_sequence(tmp_path / "a")
    (seq_dir / "lowres_wide.traj").write_text("100.0 0 0 0 0 0 0\n100.1 0 0 0 inf 0 0\n")
    with pytest.raises(SourceError, match=r"lowres_wide\.traj:2: pose is not finite"):
        open_scenefun3d(seq_dir)

    seq_dir = make_sequence(tmp_path / "b")
    (seq_dir / "highres_depth" / f"{VIDEO}_100.100.png").unlink()
    with pytest.raises(SourceError, match=rf"frame 2 \({VIDEO}_100\.100\.png\) has no depth image"):
        open_scenefun3d(seq_dir)
    assert not open_scenefun3d(seq_dir, SceneFun3DConfig(use_depth=False)).has_depth

    seq_dir = make_sequence(tmp_path / "c", pincam="none")
    with pytest.raises(SourceError, match=rf"{VIDEO}: no intrinsics"):
        open_scenefun3d(seq_dir)

    seq_dir = make_sequence(tmp_path / "d")
    (seq_dir / "wide" / f"{VIDEO}_100.050.png").write_bytes(b"\x89PNG garbage")
    with pytest.raises(SourceError, match=rf"frame 1: cannot decode rgb image .*{VIDEO}_100\.050\.png"):
        open_scenefun3d(seq_dir).frame(1)

    seq_dir = make_sequence(tmp_path / "f")
    write_rgb(seq_dir / "wide" / "frame_9.png", 0)
    (seq_dir / "wide_intrinsics" / "frame_9.pincam").write_text(f"{W} {H} 50 50 31.5 23.5\n")
    assert cv2.imwrite(str(seq_dir / "highres_depth" / "frame_9.png"), np.zeros((H, W), np.uint16))
    assert open_scenefun3d(seq_dir).stamp_source == "index"
    with pytest.raises(SourceError, match=r"frame_9\.png has no '<video>_<seconds>' stamp"):
        open_scenefun3d(seq_dir, SceneFun3DConfig(stamps=SceneFun3DStamps.FILENAME))
