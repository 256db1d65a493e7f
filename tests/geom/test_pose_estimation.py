"""Descriptor matching, PnP RANSAC and the pixel + depth Gauss-Newton refinement."""

from __future__ import annotations

import numpy as np
import pytest

from fslam.geom import exp_se3, inv_T, transform_points
from fslam.geom.camera import project_points
from fslam.geom.features import FeatureSet, PoseSolverParams, appearance_pose, guided_pose
from fslam.geom.matching import guided_matches, hamming, ratio_matches
from fslam.geom.pnp import FeatureResidualModel, feature_block, pnp_ransac
from fslam.msgs import CameraIntrinsics

CAM = CameraIntrinsics(640, 480, 535.4, 539.2, 320.1, 247.6)


def _scene(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.c_[rng.uniform(-1.5, 1.5, n), rng.uniform(-1.0, 1.0, n), rng.uniform(1.5, 4.0, n)]


def test_hamming_counts_bits() -> None:
    """Hamming distances equal the number of differing bits, for ORB-sized and other descriptors."""
    rng = np.random.default_rng(0)
    for nbytes in (32, 5):
        a = rng.integers(0, 256, (40, nbytes), dtype=np.uint8)
        b = rng.integers(0, 256, (40, nbytes), dtype=np.uint8)
        ref = np.unpackbits(a ^ b, axis=1).sum(axis=1)
        np.testing.assert_array_equal(hamming(a, b), ref)


def test_ratio_matches_are_one_to_one_and_correct() -> None:
    """Noisy copies of shuffled descriptors are matched back to their originals, one to one."""
    rng = np.random.default_rng(1)
    a = rng.integers(0, 256, (300, 32), dtype=np.uint8)
    perm = rng.permutation(300)
    flips = np.packbits(rng.random((300, 256)) < 0.05, axis=1)
    b = a[perm] ^ flips
    m = ratio_matches(a, b, ratio=0.8, max_distance=64)
    assert len(m) > 280
    assert len(set(m.idx_b.tolist())) == len(m)
    np.testing.assert_array_equal(perm[m.idx_b], m.idx_a)


def test_guided_matches_use_position_and_descriptor() -> None:
    """Guided matching finds the keypoint near the prediction with the closest descriptor."""
    rng = np.random.default_rng(2)
    desc = rng.integers(0, 256, (50, 32), dtype=np.uint8)
    kp_b = rng.uniform(0, 600, (50, 2))
    pred = kp_b + rng.normal(0, 2.0, (50, 2))
    m = guided_matches(pred, desc, kp_b, desc.copy(), radius_px=8.0, max_distance=10, ratio=1.0)
    np.testing.assert_array_equal(m.idx_a, m.idx_b)
    assert len(m) == 50
    far = guided_matches(pred + 100.0, desc, kp_b, desc, radius_px=8.0, max_distance=10, ratio=1.0)
    assert len(far) < 5


def test_feature_jacobian_matches_finite_differences() -> None:
    """The analytic Jacobian of the pixel + depth residual equals central differences."""
    X = _scene(8, 3)
    T = exp_se3(np.array([0.05, -0.02, 0.03, 0.1, -0.05, 0.2]))
    uv, _ = project_points(transform_points(T, X), CAM)
    z = transform_points(T, X)[:, 2] + 0.01
    z[2] = 0.0
    model = FeatureResidualModel()
    blk = feature_block(T, X, uv + 3.0, z, CAM, model)
    num = np.zeros_like(blk.J)
    for k in range(6):
        e = np.zeros(6)
        e[k] = 1e-6
        num[:, :, k] = (
            feature_block(exp_se3(e) @ T, X, uv + 3.0, z, CAM, model).r
            - feature_block(exp_se3(-e) @ T, X, uv + 3.0, z, CAM, model).r
        ) / 2e-6
    np.testing.assert_allclose(blk.J, num, atol=1e-5 * np.abs(blk.J).max())


def test_pnp_ransac_rejects_outliers_and_is_seeded() -> None:
    """Seeded PnP RANSAC recovers the pose with 40 % outliers, identically on every call."""
    X = _scene(200, 4)
    T_cam_ref = exp_se3(np.array([0.1, 0.2, -0.05, 0.3, -0.1, 0.2]))
    uv, _ = project_points(transform_points(T_cam_ref, X), CAM)
    rng = np.random.default_rng(5)
    out = rng.random(200) < 0.4
    uv[out] = rng.uniform(0, 600, (out.sum(), 2))
    kw = dict(iterations=500, reproj_px=2.0, confidence=0.999, min_inliers=20, seed=7)
    r1 = pnp_ransac(X, uv, CAM, **kw)
    r2 = pnp_ransac(X, uv, CAM, **kw)
    assert r1.ok
    np.testing.assert_allclose(r1.T_cam_ref, T_cam_ref, atol=1e-6)
    assert r1.T_cam_ref.tobytes() == r2.T_cam_ref.tobytes()
    assert not r1.inliers[out].any() and r1.inliers[~out].mean() > 0.95


def _feature_set(X_cam: np.ndarray, uv: np.ndarray, desc: np.ndarray) -> FeatureSet:
    return FeatureSet.from_arrays(uv, desc, X_cam)


@pytest.mark.parametrize("noise_px", [0.0, 1.0])
def test_appearance_then_guided_pose(noise_px: float) -> None:
    """Ratio matching + PnP + guided refinement recover a relative pose with pixel and depth noise."""
    rng = np.random.default_rng(6)
    X_ref = _scene(400, 7)
    desc = rng.integers(0, 256, (400, 32), dtype=np.uint8)
    uv_ref, _ = project_points(X_ref, CAM)
    T_cam_ref = exp_se3(np.array([0.02, -0.1, 0.03, 0.15, 0.02, -0.1]))
    X_cur = transform_points(T_cam_ref, X_ref)
    uv_cur, _ = project_points(X_cur, CAM)
    uv_cur += rng.normal(0, noise_px, uv_cur.shape) if noise_px else 0.0
    X_cur_noisy = X_cur * (1 + rng.normal(0, 0.002, (400, 1))) if noise_px else X_cur
    order = rng.permutation(400)
    ref = _feature_set(X_ref, uv_ref, desc)
    cur = _feature_set(X_cur_noisy[order], uv_cur[order], desc[order])
    params = PoseSolverParams()
    T0, n = appearance_pose(ref, cur, CAM, params)
    assert T0 is not None and n > 350
    est = guided_pose(ref, cur, CAM, T0, params)
    err = inv_T(T_cam_ref) @ est.T_cam_ref
    assert np.linalg.norm(err[:3, 3]) < (1e-9 if noise_px == 0 else 5e-3)
    assert est.n_inliers > 350
