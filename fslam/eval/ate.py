"""Absolute trajectory error (ATE): timestamp association, Umeyama alignment, statistics, TUM files.

Protocol (as ``evo_ape tum gt est -as``, the MASt3R-SLAM / Functional-SLAM recipe):

1. associate every estimated pose with the ground-truth pose nearest in time, within ``max_diff_s``
   (0.01 s, evo's default) after adding ``offset_s`` to the estimate's stamps; by default pairs are
   made one to one, closest first (like TUM's ``associate.py``); ``association = "nearest"`` is evo's
   convention instead (each pose of the shorter trajectory takes its nearest stamp in the other, which
   may be taken more than once; see :class:`Association`);
2. align the estimated positions to the ground truth with Umeyama's method, with scale (``sim3``),
   without (``se3``) or not at all (``none``);
3. report RMSE, mean, median, max, min and standard deviation of the position residuals in metres.

The code is self-contained (BSD-compatible; evo is GPL and only used as an external cross-check).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation
from pathlib import Path
from typing import Any

import numpy as np

from fslam.config import check_range, setting
from fslam.errors import FslamError
from fslam.eval.errors import EvalError
from fslam.geom.quat import T_from_quat_xyzw, quat_xyzw_from_R
from fslam.geom.sim3 import Sim3, umeyama

__all__ = [
    "AlignMode",
    "Association",
    "AteConfig",
    "AteError",
    "AteResult",
    "Trajectory",
    "associate",
    "associate_nearest",
    "compute_ate",
    "m_to_mm",
    "read_tum_trajectory",
    "write_tum_trajectory",
]


class AteError(EvalError):
    """Trajectory evaluation failed: unreadable TUM file, non-finite pose, or no associations."""


class AlignMode(enum.StrEnum):
    """Alignment of the estimate to the ground truth before computing residuals."""

    SIM3 = "sim3"
    SE3 = "se3"
    NONE = "none"


class Association(enum.StrEnum):
    """How estimated and ground-truth stamps are paired.

    ``ONE_TO_ONE`` (fslam's default): candidate pairs within the tolerance are taken closest first, and
    every stamp of either trajectory is used at most once. ``NEAREST`` (evo 1.38.1,
    ``sync.associate_trajectories``): every stamp of the *shorter* trajectory (the estimate when both
    have as many) takes the nearest stamp of the other one (the earlier one on a tie) if it lies within
    the tolerance; a stamp of the longer trajectory may be taken more than once.
    """

    ONE_TO_ONE = "one_to_one"
    NEAREST = "nearest"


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
class Trajectory:
    """A stamped trajectory of camera-to-world poses.

    Attributes:
        stamp_ns: N int64 stamps in nanoseconds.
        T_world_cam: N×4×4 float64 poses.
    """

    stamp_ns: np.ndarray
    T_world_cam: np.ndarray

    def __post_init__(self) -> None:
        s = np.asarray(self.stamp_ns)
        T = np.asarray(self.T_world_cam)
        if s.ndim != 1 or T.shape != (len(s), 4, 4):
            raise AteError(f"trajectory: expected N stamps and N×4×4 poses, got {s.shape} and {T.shape}")
        bad = np.flatnonzero(~np.all(np.isfinite(T.reshape(len(T), -1)), axis=1))
        if len(bad):
            raise AteError(f"trajectory: pose {int(bad[0])} (stamp {int(s[bad[0]])} ns) is not finite")

    def __len__(self) -> int:
        return len(self.stamp_ns)

    @staticmethod
    def from_poses(stamp_ns: np.ndarray, T_world_cam: np.ndarray) -> Trajectory:
        """Build from arrays (copied as int64 / float64)."""
        return Trajectory(
            np.asarray(stamp_ns, dtype=np.int64).copy(), np.asarray(T_world_cam, dtype=np.float64).copy()
        )

    @property
    def positions_m(self) -> np.ndarray:
        """N×3 camera centres in metres."""
        return self.T_world_cam[:, :3, 3]

    @property
    def quat_xyzw(self) -> np.ndarray:
        """N×4 orientation quaternions ``[x, y, z, w]`` with ``w >= 0``."""
        return (
            np.stack([quat_xyzw_from_R(T[:3, :3]) for T in self.T_world_cam])
            if len(self)
            else np.zeros((0, 4))
        )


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


def associate(
    est_stamp_ns: np.ndarray, gt_stamp_ns: np.ndarray, *, max_diff_s: float, offset_s: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one nearest-stamp association within a tolerance, closest pairs first.

    Args:
        est_stamp_ns: Estimated stamps (ns).
        gt_stamp_ns: Ground-truth stamps (ns).
        max_diff_s: Largest accepted |Δt| (seconds, inclusive).
        offset_s: Added to the estimated stamps first.

    Returns:
        ``(est_index, gt_index)`` sorted by estimate index.
    """
    est = np.asarray(est_stamp_ns, dtype=np.int64) + round(offset_s * 1e9)
    gt = np.asarray(gt_stamp_ns, dtype=np.int64)
    if len(est) == 0 or len(gt) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    tol = round(max_diff_s * 1e9)
    order = np.argsort(gt, kind="stable")
    gs = gt[order]
    lo = np.searchsorted(gs, est - tol, side="left")
    hi = np.searchsorted(gs, est + tol, side="right")
    pairs = []
    for i in range(len(est)):
        for j in range(int(lo[i]), int(hi[i])):
            pairs.append((abs(int(est[i]) - int(gs[j])), i, int(order[j])))
    # Greedy, closest first: every stamp is used at most once.
    pairs.sort()
    used_e: set[int] = set()
    used_g: set[int] = set()
    out = []
    for _, i, j in pairs:
        if i not in used_e and j not in used_g:
            used_e.add(i)
            used_g.add(j)
            out.append((i, j))
    out.sort()
    if not out:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    arr = np.asarray(out, dtype=np.int64)
    return arr[:, 0], arr[:, 1]


def _nearest(query: np.ndarray, ref: np.ndarray, tol: int) -> tuple[np.ndarray, np.ndarray]:
    """For every ``query`` stamp the index of the nearest ``ref`` stamp (lowest index on a tie) within ``tol``."""
    order = np.argsort(ref, kind="stable")
    rs = ref[order]
    right = np.clip(np.searchsorted(rs, query, side="left"), 0, len(rs) - 1)
    left = np.clip(right - 1, 0, len(rs) - 1)
    # the first sorted position of a value holds its lowest original index (the sort is stable)
    left = np.searchsorted(rs, rs[left], side="left")
    right = np.searchsorted(rs, rs[right], side="left")
    dl = np.abs(query - rs[left])
    dr = np.abs(query - rs[right])
    il, ir = order[left], order[right]
    pick_left = (dl < dr) | ((dl == dr) & (il < ir))
    idx = np.where(pick_left, il, ir)
    d = np.where(pick_left, dl, dr)
    keep = np.flatnonzero(d <= tol)
    return keep.astype(np.int64), idx[keep].astype(np.int64)


def associate_nearest(
    est_stamp_ns: np.ndarray, gt_stamp_ns: np.ndarray, *, max_diff_s: float, offset_s: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """evo's association: nearest stamp with reuse, driven by the shorter trajectory.

    Every stamp of the shorter trajectory (the estimate when both are as long) is paired with the
    nearest stamp of the other (the lowest index on a tie) when ``|Δt| <= max_diff_s``; stamps of the
    longer trajectory may be paired more than once (as ``evo.core.sync.associate_trajectories``).

    Args:
        est_stamp_ns: Estimated stamps (ns).
        gt_stamp_ns: Ground-truth stamps (ns).
        max_diff_s: Largest accepted |Δt| (seconds, inclusive).
        offset_s: Added to the estimated stamps first.

    Returns:
        ``(est_index, gt_index)`` in the order of the shorter trajectory.
    """
    est = np.asarray(est_stamp_ns, dtype=np.int64) + round(offset_s * 1e9)
    gt = np.asarray(gt_stamp_ns, dtype=np.int64)
    if len(est) == 0 or len(gt) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    tol = round(max_diff_s * 1e9)
    if len(gt) >= len(est):
        return _nearest(est, gt, tol)
    ig, ie = _nearest(gt, est, tol)
    return ie, ig


def compute_ate(est: Trajectory, gt: Trajectory, config: AteConfig | None = None) -> AteResult:
    """ATE of ``est`` against ``gt`` (see the module docstring).

    Raises:
        AteError: No pose pairs within the tolerance, or too few for the alignment.
    """
    cfg = config if config is not None else AteConfig()
    pair = associate_nearest if cfg.association is Association.NEAREST else associate
    ie, ig = pair(est.stamp_ns, gt.stamp_ns, max_diff_s=cfg.max_diff_s, offset_s=cfg.offset_s)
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


def _stamp_ns(token: str, where: str) -> int:
    try:
        value = Decimal(token)
    except InvalidOperation:
        raise AteError(f"{where}: timestamp {token!r} is not a number") from None
    if not value.is_finite():
        raise AteError(f"{where}: timestamp {token!r} is not finite")
    return int((value * 1_000_000_000).to_integral_value())


def read_tum_trajectory(path: str | Path) -> Trajectory:
    """Read a TUM trajectory file (``timestamp tx ty tz qx qy qz qw`` per line, ``#`` comments).

    Whitespace- or comma-separated; a trailing delimiter is tolerated.

    Raises:
        AteError: The file is missing, a line does not have 8 numbers, or a pose is not finite or
            its quaternion is not unit (names the file and line).
    """
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise AteError(f"{p}: cannot read TUM trajectory ({exc.strerror or exc})") from None
    stamps: list[int] = []
    poses: list[np.ndarray] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        tokens = line.replace(",", " ").split()
        where = f"{p}:{lineno}"
        if len(tokens) != 8:
            raise AteError(f"{where}: expected 8 values 'timestamp tx ty tz qx qy qz qw', got {len(tokens)}")
        stamps.append(_stamp_ns(tokens[0], where))
        try:
            vals = np.array([float(t) for t in tokens[1:]])
        except ValueError:
            raise AteError(f"{where}: non-numeric pose value in {line!r}") from None
        if not np.all(np.isfinite(vals)):
            raise AteError(f"{where}: pose is not finite ({line!r})")
        try:
            poses.append(T_from_quat_xyzw(vals[:3], vals[3:], what=where))
        except FslamError as exc:
            raise AteError(str(exc)) from None
    T = np.stack(poses) if poses else np.zeros((0, 4, 4))
    return Trajectory(np.asarray(stamps, dtype=np.int64), T)


def _format_stamp(ns: int) -> str:
    sign = "-" if ns < 0 else ""
    a = abs(int(ns))
    return f"{sign}{a // 1_000_000_000}.{a % 1_000_000_000:09d}"


def write_tum_trajectory(path: str | Path, traj: Trajectory, *, header: str | None = None) -> None:
    """Write a TUM trajectory file (stamps exact to the nanosecond, values with 17 significant digits).

    Raises:
        AteError: The file cannot be written.
    """
    lines = []
    if header:
        lines.extend(f"# {h}" for h in header.splitlines())
    lines.append("# timestamp tx ty tz qx qy qz qw")
    for ns, T in zip(traj.stamp_ns.tolist(), traj.T_world_cam, strict=True):
        q = quat_xyzw_from_R(T[:3, :3])
        vals = [*T[:3, 3].tolist(), *q.tolist()]
        lines.append(
            " ".join([_format_stamp(ns), *(repr(float(v)) if math.isfinite(v) else "nan" for v in vals)])
        )
    p = Path(path)
    try:
        p.write_text("\n".join(lines) + "\n")
    except OSError as exc:
        raise AteError(f"{p}: cannot write TUM trajectory ({exc.strerror or exc})") from None
