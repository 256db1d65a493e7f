"""The ground-truth backbone: exact poses, seeded drift, and relative measurements independent of updates."""

from __future__ import annotations

import numpy as np
import pytest

from fslam.errors import ConfigError
from fslam.geom.se3 import exp_se3
from fslam.track.ground_truth import GroundTruthBackbone, GroundTruthConfig


def _path(n: int = 60) -> list[np.ndarray]:
    poses = []
    for i in range(n):
        a = 2 * np.pi * i / n
        poses.append(exp_se3(np.array([0.0, 0.0, a, np.cos(a), np.sin(a), 0.1 * i])))
    return poses


def test_exact_mode_returns_the_ground_truth_bit_for_bit() -> None:
    """No drift configured and no update applied: every pose is the ground truth itself."""
    bb = GroundTruthBackbone(GroundTruthConfig(), np.random.default_rng(0))
    for T in _path():
        s = bb.step(T)
        assert s.T_world_cam.tobytes() == T.tobytes()
    assert bb.exact


def test_relative_measurements_do_not_depend_on_pose_updates() -> None:
    """An optimised keyframe pose moves later world poses but not the measured T_kf_cam."""
    cfg = GroundTruthConfig(drift_trans_per_m=0.02, drift_rot_rad_per_m=0.02)
    a = GroundTruthBackbone(cfg, np.random.default_rng(3))
    b = GroundTruthBackbone(cfg, np.random.default_rng(3))
    shift = np.eye(4)
    shift[:3, 3] = [0.5, -0.2, 0.1]
    updated = False
    for T in _path():
        sa, sb = a.step(T), b.step(T)
        np.testing.assert_allclose(sa.T_kf_cam, sb.T_kf_cam, atol=1e-12)
        assert (sa.kf_id, sa.new_kf_id) == (sb.kf_id, sb.new_kf_id)
        if updated:
            np.testing.assert_allclose(sb.T_world_cam, b.keyframe_pose(sb.kf_id) @ sb.T_kf_cam, atol=1e-12)
        if sa.new_kf_id == 3 and not updated:
            b.update_keyframe_poses([3], [shift @ b.keyframe_pose(3)])
            updated = True
    assert updated
    np.testing.assert_allclose(
        b.step(_path()[-1]).T_world_cam[:3, 3] - a.step(_path()[-1]).T_world_cam[:3, 3],
        [0.5, -0.2, 0.1],
        atol=0.05,
    )


def test_drift_accumulates_and_is_seeded() -> None:
    """Configured drift grows along the path; the same seed gives the same poses, another seed others."""
    cfg = GroundTruthConfig(drift_trans_per_m=0.03, drift_rot_rad_per_m=0.03)

    def run(seed: int) -> list[np.ndarray]:
        bb = GroundTruthBackbone(cfg, np.random.default_rng(seed))
        return [bb.step(T).T_world_cam for T in _path()]

    gt = _path()
    r0, r0b, r1 = run(0), run(0), run(1)
    err = [float(np.linalg.norm(e[:3, 3] - g[:3, 3])) for e, g in zip(r0, gt, strict=True)]
    assert err[0] == 0.0 and max(err[-10:]) > 5 * max(err[:5]) and max(err) > 0.05
    assert all(x.tobytes() == y.tobytes() for x, y in zip(r0, r0b, strict=True))
    assert any(x.tobytes() != y.tobytes() for x, y in zip(r0, r1, strict=True))


def test_negative_drift_is_refused() -> None:
    """A negative sigma names the key."""
    with pytest.raises(ConfigError, match=r"track\.drift_trans_per_m"):
        GroundTruthConfig(drift_trans_per_m=-0.1)
