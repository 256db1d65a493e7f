"""The optimize stage on hand-built messages: backbone covariances, partial pose updates, the gate."""

from __future__ import annotations

import numpy as np
import pytest

from fslam.eval.log_eval import keyframe_poses
from fslam.geom import exp_se3, inv_T, make_T
from fslam.map.nodes import KeyframePoses
from fslam.msgs import (
    PoseUpdate,
    TrackingResult,
    TrackStatus,
    Verification,
    VerificationResult,
)
from fslam.pipeline.cassette import Cassette, CassetteMode
from fslam.pipeline.stage import StageContext, StageEnv
from fslam.pipeline.stages.optimize import CovarianceSource, OptimizeConfig, OptimizeStage, PoseUpdateMode
from fslam.track.ground_truth import GroundTruthBackbone, GroundTruthConfig
from fslam.viz.trajectories import PoseBook


def _circle(n_frames: int, radius_m: float, laps: float) -> list[np.ndarray]:
    """Camera poses on a horizontal circle, looking along the path (y up)."""
    out = []
    for i in range(n_frames):
        a = 2 * np.pi * laps * i / n_frames
        R = exp_se3(np.array([0.0, -a, 0.0, 0.0, 0.0, 0.0]))[:3, :3]
        out.append(make_T(R, np.array([radius_m * np.cos(a), 0.0, radius_m * np.sin(a)])))
    return out


def _noise(rng: np.random.Generator, rot_rad: float, trans_m: float) -> np.ndarray:
    return exp_se3(np.concatenate([rng.normal(0, rot_rad, 3), rng.normal(0, trans_m, 3)]))


def _tracks(truth: list[np.ndarray], cfg: GroundTruthConfig, seed: int = 0) -> list[TrackingResult]:
    gt = GroundTruthBackbone(cfg, np.random.default_rng(seed))
    out = []
    for i, T in enumerate(truth):
        s = gt.step(T)
        status = TrackStatus.INIT if i == 0 else TrackStatus.OK
        out.append(
            TrackingResult(
                i,
                i * 1000,
                s.kf_id,
                s.new_kf_id,
                s.is_keyframe,
                s.T_kf_cam,
                s.T_world_cam,
                status,
                0,
                0,
                1.0,
                -1,
                "gt",
                s.information,
            )
        )
    return out


def _loop_at(
    tracks: list[TrackingResult],
    truth: list[np.ndarray],
    rng: np.random.Generator,
    *,
    min_gap: int,
    every: int,
    sigma_rot_rad: float,
    sigma_trans_m: float,
) -> dict[int, VerificationResult]:
    """Verified loops from later keyframes to the nearest earlier keyframe at least ``min_gap`` back,
    measured with noise of the stated sigmas and carrying the matching information."""
    kf_frame = {t.new_kf_id: t.frame for t in tracks if t.is_keyframe}
    info = np.diag([sigma_rot_rad**-2] * 3 + [sigma_trans_m**-2] * 3)
    out = {}
    kfs = sorted(kf_frame)
    for q in kfs[min_gap::every]:
        pq = truth[kf_frame[q]][:3, 3]
        m = min(kfs[: q - min_gap + 1], key=lambda k: float(np.linalg.norm(truth[kf_frame[k]][:3, 3] - pq)))
        T_q_m = inv_T(truth[kf_frame[q]]) @ truth[kf_frame[m]] @ _noise(rng, sigma_rot_rad, sigma_trans_m)
        v = Verification(q, m, True, 100, 80, 0.8, T_q_m, "accepted", "", (), info)
        out[kf_frame[q]] = VerificationResult(kf_frame[q], kf_frame[q] * 1000, q, (v,))
    return out


def _run(
    cfg: OptimizeConfig, tracks: list[TrackingResult], loops: dict[int, VerificationResult]
) -> list[PoseUpdate]:
    stage = OptimizeStage(cfg, StageEnv(0, False))
    cassette = Cassette(CassetteMode.REPLAY)
    rng = np.random.default_rng(0)
    updates = []
    for t in tracks:
        inputs: dict[str, object] = {"/track/result": t}
        if t.frame in loops:
            inputs["/loop/verification"] = loops[t.frame]
        out = stage.step(StageContext(t.frame, t.stamp_ns, inputs, {}, rng, "optimize", cassette))
        if "/optimize/poses" in out:
            updates.append(out["/optimize/poses"])
    return updates


def _ate_m(tracks: list[TrackingResult], updates: list[PoseUpdate], truth: list[np.ndarray]) -> float:
    poses = keyframe_poses(tracks, updates)
    kf_frame = {t.new_kf_id: t.frame for t in tracks if t.is_keyframe}
    err = [np.linalg.norm(poses[k].t - truth[f][:3, 3]) for k, f in kf_frame.items()]
    return float(np.sqrt(np.mean(np.square(err))))


@pytest.fixture(scope="module")
def exact_case() -> tuple[list[np.ndarray], list[TrackingResult], dict[int, VerificationResult]]:
    """Two laps of a 1.5 m circle with the exact ground-truth backbone, and loops measured with 5 mm /
    5 mrad errors from the second lap back to the first."""
    truth = _circle(240, 1.5, 2.0)
    tracks = _tracks(truth, GroundTruthConfig())
    loops = _loop_at(
        tracks, truth, np.random.default_rng(7), min_gap=20, every=3, sigma_rot_rad=0.005, sigma_trans_m=0.005
    )
    return truth, tracks, loops


def test_exact_ground_truth_plus_loops_keeps_ate_at_zero(exact_case: tuple) -> None:
    """With the backbone's covariances (tight for exact ground truth, the verification's for loops),
    noisy loops leave an exact trajectory exact (ATE below 0.1 mm); the fixed sigmas let them bend it."""
    truth, tracks, loops = exact_case
    assert len(loops) >= 5
    for gate in (True, False):
        updates = _run(OptimizeConfig(loop_gate=gate), tracks, loops)
        assert updates and updates[-1].n_loop_factors == len(loops)
        assert _ate_m(tracks, updates, truth) < 1e-4
    fixed = _run(OptimizeConfig(covariance=CovarianceSource.CONFIG), tracks, loops)
    assert _ate_m(tracks, fixed, truth) > 5e-4


def test_the_ground_truth_backbone_reports_its_drift_as_information() -> None:
    """Exact: the configured tight sigma; with drift: the accumulated random-walk variance."""
    truth = _circle(40, 1.5, 0.5)
    exact = [t for t in _tracks(truth, GroundTruthConfig()) if t.is_keyframe and t.frame]
    assert exact and all(np.allclose(t.odom_information, np.eye(6) * 1e12) for t in exact)
    cfg = GroundTruthConfig(drift_rot_rad_per_frame=0.001, drift_trans_m_per_frame=0.002)
    drift = [t for t in _tracks(truth, cfg) if t.is_keyframe and t.frame]
    frames = [t.frame for t in _tracks(truth, cfg) if t.is_keyframe]
    for t, f0, f1 in zip(drift, frames, frames[1:], strict=False):
        n = f1 - f0
        np.testing.assert_allclose(np.diag(t.odom_information), [1 / (n * 1e-6)] * 3 + [1 / (n * 4e-6)] * 3)


@pytest.fixture(scope="module")
def drift_case() -> tuple[list[TrackingResult], dict[int, VerificationResult]]:
    """Three laps with a drifting ground-truth backbone and loops every fourth keyframe."""
    truth = _circle(300, 1.5, 3.0)
    cfg = GroundTruthConfig(drift_rot_rad_per_m=0.02, drift_trans_per_m=0.02)
    tracks = _tracks(truth, cfg, seed=3)
    loops = _loop_at(
        tracks, truth, np.random.default_rng(1), min_gap=20, every=4, sigma_rot_rad=0.003, sigma_trans_m=0.005
    )
    return tracks, loops


def test_partial_updates_rebuild_the_full_solution(drift_case: tuple) -> None:
    """After every update, the poses rebuilt from the partial updates equal (bit for bit) those from
    full updates, for the eval's rule, the viewer's PoseBook and the map stage's keyframe poses; the
    partial updates hold fewer keyframes, and each holds the new keyframes."""
    tracks, loops = drift_case
    part = _run(OptimizeConfig(), tracks, loops)
    full = _run(OptimizeConfig(pose_updates=PoseUpdateMode.ALL), tracks, loops)
    assert len(part) == len(full) >= 10
    assert sum(len(u.kf_ids) for u in part) < 0.9 * sum(len(u.kf_ids) for u in full)
    book_p, book_f = PoseBook(), PoseBook()
    kp_p, kp_f = KeyframePoses(), KeyframePoses()
    seen: set[int] = set()
    for i, (up, uf) in enumerate(zip(part, full, strict=True)):
        assert up.n_graph_keyframes == len(uf.kf_ids)
        assert set(uf.kf_ids) - seen <= set(up.kf_ids)
        seen |= set(uf.kf_ids)
        before = [t for t in tracks if t.frame <= up.frame]
        a, b = keyframe_poses(before, part[: i + 1]), keyframe_poses(before, full[: i + 1])
        assert a.keys() == b.keys()
        for k in a:
            assert np.array_equal(a[k].matrix(), b[k].matrix()) and a[k].scale == b[k].scale
        for t in tracks:
            if part[i - 1].frame < t.frame <= up.frame if i else t.frame <= up.frame:
                book_p.add_track(t)
                book_f.add_track(t)
                if t.is_keyframe:
                    kp_p.add_keyframe(t.new_kf_id, t.kf_id, t.T_kf_cam, t.T_world_cam)
                    kp_f.add_keyframe(t.new_kf_id, t.kf_id, t.T_kf_cam, t.T_world_cam)
        book_p.add_update(up)
        book_f.add_update(uf)
        kp_p.apply(up)
        kp_f.apply(uf)
        for k, T in book_f.poses.items():
            assert np.array_equal(book_p.poses[k].matrix(), T.matrix())
        for k in kp_f.latest:
            assert np.array_equal(kp_p.latest[k], kp_f.latest[k])


def test_partial_updates_apply_to_the_ground_truth_backbone(drift_case: tuple) -> None:
    """The track stage's feedback: a backbone fed the partial updates ends with the keyframe poses of
    one fed the full updates."""
    tracks, loops = drift_case
    part = _run(OptimizeConfig(), tracks, loops)
    full = _run(OptimizeConfig(pose_updates=PoseUpdateMode.ALL), tracks, loops)
    truth = _circle(300, 1.5, 3.0)
    cfg = GroundTruthConfig(drift_rot_rad_per_m=0.02, drift_trans_per_m=0.02)
    backbones = [GroundTruthBackbone(cfg, np.random.default_rng(3)) for _ in range(2)]
    by_frame = [{u.apply_at_frame: u for u in ups} for ups in (part, full)]
    for i, T in enumerate(truth):
        for gt, ups in zip(backbones, by_frame, strict=True):
            if i in ups:
                gt.update_keyframe_poses(list(ups[i].kf_ids), ups[i].T_world_kf)
            gt.step(T)
    n_kf = len(backbones[1]._kf_world)
    for k in range(n_kf):
        assert np.array_equal(backbones[0].keyframe_pose(k), backbones[1].keyframe_pose(k))


def test_no_unverified_candidate_becomes_a_factor(exact_case: tuple) -> None:
    """A verification that failed (or was refused by the audition) never reaches the gate or the graph,
    even when its pose would be perfectly consistent; the accepted one next to it does."""
    _truth, tracks, loops = exact_case
    q_frame = min(loops)
    good = loops[q_frame].results[0]
    bad = Verification(
        good.kf_query, good.kf_match - 1, False, 100, 10, 0.1, good.T_query_match, "audition", ""
    )
    mixed = {q_frame: VerificationResult(q_frame, q_frame * 1000, good.kf_query, (bad, good))}
    stage = OptimizeStage(OptimizeConfig(), StageEnv(0, False))
    cassette = Cassette(CassetteMode.REPLAY)
    decisions, updates = [], []
    for t in tracks[: q_frame + 1]:
        inputs: dict[str, object] = {"/track/result": t}
        if t.frame in mixed:
            inputs["/loop/verification"] = mixed[t.frame]
        out = stage.step(
            StageContext(t.frame, t.stamp_ns, inputs, {}, np.random.default_rng(0), "optimize", cassette)
        )
        decisions += [d for s in [out.get("/optimize/loops")] if s is not None for d in s.decisions]
        updates += [out["/optimize/poses"]] if "/optimize/poses" in out else []
    assert [(d.kf_query, d.kf_match) for d in decisions] == [(good.kf_query, good.kf_match)]
    assert stage.graph.n_loops == 1
    assert updates and updates[-1].loop_pairs.tolist() == [[good.kf_query, good.kf_match]]
