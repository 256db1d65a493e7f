"""A tiny built-in RGB-D source: a camera orbiting above a textured floor.

It needs no data and no rendering library: the floor is a plane, so each frame is an exact
perspective warp of a seeded texture, and depth follows from the plane equation. It keeps the demo
and the tests self-contained; the synthetic functional world is the richer source.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from fslam.config import check_range, setting
from fslam.msgs import CameraIntrinsics, Frame

__all__ = ["BuiltinConfig", "BuiltinSource"]

_TEXTURE_PX_PER_M = 200.0


@dataclass(frozen=True)
class BuiltinConfig:
    """The built-in orbit source."""

    frames: int = setting(60, "Number of frames.")
    width: int = setting(160, "Image width in pixels.")
    height: int = setting(120, "Image height in pixels.")
    fov_deg: float = setting(60.0, "Horizontal field of view (degrees).")
    fps: float = setting(15.0, "Frame rate (sets the stamps).")
    radius_m: float = setting(1.0, "Orbit radius (metres).")
    height_m: float = setting(1.2, "Camera height above the floor (metres).")
    floor_size_m: float = setting(6.0, "Side of the textured floor square (metres).")

    def __post_init__(self) -> None:
        check_range("source.frames", self.frames, lo=1)
        check_range("source.width", self.width, lo=16, hi=4096)
        check_range("source.height", self.height, lo=16, hi=4096)
        check_range("source.fov_deg", self.fov_deg, lo=10.0, hi=150.0)
        check_range("source.fps", self.fps, lo=0.1)
        check_range("source.radius_m", self.radius_m, lo=0.0)
        check_range("source.height_m", self.height_m, lo=0.1)
        check_range("source.floor_size_m", self.floor_size_m, lo=1.0)


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Camera-to-world pose (OpenCV camera: x right, y down, z forward; world z up)."""
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.array([0.0, 0.0, 1.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


class BuiltinSource:
    """Frames of the built-in orbit (deterministic given the seed)."""

    def __init__(self, cfg: BuiltinConfig, seed: int) -> None:
        self.cfg = cfg
        rng = np.random.default_rng(seed)
        n = int(cfg.floor_size_m * _TEXTURE_PX_PER_M)
        coarse = rng.integers(0, 256, size=(n // 16, n // 16, 3), dtype=np.uint8)
        tex = cv2.resize(coarse, (n, n), interpolation=cv2.INTER_NEAREST)
        fine = rng.integers(0, 60, size=(n, n, 3), dtype=np.uint8)
        self.texture = cv2.add(cv2.GaussianBlur(tex, (0, 0), 2.0), fine)
        f = cfg.width / (2.0 * np.tan(np.radians(cfg.fov_deg) / 2.0))
        self.camera = CameraIntrinsics(
            cfg.width, cfg.height, f, f, (cfg.width - 1) / 2.0, (cfg.height - 1) / 2.0
        )

    def num_frames(self) -> int:
        """Frames this source yields."""
        return self.cfg.frames

    def describe(self) -> dict[str, Any]:
        """Source description for the log."""
        return {"name": "builtin orbit", "frames": self.cfg.frames, "size": [self.cfg.width, self.cfg.height]}

    def attachments(self) -> list[tuple[str, str, bytes]]:
        """No ground-truth files beyond the per-frame poses."""
        return []

    def pose(self, i: int) -> np.ndarray:
        """Ground-truth camera-to-world pose of frame ``i`` (one full orbit over the sequence)."""
        a = 2.0 * np.pi * i / self.cfg.frames
        eye = np.array([self.cfg.radius_m * np.cos(a), self.cfg.radius_m * np.sin(a), self.cfg.height_m])
        target = np.array([0.3 * np.cos(a + 0.8), 0.3 * np.sin(a + 0.8), 0.0])
        return _look_at(eye, target)

    def render(self, T_world_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """RGB (uint8) and depth (uint16 mm) of the floor seen from a pose."""
        cam = self.camera
        K = cam.K()
        T_cam_world = np.linalg.inv(T_world_cam)
        half = self.cfg.floor_size_m / 2.0
        # Texture pixel (u, v) -> floor point (x, y, 0) -> image via K [r1 r2 t].
        A = np.array([[1 / _TEXTURE_PX_PER_M, 0, -half], [0, 1 / _TEXTURE_PX_PER_M, -half], [0, 0, 1]])
        R, t = T_cam_world[:3, :3], T_cam_world[:3, 3]
        H = K @ np.column_stack([R[:, 0], R[:, 1], t]) @ A
        rgb = cv2.warpPerspective(self.texture, H, (cam.width, cam.height), flags=cv2.INTER_LINEAR)
        u, v = np.meshgrid(np.arange(cam.width, dtype=np.float64), np.arange(cam.height, dtype=np.float64))
        rays = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u)], axis=-1)
        d_world = rays @ T_world_cam[:3, :3].T
        origin_z = T_world_cam[2, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = -origin_z / d_world[..., 2]  # ray parameter = camera-frame depth (rays have z = 1)
        hit = T_world_cam[:3, 3] + s[..., None] * d_world
        valid = (s > 0) & (np.abs(hit[..., 0]) < half) & (np.abs(hit[..., 1]) < half) & (s < 10.0)
        depth = np.where(valid, np.round(s * 1000.0), 0).astype(np.uint16)
        rgb[~valid] = 0
        return rgb, depth

    def frames(self) -> Iterator[Frame]:
        """The frames in order."""
        for i in range(self.cfg.frames):
            T = self.pose(i)
            rgb, depth = self.render(T)
            stamp_ns = round(i * 1e9 / self.cfg.fps)
            yield Frame(i, stamp_ns, rgb, depth, 1000.0, self.camera, T)
