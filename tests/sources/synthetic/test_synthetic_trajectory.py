"""Camera trajectories: valid poses, smooth motion, free space, and revisits."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from fslam.sources.synthetic import (
    RevisitView,
    SceneConfig,
    TrajectoryConfig,
    generate_scene,
    make_trajectory,
)


@pytest.fixture(scope="module")
def scene():
    return generate_scene(SceneConfig(), 0)


def _angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return math.degrees(math.acos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1.0, 1.0)))


def test_poses_stamps_and_free_space(scene) -> None:
    cfg = TrajectoryConfig(num_frames=300, fps=30.0, start_stamp_ns=5_000)
    traj = make_trajectory(scene, cfg, 0)
    assert len(traj) == 300
    stamps = np.array([s for s, _ in traj])
    assert stamps[0] == 5_000 and np.all(np.diff(stamps) > 0)
    assert np.all(np.abs(np.diff(stamps) - 1e9 / 30) <= 1)
    room = np.array(scene.room_size_m)
    big = [
        n for n in scene.nodes if n.parent_id is None and (np.array(n.box_max_m) - n.box_min_m).min() > 0.2
    ]
    for _, T in traj:
        assert T.shape == (4, 4) and T.dtype == np.float64
        R, p = T[:3, :3], T[:3, 3]
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.linalg.det(R) == pytest.approx(1.0)
        assert np.allclose(T[3], [0, 0, 0, 1])
        assert np.all(p[:2] >= cfg.wall_margin_m - 1e-6) and np.all(
            p[:2] <= room[:2] - cfg.wall_margin_m + 1e-6
        )
        assert 0.2 <= p[2] <= room[2] - 0.2
        assert R[:, 1] @ np.array([0.0, 0.0, 1.0]) < -0.5  # camera y points (mostly) down
        for n in big:
            inside = np.all(p >= np.array(n.box_min_m)) and np.all(p <= np.array(n.box_max_m))
            assert not inside, f"camera inside {n.label}"


def test_motion_is_smooth(scene) -> None:
    traj = make_trajectory(scene, TrajectoryConfig(num_frames=600), 0)
    P = np.array([T[:3, 3] for _, T in traj])
    step = np.linalg.norm(np.diff(P, axis=0), axis=1)
    assert step.max() < 0.05  # < 1.5 m/s at 30 fps
    rot = [_angle(a[1][:3, :3], b[1][:3, :3]) for a, b in itertools.pairwise(traj)]
    assert max(rot) < 3.0  # degrees per frame
    accel = np.linalg.norm(np.diff(P, n=2, axis=0), axis=1)
    assert accel.max() < 0.01  # no jumps in velocity
    assert np.linalg.norm(P.max(0) - P.min(0)) > 2.0  # it actually goes around the room


def _forward(T: np.ndarray) -> np.ndarray:
    return T[:3, 2]


def test_same_view_revisit_returns_to_the_start(scene) -> None:
    traj = make_trajectory(
        scene, TrajectoryConfig(num_frames=400, revisits=1, jitter_m=0.0, jitter_rad=0.0), 0
    )
    last = traj[-1][1]
    early = [T for _, T in traj[: len(traj) // 4]]
    best = min(early, key=lambda T: np.linalg.norm(T[:3, 3] - last[:3, 3]))
    assert np.linalg.norm(best[:3, 3] - last[:3, 3]) < 0.1
    assert _angle(best[:3, :3], last[:3, :3]) < 5.0
    # and in between it went elsewhere
    mid = np.array([T[:3, 3] for _, T in traj[len(traj) // 3 : 2 * len(traj) // 3]])
    assert np.linalg.norm(mid - last[:3, 3], axis=1).min() > 1.0


def test_different_view_revisit_looks_at_the_same_place_from_elsewhere(scene) -> None:
    cfg = TrajectoryConfig(
        num_frames=400, revisits=1, revisit_view=RevisitView.DIFFERENT, jitter_m=0.0, jitter_rad=0.0
    )
    traj = make_trajectory(scene, cfg, 0)
    centre = np.array(scene.room_size_m[:2]) / 2
    first = min(
        scene.points_of_interest,
        key=lambda p: math.atan2(p.target_m[1] - centre[1], p.target_m[0] - centre[0]),
    )
    target = np.array(first.target_m)
    last = traj[-1][1]
    # the last frame looks straight at the first point of interest ...
    to_t = target - last[:3, 3]
    assert np.linalg.norm(np.cross(_forward(last), to_t / np.linalg.norm(to_t))) < 1e-6
    # ... as did the first frame, but from a clearly different place and direction
    T0 = traj[0][1]
    to_t0 = target - T0[:3, 3]
    assert np.linalg.norm(np.cross(_forward(T0), to_t0 / np.linalg.norm(to_t0))) < 1e-6
    assert np.linalg.norm(T0[:3, 3] - last[:3, 3]) > 0.5
    assert _angle(T0[:3, :3], last[:3, :3]) > 25.0


def test_same_seed_same_trajectory(scene) -> None:
    cfg = TrajectoryConfig(num_frames=50)
    a = make_trajectory(scene, cfg, 3)
    b = make_trajectory(scene, cfg, 3)
    c = make_trajectory(scene, cfg, 4)
    assert all(sa == sb and np.array_equal(Ta, Tb) for (sa, Ta), (sb, Tb) in zip(a, b, strict=True))
    assert not all(np.array_equal(Ta, Tc) for (_, Ta), (_, Tc) in zip(a, c, strict=True))


def test_single_frame_and_few_points_of_interest(scene) -> None:
    assert len(make_trajectory(scene, TrajectoryConfig(num_frames=1), 0)) == 1
    few = make_trajectory(scene, TrajectoryConfig(num_frames=30, max_points_of_interest=2, revisits=0), 0)
    assert len(few) == 30
