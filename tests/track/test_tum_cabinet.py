"""The CPU backbone end to end on real data: TUM RGB-D fr3/cabinet (58 Kinect frames, a 359° orbit).

Tracker → keyframes → visual retrieval → geometric verification → pose graph → ATE against the
motion-capture ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from fslam.eval import AteConfig, Trajectory, compute_ate
from fslam.geom import inv_T, rotation_angle_rad
from fslam.loop import BowIndex
from fslam.loop.verify import PairVerification, verify_pair
from fslam.msgs import TrackStatus
from fslam.optimize import PoseGraph, PoseGraphResult
from fslam.sources.tum import TumFrame, open_tum
from fslam.track import RgbdTracker, TrackResult

DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "tum_fr3_cabinet"
VERIFY_TOP_K = 4


@dataclass
class Run:
    frames: list[TumFrame]
    results: list[TrackResult]
    kf_frames: dict[int, int]
    verified: list[PairVerification]
    graph: PoseGraphResult
    odometry_T_world_kf: np.ndarray


def _load() -> list[TumFrame]:
    if not (DATA / "frames.txt").is_file():
        pytest.skip(f"TUM fr3/cabinet data not found at {DATA.resolve()}")
    return list(open_tum(DATA))


def _run_backbone(frames: list[TumFrame]) -> Run:
    cv2.setNumThreads(1)
    bow = BowIndex()
    tracker = RgbdTracker(frames[0].camera, reloc_source=bow)
    graph = PoseGraph()
    results: list[TrackResult] = []
    kf_frames: dict[int, int] = {}
    verified: list[PairVerification] = []
    odom: dict[int, np.ndarray] = {}
    res: PoseGraphResult | None = None
    for f in frames:
        r = tracker.track(f.index, f.stamp_ns, f.rgb, f.depth_m())
        results.append(r)
        if not r.is_keyframe:
            continue
        assert r.features is not None
        k = r.new_kf_id
        kf_frames[k] = f.index
        odom[k] = r.T_world_cam
        graph.add_keyframe(k, r.T_world_cam)
        if r.status is not TrackStatus.INIT:
            graph.add_odometry(r.kf_id, k, r.T_kf_cam)
        for cand in bow.query_and_add(k, r.features.descriptors)[:VERIFY_TOP_K]:
            v = verify_pair(r.features, tracker.keyframes[cand.kf_id])
            if v.accepted:
                verified.append(v)
                graph.add_loop(v.kf_a, v.kf_b, v.T_a_b)
        res = graph.optimize()
    assert res is not None
    return Run(frames, results, kf_frames, verified, res, np.stack([odom[k] for k in res.kf_ids]))


@pytest.fixture(scope="module")
def run() -> Run:
    """The backbone over the whole sequence, once."""
    return _run_backbone(_load())


def _gt_rel(frames: list[TumFrame], a: int, b: int) -> np.ndarray:
    Ta, Tb = frames[a].T_world_cam_gt, frames[b].T_world_cam_gt
    assert Ta is not None and Tb is not None
    return inv_T(Ta) @ Tb


def test_tracking_holds_on_every_frame(run: Run) -> None:
    """No frame is lost or needs relocalisation, and each relative pose is within 6 cm / 4° of the truth."""
    assert len(run.results) == 58
    assert run.results[0].status is TrackStatus.INIT
    assert all(r.status is TrackStatus.OK for r in run.results[1:])
    for r in run.results[1:]:
        E = inv_T(_gt_rel(run.frames, run.kf_frames[r.kf_id], r.frame_index)) @ r.T_kf_cam
        assert np.linalg.norm(E[:3, 3]) < 0.06, r.frame_index
        assert np.degrees(rotation_angle_rad(E[:3, :3])) < 4.0, r.frame_index


def test_loop_at_the_end_of_the_orbit_is_found_and_verified(run: Run, record_property) -> None:
    """A verified loop joins the last frames to the first ones; every accepted loop agrees with the truth."""
    pairs = [(run.kf_frames[v.kf_a], run.kf_frames[v.kf_b]) for v in run.verified]
    record_property("verified_loops_frames", pairs)
    assert any(fa >= 52 and fb <= 4 for fa, fb in pairs), pairs
    for v in run.verified:
        E = inv_T(_gt_rel(run.frames, run.kf_frames[v.kf_a], run.kf_frames[v.kf_b])) @ v.T_a_b
        assert np.linalg.norm(E[:3, 3]) < 0.05
        assert np.degrees(rotation_angle_rad(E[:3, :3])) < 4.0
    assert all(lp.accepted and lp.weight > 0.5 for lp in run.graph.loops)


def test_loop_closure_lowers_ate(run: Run, record_property) -> None:
    """Sim(3)-aligned keyframe ATE with loop closure is lower than odometry only."""
    stamps = np.array([run.frames[run.kf_frames[k]].stamp_ns for k in run.graph.kf_ids])
    gt_idx = [run.kf_frames[k] for k in run.graph.kf_ids]
    gt = Trajectory.from_poses(stamps, np.stack([run.frames[i].T_world_cam_gt for i in gt_idx]))
    cfg = AteConfig()
    odo = compute_ate(Trajectory.from_poses(stamps, run.odometry_T_world_kf), gt, cfg)
    loop = compute_ate(Trajectory.from_poses(stamps, run.graph.T_world_kf), gt, cfg)
    record_property("ate_odometry_mm", round(odo.rmse_mm, 1))
    record_property("ate_loop_mm", round(loop.rmse_mm, 1))
    assert odo.n_pairs == loop.n_pairs == len(run.graph.kf_ids)
    assert odo.rmse_mm < 100.0
    assert loop.rmse_mm < odo.rmse_mm - 3.0, (odo.rmse_mm, loop.rmse_mm)


def test_tracker_is_deterministic_on_real_frames() -> None:
    """The tracker on the same real frames twice gives identical results."""
    frames = _load()[:6]
    a = [RgbdTracker(frames[0].camera) for _ in range(2)]
    for f in frames:
        ra, rb = (t.track(f.index, f.stamp_ns, f.rgb, f.depth_m()) for t in a)
        assert ra.T_kf_cam.tobytes() == rb.T_kf_cam.tobytes()
        assert (ra.n_inliers, ra.match_frac, ra.is_keyframe) == (rb.n_inliers, rb.match_frac, rb.is_keyframe)
