"""A small ray-cast RGB-D world with exact ground truth, for tracker tests and benchmarks.

The world is a closed box room whose six faces carry deterministic, corner-rich textures (random
rectangles and discs of random grey levels over smooth noise). Each frame is ray cast exactly: the
depth is the z-depth of the nearest face and the colour is bilinearly sampled from its texture.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from fslam.geom.se3 import exp_so3, make_T
from fslam.msgs import CameraIntrinsics

__all__ = [
    "BoxRoom",
    "SyntheticFrame",
    "make_room",
    "orbit_poses",
    "render_box_room",
    "synthetic_rgbd_sequence",
]

_TEX = 512


@dataclass(frozen=True, eq=False)
class SyntheticFrame:
    """One rendered frame: RGB uint8 H×W×3, depth float32 metres H×W, ground-truth ``T_world_cam``."""

    rgb: np.ndarray
    depth_m: np.ndarray
    T_world_cam: np.ndarray


def _texture(rng: np.random.Generator) -> np.ndarray:
    base = cv2.GaussianBlur(rng.uniform(60, 200, (_TEX, _TEX)).astype(np.float32), (0, 0), 12)
    img = base.astype(np.uint8)
    for _ in range(260):
        c = int(rng.integers(0, 256))
        x, y = (int(v) for v in rng.integers(0, _TEX, 2))
        if rng.random() < 0.5:
            w, h = (int(v) for v in rng.integers(6, 40, 2))
            cv2.rectangle(img, (x, y), (x + w, y + h), c, thickness=-1)
        else:
            cv2.circle(img, (x, y), int(rng.integers(4, 20)), c, thickness=-1)
    return img


def _sample(texture: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear texture lookup at N float positions (cv2.remap over a padded 2-D map)."""
    n = len(x)
    cols = 1024
    rows = -(-n // cols)
    mx = np.zeros(rows * cols, dtype=np.float32)
    my = np.zeros(rows * cols, dtype=np.float32)
    mx[:n] = x
    my[:n] = y
    out = cv2.remap(texture, mx.reshape(rows, cols), my.reshape(rows, cols), cv2.INTER_LINEAR)
    return out.reshape(-1)[:n].astype(np.float32)


@dataclass(frozen=True, eq=False)
class _Face:
    origin: np.ndarray  # a corner of the face (world)
    e_u: np.ndarray  # first edge vector (world, metres)
    e_v: np.ndarray  # second edge vector
    normal: np.ndarray  # unit normal
    texture: np.ndarray


@dataclass(frozen=True, eq=False)
class BoxRoom:
    """A textured box room (six faces), made by :func:`make_room`."""

    faces: tuple[_Face, ...]


def make_room(*, size_m: tuple[float, float, float] = (4.0, 2.7, 4.0), seed: int = 0) -> BoxRoom:
    """A box room of ``size_m`` (x, y, z metres) with seeded textures; the origin is inside it, off-centre."""
    return BoxRoom(tuple(_room(size_m, seed)))


def _room(size_m: tuple[float, float, float], seed: int) -> list[_Face]:
    rng = np.random.default_rng(seed)
    sx, sy, sz = size_m
    # Off-centre, so that a camera at the origin looking along +z sees two walls and the floor.
    lo = np.array([-0.4 * sx, -0.45 * sy, -0.25 * sz])
    X, Y, Z = np.eye(3)
    specs = [
        (lo, sx * X, sz * Z),  # y = lo wall
        (lo + sy * Y, sx * X, sz * Z),
        (lo, sy * Y, sz * Z),  # x = lo wall
        (lo + sx * X, sy * Y, sz * Z),
        (lo, sx * X, sy * Y),  # z = lo
        (lo + sz * Z, sx * X, sy * Y),
    ]
    faces = []
    for o, eu, ev in specs:
        n = np.cross(eu, ev)
        faces.append(_Face(o, eu, ev, n / np.linalg.norm(n), _texture(rng)))
    return faces


def render_box_room(T_world_cam: np.ndarray, camera: CameraIntrinsics, room: BoxRoom) -> SyntheticFrame:
    """Ray cast the box room from a camera pose (camera inside the room, z forward, y down)."""
    faces = room.faces
    h, w = camera.height, camera.width
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    d_cam = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], -1)
    R = T_world_cam[:3, :3]
    c = T_world_cam[:3, 3]
    d = d_cam.reshape(-1, 3) @ R.T
    best_t = np.full(len(d), np.inf)
    gray = np.zeros(len(d), dtype=np.float32)
    for f in faces:
        denom = d @ f.normal
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((f.origin - c) @ f.normal) / denom
        p = c + t[:, None] * d
        rel = p - f.origin
        a = rel @ f.e_u / (f.e_u @ f.e_u)
        b = rel @ f.e_v / (f.e_v @ f.e_v)
        hit = (t > 1e-6) & (a >= 0) & (a <= 1) & (b >= 0) & (b <= 1) & (t < best_t)
        if not np.any(hit):
            continue
        gray[hit] = _sample(f.texture, a[hit] * (_TEX - 1), b[hit] * (_TEX - 1))
        best_t[hit] = t[hit]
    depth = np.where(np.isfinite(best_t), best_t, 0.0).reshape(h, w).astype(np.float32)
    g = np.clip(gray.reshape(h, w), 0, 255).astype(np.uint8)
    rgb = np.stack([g, g, g], -1)
    return SyntheticFrame(rgb, depth, np.array(T_world_cam, dtype=np.float64))


def orbit_poses(n: int, *, radius_m: float = 0.6, step_rad: float = 0.02) -> list[np.ndarray]:
    """Camera poses on a small horizontal circle, slowly panning (about 2 cm and 1° per frame)."""
    poses = []
    for i in range(n):
        a = i * step_rad
        t = np.array([radius_m * np.sin(a), 0.1 * np.sin(3 * a), radius_m * (1 - np.cos(a))])
        R = exp_so3(np.array([0.05 * np.sin(2 * a), 0.5 * a, 0.0]))
        poses.append(make_T(R, t))
    return poses


def synthetic_rgbd_sequence(
    n_frames: int,
    *,
    width: int = 640,
    height: int = 480,
    seed: int = 0,
    step_rad: float = 0.02,
) -> tuple[CameraIntrinsics, list[SyntheticFrame]]:
    """Render ``n_frames`` of the box room along :func:`orbit_poses` with TUM-fr3-like intrinsics."""
    sx = width / 640.0
    sy = height / 480.0
    camera = CameraIntrinsics(width, height, 535.4 * sx, 539.2 * sy, 320.1 * sx, 247.6 * sy)
    room = make_room(seed=seed)
    frames = [render_box_room(T, camera, room) for T in orbit_poses(n_frames, step_rad=step_rad)]
    return camera, frames
