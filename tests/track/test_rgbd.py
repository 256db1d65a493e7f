"""The CPU RGB-D tracker on the ray-cast synthetic room (exact ground truth)."""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest

from fslam.config import ConfigError
from fslam.geom import exp_so3, inv_T, make_T, rotation_angle_rad
from fslam.loop import BowConfig, BowIndex
from fslam.msgs import TrackStatus, messages_equal, pointmap_from_depth
from fslam.track import RgbdTracker, RgbdTrackerConfig, TrackError, TrackResult, rgbd_pointmap
from fslam.track.bench import bench_tracking
from fslam.track.synthetic import SyntheticFrame, make_room, render_box_room, synthetic_rgbd_sequence


@pytest.fixture(scope="module")
def room() -> tuple:
    """A 24-frame synthetic orbit (about 2 cm and 1.2° per frame)."""
    return synthetic_rgbd_sequence(24)


def _run(camera, frames: list[SyntheticFrame], config: RgbdTrackerConfig | None = None) -> list[TrackResult]:
    tracker = RgbdTracker(camera, config)
    return [tracker.track(i, 1000 * i, f.rgb, f.depth_m) for i, f in enumerate(frames)]


def test_tracks_synthetic_orbit_accurately(room: tuple) -> None:
    """Every frame tracks; world poses stay within 5 mm / 0.2° of the truth (first frame = world)."""
    camera, frames = room
    results = _run(camera, frames)
    assert results[0].status is TrackStatus.INIT and results[0].is_keyframe
    T0 = frames[0].T_world_cam
    for r, f in zip(results[1:], frames[1:], strict=True):
        assert r.status is TrackStatus.OK
        E = inv_T(inv_T(T0) @ f.T_world_cam) @ r.T_world_cam
        assert np.linalg.norm(E[:3, 3]) < 5e-3, r.frame_index
        assert np.degrees(rotation_angle_rad(E[:3, :3])) < 0.2, r.frame_index
        assert r.n_inliers >= 100 and 0.0 < r.match_frac <= 1.0


def test_keyframe_rule_uses_match_fraction(room: tuple) -> None:
    """A new keyframe is made exactly when the match fraction drops below match_frac_thresh."""
    camera, frames = room
    cfg = RgbdTrackerConfig(match_frac_thresh=0.6, kf_min_inliers=0)
    results = _run(camera, frames, cfg)
    kfs = [r for r in results[1:] if r.is_keyframe]
    assert 1 <= len(kfs) < len(frames) - 1
    for r in results[1:]:
        assert r.is_keyframe == (r.match_frac < 0.6), (r.frame_index, r.match_frac)
        if r.is_keyframe:
            assert r.features is not None and r.features.kf_id == r.new_kf_id
            assert r.new_kf_id > r.kf_id
        else:
            assert r.features is None and r.new_kf_id == -1
    # Frames after a keyframe are measured against it.
    for prev, cur in itertools.pairwise(results):
        if prev.is_keyframe:
            assert cur.kf_id == prev.new_kf_id


def test_keyframe_features_are_compact_and_consistent(room: tuple) -> None:
    """Keyframe features carry keypoints, ORB descriptors and keyframe-frame 3D points (NaN = no depth)."""
    camera, frames = room
    feats = _run(camera, frames[:2])[0].features
    assert feats is not None
    n = len(feats.keypoints_px)
    assert feats.keypoints_px.shape == (n, 2) and feats.keypoints_px.dtype == np.float32
    assert feats.descriptors.shape == (n, 32) and feats.descriptors.dtype == np.uint8
    assert feats.points_kf.shape == (n, 3) and feats.points_kf.dtype == np.float32
    ok = np.all(np.isfinite(feats.points_kf), axis=1)
    assert ok.mean() > 0.8
    z = feats.points_kf[ok, 2]
    u = feats.points_kf[ok, 0] / z * camera.fx + camera.cx
    np.testing.assert_allclose(u, feats.keypoints_px[ok, 0], atol=1e-3)


def test_tracking_is_deterministic(room: tuple) -> None:
    """Two trackers on the same frames give bit-identical results."""
    camera, frames = room
    a = _run(camera, frames[:8])
    b = _run(camera, frames[:8])
    for ra, rb in zip(a, b, strict=True):
        assert ra.T_kf_cam.tobytes() == rb.T_kf_cam.tobytes()
        assert ra.T_world_cam.tobytes() == rb.T_world_cam.tobytes()
        assert (ra.n_matches, ra.n_inliers, ra.match_frac, ra.is_keyframe) == (
            rb.n_matches,
            rb.n_inliers,
            rb.match_frac,
            rb.is_keyframe,
        )
        assert (ra.features is None) == (rb.features is None)
        if ra.features is not None:
            assert messages_equal(ra.features, rb.features)


def test_pointmap_matches_the_message_rule(room: tuple) -> None:
    """The pointmap is bit-identical to fslam.msgs.pointmap_from_depth; confidence is 0 where invalid."""
    camera, frames = room
    depth = frames[3].depth_m.copy()
    depth[:40] = 0.0
    depth[100:110, 200:260] = 9.0
    cfg = RgbdTrackerConfig()
    tracker = RgbdTracker(camera, cfg)
    r = tracker.track(0, 0, frames[3].rgb, depth)
    xyz, valid = pointmap_from_depth(depth, camera, min_depth_m=cfg.min_depth_m, max_depth_m=cfg.max_depth_m)
    assert r.pointmap.dtype == np.float32 and r.pointmap.shape == (camera.height, camera.width, 3)
    assert r.pointmap.tobytes() == xyz.tobytes()
    assert r.confidence.dtype == np.float32
    assert np.all(r.confidence[valid == 0] == 0) and np.all(r.confidence[valid > 0] > 0)
    assert r.confidence.max() <= 1.0
    near, far = (
        rgbd_pointmap(np.full((480, 640), 1.0, np.float32), camera, cfg)[1],
        rgbd_pointmap(np.full((480, 640), 3.0, np.float32), camera, cfg)[1],
    )
    assert np.all(far < near)


def test_relocalises_through_retrieval_after_losing_track(room: tuple) -> None:
    """After turning 80° away and a blank (lost) frame, a view of the start relocalises against an early
    keyframe proposed by the retrieval index, and the frame becomes a keyframe."""
    camera, frames = room
    scene = make_room(seed=0)
    poses = [f.T_world_cam for f in frames[:6]]
    poses += [make_T(exp_so3(np.array([0.0, 0.12 + 0.07 * k, 0.0])), poses[-1][:3, 3]) for k in range(18)]
    bow = BowIndex(BowConfig(train_after_keyframes=3, temporal_gap=0, retrain_budget_per_keyframe=0))
    tracker = RgbdTracker(camera, RgbdTrackerConfig(match_frac_thresh=0.6), reloc_source=bow)
    for i, T in enumerate(poses):
        f = render_box_room(T, camera, scene)
        r = tracker.track(i, i, f.rgb, f.depth_m)
        assert r.status in (TrackStatus.INIT, TrackStatus.OK), i
        if r.is_keyframe:
            assert r.features is not None
            bow.add(r.new_kf_id, r.features.descriptors)
    n_kf = len(tracker.keyframes)
    blank = tracker.track(90, 90, np.zeros_like(frames[0].rgb), np.zeros_like(frames[0].depth_m))
    assert blank.status is TrackStatus.LOST and not blank.is_keyframe and blank.new_kf_id == -1
    assert blank.reloc is not None and blank.reloc.accepted_kf_id == -1
    back = tracker.track(91, 91, frames[2].rgb, frames[2].depth_m)
    assert back.status is TrackStatus.RELOCALIZED and back.is_keyframe and back.new_kf_id == n_kf
    assert back.reloc is not None and back.reloc.accepted_kf_id == back.kf_id
    assert back.kf_id <= 2  # an early keyframe, not one of the recent, turned-away ones
    E = inv_T(inv_T(frames[0].T_world_cam) @ frames[2].T_world_cam) @ back.T_world_cam
    assert np.linalg.norm(E[:3, 3]) < 0.02


def test_bad_inputs_are_rejected(room: tuple) -> None:
    """Wrong image sizes or dtypes raise TrackError naming the frame; bad settings raise ConfigError."""
    camera, frames = room
    tracker = RgbdTracker(camera)
    with pytest.raises(TrackError, match="frame 5: rgb"):
        tracker.track(5, 0, frames[0].rgb[:100], frames[0].depth_m)
    with pytest.raises(TrackError, match="frame 6: depth"):
        tracker.track(6, 0, frames[0].rgb, frames[0].depth_m.astype(np.uint16))
    with pytest.raises(ConfigError, match="match_frac_thresh"):
        RgbdTrackerConfig(match_frac_thresh=1.5)
    with pytest.raises(ConfigError, match="min_depth_m"):
        replace(RgbdTrackerConfig(), min_depth_m=-1.0)


def test_bench_tracking_reports_numbers(room: tuple) -> None:
    """The tracking benchmark returns per-frame timings for a given sequence."""
    camera, frames = room
    b = bench_tracking([(f.rgb, f.depth_m) for f in frames[:4]], camera, repeats=1, source="room")
    assert b.n_frames == 3 and b.threads == 1 and b.width == 640
    assert 0.0 < b.ms_median <= b.ms_p90 * 1.0001 and b.n_lost == 0
