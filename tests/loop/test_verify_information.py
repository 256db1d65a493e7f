"""The verification's information matrix: consistent with the actual error of ``T_a_b``."""

from __future__ import annotations

import numpy as np
import pytest

from fslam.geom import exp_so3, inv_T, make_T
from fslam.geom.se3 import log_se3, transform_points
from fslam.loop.verify import VerifyConfig, VerifyMethod, verify_pair
from fslam.msgs import CameraIntrinsics, KeyframeFeatures

CAMERA = CameraIntrinsics(width=640, height=480, fx=500.0, fy=500.0, cx=320.0, cy=240.0)


def _views(
    rng: np.random.Generator, T_a_b: np.ndarray, cfg: VerifyConfig, n: int = 250
) -> tuple[KeyframeFeatures, KeyframeFeatures]:
    """One set of 3D points seen from keyframes a and b, with pixel and depth noise of the
    verification's own model (``sigma_px``, ``σ(z) = depth_sigma_m + depth_sigma_quad z²``) on both."""
    P_a = np.column_stack([rng.uniform(-1.5, 1.5, n), rng.uniform(-1.0, 1.0, n), rng.uniform(1.5, 3.5, n)])
    desc = rng.integers(0, 256, (n, 32), dtype=np.uint8)
    feats = []
    for i, P in enumerate((P_a, transform_points(inv_T(T_a_b), P_a))):
        uv = np.column_stack(
            [CAMERA.fx * P[:, 0] / P[:, 2] + CAMERA.cx, CAMERA.fy * P[:, 1] / P[:, 2] + CAMERA.cy]
        )
        uv += rng.normal(0.0, cfg.sigma_px, uv.shape)
        z = P[:, 2] + rng.normal(0.0, 1.0, n) * (cfg.depth_sigma_m + cfg.depth_sigma_quad * P[:, 2] ** 2)
        pts = np.column_stack(
            [(uv[:, 0] - CAMERA.cx) / CAMERA.fx * z, (uv[:, 1] - CAMERA.cy) / CAMERA.fy * z, z]
        )
        feats.append(KeyframeFeatures(i, i, i, uv, desc, pts, CAMERA, "orb"))
    return feats[0], feats[1]


@pytest.mark.parametrize("method", list(VerifyMethod))
def test_information_matches_the_error_of_the_loop_measurement(method: VerifyMethod) -> None:
    """Over noisy trials, the right-perturbation error ε = Log(T_true⁻¹ T_a_b) has εᵀ Λ ε averaging
    about 6 (χ², 6 dof): the information has the right scale, order and frame. The same errors
    measured in the wrong frame (a left perturbation) do not fit, since the pair is far apart."""
    cfg = VerifyConfig(method=method)
    T_true = make_T(exp_so3(np.array([0.05, 0.6, -0.1])), np.array([0.8, -0.1, 0.4]))
    rng = np.random.default_rng(5)
    chi2, chi2_left = [], []
    for _ in range(15):
        a, b = _views(rng, T_true, cfg)
        res = verify_pair(a, b, cfg)
        assert res.accepted, res.detail
        info = res.information_ab
        assert info is not None and info.shape == (6, 6)
        assert np.allclose(info, info.T) and np.linalg.eigvalsh(info)[0] > 0
        eps = log_se3(inv_T(T_true) @ res.T_a_b)
        eps_left = log_se3(res.T_a_b @ inv_T(T_true))
        chi2.append(float(eps @ info @ eps))
        chi2_left.append(float(eps_left @ info @ eps_left))
    assert 2.5 < np.mean(chi2) < 15.0, np.mean(chi2)
    assert np.mean(chi2_left) > 2 * np.mean(chi2)
