"""The RGB-D tracker's information of ``T_kf_cam``: present, positive definite, not overconfident."""

from __future__ import annotations

import numpy as np

from fslam.geom import inv_T
from fslam.geom.se3 import log_se3
from fslam.track import RgbdTracker, RgbdTrackerConfig
from fslam.track.synthetic import synthetic_rgbd_sequence


def test_tracker_information_bounds_its_actual_error() -> None:
    """Against the synthetic room's true poses, εᵀ Λ ε of the tracked ``T_kf_cam`` (right-perturbation
    error) stays within the χ² range of 6 dof on average: the Gauss-Newton information does not claim
    more certainty than the tracker has. Every tracked frame carries a symmetric positive definite
    6×6 information."""
    camera, frames = synthetic_rgbd_sequence(20)
    tracker = RgbdTracker(camera, RgbdTrackerConfig())
    T_world_kf: dict[int, np.ndarray] = {}
    chi2 = []
    for i, f in enumerate(frames):
        r = tracker.track(i, i, f.rgb, f.depth_m)
        if i and r.kf_id in T_world_kf:
            info = r.information
            assert info is not None and info.shape == (6, 6)
            assert np.allclose(info, info.T) and np.linalg.eigvalsh(info)[0] > 0
            T_true = inv_T(T_world_kf[r.kf_id]) @ f.T_world_cam
            e = log_se3(inv_T(T_true) @ r.T_kf_cam)
            chi2.append(float(e @ info @ e))
        if r.is_keyframe:
            T_world_kf[r.new_kf_id] = f.T_world_cam
    assert len(chi2) >= 15
    assert np.mean(chi2) < 12.0, np.round(chi2, 1)
