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
    exact_sigma_rot_rad: float = setting(
        1e-6, "Odometry rotation sigma reported without drift (radians; the poses are exact)."
    )
    exact_sigma_trans_m: float = setting(
        1e-6, "Odometry translation sigma reported without drift (metres; the poses are exact)."
    )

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
        check_range("track.ground_truth.exact_sigma_rot_rad", self.exact_sigma_rot_rad, lo=1e-12)
        check_range("track.ground_truth.exact_sigma_trans_m", self.exact_sigma_trans_m, lo=1e-12)


@dataclass(frozen=True)
class GroundTruthStep:
    """Result of one frame, with the same keyframe semantics as the RGB-D tracker.

    Attributes:
        T_world_cam: Estimated camera-to-world pose (ground truth plus accumulated drift).
        kf_id: Reference keyframe that ``T_kf_cam`` is measured against.
        T_kf_cam: Pose in ``kf_id``'s camera frame; for a new keyframe, the odometry constraint.
        new_kf_id: Id of the keyframe this frame became, or -1.
        information: For a new keyframe, the 6×6 information of ``T_kf_cam`` (tangent [rotation,
            translation], right perturbation): the inverse of the drift variance accumulated since the
            reference keyframe (per axis, σ² summed over the frames; each σ at least the configured
            ``exact_sigma_*``, so exact ground truth reports a tight diagonal). None otherwise.
    """

    T_world_cam: np.ndarray
    kf_id: int
    T_kf_cam: np.ndarray
    new_kf_id: int
    information: np.ndarray | None = None

    @property
    def is_keyframe(self) -> bool:
        """The frame became a keyframe."""
        return self.new_kf_id >= 0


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

    Like a real tracker it measures each frame relative to its reference keyframe in its own odometry
    frame, and composes world poses from the keyframes' current (possibly optimised) world poses:
    ``T_world_cam = T_world_kf(ref) · T_kf_cam``. The drift is a random walk applied on the right of the
    pose increment, so it accumulates like odometry error: ``T_odo(t) = T_odo(t-1) · ΔT_gt · Exp(ξ)``,
    ξ ~ N(0, σ² scaled by distance). With every drift σ zero and no optimised pose applied, the estimate
    is the ground truth exactly.
    """

    def __init__(self, cfg: GroundTruthConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self._prev_gt: np.ndarray | None = None
        self._odo: np.ndarray | None = None
        self._kf_odo: list[np.ndarray] = []
        self._kf_world: list[np.ndarray] = []
        self._corrected: list[bool] = []
        self._var_rot = 0.0
        self._var_trans = 0.0

    @property
    def exact(self) -> bool:
        """No drift is configured."""
        c = self.cfg
        return not (
            c.drift_rot_rad_per_m
            or c.drift_trans_per_m
            or c.drift_rot_rad_per_frame
            or c.drift_trans_m_per_frame
        )

    def keyframe_pose(self, kf_id: int) -> np.ndarray:
        """The current world pose of a keyframe (estimated, or the last applied update)."""
        return self._kf_world[kf_id].copy()

    def update_keyframe_poses(self, kf_ids: list[int] | tuple[int, ...], T_world_kf: np.ndarray) -> None:
        """Apply optimised keyframe poses; later frames are composed from them."""
        for kf, T in zip(kf_ids, T_world_kf, strict=True):
            k = int(kf)
            self._kf_world[k] = np.array(T, dtype=np.float64)
            self._corrected[k] = True

    def _information(self) -> np.ndarray:
        """Diagonal information of the odometry since the reference keyframe (see GroundTruthStep)."""
        cfg = self.cfg
        var_rot = max(self._var_rot, cfg.exact_sigma_rot_rad**2)
        var_trans = max(self._var_trans, cfg.exact_sigma_trans_m**2)
        return np.diag([1.0 / var_rot] * 3 + [1.0 / var_trans] * 3)

    def step(self, T_world_cam_gt: np.ndarray) -> GroundTruthStep:
        """Process the next frame's ground-truth pose."""
        cfg = self.cfg
        if self._odo is None or self._prev_gt is None or self.exact:
            odo = np.array(T_world_cam_gt, dtype=np.float64)
        else:
            delta = np.linalg.inv(self._prev_gt) @ T_world_cam_gt
            dist = float(np.linalg.norm(delta[:3, 3]))
            sr = cfg.drift_rot_rad_per_frame + cfg.drift_rot_rad_per_m * dist
            st = cfg.drift_trans_m_per_frame + cfg.drift_trans_per_m * dist
            noise = self.rng.standard_normal(6)
            odo = self._odo @ delta @ _exp_se3(noise[:3] * sr, noise[3:] * st)
            self._var_rot += sr * sr
            self._var_trans += st * st
        self._prev_gt = np.array(T_world_cam_gt, dtype=np.float64)
        self._odo = odo
        if not self._kf_odo:
            self._kf_odo.append(odo.copy())
            self._kf_world.append(odo.copy())
            self._corrected.append(False)
            return GroundTruthStep(odo.copy(), 0, np.eye(4), 0)
        ref = len(self._kf_odo) - 1
        rel = np.linalg.inv(self._kf_odo[ref]) @ odo
        # Uncorrected keyframes share the odometry frame: keep the pose itself (exact ground truth).
        world = self._kf_world[ref] @ rel if self._corrected[ref] else odo.copy()
        new_kf = (
            float(np.linalg.norm(rel[:3, 3])) > cfg.kf_trans_m or _rot_angle_deg(rel[:3, :3]) > cfg.kf_rot_deg
        )
        if new_kf:
            self._kf_odo.append(odo.copy())
            self._kf_world.append(world.copy())
            self._corrected.append(self._corrected[ref])
            info = self._information()
            self._var_rot = self._var_trans = 0.0
            return GroundTruthStep(world, ref, rel, ref + 1, info)
        return GroundTruthStep(world, ref, rel, -1)
