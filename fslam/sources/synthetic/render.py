"""A CPU z-buffer rasteriser of the synthetic scene with a Kinect-like depth model.

Faces are rasterised one by one over their projected bounding rectangle: coverage by edge functions at
pixel centres, depth from the face plane (inverse depth is affine in pixel coordinates), a z-test into
an inverse-depth buffer. Everything after that (texture, shading, masks, depth noise) is one vectorised
pass over the face-id buffer.

Camera convention (OpenCV): ``T_world_cam`` is the 4×4 camera-to-world pose; the camera's x axis points
right, y down, z forward. Pixel (u, v) = (column, row) has its centre at integer coordinates, so
``u = fx · x / z + cx``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from fslam.config import check_range, setting
from fslam.errors import ConfigError
from fslam.msgs.base import CameraIntrinsics, Role
from fslam.sources.synthetic.geometry import Primitive, build_faces
from fslam.sources.synthetic.scene import Scene
from fslam.sources.synthetic.textures import TextureBank
from fslam.sources.synthetic.vocab import label_index

__all__ = ["ROLE_CODES", "RenderConfig", "RenderedFrame", "Renderer"]

#: Values of the role mask: 0 background, then O, C, U.
ROLE_CODES: dict[Role, int] = {Role.O: 1, Role.C: 2, Role.U: 3}


@dataclass(frozen=True)
class RenderConfig:
    """Image size, intrinsics, shading, and the depth-sensor model."""

    width: int = setting(640, "Image width in pixels.")
    height: int = setting(480, "Image height in pixels.")
    fov_x_deg: float = setting(62.0, "Horizontal field of view in degrees (used when fx is not given).")
    fx: float | None = setting(None, "Focal length x in pixels; None = from fov_x_deg.")
    fy: float | None = setting(None, "Focal length y in pixels; None = fx (square pixels).")
    cx: float | None = setting(None, "Principal point x in pixels; None = (width - 1) / 2.")
    cy: float | None = setting(None, "Principal point y in pixels; None = (height - 1) / 2.")
    near_m: float = setting(0.05, "Near clipping plane in metres.")
    texture_size: int = setting(128, "Texture side in texels (power of two).")
    texture_levels: int = setting(4, "Mip levels of each texture (anti-aliasing of distant surfaces).")
    ambient: float = setting(0.55, "Ambient light fraction.")
    diffuse: float = setting(0.7, "Point-light diffuse strength (light at the room's ceiling centre).")
    light_falloff_m: float = setting(3.5, "Distance at which the point light falls to half strength.")
    rgb_noise_std: float = setting(1.5, "Gaussian RGB sensor noise, standard deviation in 8-bit levels.")
    blur_sigma_px: float = setting(0.5, "Optical blur of the RGB image (Gaussian sigma in pixels; 0 = off).")
    motion_blur_exposure: float = setting(
        0.0, "Exposure as a fraction of the frame interval for motion blur from the previous pose (0 = off)."
    )
    depth_noise_coeff: float = setting(1.5e-3, "Axial depth noise sigma(z) = coeff * z^2 (1/m); 0 = off.")
    depth_quantization_m: float = setting(0.001, "Depth is rounded to multiples of this (metres); 0 = off.")
    depth_min_m: float = setting(0.3, "Depth closer than this is invalid (0).")
    depth_max_m: float = setting(5.0, "Depth beyond this is invalid (0).")
    depth_max_incidence_deg: float = setting(
        78.0, "Pixels whose surface is seen at a larger angle from its normal are invalid (grazing)."
    )
    depth_edge_jump_m: float = setting(0.05, "Depth step between neighbours that counts as an edge (metres).")
    depth_edge_dropout: float = setting(0.5, "Probability that a pixel next to a depth edge is invalid.")
    depth_dropout: float = setting(0.0, "Probability that any pixel is invalid (speckle dropout).")

    def __post_init__(self) -> None:
        check_range("width", self.width, lo=16, hi=8192)
        check_range("height", self.height, lo=16, hi=8192)
        check_range("fov_x_deg", self.fov_x_deg, lo=10.0, hi=150.0)
        for key in ("fx", "fy"):
            v = getattr(self, key)
            if v is not None:
                check_range(key, v, lo=1.0)
        check_range("near_m", self.near_m, lo=1e-3, hi=1.0)
        if self.texture_size < 16 or self.texture_size & (self.texture_size - 1):
            raise ConfigError(f"'texture_size' must be a power of two >= 16, got {self.texture_size}")
        check_range("texture_levels", self.texture_levels, lo=1, hi=8)
        check_range("ambient", self.ambient, lo=0.0, hi=2.0)
        check_range("diffuse", self.diffuse, lo=0.0, hi=2.0)
        check_range("light_falloff_m", self.light_falloff_m, lo=0.1)
        check_range("rgb_noise_std", self.rgb_noise_std, lo=0.0, hi=50.0)
        check_range("blur_sigma_px", self.blur_sigma_px, lo=0.0, hi=10.0)
        check_range("motion_blur_exposure", self.motion_blur_exposure, lo=0.0, hi=1.0)
        check_range("depth_noise_coeff", self.depth_noise_coeff, lo=0.0, hi=0.1)
        check_range("depth_quantization_m", self.depth_quantization_m, lo=0.0, hi=0.1)
        check_range("depth_min_m", self.depth_min_m, lo=0.0)
        check_range("depth_max_m", self.depth_max_m, lo=0.0)
        if self.depth_max_m <= self.depth_min_m:
            raise ConfigError(
                f"'depth_max_m' ({self.depth_max_m}) must be greater than 'depth_min_m' ({self.depth_min_m})"
            )
        check_range("depth_max_incidence_deg", self.depth_max_incidence_deg, lo=0.0, hi=90.0)
        check_range("depth_edge_jump_m", self.depth_edge_jump_m, lo=0.0)
        check_range("depth_edge_dropout", self.depth_edge_dropout, lo=0.0, hi=1.0)
        check_range("depth_dropout", self.depth_dropout, lo=0.0, hi=1.0)

    def intrinsics(self) -> CameraIntrinsics:
        """The pinhole intrinsics these settings describe."""
        fx = self.fx if self.fx is not None else (self.width / 2) / math.tan(math.radians(self.fov_x_deg) / 2)
        fy = self.fy if self.fy is not None else fx
        cx = self.cx if self.cx is not None else (self.width - 1) / 2
        cy = self.cy if self.cy is not None else (self.height - 1) / 2
        return CameraIntrinsics(self.width, self.height, float(fx), float(fy), float(cx), float(cy))


@dataclass(frozen=True, eq=False)
class RenderedFrame:
    """One rendered view.

    Attributes:
        rgb: H×W×3 uint8, RGB order.
        depth_m: H×W float32 sensor depth along the optical axis in metres, 0 where invalid.
        depth_gt_m: H×W float32 noise-free depth (0 where no surface).
        instance: H×W int32 node id per pixel (0 = walls, floor, ceiling or nothing).
        role: H×W uint8 role code (:data:`ROLE_CODES`; 0 = background).
        semantic: H×W int32 label index (:func:`~fslam.sources.synthetic.vocab.label_index`; 0 = background).
        rgb_clean: H×W×3 uint8, the noise-free image rounded to 8 bits (``rgb`` before the sensor noise).
        noise_state: ``rng.bit_generator.state`` before the noise draws: the RGB noise
            (``standard_normal((H, W, 3), float32)``, when ``rgb_noise_std > 0``), then the depth noise
            (``standard_normal((H, W), float32)``, when ``depth_noise_coeff > 0``), then the dropout draws.
    """

    rgb: np.ndarray
    depth_m: np.ndarray
    depth_gt_m: np.ndarray
    instance: np.ndarray
    role: np.ndarray
    semantic: np.ndarray
    rgb_clean: np.ndarray | None = None
    noise_state: dict[str, Any] | None = None


def _clip_near(poly: np.ndarray, near: float) -> np.ndarray:
    """Sutherland–Hodgman clip of a camera-frame polygon against z >= near."""
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        ina, inb = a[2] >= near, b[2] >= near
        if ina:
            out.append(a)
        if ina != inb:
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out) if out else np.zeros((0, 3))


class Renderer:
    """Renders a :class:`Scene` from camera poses.

    Construction meshes every primitive and builds the texture pyramid once; :meth:`render` then costs
    one rasterisation and one shading pass per frame.
    """

    def __init__(self, scene: Scene, cfg: RenderConfig | None = None) -> None:
        self.scene = scene
        self.cfg = cfg or RenderConfig()
        self.camera = self.cfg.intrinsics()
        prims: list[Primitive] = list(scene.background)
        owner_node = [0] * len(scene.background)
        for n in scene.nodes:
            prims.extend(n.primitives)
            owner_node.extend([n.node_id] * len(n.primitives))
        fs = build_faces(prims)
        self._fs = fs
        nf = len(fs.faces)
        node_of_prim = np.asarray(owner_node, dtype=np.int32)
        face_node = node_of_prim[fs.owner] if nf else np.zeros(0, np.int32)
        role_of_node = np.zeros(len(scene.nodes) + 1, dtype=np.uint8)
        label_of_node = np.zeros(len(scene.nodes) + 1, dtype=np.int32)
        for n in scene.nodes:
            role_of_node[n.node_id] = ROLE_CODES[n.role]
            label_of_node[n.node_id] = label_index(n.label)
        # index nf is a "no surface" sentinel face
        self._face_node = np.append(face_node, 0).astype(np.int32)
        self._face_role = np.append(role_of_node[face_node], 0).astype(np.uint8)
        self._face_label = np.append(label_of_node[face_node], 0).astype(np.int32)
        self._face_mat = np.append(fs.material, 0)
        self._normal = np.vstack([fs.normal, np.zeros((1, 3))])
        self._bank = TextureBank(scene.materials, self.cfg.texture_size, self.cfg.texture_levels)
        tpm = self._bank.texels_per_m[fs.material] if nf else np.zeros((0, 2))
        # texture coordinates in texels: s = P·S + s_off (world point P)
        self._S = np.vstack([fs.s_axis * tpm[:, :1], np.zeros((1, 3))])
        self._T = np.vstack([fs.t_axis * tpm[:, 1:], np.zeros((1, 3))])
        self._s_off = np.append(-fs.s0 * tpm[:, 0], 0.0)
        self._t_off = np.append(-fs.t0 * tpm[:, 1], 0.0)
        self._log2_tpm = np.append(np.log2(np.sqrt(tpm[:, 0] * tpm[:, 1])), 0.0) if nf else np.zeros(1)
        self._p0 = np.array([fs.vertices[f[0]] for f in fs.faces]).reshape(-1, 3)
        kmax = max((len(f) for f in fs.faces), default=1)
        pad = np.zeros((nf, kmax), dtype=np.int64)
        for i, f in enumerate(fs.faces):
            pad[i, : len(f)] = f
            pad[i, len(f) :] = f[0]
        self._pad = pad
        c = self.camera
        self._us = np.arange(c.width, dtype=np.float64)
        self._vs = np.arange(c.height, dtype=np.float64)
        ray_x = (self._us - c.cx) / c.fx
        ray_y = (self._vs - c.cy) / c.fy
        self._rays = np.stack(
            np.broadcast_arrays(ray_x[None, :], ray_y[:, None], np.ones((c.height, c.width))), axis=-1
        )
        self._ray_norm = np.linalg.norm(self._rays, axis=-1)
        self._rx = np.broadcast_to(ray_x[None, :], (c.height, c.width)).ravel().astype(np.float32)
        self._ry = np.broadcast_to(ray_y[:, None], (c.height, c.width)).ravel().astype(np.float32)
        self._inv_ray_norm = (1.0 / self._ray_norm).ravel().astype(np.float32)
        # log2 texels per pixel at 1 m depth, per face (the pixel footprint is z / f)
        self._log2_tpm_f = (self._log2_tpm - np.log2(0.5 * (c.fx + c.fy))).astype(np.float32)
        self._light = np.asarray(scene.light_m, dtype=np.float64)

    # ---------------------------------------------------------------------------------------------
    def rasterize(self, T_world_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Noise-free depth (H×W float32 metres, 0 = nothing) and face ids (H×W int32, -1 = nothing)."""
        T = np.asarray(T_world_cam, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ConfigError(f"T_world_cam must be a finite 4x4 matrix, got shape {T.shape}")
        c = self.camera
        W, H = c.width, c.height
        R, t = T[:3, :3], T[:3, 3]
        fs = self._fs
        nf = len(fs.faces)
        invz = np.zeros((H, W), dtype=np.float64)
        fid = np.full((H, W), -1, dtype=np.int32)
        if nf == 0:
            return invz.astype(np.float32), fid
        near = self.cfg.near_m
        Vc = (fs.vertices - t) @ R
        Zp = Vc[self._pad, 2]
        front = np.einsum("ij,ij->i", t - self._p0, fs.normal) > 1e-9
        zmax = Zp.max(axis=1)
        zmin = Zp.min(axis=1)
        cand = front & (zmax > near)
        zs = np.maximum(Vc[:, 2], near)
        U = c.fx * Vc[:, 0] / zs + c.cx
        V = c.fy * Vc[:, 1] / zs + c.cy
        Up, Vp = U[self._pad], V[self._pad]
        full = cand & (zmin > near)
        onscreen = (Up.max(1) >= -0.5) & (Up.min(1) <= W - 0.5) & (Vp.max(1) >= -0.5) & (Vp.min(1) <= H - 0.5)
        cand &= ~full | onscreen
        # plane of each face in the camera frame: n_c · X = d; 1/z = A u + B v + C
        n_c = fs.normal @ R
        d = np.einsum("ij,ij->i", self._p0 - t, fs.normal)
        with np.errstate(divide="ignore", invalid="ignore"):
            A = n_c[:, 0] / (c.fx * d)
            B = n_c[:, 1] / (c.fy * d)
            C = (n_c[:, 2] - n_c[:, 0] * c.cx / c.fx - n_c[:, 1] * c.cy / c.fy) / d
        us, vs = self._us, self._vs
        for f in np.flatnonzero(cand):
            if full[f]:
                k = len(fs.faces[f])
                pu, pv = Up[f, :k], Vp[f, :k]
            else:
                poly = _clip_near(Vc[fs.faces[f]], near)
                if len(poly) < 3:
                    continue
                pu = c.fx * poly[:, 0] / poly[:, 2] + c.cx
                pv = c.fy * poly[:, 1] / poly[:, 2] + c.cy
            u0 = max(math.ceil(pu.min()), 0)
            u1 = min(math.floor(pu.max()), W - 1)
            v0 = max(math.ceil(pv.min()), 0)
            v1 = min(math.floor(pv.max()), H - 1)
            if u0 > u1 or v0 > v1:
                continue
            su = us[u0 : u1 + 1]
            sv = vs[v0 : v1 + 1, None]
            qu, qv = np.roll(pu, -1), np.roll(pv, -1)
            ex, ey = qu - pu, qv - pv
            area = np.sum(pu * qv - qu * pv)
            sign = 1.0 if area >= 0 else -1.0
            inside = None
            for i in range(len(pu)):
                e = sign * (ex[i] * (sv - pv[i]) - ey[i] * (su - pu[i]))
                m = e >= -1e-9
                inside = m if inside is None else inside & m
            z_new = A[f] * su + (B[f] * sv + C[f])
            zb = invz[v0 : v1 + 1, u0 : u1 + 1]
            upd = inside & (z_new > zb)
            np.copyto(zb, z_new, where=upd)
            np.copyto(fid[v0 : v1 + 1, u0 : u1 + 1], f, where=upd)
        depth = np.zeros((H, W), dtype=np.float32)
        hit = fid >= 0
        depth[hit] = (1.0 / invz[hit]).astype(np.float32)
        return depth, fid

    def geometry(self, T_world_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Noise-free depth (H×W float32 metres) and instance mask (H×W int32) only; no shading."""
        depth, fid = self.rasterize(T_world_cam)
        return depth, self._face_node[np.where(fid >= 0, fid, len(self._fs.faces))]

    # ---------------------------------------------------------------------------------------------
    def render(
        self, T_world_cam: np.ndarray, rng: np.random.Generator, T_world_cam_prev: np.ndarray | None = None
    ) -> RenderedFrame:
        """Render RGB, sensor depth, noise-free depth and masks.

        Args:
            T_world_cam: 4×4 camera-to-world pose.
            rng: Generator for the RGB and depth noise (seed it per frame for reproducible frames).
            T_world_cam_prev: Pose of the previous frame; used only for motion blur.
        """
        cfg = self.cfg
        c = self.camera
        T = np.asarray(T_world_cam, dtype=np.float64)
        depth_gt, fid = self.rasterize(T)
        R, t = T[:3, :3], T[:3, 3]
        f32 = np.float32
        nf = len(self._fs.faces)
        f = np.where(fid >= 0, fid, nf)
        hit = fid >= 0
        # everything below works in the camera frame on flat float32 arrays: per-face coefficients are
        # moved into the camera frame once, then gathered per pixel
        ff = f.ravel()
        z = depth_gt.ravel()
        rx, ry = self._rx, self._ry
        n_c = (self._normal @ R).astype(f32)[ff]
        nx, ny, nz = n_c[:, 0], n_c[:, 1], n_c[:, 2]
        cos_inc = np.abs(nx * rx + ny * ry + nz) * self._inv_ray_norm
        S_c = (self._S @ R).astype(f32)
        T_c = (self._T @ R).astype(f32)
        s_off = (self._S @ t + self._s_off).astype(f32)
        t_off = (self._T @ t + self._t_off).astype(f32)
        s = z * (rx * S_c[ff, 0] + ry * S_c[ff, 1] + S_c[ff, 2]) + s_off[ff]
        tt = z * (rx * T_c[ff, 0] + ry * T_c[ff, 1] + T_c[ff, 2]) + t_off[ff]
        # mip level from the texel footprint of one pixel
        footprint = np.log2(np.maximum(z, f32(1e-6)) / np.maximum(cos_inc, f32(0.3))) + self._log2_tpm_f[ff]
        level = np.clip(np.floor(footprint), 0, cfg.texture_levels - 1).astype(np.int64)
        bank = self._bank
        size = bank.size
        si = np.floor(s).astype(np.int64) & (size - 1)
        ti = np.floor(tt).astype(np.int64) & (size - 1)
        idx = ((level * bank.atlas.shape[1] + self._face_mat[ff]) * size + ti) * size + si
        albedo = bank.flat[idx].astype(f32)
        light_c = ((self._light - t) @ R).astype(f32)
        lx = light_c[0] - rx * z
        ly = light_c[1] - ry * z
        lz = light_c[2] - z
        dist = np.maximum(np.sqrt(lx * lx + ly * ly + lz * lz), f32(1e-6))
        lambert = np.clip((nx * lx + ny * ly + nz * lz) / dist, 0.0, 1.0)
        atten = 1.0 / (1.0 + (dist * f32(1.0 / cfg.light_falloff_m)) ** 2)
        shade = f32(cfg.ambient) + f32(cfg.diffuse) * lambert * atten
        shade[~hit.ravel()] = 0.0
        rgb = (albedo * shade[:, None]).reshape(c.height, c.width, 3)
        cos_inc = cos_inc.reshape(c.height, c.width)
        if cfg.motion_blur_exposure > 0 and T_world_cam_prev is not None:
            zz = depth_gt.astype(np.float64)
            rgb = self._motion_blur(rgb, zz, T, np.asarray(T_world_cam_prev, dtype=np.float64))
        if cfg.blur_sigma_px > 0:
            rgb = cv2.GaussianBlur(rgb, (0, 0), cfg.blur_sigma_px)
        rgb_clean = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)
        noise_state = rng.bit_generator.state
        if cfg.rgb_noise_std > 0:
            rgb = rgb + rng.standard_normal(rgb.shape, dtype=f32) * f32(cfg.rgb_noise_std)
        rgb8 = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)
        depth = self._sensor_depth(depth_gt, cos_inc, hit, rng)
        return RenderedFrame(
            rgb=rgb8,
            depth_m=depth,
            depth_gt_m=depth_gt,
            instance=self._face_node[f],
            role=self._face_role[f],
            semantic=self._face_label[f],
            rgb_clean=rgb_clean,
            noise_state=noise_state,
        )

    def _sensor_depth(
        self, depth_gt: np.ndarray, cos_inc: np.ndarray, hit: np.ndarray, rng: np.random.Generator
    ) -> np.ndarray:
        cfg = self.cfg
        z = depth_gt
        noisy = z.copy()
        if cfg.depth_noise_coeff > 0:
            sigma = np.float32(cfg.depth_noise_coeff) * z * z
            noisy = noisy + rng.standard_normal(z.shape, dtype=np.float32) * sigma
        if cfg.depth_quantization_m > 0:
            q = np.float32(cfg.depth_quantization_m)
            noisy = np.rint(noisy / q) * q
        invalid = ~hit | (z < cfg.depth_min_m) | (z > cfg.depth_max_m)
        invalid |= cos_inc < math.cos(math.radians(cfg.depth_max_incidence_deg))
        if cfg.depth_edge_dropout > 0:
            jump = np.float32(cfg.depth_edge_jump_m)
            edge = np.zeros(z.shape, dtype=bool)
            dx = np.abs(np.diff(z, axis=1)) > jump
            dy = np.abs(np.diff(z, axis=0)) > jump
            edge[:, 1:] |= dx
            edge[:, :-1] |= dx
            edge[1:, :] |= dy
            edge[:-1, :] |= dy
            invalid |= edge & (rng.random(z.shape, dtype=np.float32) < cfg.depth_edge_dropout)
        if cfg.depth_dropout > 0:
            invalid |= rng.random(z.shape, dtype=np.float32) < cfg.depth_dropout
        noisy[invalid] = 0.0
        return np.maximum(noisy, 0.0).astype(np.float32)

    def _motion_blur(self, rgb: np.ndarray, z: np.ndarray, T: np.ndarray, T_prev: np.ndarray) -> np.ndarray:
        """Blur along the mean image motion between the previous and the current pose."""
        c = self.camera
        H, W = z.shape
        ys, xs = np.mgrid[H // 6 : H : H // 3, W // 6 : W : W // 3]
        zz = z[ys, xs]
        ok = zz > 0
        if not ok.any():
            return rgb
        P_cam = self._rays[ys[ok], xs[ok]] * zz[ok][:, None]
        P_world = P_cam @ T[:3, :3].T + T[:3, 3]
        P_prev = (P_world - T_prev[:3, 3]) @ T_prev[:3, :3]
        front = P_prev[:, 2] > 1e-3
        if not front.any():
            return rgb
        up = c.fx * P_prev[front, 0] / P_prev[front, 2] + c.cx
        vp = c.fy * P_prev[front, 1] / P_prev[front, 2] + c.cy
        du = float(np.mean(xs[ok][front] - up)) * self.cfg.motion_blur_exposure
        dv = float(np.mean(ys[ok][front] - vp)) * self.cfg.motion_blur_exposure
        length = math.hypot(du, dv)
        if length < 1.0:
            return rgb
        k = math.ceil(length) | 1
        kernel = np.zeros((k, k), dtype=np.float32)
        cx = cy = k // 2
        cv2.line(
            kernel,
            (round(cx - du / 2), round(cy - dv / 2)),
            (round(cx + du / 2), round(cy + dv / 2)),
            1.0,
            1,
        )
        kernel /= kernel.sum()
        return cv2.filter2D(rgb, -1, kernel, borderType=cv2.BORDER_REFLECT)
