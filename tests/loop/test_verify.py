"""Geometric verification of keyframe pairs from recorded features only."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fslam.geom import exp_so3, inv_T, make_T, rotation_angle_rad
from fslam.loop import LoopError
from fslam.loop.verify import RejectReason, VerifyConfig, VerifyMethod, verify_pair
from fslam.msgs import CameraIntrinsics, KeyframeFeatures
from fslam.track import RgbdTrackerConfig, extract_features
from fslam.track.synthetic import make_room, render_box_room, synthetic_rgbd_sequence


@pytest.fixture(scope="module")
def views() -> tuple[CameraIntrinsics, dict[str, tuple[KeyframeFeatures, np.ndarray]]]:
    """Keyframe features of three views of the synthetic room with their true poses."""
    camera, frames = synthetic_rgbd_sequence(1)
    room = make_room(seed=0)
    poses = {
        "a": frames[0].T_world_cam,
        "b": make_T(exp_so3(np.array([0.02, 0.15, 0.0])), np.array([0.25, 0.05, 0.3])),
        "away": make_T(exp_so3(np.array([0.0, np.pi, 0.0])), np.array([0.2, 0.0, 0.5])),
    }
    out = {}
    for i, (name, T) in enumerate(poses.items()):
        f = render_box_room(T, camera, room)
        uv, desc, pts = extract_features(f.rgb, f.depth_m, camera, RgbdTrackerConfig())
        out[name] = (KeyframeFeatures(i, i, i, uv, desc, pts, camera, "orb"), T)
    return camera, out


@pytest.mark.parametrize("method", list(VerifyMethod))
def test_overlapping_pair_is_accepted_with_accurate_pose(views, method: VerifyMethod) -> None:
    """Two views 0.4 m / 9° apart verify, and T_a_b matches the truth within 1 cm / 0.3°."""
    _, v = views
    (fa, Ta), (fb, Tb) = v["a"], v["b"]
    res = verify_pair(fa, fb, VerifyConfig(method=method))
    assert res.accepted and res.reason is RejectReason.ACCEPTED, res.detail
    assert (res.kf_a, res.kf_b) == (0, 1)
    assert res.n_inliers >= 100 and 0.3 <= res.inlier_frac <= 1.0
    E = inv_T(inv_T(Ta) @ Tb) @ res.T_a_b
    assert np.linalg.norm(E[:3, 3]) < 0.01
    assert np.degrees(rotation_angle_rad(E[:3, :3])) < 0.3
    if method is VerifyMethod.PNP:
        assert res.direction_trans_m < 0.01


def test_pair_without_overlap_is_rejected_with_a_reason(views) -> None:
    """Views of opposite walls do not verify; the reason says which test failed."""
    _, v = views
    res = verify_pair(v["a"][0], v["away"][0])
    assert not res.accepted
    assert res.reason in (
        RejectReason.TOO_FEW_MATCHES,
        RejectReason.NO_CONSENSUS,
        RejectReason.TOO_FEW_INLIERS,
    )
    assert res.detail


def test_strict_thresholds_reject_with_the_failing_test(views) -> None:
    """A pair that passes by default is rejected by raised thresholds, naming the threshold."""
    _, v = views
    fa, fb = v["a"][0], v["b"][0]
    assert verify_pair(fa, fb, VerifyConfig(min_inliers=100000)).reason is RejectReason.TOO_FEW_FEATURES
    res = verify_pair(fa, fb, VerifyConfig(min_match_frac=0.99))
    assert res.reason is RejectReason.LOW_MATCH_FRACTION and not res.accepted


def test_verification_is_deterministic(views) -> None:
    """Verifying the same pair twice gives the same bytes."""
    _, v = views
    r1 = verify_pair(v["a"][0], v["b"][0])
    r2 = verify_pair(v["a"][0], v["b"][0])
    assert r1.T_a_b.tobytes() == r2.T_a_b.tobytes() and r1.n_inliers == r2.n_inliers


def test_malformed_features_raise(views) -> None:
    """Inconsistent arrays or different cameras raise LoopError naming the keyframe."""
    _, v = views
    fa = v["a"][0]
    broken = replace(fa, kf_id=7, descriptors=fa.descriptors[:10])
    with pytest.raises(LoopError, match="keyframe 7"):
        verify_pair(broken, v["b"][0])
    other = replace(v["b"][0], camera=CameraIntrinsics(640, 480, 500.0, 500.0, 320.0, 240.0))
    with pytest.raises(LoopError, match="different intrinsics"):
        verify_pair(fa, other)
