"""Smooth hand-held camera trajectories that look at the furniture and come back to earlier places.

The camera visits one viewpoint per point of interest of the scene, ordered around the room, then
revisits the first few (the loop closures). Positions and viewing directions (yaw, pitch) are Catmull-Rom
splines through the viewpoints with a little smooth hand-held jitter; the camera slows down (but does not
stop) at each
viewpoint. Poses are ``T_world_cam`` (camera-to-world, OpenCV camera axes: x right, y down, z forward).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from fslam.config import check_range, setting
from fslam.errors import ConfigError
from fslam.sources.synthetic.errors import SyntheticError
from fslam.sources.synthetic.scene import Scene

__all__ = ["RevisitView", "TrajectoryConfig", "look_at", "make_trajectory"]


class RevisitView(enum.StrEnum):
    """How the end of the trajectory revisits the first viewpoints."""

    SAME = "same"
    DIFFERENT = "different"


@dataclass(frozen=True)
class TrajectoryConfig:
    """Length, speed and shape of the camera path."""

    num_frames: int = setting(300, "Number of frames.")
    fps: float = setting(30.0, "Frame rate; stamps are start_stamp_ns + i * 1e9 / fps.")
    start_stamp_ns: int = setting(0, "Stamp of the first frame in nanoseconds.")
    view_distance_m: float = setting(1.6, "Preferred horizontal distance from a viewpoint to its target.")
    min_view_distance_m: float = setting(0.8, "Closest the viewpoint may move in when the room is tight.")
    camera_height_offset_m: float = setting(0.35, "Camera height above the target it looks at.")
    min_camera_height_m: float = setting(0.9, "Lowest camera height.")
    max_camera_height_m: float = setting(1.8, "Highest camera height.")
    wall_margin_m: float = setting(0.35, "Smallest distance between the camera and a wall.")
    obstacle_margin_m: float = setting(0.25, "Smallest horizontal distance between the camera and furniture.")
    revisits: int = setting(2, "How many of the first viewpoints are visited again at the end.")
    revisit_view: RevisitView = setting(
        RevisitView.SAME,
        "'same': come back to the same viewpoints; 'different': look at the same places "
        "from another side and height (hard for appearance-based retrieval).",
    )
    revisit_yaw_deg: float = setting(40.0, "With revisit_view 'different': yaw offset around the target.")
    jitter_m: float = setting(0.01, "Amplitude of the smooth hand-held position jitter (metres).")
    jitter_rad: float = setting(0.01, "Amplitude of the smooth hand-held rotation jitter (radians).")
    max_points_of_interest: int = setting(0, "Visit at most this many points of interest (0 = all).")

    def __post_init__(self) -> None:
        if not isinstance(self.revisit_view, RevisitView):
            try:
                object.__setattr__(self, "revisit_view", RevisitView(self.revisit_view))
            except ValueError:
                raise ConfigError(
                    f"'revisit_view' = {self.revisit_view!r} is not one of {[v.value for v in RevisitView]}"
                ) from None
        check_range("num_frames", self.num_frames, lo=1, hi=1_000_000)
        check_range("fps", self.fps, lo=0.1, hi=1000.0)
        check_range("start_stamp_ns", self.start_stamp_ns, lo=0)
        check_range("view_distance_m", self.view_distance_m, lo=0.2, hi=10.0)
        check_range("min_view_distance_m", self.min_view_distance_m, lo=0.1, hi=self.view_distance_m)
        check_range("camera_height_offset_m", self.camera_height_offset_m, lo=-1.0, hi=2.0)
        check_range("min_camera_height_m", self.min_camera_height_m, lo=0.1)
        check_range("max_camera_height_m", self.max_camera_height_m, lo=self.min_camera_height_m)
        check_range("wall_margin_m", self.wall_margin_m, lo=0.05)
        check_range("obstacle_margin_m", self.obstacle_margin_m, lo=0.0)
        check_range("revisits", self.revisits, lo=0)
        check_range("revisit_yaw_deg", self.revisit_yaw_deg, lo=0.0, hi=90.0)
        check_range("jitter_m", self.jitter_m, lo=0.0, hi=0.5)
        check_range("jitter_rad", self.jitter_rad, lo=0.0, hi=0.5)
        check_range("max_points_of_interest", self.max_points_of_interest, lo=0)


def look_at(position_m: np.ndarray, target_m: np.ndarray, roll_rad: float = 0.0) -> np.ndarray:
    """The camera-to-world pose of a camera at ``position_m`` looking at ``target_m`` (world z up)."""
    p = np.asarray(position_m, dtype=np.float64)
    z = np.asarray(target_m, dtype=np.float64) - p
    norm = np.linalg.norm(z)
    if norm < 1e-9:
        raise SyntheticError("look_at: position and target coincide")
    z /= norm
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-6:
        x = np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    if roll_rad:
        c, s = math.cos(roll_rad), math.sin(roll_rad)
        x, y = c * x + s * y, -s * x + c * y
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, p
    return T


class _Space:
    """Free-space test: inside the room with a margin and outside furniture footprints."""

    def __init__(self, scene: Scene, cfg: TrajectoryConfig) -> None:
        self.lo = np.array([cfg.wall_margin_m, cfg.wall_margin_m])
        self.hi = np.array(scene.room_size_m[:2]) - cfg.wall_margin_m
        if np.any(self.hi <= self.lo):
            raise SyntheticError(f"trajectory: room {list(scene.room_size_m)} is too small for wall_margin_m")
        m = cfg.obstacle_margin_m
        boxes = [(n.box_min_m, n.box_max_m) for n in scene.nodes if n.parent_id is None]
        self.bmin = np.array([[b[0][0] - m, b[0][1] - m, b[0][2]] for b in boxes]).reshape(-1, 3)
        self.bmax = np.array([[b[1][0] + m, b[1][1] + m, b[1][2]] for b in boxes]).reshape(-1, 3)

    def blocked(self, p: np.ndarray) -> np.ndarray:
        """Which obstacle boxes contain the camera point (with 0.15 m vertical clearance)."""
        return (
            (p[0] > self.bmin[:, 0])
            & (p[0] < self.bmax[:, 0])
            & (p[1] > self.bmin[:, 1])
            & (p[1] < self.bmax[:, 1])
            & (p[2] > self.bmin[:, 2] - 0.15)
            & (p[2] < self.bmax[:, 2] + 0.15)
        )

    def free(self, p: np.ndarray) -> bool:
        return bool(np.all(p[:2] >= self.lo) and np.all(p[:2] <= self.hi) and not self.blocked(p).any())

    def push_out(self, p: np.ndarray) -> np.ndarray:
        q = p.copy()
        for _ in range(4):
            hits = np.flatnonzero(self.blocked(q))
            if len(hits) == 0:
                break
            i = hits[0]
            cand = [
                (q[0] - self.bmin[i, 0], np.array([self.bmin[i, 0], q[1]])),
                (self.bmax[i, 0] - q[0], np.array([self.bmax[i, 0], q[1]])),
                (q[1] - self.bmin[i, 1], np.array([q[0], self.bmin[i, 1]])),
                (self.bmax[i, 1] - q[1], np.array([q[0], self.bmax[i, 1]])),
            ]
            inside = [c for c in cand if np.all(c[1] >= self.lo) and np.all(c[1] <= self.hi)]
            best = min(inside or cand, key=lambda c: c[0])
            q[:2] = best[1]
        q[:2] = np.clip(q[:2], self.lo, self.hi)
        return q


def _viewpoint(
    space: _Space,
    target: np.ndarray,
    facing: np.ndarray,
    cfg: TrajectoryConfig,
    scale: float = 1.0,
    dz: float = 0.0,
) -> np.ndarray:
    z = float(
        np.clip(target[2] + cfg.camera_height_offset_m + dz, cfg.min_camera_height_m, cfg.max_camera_height_m)
    )
    dists = np.linspace(cfg.view_distance_m * scale, cfg.min_view_distance_m, 6)
    for d in dists:
        p = np.array([target[0] + facing[0] * d, target[1] + facing[1] * d, z])
        if space.free(p):
            return p
    p = np.array([target[0] + facing[0] * dists[-1], target[1] + facing[1] * dists[-1], z])
    return space.push_out(p)


def _rot_z(v: np.ndarray, yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])


def _catmull_rom(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray, p3: np.ndarray, u: np.ndarray) -> np.ndarray:
    u = u[:, None]
    return 0.5 * (
        2 * p1 + (-p0 + p2) * u + (2 * p0 - 5 * p1 + 4 * p2 - p3) * u**2 + (-p0 + 3 * p1 - 3 * p2 + p3) * u**3
    )


def _smooth_noise(rng: np.random.Generator, t_s: np.ndarray, dims: int) -> np.ndarray:
    """Sum of three random low-frequency sinusoids per dimension, amplitude ~1."""
    out = np.zeros((len(t_s), dims))
    for d in range(dims):
        for _ in range(3):
            freq = rng.uniform(0.1, 0.6)
            phase = rng.uniform(0, 2 * np.pi)
            out[:, d] += np.sin(2 * np.pi * freq * t_s + phase) / 1.7
    return out


def make_trajectory(scene: Scene, cfg: TrajectoryConfig, seed: int) -> list[tuple[int, np.ndarray]]:
    """Camera poses through the scene's points of interest.

    Returns:
        ``num_frames`` pairs ``(stamp_ns, T_world_cam)``, the pose a 4×4 float64 camera-to-world matrix.

    Raises:
        SyntheticError: The scene has no point of interest, or the room cannot hold the camera.
    """
    rng = np.random.default_rng([int(seed), 1])
    pois = list(scene.points_of_interest)
    if not pois:
        raise SyntheticError(f"trajectory: scene {scene.scene_id} has no points of interest")
    centre = np.array(scene.room_size_m[:2]) / 2
    pois.sort(key=lambda p: math.atan2(p.target_m[1] - centre[1], p.target_m[0] - centre[0]))
    if cfg.max_points_of_interest and len(pois) > cfg.max_points_of_interest:
        keep = np.linspace(0, len(pois) - 1, cfg.max_points_of_interest).round().astype(int)
        pois = [pois[i] for i in sorted(set(keep.tolist()))]
    space = _Space(scene, cfg)
    pos: list[np.ndarray] = []
    tgt: list[np.ndarray] = []
    for p in pois:
        t = np.asarray(p.target_m, dtype=np.float64)
        pos.append(_viewpoint(space, t, np.asarray(p.facing, dtype=np.float64), cfg))
        tgt.append(t)
    for i in range(min(cfg.revisits, len(pois))):
        t = tgt[i]
        facing = np.asarray(pois[i].facing, dtype=np.float64)
        if cfg.revisit_view is RevisitView.SAME:
            offset = np.append(rng.uniform(-0.05, 0.05, size=2), 0.0)
            pos.append(space.push_out(pos[i] + offset))
        else:
            yaw = math.radians(cfg.revisit_yaw_deg)
            options = [_viewpoint(space, t, _rot_z(facing, sgn * yaw), cfg, 1.15, 0.3) for sgn in (1.0, -1.0)]
            pos.append(max(options, key=lambda q: float(np.linalg.norm(q[:2] - pos[i][:2]))))
        tgt.append(t.copy())
    P = np.array(pos)
    L = np.array(tgt)
    # the view is interpolated as (yaw, pitch), not as a look-at point: a target point swept across
    # the room would pass under the camera and flip the view
    D = (L - P) / np.linalg.norm(L - P, axis=1, keepdims=True)
    yaw = np.unwrap(np.arctan2(D[:, 1], D[:, 0]))
    pitch = np.arcsin(np.clip(D[:, 2], -1.0, 1.0))
    A = np.stack([yaw, pitch], axis=1)
    n_knots = len(P)
    N = cfg.num_frames
    if n_knots == 1 or N == 1:
        frames_P = np.repeat(P[:1], N, axis=0)
        frames_A = np.repeat(A[:1], N, axis=0)
    else:
        seg_len = np.linalg.norm(np.diff(P, axis=0), axis=1)
        seg_ang = np.arccos(np.clip(np.einsum("ij,ij->i", D[:-1], D[1:]), -1.0, 1.0))
        weight = seg_len + 0.6 * seg_ang + 0.15
        knot_frame = np.concatenate([[0.0], np.cumsum(weight)]) / weight.sum() * (N - 1)
        idx = np.arange(N, dtype=np.float64)
        seg = np.clip(np.searchsorted(knot_frame, idx, side="right") - 1, 0, n_knots - 2)
        span = knot_frame[seg + 1] - knot_frame[seg]
        u = np.clip((idx - knot_frame[seg]) / np.maximum(span, 1e-9), 0.0, 1.0)
        u = 0.5 * u + 0.5 * u * u * (3 - 2 * u)
        Pe = np.vstack([P[:1], P, P[-1:]])
        Ae = np.vstack([A[:1], A, A[-1:]])
        frames_P = np.empty((N, 3))
        frames_A = np.empty((N, 2))
        for k in np.unique(seg):
            sel = seg == k
            frames_P[sel] = _catmull_rom(Pe[k], Pe[k + 1], Pe[k + 2], Pe[k + 3], u[sel])
            frames_A[sel] = _catmull_rom(Ae[k], Ae[k + 1], Ae[k + 2], Ae[k + 3], u[sel])
    t_s = np.arange(N) / cfg.fps
    frames_P = frames_P + cfg.jitter_m * _smooth_noise(rng, t_s, 3)
    frames_A = frames_A + cfg.jitter_rad * _smooth_noise(rng, t_s, 2)
    frames_A[:, 1] = np.clip(frames_A[:, 1], -1.2, 1.2)
    roll = cfg.jitter_rad * _smooth_noise(rng, t_s, 1)[:, 0]
    forward = np.stack(
        [
            np.cos(frames_A[:, 1]) * np.cos(frames_A[:, 0]),
            np.cos(frames_A[:, 1]) * np.sin(frames_A[:, 0]),
            np.sin(frames_A[:, 1]),
        ],
        axis=1,
    )
    out: list[tuple[int, np.ndarray]] = []
    h = scene.room_size_m[2]
    for i in range(N):
        p = space.push_out(frames_P[i])
        p[2] = float(np.clip(p[2], 0.2, h - 0.2))
        stamp = cfg.start_stamp_ns + round(i * 1e9 / cfg.fps)
        out.append((int(stamp), look_at(p, p + forward[i], float(roll[i]))))
    return out
