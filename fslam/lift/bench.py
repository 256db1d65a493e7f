"""A micro-benchmark of the lift over a recorded run (the inputs the stage reads, decoded once).

:func:`time_lift_log` times :func:`~fslam.lift.lift_frame` plus the pointmap resolution per frame, as
the stage runs it, taking the fastest of ``repeats`` passes per frame (the usual way to remove
scheduler noise from a single-threaded timing), in wall time and in process CPU time. ``fslam bench`` builds its mapper suite on top.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fslam.lift.config import LiftConfig
from fslam.lift.errors import LiftError
from fslam.lift.lift import lift_frame, resolve_pointmap

__all__ = ["LiftTimings", "time_lift_log"]

_TOPICS = ("/sensor", "/track/result", "/track/pointmap", "/perceive/detections", "/perceive/frame_result")


@dataclass(frozen=True, eq=False)
class LiftTimings:
    """Per-frame lift times of a log.

    Attributes:
        frames: Frame indices that have detections.
        wall_ms: Fastest wall time per frame (milliseconds).
        cpu_ms: Fastest process CPU time per frame (milliseconds; robust on a busy machine).
        is_keyframe: The frame is a keyframe (DBSCAN cleaning runs by default).
        n_detections: Detections of the frame.
        n_observations: Observations the lift produced.
    """

    frames: np.ndarray
    wall_ms: np.ndarray
    cpu_ms: np.ndarray
    is_keyframe: np.ndarray
    n_detections: np.ndarray
    n_observations: np.ndarray

    def summary(self, *, cpu: bool = False) -> dict[str, float]:
        """Median / max over all frames, keyframes and other frames (NaN where there are none), and the mean.

        Args:
            cpu: Summarise the CPU times instead of the wall times.
        """
        times = self.cpu_ms if cpu else self.wall_ms

        def stats(sel: np.ndarray, name: str) -> dict[str, float]:
            t = times[sel]
            if t.size == 0:
                return {f"{name}_median_ms": float("nan"), f"{name}_max_ms": float("nan")}
            return {f"{name}_median_ms": float(np.median(t)), f"{name}_max_ms": float(t.max())}

        out = {
            "frames": float(self.frames.size),
            "mean_ms": float(times.mean()) if self.frames.size else float("nan"),
            "mean_detections": float(self.n_detections.mean()) if self.frames.size else float("nan"),
        }
        out.update(stats(np.ones(self.frames.size, bool), "all"))
        out.update(stats(self.is_keyframe, "keyframe"))
        out.update(stats(~self.is_keyframe, "other"))
        return out


def time_lift_log(path: str | Path, cfg: LiftConfig | None = None, *, repeats: int = 3) -> LiftTimings:
    """Time the lift of every perceived frame of a recorded run.

    Args:
        path: A log with the sensor, track and perceive topics.
        cfg: Lift settings (defaults: the reference's).
        repeats: Passes over the log; the fastest time of each frame is kept.

    Raises:
        LiftError: The log lacks one of the topics the lift reads.
    """
    from fslam.log import open_log

    cfg = cfg or LiftConfig()
    log = open_log(path)
    have = set(log.logical_topics())
    missing = [t for t in _TOPICS if t not in have]
    if missing:
        raise LiftError(f"{path}: the log has no {', '.join(missing)} (the lift's inputs)")
    by = {t: {m.frame: m for m in log.read_topic(t)} for t in _TOPICS}
    frames = sorted(by["/perceive/detections"])
    best = np.full(len(frames), np.inf)
    best_cpu = np.full(len(frames), np.inf)
    n_obs = np.zeros(len(frames), np.int64)
    for _ in range(max(1, repeats)):
        for k, f in enumerate(frames):
            sensor = by["/sensor"][f]
            t0, c0 = time.perf_counter(), time.process_time()
            xyz, conf = resolve_pointmap(by["/track/pointmap"][f], sensor)
            pointmap = by["/track/pointmap"][f]
            obs = lift_frame(
                by["/perceive/detections"][f],
                by["/perceive/frame_result"][f],
                by["/track/result"][f],
                xyz,
                conf,
                sensor.camera,
                cfg.for_pointmap(pointmap.source),  # as the stage does
            )
            best[k] = min(best[k], (time.perf_counter() - t0) * 1e3)
            best_cpu[k] = min(best_cpu[k], (time.process_time() - c0) * 1e3)
            n_obs[k] = len(obs.observations)
    return LiftTimings(
        frames=np.asarray(frames, np.int64),
        wall_ms=best,
        cpu_ms=best_cpu,
        is_keyframe=np.asarray([by["/track/result"][f].is_keyframe for f in frames], bool),
        n_detections=np.asarray([len(by["/perceive/detections"][f].detections) for f in frames], np.int64),
        n_observations=n_obs,
    )
