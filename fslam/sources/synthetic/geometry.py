"""Primitives of the synthetic world (boxes and n-gon prisms), their materials, and their face meshes.

A primitive is a convex polyhedron given by a shape, a centre and size in metres, and a yaw about the world
z axis. Its faces are planar convex polygons, which is all the rasteriser and the point sampler need.
Furniture is built in a local frame whose x runs along a wall, y points into the room and z is up, so the
local ``+y`` face of a box is its front (the face that gets ``front_material``).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Axis",
    "FaceSet",
    "Material",
    "Primitive",
    "Shape",
    "TextureKind",
    "build_faces",
    "primitive_vertices",
    "sample_face_points",
]

Vec3 = tuple[float, float, float]


class Shape(enum.StrEnum):
    """Primitive shapes."""

    BOX = "box"
    PRISM = "prism"


class Axis(enum.StrEnum):
    """The local axis along which a prism extends."""

    X = "x"
    Y = "y"
    Z = "z"


class TextureKind(enum.StrEnum):
    """Procedural texture families (see :mod:`fslam.sources.synthetic.textures`)."""

    PLAIN = "plain"
    WOOD = "wood"
    TILES = "tiles"
    PARQUET = "parquet"
    POSTER = "poster"
    WALLPAPER = "wallpaper"
    METAL = "metal"
    FABRIC = "fabric"
    MARBLE = "marble"
    SCREEN = "screen"
    BURNERS = "burners"
    GLASS = "glass"
    PLASTIC = "plastic"
    WINDOW = "window"
    PANEL = "panel"
    FRONT = "front"


@dataclass(frozen=True)
class Material:
    """A procedural surface: texture family, base colour, texture seed and the size of one texture tile.

    Attributes:
        kind: Texture family.
        rgb: Base colour, 0–255 per channel.
        seed: Seed of the texture's own generator (equal seeds give equal textures).
        tile_m: Size in metres of one texture repeat along the face's horizontal and vertical axes.
    """

    kind: TextureKind
    rgb: tuple[int, int, int]
    seed: int
    tile_m: tuple[float, float] = (0.5, 0.5)


@dataclass(frozen=True)
class Primitive:
    """A convex solid in the world frame.

    Attributes:
        shape: Box or prism.
        center_m: Centre of the solid's local bounding box, world frame, metres.
        size_m: Extents along the local x, y, z axes (before the yaw), metres. A prism's ellipse
            spans the two extents across its axis.
        yaw_rad: Rotation about the world z axis from the local to the world frame.
        axis: Prism only: the local axis the prism extends along.
        sides: Prism only: number of sides of the n-gon.
        taper: Prism only: radius at the ``+axis`` end over the radius at the ``-axis`` end.
        material: Index into the scene's materials for every face.
        front_material: Material of the box's local ``+y`` face or the prism's ``+axis`` cap (-1: same).
        top_material: Material of the box's ``+z`` face (-1: same).
    """

    shape: Shape
    center_m: Vec3
    size_m: Vec3
    yaw_rad: float = 0.0
    axis: Axis = Axis.Z
    sides: int = 8
    taper: float = 1.0
    material: int = 0
    front_material: int = -1
    top_material: int = -1


_BOX_FACES = ((0, 4, 6, 2), (1, 3, 7, 5), (0, 1, 5, 4), (2, 6, 7, 3), (0, 2, 3, 1), (4, 5, 7, 6))
_BOX_FRONT = 3
_BOX_TOP = 5


def _rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _local_mesh(p: Primitive) -> tuple[np.ndarray, list[tuple[int, ...]], int, int]:
    sx, sy, sz = p.size_m
    if p.shape is Shape.BOX:
        bits = np.array([[i & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], dtype=np.float64)
        verts = (bits - 0.5) * np.array([sx, sy, sz])
        return verts, [tuple(f) for f in _BOX_FACES], _BOX_FRONT, _BOX_TOP
    n = p.sides
    if p.axis is Axis.Z:
        rx, ry, h = sx / 2, sy / 2, sz
    elif p.axis is Axis.X:
        rx, ry, h = sy / 2, sz / 2, sx
    else:
        rx, ry, h = sz / 2, sx / 2, sy
    theta = 2 * np.pi * np.arange(n) / n + np.pi / n
    ring = np.stack([rx * np.cos(theta), ry * np.sin(theta)], axis=1)
    bottom = np.concatenate([ring, np.full((n, 1), -h / 2)], axis=1)
    top = np.concatenate([ring * p.taper, np.full((n, 1), h / 2)], axis=1)
    verts = np.concatenate([bottom, top], axis=0)
    if p.axis is Axis.X:
        verts = verts[:, [2, 0, 1]]
    elif p.axis is Axis.Y:
        verts = verts[:, [1, 2, 0]]
    faces = [(k, (k + 1) % n, n + (k + 1) % n, n + k) for k in range(n)]
    faces.append(tuple(range(n - 1, -1, -1)))
    faces.append(tuple(range(n, 2 * n)))
    return verts, faces, n + 1, -1


def primitive_vertices(p: Primitive) -> np.ndarray:
    """The primitive's vertices in the world frame, (n, 3) float64 metres."""
    verts, _, _, _ = _local_mesh(p)
    return verts @ _rot_z(p.yaw_rad).T + np.asarray(p.center_m, dtype=np.float64)


def _newell_normal(poly: np.ndarray) -> np.ndarray:
    nxt = np.roll(poly, -1, axis=0)
    n = np.array(
        [
            np.sum((poly[:, 1] - nxt[:, 1]) * (poly[:, 2] + nxt[:, 2])),
            np.sum((poly[:, 2] - nxt[:, 2]) * (poly[:, 0] + nxt[:, 0])),
            np.sum((poly[:, 0] - nxt[:, 0]) * (poly[:, 1] + nxt[:, 1])),
        ]
    )
    norm = np.linalg.norm(n)
    return n / norm if norm > 0 else n


@dataclass(frozen=True, eq=False)
class FaceSet:
    """Planar convex faces of a list of primitives, with per-face attributes (renderer input).

    Attributes:
        vertices: (V, 3) world vertices, metres.
        faces: Per face, the vertex indices counter-clockwise seen from outside.
        owner: (F,) index of the primitive list entry (owner) each face came from.
        material: (F,) material index per face.
        normal: (F, 3) outward unit normals, world frame.
        s_axis, t_axis: (F, 3) unit texture axes in the face plane (s horizontal, t pointing down on
            vertical faces), world frame.
        s0, t0: (F,) texture-coordinate offsets in metres, so that ``s = P·s_axis - s0`` starts at 0
            at the face's extreme vertex.
    """

    vertices: np.ndarray
    faces: tuple[np.ndarray, ...]
    owner: np.ndarray
    material: np.ndarray
    normal: np.ndarray
    s_axis: np.ndarray
    t_axis: np.ndarray
    s0: np.ndarray
    t0: np.ndarray


def build_faces(primitives: list[Primitive] | tuple[Primitive, ...]) -> FaceSet:
    """Mesh every primitive into outward-oriented planar faces with texture axes."""
    verts_all: list[np.ndarray] = []
    faces: list[np.ndarray] = []
    owner: list[int] = []
    material: list[int] = []
    normals: list[np.ndarray] = []
    s_axes: list[np.ndarray] = []
    t_axes: list[np.ndarray] = []
    s0: list[float] = []
    t0: list[float] = []
    base = 0
    up = np.array([0.0, 0.0, 1.0])
    for i, p in enumerate(primitives):
        local, loops, front, top = _local_mesh(p)
        world = local @ _rot_z(p.yaw_rad).T + np.asarray(p.center_m, dtype=np.float64)
        centre = world.mean(axis=0)
        for j, loop in enumerate(loops):
            idx = np.array(loop, dtype=np.int64)
            poly = world[idx]
            n = _newell_normal(poly)
            if np.dot(n, poly.mean(axis=0) - centre) < 0:
                idx = idx[::-1]
                n = -n
            if abs(n[2]) < 0.7:
                s = np.cross(up, n)
                s /= np.linalg.norm(s)
            else:
                s = np.array([1.0, 0.0, 0.0]) - n * n[0]
                if np.linalg.norm(s) < 1e-6:
                    s = np.array([0.0, 1.0, 0.0]) - n * n[1]
                s /= np.linalg.norm(s)
            t = np.cross(s, n)
            proj_s = poly @ s
            proj_t = poly @ t
            faces.append(idx + base)
            owner.append(i)
            if j == front and p.front_material >= 0:
                material.append(p.front_material)
            elif j == top and p.top_material >= 0:
                material.append(p.top_material)
            else:
                material.append(p.material)
            normals.append(n)
            s_axes.append(s)
            t_axes.append(t)
            s0.append(float(proj_s.min()))
            t0.append(float(proj_t.min()))
        verts_all.append(world)
        base += len(world)
    return FaceSet(
        vertices=np.concatenate(verts_all, axis=0) if verts_all else np.zeros((0, 3)),
        faces=tuple(faces),
        owner=np.asarray(owner, dtype=np.int64),
        material=np.asarray(material, dtype=np.int64),
        normal=np.asarray(normals, dtype=np.float64).reshape(-1, 3),
        s_axis=np.asarray(s_axes, dtype=np.float64).reshape(-1, 3),
        t_axis=np.asarray(t_axes, dtype=np.float64).reshape(-1, 3),
        s0=np.asarray(s0, dtype=np.float64),
        t0=np.asarray(t0, dtype=np.float64),
    )


def sample_face_points(fs: FaceSet, face: int, spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Points on one face: a regular grid of the given spacing plus the face's vertices and edge samples.

    Returns:
        The (n, 3) world points and their (n, 2) texture coordinates (s, t) in metres.
    """
    poly = fs.vertices[fs.faces[face]]
    s_ax, t_ax = fs.s_axis[face], fs.t_axis[face]
    uv = np.stack([poly @ s_ax - fs.s0[face], poly @ t_ax - fs.t0[face]], axis=1)
    origin = poly[0] - (uv[0, 0] * s_ax + uv[0, 1] * t_ax)
    smax, tmax = uv[:, 0].max(), uv[:, 1].max()
    gs = np.arange(spacing_m / 2, smax, spacing_m)
    gt = np.arange(spacing_m / 2, tmax, spacing_m)
    grid = np.stack(np.meshgrid(gs, gt, indexing="xy"), axis=-1).reshape(-1, 2)
    if len(grid):
        inside = np.ones(len(grid), dtype=bool)
        area2 = np.sum(uv[:, 0] * np.roll(uv[:, 1], -1) - np.roll(uv[:, 0], -1) * uv[:, 1])
        sign = 1.0 if area2 >= 0 else -1.0
        for k in range(len(uv)):
            a, b = uv[k], uv[(k + 1) % len(uv)]
            cross = (b[0] - a[0]) * (grid[:, 1] - a[1]) - (b[1] - a[1]) * (grid[:, 0] - a[0])
            inside &= sign * cross >= 0
        grid = grid[inside]
    edge_pts = [uv]
    for k in range(len(uv)):
        a, b = uv[k], uv[(k + 1) % len(uv)]
        m = int(np.linalg.norm(b - a) // spacing_m)
        if m > 0:
            f = (np.arange(1, m + 1) / (m + 1))[:, None]
            edge_pts.append(a + f * (b - a))
    st = np.concatenate([grid, *edge_pts], axis=0)
    pts = origin + st[:, :1] * s_ax + st[:, 1:2] * t_ax
    return pts, st
