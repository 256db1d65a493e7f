"""SE(3), quaternion and Sim(3) helpers."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from fslam.geom import (
    GeomError,
    R_from_quat_xyzw,
    Sim3,
    T_from_quat_xyzw,
    check_T,
    exp_se3,
    exp_so3,
    inv_T,
    log_se3,
    log_so3,
    quat_xyzw_from_R,
    rotation_angle_rad,
    umeyama,
)


def _random_twists(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xi = rng.normal(size=(n, 6)) * np.array([0.8, 0.8, 0.8, 2.0, 2.0, 2.0])
    return xi[np.linalg.norm(xi[:, :3], axis=1) < 3.0]


def test_exp_matches_gtsam_and_log_inverts_it() -> None:
    """exp_se3 uses gtsam's [rot, trans] tangent order and log_se3 inverts it."""
    for xi in _random_twists(200, 0):
        T = exp_se3(xi)
        np.testing.assert_allclose(T, gtsam.Pose3.Expmap(xi).matrix(), atol=1e-12)
        np.testing.assert_allclose(log_se3(T), xi, atol=1e-9)


def test_log_so3_near_pi() -> None:
    """The rotation log stays accurate close to a half turn."""
    axis = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    for gap in (1e-3, 1e-5, 1e-7):
        w = axis * (np.pi - gap)
        np.testing.assert_allclose(log_so3(exp_so3(w)), w, atol=1e-7)
    assert rotation_angle_rad(exp_so3(axis * np.pi)) == pytest.approx(np.pi, abs=1e-7)


def test_quaternion_order_is_xyzw() -> None:
    """A quarter turn about z is [0, 0, sin 45°, cos 45°] in xyzw order, and conversion round-trips."""
    Rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(quat_xyzw_from_R(Rz), [0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-12)
    for xi in _random_twists(100, 1):
        R = exp_se3(xi)[:3, :3]
        q = quat_xyzw_from_R(R)
        assert q[3] >= 0.0
        np.testing.assert_allclose(R_from_quat_xyzw(q), R, atol=1e-12)
        gq = gtsam.Rot3(R).toQuaternion()
        np.testing.assert_allclose(np.abs(q), np.abs([gq.x(), gq.y(), gq.z(), gq.w()]), atol=1e-12)


def test_bad_quaternion_and_transform_are_named() -> None:
    """Non-unit quaternions and non-rigid matrices raise GeomError naming the input."""
    with pytest.raises(GeomError, match=r"line 7.*norm"):
        R_from_quat_xyzw(np.array([0.0, 0.0, 0.0, 2.0]), what="line 7")
    with pytest.raises(GeomError, match=r"pose 3: .*non-finite"):
        T_from_quat_xyzw(np.array([np.nan, 0, 0]), np.array([0, 0, 0, 1.0]), what="pose 3")
    with pytest.raises(GeomError, match="kf 2: rotation"):
        check_T(np.diag([1.0, 2.0, 1.0, 1.0]), "kf 2")
    with pytest.raises(GeomError, match="4×4"):
        check_T(np.eye(3), "kf 2")


def test_inverse_and_composition() -> None:
    """inv_T inverts rigid transforms; Sim3 compose / inverse / apply agree with 4×4 matrices."""
    rng = np.random.default_rng(2)
    for xi in _random_twists(20, 3):
        T = exp_se3(xi)
        np.testing.assert_allclose(T @ inv_T(T), np.eye(4), atol=1e-12)
        A = Sim3.from_T(T, scale=float(rng.uniform(0.2, 5.0)))
        B = Sim3.from_T(exp_se3(xi[::-1]), scale=float(rng.uniform(0.2, 5.0)))
        np.testing.assert_allclose(A.compose(B).matrix(), A.matrix() @ B.matrix(), atol=1e-10)
        np.testing.assert_allclose(A.inverse().matrix(), np.linalg.inv(A.matrix()), atol=1e-10)
        p = rng.normal(size=(5, 3))
        np.testing.assert_allclose(A.apply(p), (A.matrix() @ np.c_[p, np.ones(5)].T).T[:, :3], atol=1e-10)


@pytest.mark.parametrize("with_scale", [True, False])
def test_umeyama_recovers_a_known_transform(with_scale: bool) -> None:
    """Umeyama recovers an exact similarity (or rigid) transform from noiseless points."""
    rng = np.random.default_rng(4)
    src = rng.normal(size=(50, 3))
    truth = Sim3.from_T(exp_se3(np.array([0.3, -1.2, 2.0, 4.0, -1.0, 0.5])), scale=2.5 if with_scale else 1.0)
    S = umeyama(src, truth.apply(src), with_scale=with_scale)
    np.testing.assert_allclose(S.R, truth.R, atol=1e-12)
    np.testing.assert_allclose(S.t, truth.t, atol=1e-12)
    assert S.scale == pytest.approx(truth.scale, abs=1e-12)


def test_umeyama_never_returns_a_reflection() -> None:
    """Mirrored point sets give a proper rotation (det +1), not the reflection that fits them exactly."""
    rng = np.random.default_rng(5)
    src = rng.normal(size=(30, 3))
    dst = src * np.array([1.0, 1.0, -1.0])
    S = umeyama(src, dst, with_scale=True)
    assert np.linalg.det(S.R) == pytest.approx(1.0, abs=1e-12)


def test_umeyama_rejects_degenerate_input() -> None:
    """Too few, mismatched or identical points raise GeomError."""
    with pytest.raises(GeomError, match="at least 3"):
        umeyama(np.zeros((2, 3)), np.zeros((2, 3)), with_scale=True)
    with pytest.raises(GeomError, match="equal shape"):
        umeyama(np.zeros((4, 3)), np.zeros((5, 3)), with_scale=True)
    with pytest.raises(GeomError, match="identical"):
        umeyama(np.ones((4, 3)), np.zeros((4, 3)), with_scale=True)
