"""Stamped trajectories and their files: the :class:`Trajectory` type, TUM and ICL-NUIM / Open3D ``.log``
reading, TUM writing, and stamp association.

Every package that reads or pairs trajectories (the dataset sources, ATE, the CLI) uses this module, so a
trajectory file means the same thing everywhere.

* **TUM** (``timestamp tx ty tz qx qy qz qw`` per line, camera-to-world, ``#`` comments; whitespace- or
  comma-separated). Stamps are parsed exactly (decimal seconds to integer nanoseconds).
* **.log** (ICL-NUIM, Open3D ``PinholeCameraTrajectory``): blocks of five lines, a metadata line of three
  integers ``frame frame count`` and the four rows of a 4×4 camera-to-world matrix. The file holds
  frame indices, not stamps: the first integer of the metadata line is the 0-based frame index, and the
  caller says which stamp a frame index has (the stamps of the frames of the associated image list, or
  ``index / fps``).
* **Association**: ``one_to_one`` (TUM's ``associate.py``: candidate pairs within the tolerance, closest
  first, every stamp used at most once) and ``nearest`` (evo 1.38.1's ``associate_trajectories``: each
  stamp of the shorter trajectory takes the nearest stamp of the other, which may be reused).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation
from pathlib import Path

import numpy as np

from fslam.errors import FslamError
from fslam.geom.errors import GeomError
from fslam.geom.quat import T_from_quat_xyzw, quat_xyzw_from_R

__all__ = [
    "Association",
    "Trajectory",
    "TrajectoryError",
    "TrajectoryFormat",
    "associate",
    "associate_nearest",
    "associate_stamps",
    "parse_stamp_ns",
    "read_log_poses",
    "read_log_trajectory",
    "read_trajectory",
    "read_tum_trajectory",
    "trajectory_format",
    "write_tum_trajectory",
]


class TrajectoryError(GeomError):
    """A trajectory is malformed or its file cannot be read or written (names the file and line)."""


class TrajectoryFormat(enum.StrEnum):
    """Format of a trajectory file (``auto``: ``.log`` by its extension, anything else TUM)."""

    AUTO = "auto"
    TUM = "tum"
    LOG = "log"


class Association(enum.StrEnum):
    """How the stamps of two trajectories are paired.

    ``ONE_TO_ONE`` (fslam's default): candidate pairs within the tolerance are taken closest first, and
    every stamp of either trajectory is used at most once. ``NEAREST`` (evo 1.38.1,
    ``sync.associate_trajectories``): every stamp of the *shorter* trajectory (the estimate when both
    have as many) takes the nearest stamp of the other one (the earlier one on a tie) if it lies within
    the tolerance; a stamp of the longer trajectory may be taken more than once.
    """

    ONE_TO_ONE = "one_to_one"
    NEAREST = "nearest"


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
            raise TrajectoryError(
                f"trajectory: expected N stamps and N×4×4 poses, got {s.shape} and {T.shape}"
            )
        bad = np.flatnonzero(~np.all(np.isfinite(T.reshape(len(T), -1)), axis=1))
        if len(bad):
            raise TrajectoryError(f"trajectory: pose {int(bad[0])} (stamp {int(s[bad[0]])} ns) is not finite")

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


# ------------------------------------------------------------------------------------------ stamps


def parse_stamp_ns(token: str, where: str, *, error: type[FslamError] = TrajectoryError) -> int:
    """Decimal seconds (``"1341841290.0416"``) to integer nanoseconds, exactly (no float rounding).

    Args:
        token: The number as written in the file.
        where: File and line (or file name) for the error message.
        error: The exception type to raise (the caller's package family).

    Raises:
        error: The token is not a finite number.
    """
    try:
        value = Decimal(token)
    except InvalidOperation:
        raise error(f"{where}: timestamp {token!r} is not a number") from None
    if not value.is_finite():
        raise error(f"{where}: timestamp {token!r} is not finite")
    return int((value * 1_000_000_000).to_integral_value())


def _format_stamp(ns: int) -> str:
    sign = "-" if ns < 0 else ""
    a = abs(int(ns))
    return f"{sign}{a // 1_000_000_000}.{a % 1_000_000_000:09d}"


# ------------------------------------------------------------------------------------- association


def _empty_pairs() -> tuple[np.ndarray, np.ndarray]:
    return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)


def associate(
    est_stamp_ns: np.ndarray, gt_stamp_ns: np.ndarray, *, max_diff_s: float, offset_s: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one nearest-stamp association within a tolerance, closest pairs first.

    Args:
        est_stamp_ns: Estimated (or query) stamps (ns).
        gt_stamp_ns: Ground-truth (or reference) stamps (ns).
        max_diff_s: Largest accepted |Δt| (seconds, inclusive).
        offset_s: Added to the estimated stamps first.

    Returns:
        ``(est_index, gt_index)`` sorted by estimate index.
    """
    est = np.asarray(est_stamp_ns, dtype=np.int64) + round(offset_s * 1e9)
    gt = np.asarray(gt_stamp_ns, dtype=np.int64)
    if len(est) == 0 or len(gt) == 0:
        return _empty_pairs()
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
        return _empty_pairs()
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
        return _empty_pairs()
    tol = round(max_diff_s * 1e9)
    if len(gt) >= len(est):
        return _nearest(est, gt, tol)
    ig, ie = _nearest(gt, est, tol)
    return ie, ig


def associate_stamps(
    est_stamp_ns: np.ndarray,
    gt_stamp_ns: np.ndarray,
    association: Association,
    *,
    max_diff_s: float,
    offset_s: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Pair two stamp lists by ``association`` (:func:`associate` or :func:`associate_nearest`)."""
    pair = associate_nearest if association is Association.NEAREST else associate
    return pair(est_stamp_ns, gt_stamp_ns, max_diff_s=max_diff_s, offset_s=offset_s)


# ------------------------------------------------------------------------------------------- files


def _read_text(p: Path, what: str) -> str:
    try:
        return p.read_text()
    except OSError as exc:
        raise TrajectoryError(f"{p}: cannot read {what} ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise TrajectoryError(f"{p}: cannot read {what} (not a text file)") from None


def read_tum_trajectory(path: str | Path) -> Trajectory:
    """Read a TUM trajectory file (``timestamp tx ty tz qx qy qz qw`` per line, ``#`` comments).

    Whitespace- or comma-separated; a trailing delimiter is tolerated.

    Raises:
        TrajectoryError: The file is missing, a line does not have 8 numbers, or a pose is not finite or
            its quaternion is not unit (names the file and line).
    """
    p = Path(path)
    text = _read_text(p, "TUM trajectory")
    stamps: list[int] = []
    poses: list[np.ndarray] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        tokens = line.replace(",", " ").split()
        where = f"{p}:{lineno}"
        if len(tokens) != 8:
            raise TrajectoryError(
                f"{where}: expected 8 values 'timestamp tx ty tz qx qy qz qw', got {len(tokens)}"
            )
        stamps.append(parse_stamp_ns(tokens[0], where))
        try:
            vals = np.array([float(t) for t in tokens[1:]])
        except ValueError:
            raise TrajectoryError(f"{where}: non-numeric pose value in {line!r}") from None
        if not np.all(np.isfinite(vals)):
            raise TrajectoryError(f"{where}: pose is not finite ({line!r})")
        try:
            poses.append(T_from_quat_xyzw(vals[:3], vals[3:], what=where))
        except GeomError as exc:
            raise TrajectoryError(str(exc)) from None
    T = np.stack(poses) if poses else np.zeros((0, 4, 4))
    return Trajectory(np.asarray(stamps, dtype=np.int64), T)


#: Largest deviation of a ``.log`` matrix's last row from ``0 0 0 1`` and of its rotation from orthonormal.
_LOG_TOL = 1e-4


def read_log_poses(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read an ICL-NUIM / Open3D ``.log`` file: frame indices and camera-to-world poses, in file order.

    Each pose is five lines: ``frame frame count`` (three integers; the first is the 0-based frame
    index) and the four rows of the 4×4 camera-to-world matrix.

    Returns:
        ``(frame_index, T_world_cam)``: N int64 indices and N×4×4 float64 poses.

    Raises:
        TrajectoryError: The file cannot be read, a block is incomplete or not numeric, a matrix is not
            a rigid transform, or a frame index is negative or repeated (names the file and line).
    """
    p = Path(path)
    rows = [
        (lineno, line.split())
        for lineno, raw in enumerate(_read_text(p, ".log trajectory").splitlines(), start=1)
        if (line := raw.strip()) and not line.startswith("#")
    ]
    if len(rows) % 5:
        lineno = rows[-(len(rows) % 5)][0]
        raise TrajectoryError(
            f"{p}:{lineno}: incomplete pose block (a .log pose is a 'frame frame count' line and 4 matrix rows)"
        )
    index: list[int] = []
    poses: list[np.ndarray] = []
    seen: dict[int, int] = {}
    for b in range(0, len(rows), 5):
        lineno, meta = rows[b]
        where = f"{p}:{lineno}"
        if len(meta) != 3:
            raise TrajectoryError(
                f"{where}: expected the metadata line 'frame frame count', got {len(meta)} values"
            )
        try:
            k = int(meta[0])
            int(meta[1]), int(meta[2])
        except ValueError:
            raise TrajectoryError(
                f"{where}: metadata line {' '.join(meta)!r} is not three integers"
            ) from None
        if k < 0:
            raise TrajectoryError(f"{where}: frame index {k} is negative")
        if k in seen:
            raise TrajectoryError(f"{where}: frame {k} is also at line {seen[k]}")
        seen[k] = lineno
        M = np.zeros((4, 4))
        for r in range(4):
            rl, tok = rows[b + 1 + r]
            if len(tok) != 4:
                raise TrajectoryError(f"{p}:{rl}: expected 4 matrix values, got {len(tok)}")
            try:
                M[r] = [float(t) for t in tok]
            except ValueError:
                raise TrajectoryError(f"{p}:{rl}: non-numeric matrix value in {' '.join(tok)!r}") from None
        if not np.all(np.isfinite(M)):
            raise TrajectoryError(f"{where}: pose of frame {k} is not finite")
        R = M[:3, :3]
        if (
            np.max(np.abs(M[3] - [0.0, 0.0, 0.0, 1.0])) > _LOG_TOL
            or np.max(np.abs(R.T @ R - np.eye(3))) > _LOG_TOL
        ):
            raise TrajectoryError(f"{where}: pose of frame {k} is not a rigid transform")
        M[3] = [0.0, 0.0, 0.0, 1.0]
        index.append(k)
        poses.append(M)
    return np.asarray(index, dtype=np.int64), (np.stack(poses) if poses else np.zeros((0, 4, 4)))


def read_log_trajectory(
    path: str | Path, *, frame_stamps_ns: Sequence[int] | np.ndarray | None = None, fps: float | None = None
) -> Trajectory:
    """Read a ``.log`` trajectory and give each frame index its stamp.

    Frame index ``k`` gets ``frame_stamps_ns[k]`` when given (the stamps of the sequence's frames, in
    order), else ``round(k / fps)`` seconds in nanoseconds.

    Raises:
        TrajectoryError: As :func:`read_log_poses`; neither stamps nor fps are given; or a frame index is
            beyond the given stamps.
    """
    p = Path(path)
    index, T = read_log_poses(p)
    if frame_stamps_ns is not None:
        stamps = np.asarray(frame_stamps_ns, dtype=np.int64)
        over = np.flatnonzero(index >= len(stamps))
        if len(over):
            raise TrajectoryError(
                f"{p}: frame index {int(index[over[0]])} is beyond the {len(stamps)} frames it is matched to"
            )
        return Trajectory(stamps[index], T)
    if fps is None or not fps > 0.0:
        raise TrajectoryError(
            f"{p}: a .log trajectory holds frame indices; give the frame stamps or an fps > 0"
        )
    return Trajectory(np.asarray([round(int(k) * 1e9 / fps) for k in index], dtype=np.int64), T)


def trajectory_format(path: str | Path, fmt: TrajectoryFormat = TrajectoryFormat.AUTO) -> TrajectoryFormat:
    """The format of a trajectory file: ``fmt`` unless it is ``auto``, then ``log`` for ``.log`` files, else ``tum``."""
    fmt = TrajectoryFormat(fmt)
    if fmt is not TrajectoryFormat.AUTO:
        return fmt
    return TrajectoryFormat.LOG if Path(path).suffix.lower() == ".log" else TrajectoryFormat.TUM


def read_trajectory(
    path: str | Path,
    fmt: TrajectoryFormat = TrajectoryFormat.AUTO,
    *,
    frame_stamps_ns: Sequence[int] | np.ndarray | None = None,
    fps: float | None = None,
) -> Trajectory:
    """Read a TUM or ``.log`` trajectory (see :func:`trajectory_format`; the stamps of a ``.log`` as in
    :func:`read_log_trajectory`).

    Raises:
        TrajectoryError: The file cannot be read or is malformed (names the file and line).
    """
    if trajectory_format(path, fmt) is TrajectoryFormat.LOG:
        return read_log_trajectory(path, frame_stamps_ns=frame_stamps_ns, fps=fps)
    return read_tum_trajectory(path)


def write_tum_trajectory(path: str | Path, traj: Trajectory, *, header: str | None = None) -> None:
    """Write a TUM trajectory file (stamps exact to the nanosecond, values with 17 significant digits).

    Raises:
        TrajectoryError: The file cannot be written.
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
        raise TrajectoryError(f"{p}: cannot write TUM trajectory ({exc.strerror or exc})") from None
