"""Tracking benchmark of the CPU RGB-D backbone (ms/frame on one core).

Returns numbers and prints nothing; ``fslam bench`` formats them. Timings use ``time.perf_counter``
with OpenCV restricted to one thread (restored afterwards). The pose-graph benchmark is
:func:`fslam.optimize.bench.bench_pose_graph`.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from fslam.msgs import CameraIntrinsics
from fslam.track.rgbd import RgbdTracker, RgbdTrackerConfig
from fslam.track.synthetic import synthetic_rgbd_sequence

__all__ = ["TrackingBench", "bench_tracking"]


@dataclass(frozen=True)
class TrackingBench:
    """Tracking speed over a sequence (the first frame, which only initialises, is excluded).

    Attributes:
        source: What was tracked (``synthetic`` or a caller-given label).
        width: Image width in pixels.
        height: Image height in pixels.
        n_frames: Frames timed per repeat.
        repeats: Passes over the sequence; the statistics are of the fastest pass (least disturbed).
        ms_median: Median milliseconds per frame.
        ms_mean: Mean milliseconds per frame.
        ms_p90: 90th percentile milliseconds per frame.
        n_keyframes: Keyframes created in one pass.
        n_lost: Frames reported lost in one pass.
        threads: OpenCV threads used (1).
    """

    source: str
    width: int
    height: int
    n_frames: int
    repeats: int
    ms_median: float
    ms_mean: float
    ms_p90: float
    n_keyframes: int
    n_lost: int
    threads: int


def bench_tracking(
    frames: Sequence[tuple[np.ndarray, np.ndarray]] | None = None,
    camera: CameraIntrinsics | None = None,
    *,
    config: RgbdTrackerConfig | None = None,
    repeats: int = 3,
    n_synthetic: int = 40,
    source: str = "synthetic",
) -> TrackingBench:
    """Time :class:`RgbdTracker` per frame on one core.

    Args:
        frames: ``(rgb uint8 H×W×3, depth float32 metres H×W)`` pairs; a synthetic 640×480 box-room
            sequence of ``n_synthetic`` frames when omitted.
        camera: Intrinsics of ``frames`` (required with ``frames``).
        config: Tracker settings (defaults when omitted).
        repeats: Passes; statistics are from the pass with the lowest median.
        n_synthetic: Length of the synthetic sequence.
        source: Label stored in the result.
    """
    if frames is None:
        camera, synth = synthetic_rgbd_sequence(n_synthetic)
        frames = [(f.rgb, f.depth_m) for f in synth]
    elif camera is None:
        raise ValueError("bench_tracking: camera is required when frames are given")
    assert camera is not None
    old_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        best: np.ndarray | None = None
        n_kf = n_lost = 0
        for _ in range(max(1, repeats)):
            tracker = RgbdTracker(camera, config)
            times = []
            kf = lost = 0
            for i, (rgb, depth) in enumerate(frames):
                t0 = time.perf_counter()
                res = tracker.track(i, i, rgb, depth)
                dt = time.perf_counter() - t0
                if i > 0:
                    times.append(dt * 1e3)
                kf += int(res.is_keyframe)
                lost += int(res.status.value == "lost")
            arr = np.asarray(times)
            if best is None or np.median(arr) < np.median(best):
                best, n_kf, n_lost = arr, kf, lost
    finally:
        cv2.setNumThreads(old_threads)
    assert best is not None
    return TrackingBench(
        source=source,
        width=camera.width,
        height=camera.height,
        n_frames=len(best),
        repeats=max(1, repeats),
        ms_median=float(np.median(best)),
        ms_mean=float(np.mean(best)),
        ms_p90=float(np.percentile(best, 90)),
        n_keyframes=n_kf,
        n_lost=n_lost,
        threads=1,
    )
