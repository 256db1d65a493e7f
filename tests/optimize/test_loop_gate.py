"""The loop consistency gate: a drift budget that grows with the path between the two keyframes."""

from __future__ import annotations

import numpy as np
import pytest

from fslam.optimize import LoopGateLimits, gate_loop, path_between_m

LIMITS = LoopGateLimits(enabled=True, trans_m=0.15, trans_per_m=0.05, rot_rad=0.15, rot_per_m=0.02)


def _T(yaw_rad: float = 0.0, t: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = t
    return T


def test_a_loop_that_agrees_with_the_estimate_is_added() -> None:
    T_world_a = _T(0.3, (1.0, 2.0, 0.5))
    T_a_b = _T(-0.2, (0.4, 0.0, 0.1))
    v = gate_loop(T_world_a, T_world_a @ T_a_b, T_a_b, 0.0, LIMITS)
    assert v.added and v.reason == "added"
    assert v.trans_discrepancy_m == pytest.approx(0.0, abs=1e-12)
    assert v.rot_discrepancy_rad == pytest.approx(0.0, abs=1e-7)


def test_the_translation_budget_grows_with_the_path() -> None:
    # The measurement puts b 0.2 m further along a's x axis than the estimate does.
    T_world_a, T_world_b = _T(0.5, (1.0, 0.0, 0.0)), _T(0.5, (1.0, 0.0, 0.0)) @ _T(0.0, (1.0, 0.0, 0.0))
    T_a_b = _T(0.0, (1.2, 0.0, 0.0))
    short = gate_loop(T_world_a, T_world_b, T_a_b, 0.0, LIMITS)
    assert not short.added
    assert short.reason == "translation 0.20 m > 0.15 m"
    assert short.trans_discrepancy_m == pytest.approx(0.2)
    long = gate_loop(T_world_a, T_world_b, T_a_b, 2.0, LIMITS)  # budget 0.15 + 0.05 * 2 = 0.25 m
    assert long.added and long.path_m == 2.0


def test_rotation_is_gated_and_disabling_only_stops_the_refusal() -> None:
    T_a_b = _T(0.2)
    v = gate_loop(np.eye(4), np.eye(4), T_a_b, 1.0, LIMITS)  # budget 0.15 + 0.02 = 0.17 rad
    assert not v.added
    assert v.reason == "rotation 0.200 rad > 0.170 rad"
    off = gate_loop(np.eye(4), np.eye(4), T_a_b, 1.0, LoopGateLimits(False, 0.15, 0.05, 0.15, 0.02))
    assert off.added and off.reason == "added"
    assert off.rot_discrepancy_rad == pytest.approx(0.2)


def test_path_between_keyframes() -> None:
    path = {0: 0.0, 3: 1.5, 7: 4.0}
    assert path_between_m(path, 7, 3) == 2.5
    assert path_between_m(path, 3, 7) == 2.5
    assert path_between_m(path, 9, 3) == 1.5  # an unknown keyframe counts as the start
