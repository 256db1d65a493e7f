"""Pinhole projection helpers over :class:`fslam.msgs.CameraIntrinsics`."""

from __future__ import annotations

import numpy as np

from fslam.msgs import CameraIntrinsics

__all__ = ["backproject_px", "project_points", "sample_depth"]


def backproject_px(uv_px: np.ndarray, depth_m: np.ndarray, camera: CameraIntrinsics) -> np.ndarray:
    """Back-project N pixels with N depths (metres) to N×3 camera-frame points (float64)."""
    uv = np.asarray(uv_px, dtype=np.float64)
    z = np.asarray(depth_m, dtype=np.float64)
    x = (uv[:, 0] - camera.cx) / camera.fx * z
    y = (uv[:, 1] - camera.cy) / camera.fy * z
    return np.stack([x, y, z], axis=1)


def project_points(points_cam: np.ndarray, camera: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Project N×3 camera-frame points to pixels.

    Returns:
        ``(uv_px, in_front)``: N×2 float64 pixel positions (garbage where ``in_front`` is false) and
        an N boolean mask of points with positive depth.
    """
    P = np.asarray(points_cam, dtype=np.float64)
    z = P[:, 2]
    in_front = z > 1e-6
    zs = np.where(in_front, z, 1.0)
    u = camera.fx * P[:, 0] / zs + camera.cx
    v = camera.fy * P[:, 1] / zs + camera.cy
    return np.stack([u, v], axis=1), in_front


def sample_depth(depth_m: np.ndarray, uv_px: np.ndarray) -> np.ndarray:
    """Nearest-pixel depth lookup (metres, 0 outside the image) at N float pixel positions."""
    h, w = depth_m.shape
    u = np.floor(np.asarray(uv_px)[:, 0] + 0.5).astype(np.int64)
    v = np.floor(np.asarray(uv_px)[:, 1] + 0.5).astype(np.int64)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    out = np.zeros(len(u), dtype=np.float64)
    out[inside] = depth_m[v[inside], u[inside]]
    return out
