"""The ground-truth backbone: exact poses, or poses with a seeded random-walk drift.

It gives the paper's "GT pose" setting (``drift`` zero) and a controllable "estimated pose" setting
in which the map stage sees realistic, accumulating pose error without running a tracker.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from fslam.config import check_range, setting

__all__ = ["GroundTruthBackbone", "GroundTruthConfig", "GroundTruthStep"]


@dataclass(frozen=True)
class GroundTruthConfig:
    """Ground-truth backbone with optional drift."""

    drift_rot_rad_per_m: float = setting(0.0, "Random-walk rotation drift σ per metre travelled (rad).")
    drift_trans_per_m: float = setting(0.0, "Random-walk translation drift σ per metre travelled (m/m).")
    drift_rot_rad_per_frame: float = setting(0.0, "Random-walk rotation drift σ per frame (rad).")
    drift_trans_m_per_frame: float = setting(0.0, "Random-walk translation drift σ per frame (m).")
    kf_trans_m: float = setting(0.25, "New keyframe after this much translation from the last one (m).")
    kf_rot_deg: float = setting(15.0, "New keyframe after this much rotation from the last one (degrees).")

    def __post_init__(self) -> None:
        for name in (
            "drift_rot_rad_per_m",
            "drift_trans_per_m",
            "drift_rot_rad_per_frame",
            "drift_trans_m_per_frame",
        ):
            check_range(f"track.{name}", getattr(self, name), lo=0.0)
        check_range("track.kf_trans_m", self.kf_trans_m, lo=0.0)
        check_range("track.kf_rot_deg", self.kf_rot_deg, lo=0.0)


@dataclass(frozen=True)
class GroundTruthStep:
    """Result of one frame: estimated pose, reference keyframe and keyframe decision."""

    T_world_cam: np.ndarray
    T_kf_cam: np.ndarray
    kf_id: int
    is_keyframe: bool


def _exp_se3(rotvec: np.ndarray, trans: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rotvec.reshape(3, 1))[0]
    T[:3, 3] = trans
    return T


def _rot_angle_deg(R: np.ndarray) -> float:
    c = (np.trace(R) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


class GroundTruthBackbone:
    """Turns ground-truth poses into estimated poses with accumulated drift, and picks keyframes.

    The drift is a random walk applied on the right of the pose increment, so it accumulates like
    odometry error: ``T_est(t) = T_est(t-1) · ΔT_gt · Exp(ξ)``, ξ ~ N(0, σ² scaled by distance).
    """

    def __init__(self, cfg: GroundTruthConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self._prev_gt: np.ndarray | None = None
        self._est: np.ndarray | None = None
        self._kf_est: np.ndarray | None = None
        self._kf_id = -1

    def step(self, T_world_cam_gt: np.ndarray) -> GroundTruthStep:
        """Process the next frame's ground-truth pose."""
        cfg = self.cfg
        exact = not (
            cfg.drift_rot_rad_per_m
            or cfg.drift_trans_per_m
            or cfg.drift_rot_rad_per_frame
            or cfg.drift_trans_m_per_frame
        )
        if self._est is None or self._prev_gt is None or exact:
            est = np.array(T_world_cam_gt, dtype=np.float64)
        else:
            delta = np.linalg.inv(self._prev_gt) @ T_world_cam_gt
            dist = float(np.linalg.norm(delta[:3, 3]))
            sr = cfg.drift_rot_rad_per_frame + cfg.drift_rot_rad_per_m * dist
            st = cfg.drift_trans_m_per_frame + cfg.drift_trans_per_m * dist
            noise = self.rng.standard_normal(6)
            est = self._est @ delta @ _exp_se3(noise[:3] * sr, noise[3:] * st)
        self._prev_gt = np.array(T_world_cam_gt, dtype=np.float64)
        self._est = est
        new_kf = self._kf_est is None
        if not new_kf:
            assert self._kf_est is not None
            rel = np.linalg.inv(self._kf_est) @ est
            new_kf = (
                float(np.linalg.norm(rel[:3, 3])) > cfg.kf_trans_m
                or _rot_angle_deg(rel[:3, :3]) > cfg.kf_rot_deg
            )
        if new_kf:
            self._kf_id += 1
            self._kf_est = est
        assert self._kf_est is not None
        return GroundTruthStep(est, np.linalg.inv(self._kf_est) @ est, self._kf_id, new_kf)
