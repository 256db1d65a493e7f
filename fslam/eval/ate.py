"""Absolute trajectory error (ATE): timestamp association, Umeyama alignment, statistics, TUM files.

Protocol (as ``evo_ape tum gt est -as``, the MASt3R-SLAM / Functional-SLAM recipe):

1. associate every estimated pose with the ground-truth pose nearest in time, within ``max_diff_s``
   (0.01 s, evo's default) after adding ``offset_s`` to the estimate's stamps; by default pairs are
   made one to one, closest first (like TUM's ``associate.py``); ``association = "nearest"`` is evo's
   convention instead (each pose of the shorter trajectory takes its nearest stamp in the other, which
   may be taken more than once; see :class:`fslam.geom.trajectory.Association`);
2. align the estimated positions to the ground truth with Umeyama's method, with scale (``sim3``),
   without (``se3``) or not at all (``none``);
3. report RMSE, mean, median, max, min and standard deviation of the position residuals in metres.

Trajectories, their files and the association live in :mod:`fslam.geom.trajectory` (re-exported here).
The code is self-contained (BSD-compatible; evo is GPL and only used as an external cross-check).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fslam.config import check_range, setting
from fslam.eval.errors import EvalError
from fslam.geom.sim3 import Sim3, umeyama
from fslam.geom.trajectory import (
    Association,
    Trajectory,
    TrajectoryFormat,
    associate,
    associate_nearest,
    associate_stamps,
    read_trajectory,
    read_tum_trajectory,
    trajectory_format,
    write_tum_trajectory,
)

if TYPE_CHECKING:
    from fslam.log import Log

__all__ = [
    "AlignMode",
    "Association",
    "AteConfig",
    "AteError",
    "AteResult",
    "Trajectory",
    "TrajectoryFormat",
    "associate",
    "associate_nearest",
    "compute_ate",
    "m_to_mm",
    "read_ground_truth",
    "read_tum_trajectory",
    "write_tum_trajectory",
]


class AteError(EvalError):
    """Trajectory evaluation failed: no associations, or too few for the alignment.

    Reading and building trajectories raise :class:`fslam.geom.trajectory.TrajectoryError`.
    """


class AlignMode(enum.StrEnum):
    """Alignment of the estimate to the ground truth before computing residuals."""

    SIM3 = "sim3"
    SE3 = "se3"
    NONE = "none"


@dataclass(frozen=True)
class AteConfig:
    """Settings of the ATE evaluation (section ``eval.ate``)."""

    align: AlignMode = setting(AlignMode.SIM3, "Umeyama alignment: sim3 (with scale), se3 or none.")
    max_diff_s: float = setting(
        0.01, "Largest stamp difference of an associated pair (seconds; evo default)."
    )
    offset_s: float = setting(0.0, "Offset added to the estimate's stamps before association (seconds).")
    association: Association = setting(
        Association.ONE_TO_ONE, "Stamp pairing: one_to_one (fslam) or nearest (evo; stamps may be reused)."
    )

    def __post_init__(self) -> None:
        check_range("eval.ate.max_diff_s", self.max_diff_s, lo=0.0)
        check_range("eval.ate.offset_s", self.offset_s)


@dataclass(frozen=True, eq=False)
class AteResult:
    """ATE of an estimate against ground truth.

    Attributes:
        rmse_m: Root mean square position error (metres).
        mean_m: Mean error.
        median_m: Median error.
        max_m: Largest error.
        min_m: Smallest error.
        std_m: Standard deviation of the errors.
        n_pairs: Associated pose pairs used.
        align: The alignment mode.
        alignment: ``S_gt_est`` mapping estimated positions into the ground-truth frame.
        errors_m: Per-pair position errors (metres).
        est_index: Index of each pair's pose in the estimate.
        gt_index: Index of each pair's pose in the ground truth.
    """

    rmse_m: float
    mean_m: float
    median_m: float
    max_m: float
    min_m: float
    std_m: float
    n_pairs: int
    align: AlignMode
    alignment: Sim3
    errors_m: np.ndarray
    est_index: np.ndarray
    gt_index: np.ndarray

    @property
    def rmse_mm(self) -> float:
        """RMSE in millimetres (the unit the paper reports)."""
        return m_to_mm(self.rmse_m)

    def to_json(self) -> dict[str, Any]:
        """Statistics, pair count and alignment as plain JSON values (no per-pair arrays)."""
        return {
            "align": self.align.value,
            "n_pairs": self.n_pairs,
            "rmse_m": self.rmse_m,
            "rmse_mm": self.rmse_mm,
            "mean_m": self.mean_m,
            "median_m": self.median_m,
            "max_m": self.max_m,
            "min_m": self.min_m,
            "std_m": self.std_m,
            "scale": float(self.alignment.scale),
        }


def m_to_mm(value_m: float) -> float:
    """Metres to millimetres."""
    return value_m * 1000.0


def compute_ate(est: Trajectory, gt: Trajectory, config: AteConfig | None = None) -> AteResult:
    """ATE of ``est`` against ``gt`` (see the module docstring).

    Raises:
        AteError: No pose pairs within the tolerance, or too few for the alignment.
    """
    cfg = config if config is not None else AteConfig()
    ie, ig = associate_stamps(
        est.stamp_ns, gt.stamp_ns, cfg.association, max_diff_s=cfg.max_diff_s, offset_s=cfg.offset_s
    )
    if len(ie) == 0:
        raise AteError(
            f"ATE: no estimated pose has a ground-truth stamp within {cfg.max_diff_s} s "
            f"(estimate {len(est)} poses, ground truth {len(gt)}; check stamps and offset_s)"
        )
    P = est.positions_m[ie]
    G = gt.positions_m[ig]
    if cfg.align is AlignMode.NONE:
        S = Sim3.identity()
    else:
        if len(ie) < 3:
            raise AteError(
                f"ATE: {len(ie)} associated poses, at least 3 are needed for {cfg.align.value} alignment"
            )
        S = umeyama(P, G, with_scale=cfg.align is AlignMode.SIM3)
    err = np.linalg.norm(S.apply(P) - G, axis=1)
    return AteResult(
        rmse_m=float(np.sqrt(np.mean(err * err))),
        mean_m=float(np.mean(err)),
        median_m=float(np.median(err)),
        max_m=float(np.max(err)),
        min_m=float(np.min(err)),
        std_m=float(np.std(err)),
        n_pairs=len(ie),
        align=cfg.align,
        alignment=S,
        errors_m=err,
        est_index=ie,
        gt_index=ig,
    )


#: Frame rate that gives a ``.log`` ground truth its stamps when no log is at hand (ICL-NUIM: 30 Hz).
LOG_FPS = 30.0


def read_ground_truth(
    path: str | Path,
    fmt: TrajectoryFormat = TrajectoryFormat.AUTO,
    *,
    log: Log | None = None,
    fps: float = LOG_FPS,
) -> Trajectory:
    """A ground-truth trajectory file for ``fslam ate`` / ``fslam eval --gt``: TUM, or ICL-NUIM / Open3D ``.log``.

    A ``.log`` holds frame indices. Against a log, frame ``k`` takes the stamp of the log's frame ``k``
    (its ``/source/frame`` tick), so the poses pair with the frames exactly; without one it takes
    ``k / fps`` seconds.

    Raises:
        TrajectoryError: The file cannot be read or is malformed, or a frame index is not in the log.
    """
    if trajectory_format(path, fmt) is not TrajectoryFormat.LOG:
        return read_tum_trajectory(path)
    if log is None:
        return read_trajectory(path, TrajectoryFormat.LOG, fps=fps)
    stamps = {m.sequence: m.log_time for m in log.iter_raw(["/source/frame"], on_damaged=lambda _: None)}
    n = max(stamps, default=-1) + 1
    frame_stamps = np.array([stamps.get(k, -1) for k in range(n)], dtype=np.int64)
    traj = read_trajectory(path, TrajectoryFormat.LOG, frame_stamps_ns=frame_stamps)
    keep = traj.stamp_ns >= 0  # frames the log does not hold (e.g. in a damaged chunk) pair with nothing
    return Trajectory(traj.stamp_ns[keep], traj.T_world_cam[keep])
