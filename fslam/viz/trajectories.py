"""Trajectories in one gravity-up frame: the display alignment and the keyframe poses as they evolve.

The viewer draws everything in the ground-truth world (Z up). The estimate (camera poses, keyframes,
node boxes, loop lines) is mapped into it by the Sim(3) that ``fslam eval`` uses for the ATE
(:func:`fslam.eval.ate.compute_ate` on the keyframe trajectory of :func:`fslam.eval.log_eval.log_trajectories`,
Umeyama with the eval's default alignment mode). A log without ground truth is shown in the
estimate's own frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from fslam.eval.ate import AteConfig, compute_ate
from fslam.eval.errors import EvalError
from fslam.eval.log_eval import FrameSet, log_trajectories
from fslam.geom.errors import GeomError
from fslam.geom.sim3 import Sim3

if TYPE_CHECKING:
    from fslam.log.reader import Log
    from fslam.msgs import PoseUpdate, TrackingResult

__all__ = ["DisplayFrame", "PoseBook", "display_frame"]


@dataclass(frozen=True, eq=False)
class DisplayFrame:
    """How estimated geometry is brought into the displayed world.

    Attributes:
        S_world_est: Maps estimated positions into the displayed (ground-truth) world.
        note: How it was obtained, for the recording's description.
    """

    S_world_est: Sim3
    note: str

    def pose(self, T_est_cam: np.ndarray) -> np.ndarray:
        """A 4×4 estimated camera pose in the displayed world (rotation composed, unit scale)."""
        return self.S_world_est.apply_to_pose(np.asarray(T_est_cam, dtype=np.float64))

    def points(self, p_est: np.ndarray) -> np.ndarray:
        """N×3 (or 3) estimated points in the displayed world."""
        return self.S_world_est.apply(np.asarray(p_est, dtype=np.float64))


def display_frame(log: Log) -> DisplayFrame:
    """The eval's ATE alignment of ``log`` (identity when it has no tracking or no ground truth)."""
    try:
        traj = log_trajectories(log, frames=FrameSet.KEYFRAMES)
    except EvalError:
        return DisplayFrame(Sim3.identity(), "no /track/result: ground truth only")
    if traj.ground_truth is None:
        return DisplayFrame(Sim3.identity(), "no ground truth: the estimate in its own frame")
    cfg = AteConfig()
    try:
        ate = compute_ate(traj.optimized, traj.ground_truth, cfg)
    except (EvalError, GeomError) as exc:
        return DisplayFrame(Sim3.identity(), f"not aligned ({exc})")
    return DisplayFrame(
        ate.alignment,
        f"estimate aligned to ground truth as `fslam eval` aligns it ({cfg.align.value} Umeyama on "
        f"{ate.n_pairs} keyframes, scale {ate.alignment.scale:.4f}, ATE {ate.rmse_m:.3f} m)",
    )


@dataclass
class PoseBook:
    """Keyframe world poses as known at the current frame, by the rule of
    :func:`fslam.eval.log_eval.keyframe_poses` (so that at the end of the log they equal the eval's).

    A keyframe takes its pose from the latest ``/optimize/poses`` update that has it, else from its
    reference keyframe composed with ``T_kf_cam``, else (first keyframe, chain restart) from its
    tracking-time pose. A new keyframe is added in O(1); an update recomposes every keyframe once.
    """

    poses: dict[int, Sim3] = field(default_factory=dict)
    _tracks: list[TrackingResult] = field(default_factory=list)
    _latest: dict[int, Sim3] = field(default_factory=dict)

    def _place(self, t: TrackingResult, out: dict[int, Sim3]) -> None:
        k = t.new_kf_id
        opt = self._latest.get(k)
        if opt is not None:
            out[k] = opt
        elif k == t.kf_id or t.kf_id not in out:
            out[k] = Sim3.from_T(np.asarray(t.T_world_cam, dtype=np.float64))
        else:
            out[k] = out[t.kf_id].compose(Sim3.from_T(np.asarray(t.T_kf_cam, dtype=np.float64)))

    def add_track(self, t: TrackingResult) -> bool:
        """Record a tracking result; True when it created a keyframe."""
        if not t.is_keyframe:
            return False
        self._tracks.append(t)
        self._place(t, self.poses)
        return True

    def add_update(self, u: PoseUpdate) -> None:
        """Apply an optimiser update: every keyframe is recomposed."""
        for k, T, scale in zip(u.kf_ids, u.T_world_kf, u.scale, strict=True):
            self._latest[int(k)] = Sim3.from_T(np.asarray(T, dtype=np.float64), float(scale))
        out: dict[int, Sim3] = {}
        for t in self._tracks:
            self._place(t, out)
        for k, pose in self._latest.items():
            out.setdefault(k, pose)
        self.poses = out

    def position(self, kf: int) -> np.ndarray | None:
        """The keyframe's camera centre (estimate frame), or None when unknown."""
        p = self.poses.get(kf)
        return None if p is None else p.t
