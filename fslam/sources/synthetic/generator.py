"""Seeded procedural rooms: kitchens, bathrooms, living rooms and bedrooms with O/C/U ground truth.

World frame: metres, z up, the room spans ``[0, Lx] × [0, Ly] × [0, H]``. The four walls are named by
where they stand: ``south`` (y = 0), ``east`` (x = Lx), ``north`` (y = Ly), ``west`` (x = 0). Furniture
is built in a wall frame whose x runs along the wall (counter-clockwise seen from above), y points into
the room and z is up.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from fslam.config import check_range, setting
from fslam.errors import ConfigError
from fslam.msgs.base import Role
from fslam.sources.synthetic.geometry import Axis, Material, Primitive, Shape, TextureKind
from fslam.sources.synthetic.scene import Node, PointOfInterest, Relation, Scene, box_of
from fslam.sources.synthetic.vocab import RelationKind, SceneType, Text

__all__ = ["MIN_ROOM_SIZE_M", "SceneConfig", "generate_scene"]

Vec3 = tuple[float, float, float]

#: Smallest room (x, y, z) in metres each scene type's furniture fits into.
MIN_ROOM_SIZE_M: dict[SceneType, Vec3] = {
    SceneType.KITCHEN: (3.4, 3.0, 2.4),
    SceneType.BATHROOM: (2.6, 2.4, 2.3),
    SceneType.LIVINGROOM: (3.8, 3.4, 2.4),
    SceneType.BEDROOM: (3.6, 3.4, 2.4),
}
_MAX_ROOM_M = 12.0
_MODULE_W = 0.6
_KITCHEN_FIXED_W = 0.1 + 0.75 + 0.8 + 0.6  # margins, fridge, sink, stove


def _storage_capacity(scene_type: SceneType, room: Vec3) -> int:
    """How many 0.6 m cabinet modules the main storage run of a room can hold."""
    lx, ly, _ = room
    if scene_type is SceneType.KITCHEN:
        return int((lx - _KITCHEN_FIXED_W) // _MODULE_W)
    if scene_type is SceneType.LIVINGROOM:
        return int((ly - 1.6) // _MODULE_W)
    if scene_type is SceneType.BEDROOM:
        return int((lx - 1.7) // _MODULE_W)
    return int((lx - 1.4) // _MODULE_W)


def _west_run_span(cfg: SceneConfig) -> tuple[float, float]:
    """Where a west run may stand, in the west wall's frame (x from the north-west corner)."""
    start = 0.66 if cfg.opposite_run else 0.3  # clear of the opposite run's base cabinets
    return start, cfg.room_size_m[1] - 0.7  # clear of the fridge in the south-west corner


def _west_run_modules(cfg: SceneConfig) -> int:
    """How many cabinet modules a west run holds (at least 3 in the smallest kitchen)."""
    a, c = _west_run_span(cfg)
    return max(0, int((c - a + 1e-9) // _MODULE_W))


@dataclass(frozen=True)
class SceneConfig:
    """What kind of room to generate and how busy it is."""

    scene_type: SceneType = setting(SceneType.KITCHEN, "Room type: kitchen, bathroom, livingroom or bedroom.")
    room_size_m: tuple[float, ...] = setting((4.8, 3.8, 2.6), "Room extents x, y, z in metres (3 values).")
    cabinet_modules: int = setting(
        0, "0.6 m cabinet modules in the main storage run (kitchen counter, sideboard, ...); 0 = default."
    )
    identical_cabinets: bool = setting(
        False, "All cabinet modules share one design, material and handle style (repetitive appearance)."
    )
    opposite_run: bool = setting(
        False, "Kitchen only: a second run of identical cabinets on the opposite wall (perceptual aliasing)."
    )
    west_run: bool = setting(
        False, "Kitchen only: base and wall cabinets along the west wall instead of the window (U shape)."
    )
    element_density: float = setting(
        1.0, "Scales small elements: drawers vs doors, buttons per panel, second handles, outlets (0.25-3)."
    )
    knob_fraction: float = setting(0.3, "Probability that a cabinet uses knobs instead of bar handles (0-1).")
    bank_drawers: int = setting(
        3, "Drawers stacked in a drawer-bank base module of a kitchen run (2-8; 3 = a usual kitchen)."
    )
    clutter: float = setting(0.5, "Density of non-functional small objects on counters and tables (0-1).")
    texture_poor_walls: bool = setting(
        False, "Plain, nearly uniform walls, no tiled backsplash (degraded texture)."
    )
    pictures: int = setting(3, "Pictures / posters hung on free wall spans.")

    def __post_init__(self) -> None:
        if not isinstance(self.scene_type, SceneType):
            try:
                object.__setattr__(self, "scene_type", SceneType(self.scene_type))
            except ValueError:
                options = [t.value for t in SceneType]
                raise ConfigError(f"'scene_type' = {self.scene_type!r} is not one of {options}") from None
        room = tuple(self.room_size_m)
        if len(room) != 3:
            raise ConfigError(f"'room_size_m' needs 3 values (x, y, z), got {self.room_size_m!r}")
        for i, v in enumerate(room):
            check_range(f"room_size_m[{i}]", float(v), lo=0.0, hi=_MAX_ROOM_M)
        object.__setattr__(self, "room_size_m", tuple(float(v) for v in room))
        need = MIN_ROOM_SIZE_M[self.scene_type]
        if self.opposite_run and self.scene_type is SceneType.KITCHEN:
            need = (need[0], max(need[1], 3.4), need[2])
        if any(r < n for r, n in zip(self.room_size_m, need, strict=True)):
            raise ConfigError(
                f"'room_size_m' = {list(self.room_size_m)} is too small for a {self.scene_type.value}"
                f"{' with an opposite run' if self.opposite_run else ''}: it needs at least "
                f"{need[0]} x {need[1]} x {need[2]} m"
            )
        cap = _storage_capacity(self.scene_type, self.room_size_m)
        check_range("cabinet_modules", self.cabinet_modules, lo=0)
        if self.cabinet_modules > cap:
            raise ConfigError(
                f"'cabinet_modules' = {self.cabinet_modules} does not fit: a {self.scene_type.value} of "
                f"{list(self.room_size_m)} m holds at most {cap}"
            )
        check_range("element_density", self.element_density, lo=0.25, hi=3.0)
        check_range("knob_fraction", self.knob_fraction, lo=0.0, hi=1.0)
        check_range("bank_drawers", self.bank_drawers, lo=2, hi=8)
        check_range("clutter", self.clutter, lo=0.0, hi=1.0)
        check_range("pictures", self.pictures, lo=0, hi=20)


# --------------------------------------------------------------------------------------------------
# building blocks


@dataclass(frozen=True)
class _Frame:
    """A local frame on the floor plan: world = origin + Rz(yaw) · local."""

    ox: float
    oy: float
    oz: float
    yaw: float

    def world(self, x: float, y: float, z: float) -> Vec3:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return (self.ox + c * x - s * y, self.oy + s * x + c * y, self.oz + z)

    def at(self, x: float, y: float = 0.0, z: float = 0.0) -> _Frame:
        wx, wy, wz = self.world(x, y, z)
        return _Frame(wx, wy, wz, self.yaw)

    def turned(self, yaw: float) -> _Frame:
        return _Frame(self.ox, self.oy, self.oz, self.yaw + yaw)

    @property
    def inward(self) -> Vec3:
        return (-math.sin(self.yaw), math.cos(self.yaw), 0.0)


def _wall_frames(room: Vec3) -> dict[str, tuple[_Frame, float]]:
    lx, ly, _ = room
    return {
        "south": (_Frame(0.0, 0.0, 0.0, 0.0), lx),
        "east": (_Frame(lx, 0.0, 0.0, math.pi / 2), ly),
        "north": (_Frame(lx, ly, 0.0, math.pi), lx),
        "west": (_Frame(0.0, ly, 0.0, 3 * math.pi / 2), ly),
    }


@dataclass
class _Surface:
    """A horizontal rectangle (in a frame) on which small things are placed without overlap."""

    frame: _Frame
    x0: float
    x1: float
    y0: float
    y1: float
    z: float
    taken: list[tuple[float, float, float, float]]

    def place(
        self, rng: np.random.Generator, w: float, d: float, tries: int = 30
    ) -> tuple[float, float] | None:
        for _ in range(tries):
            if self.x1 - self.x0 < w or self.y1 - self.y0 < d:
                return None
            x = float(rng.uniform(self.x0 + w / 2, self.x1 - w / 2))
            y = float(rng.uniform(self.y0 + d / 2, self.y1 - d / 2))
            box = (x - w / 2 - 0.02, x + w / 2 + 0.02, y - d / 2 - 0.02, y + d / 2 + 0.02)
            if all(box[1] < t[0] or box[0] > t[1] or box[3] < t[2] or box[2] > t[3] for t in self.taken):
                self.taken.append(box)
                return x, y
        return None

    def block(self, x0: float, x1: float, y0: float, y1: float) -> None:
        self.taken.append((x0, x1, y0, y1))


class _Builder:
    """Accumulates nodes, relations, materials and views while a layout is built."""

    def __init__(self, cfg: SceneConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.room = cfg.room_size_m
        self.materials: list[Material] = []
        self._mat_keys: dict[object, int] = {}
        self.background: list[Primitive] = []
        self.nodes: list[Node] = []
        self.relations: list[Relation] = []
        self.views: list[tuple[Vec3, Vec3, list[int]]] = []
        self.surfaces: list[_Surface] = []
        self.walls = _wall_frames(self.room)
        self.eye_band: dict[str, list[tuple[float, float]]] = {w: [] for w in self.walls}

    # materials -----------------------------------------------------------------------------------
    def mat(
        self,
        kind: TextureKind,
        rgb: tuple[int, int, int],
        tile: tuple[float, float] = (0.5, 0.5),
        key: object = None,
    ) -> int:
        if key is not None and key in self._mat_keys:
            return self._mat_keys[key]
        self.materials.append(Material(kind, rgb, int(self.rng.integers(0, 2**31 - 1)), tile))
        idx = len(self.materials) - 1
        if key is not None:
            self._mat_keys[key] = idx
        return idx

    def colour(self, base: tuple[int, int, int], spread: float = 0.15) -> tuple[int, int, int]:
        f = 1 + spread * self.rng.uniform(-1, 1) + 0.3 * spread * self.rng.uniform(-1, 1, size=3)
        return tuple(int(np.clip(c * k, 0, 255)) for c, k in zip(base, f, strict=True))  # type: ignore[return-value]

    # primitives ----------------------------------------------------------------------------------
    @staticmethod
    def box(f: _Frame, lo: Vec3, hi: Vec3, mat: int, front: int = -1, top: int = -1) -> Primitive:
        c = f.world((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2)
        size = (hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2])
        return Primitive(
            Shape.BOX, c, size, f.yaw % (2 * math.pi), material=mat, front_material=front, top_material=top
        )

    @staticmethod
    def prism(
        f: _Frame,
        c: Vec3,
        size: Vec3,
        mat: int,
        axis: Axis = Axis.Z,
        sides: int = 10,
        taper: float = 1.0,
        cap: int = -1,
    ) -> Primitive:
        return Primitive(
            Shape.PRISM, f.world(*c), size, f.yaw % (2 * math.pi), axis, sides, taper, mat, front_material=cap
        )

    # graph ---------------------------------------------------------------------------------------
    def node(self, label: str, role: Role, prims: list[Primitive], parent: int | None = None) -> int:
        lo, hi = box_of(prims)
        nid = len(self.nodes) + 1
        self.nodes.append(Node(nid, label, role, tuple(prims), lo, hi, parent))
        return nid

    def relate(
        self, element: int, obj: int, text: str, carrier: int | None = None, remote: bool = False
    ) -> None:
        kind = RelationKind.REMOTE if remote else RelationKind.LOCAL
        self.relations.append(Relation(element, obj, text, kind, carrier))

    def view(self, f: _Frame, x: float, y: float, z: float, ids: list[int]) -> None:
        if ids:
            self.views.append((f.world(x, y, z), f.inward, list(ids)))

    # elements ------------------------------------------------------------------------------------
    def handle(
        self,
        f: _Frame,
        x: float,
        z: float,
        y_front: float,
        length: float,
        vertical: bool,
        mat: int,
        parent: int,
    ) -> int:
        if vertical:
            lo, hi = (x - 0.011, y_front, z - length / 2), (x + 0.011, y_front + 0.03, z + length / 2)
        else:
            lo, hi = (x - length / 2, y_front, z - 0.011), (x + length / 2, y_front + 0.03, z + 0.011)
        return self.node("handle", Role.U, [self.box(f, lo, hi, mat)], parent)

    def knob(
        self, f: _Frame, x: float, z: float, y_front: float, mat: int, parent: int, d: float = 0.036
    ) -> int:
        prim = self.prism(f, (x, y_front + 0.0125, z), (d, 0.025, d), mat, Axis.Y, 10, 0.85)
        return self.node("knob", Role.U, [prim], parent)

    def button(
        self, f: _Frame, x: float, z: float, y_front: float, mat: int, parent: int, w: float = 0.024
    ) -> int:
        prim = self.box(f, (x - w / 2, y_front, z - 0.008), (x + w / 2, y_front + 0.008, z + 0.008), mat)
        return self.node("button", Role.U, [prim], parent)


_CABINET_FINISHES: tuple[tuple[TextureKind, tuple[int, int, int]], ...] = (
    (TextureKind.WOOD, (196, 160, 118)),
    (TextureKind.WOOD, (128, 88, 60)),
    (TextureKind.FRONT, (232, 232, 226)),
    (TextureKind.FRONT, (150, 158, 164)),
    (TextureKind.FRONT, (152, 172, 146)),
    (TextureKind.FRONT, (64, 74, 104)),
)


@dataclass(frozen=True)
class _Style:
    carcass: int
    finish: TextureKind
    rgb: tuple[int, int, int]
    key: object
    handle: int
    knobs: bool
    variant: int


def _cabinet_style(b: _Builder, key: str, base_rgb: tuple[int, int, int] | None = None) -> _Style:
    """One cabinet design; with identical_cabinets every module of a room shares it."""
    same = b.cfg.identical_cabinets
    if same:
        finish, rgb = _CABINET_FINISHES[0] if base_rgb is None else (TextureKind.FRONT, base_rgb)
        skey: object = (key, "shared")
    else:
        finish, rgb = _CABINET_FINISHES[int(b.rng.integers(0, len(_CABINET_FINISHES)))]
        if base_rgb is not None:
            finish, rgb = TextureKind.FRONT, base_rgb
        rgb = b.colour(rgb, 0.08)
        skey = None
    carcass = b.mat(
        TextureKind.PLASTIC, tuple(int(c * 0.92) for c in rgb), key=(skey, "carcass") if skey else None
    )  # type: ignore[arg-type]
    handle = b.mat(TextureKind.METAL, (170, 172, 176), key="handle-metal")
    if same:
        knobs = b.cfg.knob_fraction >= 0.5
        variant = 1
    else:
        knobs = bool(b.rng.random() < b.cfg.knob_fraction)
        p_drawers = min(0.9, 0.3 * b.cfg.element_density)
        variant = 0 if b.rng.random() < p_drawers else int(b.rng.integers(1, 3))
    return _Style(carcass, finish, rgb, skey, handle, knobs, variant)


def _front_material(b: _Builder, style: _Style, w: float, h: float) -> int:
    """The material of one front: its texture tile is the front itself, so the bevel frames it."""
    tile = (0.6, 0.6) if style.finish is TextureKind.WOOD else (w, h)
    key = (style.key, "front", round(w, 4), round(h, 4)) if style.key is not None else None
    return b.mat(style.finish, style.rgb, tile, key=key)


def _fronts(
    b: _Builder,
    f: _Frame,
    cab: int,
    x0: float,
    width: float,
    depth: float,
    z0: float,
    z1: float,
    layout: list[tuple[str, float]],
    style: _Style,
    hinge_left: bool = True,
) -> list[int]:
    """Drawer / door fronts stacked bottom-up over [z0, z1], each with a handle or knob."""
    gap = 0.004
    elements: list[int] = []
    total = sum(h for _, h in layout)
    z = z0
    for kind, frac in layout:
        h = (z1 - z0) * frac / total
        lo = (x0 + gap, depth, z + gap)
        hi = (x0 + width - gap, depth + 0.02, z + h - gap)
        label = "drawer" if kind == "drawer" else "door"
        fm = _front_material(b, style, hi[0] - lo[0], hi[2] - lo[2])
        carrier = b.node(label, Role.C, [b.box(f, lo, hi, style.carcass, front=fm)], cab)
        yf = depth + 0.02
        if kind == "drawer":
            xc, zc = x0 + width / 2, z + h - min(0.06, h / 3)
            if style.knobs:
                el = b.knob(f, xc, zc, yf, style.handle, carrier)
            else:
                el = b.handle(f, xc, zc, yf, min(0.16, width * 0.45), False, style.handle, carrier)
            els = [el]
            if b.cfg.element_density >= 2.0 and width >= 0.55 and not style.knobs:
                # wide drawers get a second handle in dense rooms
                els = [el, b.handle(f, xc + width * 0.3, zc, yf, 0.1, False, style.handle, carrier)]
        else:
            xc = x0 + width - 0.05 if hinge_left else x0 + 0.05
            if h > 1.2 and z < 1.0 < z + h:
                zc, length = 1.05, 0.3
            elif z + h < 1.3:
                zc, length = z + h - 0.1, min(0.16, h * 0.4)
            else:
                zc, length = z + 0.12, min(0.16, h * 0.4)
            if style.knobs:
                el = b.knob(f, xc, zc, yf, style.handle, carrier)
            else:
                el = b.handle(f, xc, zc, yf, length, True, style.handle, carrier)
            els = [el]
        for el in els:
            b.relate(el, cab, Text.PULL_OPEN, carrier)
        elements.extend(els)
        z += h
    return elements


def _base_module(
    b: _Builder, f: _Frame, x0: float, width: float, style: _Style, depth: float = 0.58, height: float = 0.86
) -> tuple[int, list[int]]:
    carcass = b.box(f, (x0, 0.0, 0.0), (x0 + width, depth, height), style.carcass)
    plinth = b.box(f, (x0 + 0.01, depth - 0.06, 0.0), (x0 + width - 0.01, depth, 0.08), style.carcass)
    cab = b.node("cabinet", Role.O, [carcass, plinth])
    if style.variant == 0 and b.cfg.bank_drawers == 3:
        layout = [("drawer", 0.36), ("drawer", 0.33), ("drawer", 0.31)]
    elif style.variant == 0:
        layout = [("drawer", 1.0)] * b.cfg.bank_drawers
    elif style.variant == 1:
        layout = [("door", 0.78), ("drawer", 0.22)]
    else:
        layout = [("door", 1.0)]
    hinge_left = True if b.cfg.identical_cabinets else bool(b.rng.random() < 0.5)
    els = _fronts(b, f, cab, x0, width, depth, 0.09, height, layout, style, hinge_left=hinge_left)
    return cab, els


def _wall_module(
    b: _Builder, f: _Frame, x0: float, width: float, z0: float, z1: float, style: _Style, depth: float = 0.35
) -> tuple[int, list[int]]:
    cab = b.node("cabinet", Role.O, [b.box(f, (x0, 0.0, z0), (x0 + width, depth, z1), style.carcass)])
    if width > 0.7:
        half = width / 2
        els = _fronts(b, f, cab, x0, half, depth, z0, z1, [("door", 1.0)], style, hinge_left=True)
        els += _fronts(b, f, cab, x0 + half, half, depth, z0, z1, [("door", 1.0)], style, hinge_left=False)
    else:
        hinge_left = True if b.cfg.identical_cabinets else bool(b.rng.random() < 0.5)
        els = _fronts(b, f, cab, x0, width, depth, z0, z1, [("door", 1.0)], style, hinge_left=hinge_left)
    return cab, els


def _outlet(b: _Builder, wall: str, s: float, z: float, target: int) -> int:
    f, _ = b.walls[wall]
    plate = b.mat(TextureKind.PLASTIC, (236, 234, 228), key="switch-plate")
    prims = [
        b.box(f, (s - 0.04, 0.0, z - 0.04), (s + 0.04, 0.012, z + 0.04), plate),
        b.box(
            f,
            (s - 0.022, 0.012, z - 0.022),
            (s + 0.022, 0.016, z + 0.022),
            b.mat(TextureKind.PLASTIC, (200, 198, 190), key="socket"),
        ),
    ]
    el = b.node("electric outlet", Role.U, prims)
    b.relate(el, target, Text.PLUG_POWER, remote=True)
    return el


def _light_switch(b: _Builder, wall: str, s: float, target: int, z: float = 1.1) -> int:
    f, _ = b.walls[wall]
    plate = b.mat(TextureKind.PLASTIC, (236, 234, 228), key="switch-plate")
    rocker = b.mat(TextureKind.PLASTIC, (215, 212, 205), key="rocker")
    prims = [
        b.box(f, (s - 0.042, 0.0, z - 0.042), (s + 0.042, 0.012, z + 0.042), plate),
        b.box(f, (s - 0.02, 0.012, z - 0.028), (s + 0.02, 0.02, z + 0.028), rocker),
    ]
    el = b.node("light switch", Role.U, prims)
    b.relate(el, target, Text.TOGGLE_LIGHT, remote=True)
    b.view(f, s, 0.0, z - 0.1, [el])
    return el


def _room_door(b: _Builder, wall: str, s0: float, lamp: int) -> None:
    f, _ = b.walls[wall]
    wood = b.mat(TextureKind.WOOD, b.colour((150, 110, 75)), (0.9, 2.0))
    frame_mat = b.mat(TextureKind.PLASTIC, (240, 238, 232), key="door-frame")
    width, height = 0.86, min(2.05, b.room[2] - 0.15)
    prims = [
        b.box(f, (s0, 0.0, 0.0), (s0 + width, 0.04, height), wood, front=wood),
        b.box(f, (s0 - 0.06, 0.0, 0.0), (s0, 0.03, height + 0.06), frame_mat),
        b.box(f, (s0 + width, 0.0, 0.0), (s0 + width + 0.06, 0.03, height + 0.06), frame_mat),
        b.box(f, (s0, 0.0, height), (s0 + width, 0.03, height + 0.06), frame_mat),
    ]
    door = b.node("door", Role.O, prims)
    metal = b.mat(TextureKind.METAL, (180, 180, 185), key="handle-metal")
    h = b.node(
        "handle",
        Role.U,
        [b.box(f, (s0 + width - 0.2, 0.04, 1.0), (s0 + width - 0.06, 0.1, 1.03), metal)],
        door,
    )
    b.relate(h, door, Text.PUSH_DOWN_DOOR)
    b.eye_band[wall].append((s0 - 0.1, s0 + width + 0.1))
    b.view(f, s0 + width / 2, 0.05, 1.0, [h])
    sw = s0 + width + 0.18
    if sw + 0.1 > b.walls[wall][1]:
        sw = s0 - 0.18
    _light_switch(b, wall, sw, lamp)
    b.eye_band[wall].append((sw - 0.1, sw + 0.1))


def _window(b: _Builder, wall: str, s0: float, width: float = 1.0) -> None:
    f, _ = b.walls[wall]
    z0, z1 = 0.95, min(2.15, b.room[2] - 0.2)
    frame_rgb = (235, 235, 232)
    glass = b.mat(TextureKind.WINDOW, frame_rgb, (width, z1 - z0))
    frame_mat = b.mat(TextureKind.PLASTIC, frame_rgb, key="window-frame")
    prims = [
        b.box(f, (s0, 0.0, z0), (s0 + width, 0.03, z1), frame_mat, front=glass),
        b.box(f, (s0 - 0.03, 0.0, z0 - 0.04), (s0 + width + 0.03, 0.15, z0), frame_mat),
    ]
    win = b.node("window", Role.O, prims)
    metal = b.mat(TextureKind.METAL, (200, 200, 205), key="window-metal")
    zc = (z0 + z1) / 2
    h = b.node(
        "handle",
        Role.U,
        [b.box(f, (s0 + width - 0.07, 0.03, zc - 0.08), (s0 + width - 0.045, 0.07, zc + 0.02), metal)],
        win,
    )
    b.relate(h, win, Text.ROTATE_WINDOW)
    b.eye_band[wall].append((s0 - 0.05, s0 + width + 0.05))
    b.view(f, s0 + width / 2, 0.05, 1.25, [h])


def _radiator(b: _Builder, wall: str, s0: float, width: float = 0.9) -> None:
    f, _ = b.walls[wall]
    white = b.mat(TextureKind.PLASTIC, (238, 238, 236), key="radiator")
    prims = [
        b.box(
            f, (s0 + i * width / 8 + 0.005, 0.04, 0.15), (s0 + (i + 1) * width / 8 - 0.005, 0.12, 0.75), white
        )
        for i in range(8)
    ]
    prims.append(b.box(f, (s0, 0.05, 0.18), (s0 + width, 0.11, 0.72), white))
    rad = b.node("radiator", Role.O, prims)
    knob = b.node(
        "knob",
        Role.U,
        [
            b.prism(
                b.walls[wall][0],
                (s0 + width + 0.03, 0.08, 0.3),
                (0.05, 0.05, 0.07),
                b.mat(TextureKind.PLASTIC, (250, 250, 250), key="thermo"),
                Axis.Z,
                12,
            )
        ],
        rad,
    )
    b.relate(knob, rad, Text.ROTATE_TEMPERATURE)
    b.view(f, s0 + width / 2, 0.1, 0.65, [knob])


def _picture(b: _Builder, wall: str, s0: float, w: float, h: float, z0: float) -> None:
    f, _ = b.walls[wall]
    poster = b.mat(TextureKind.POSTER, b.colour((235, 230, 220), 0.05), (w, h))
    frame_mat = b.mat(TextureKind.PLASTIC, (40, 38, 36), key="picture-frame")
    b.node("picture", Role.O, [b.box(f, (s0, 0.0, z0), (s0 + w, 0.025, z0 + h), frame_mat, front=poster)])


def _hang_pictures(b: _Builder, count: int) -> None:
    """Hang pictures into free eye-level wall spans (z 1.3-2.0)."""
    if count <= 0:
        return
    spans: list[tuple[str, float, float]] = []
    for wall, (_, length) in b.walls.items():
        taken = sorted(b.eye_band[wall])
        s = 0.3
        for a, c in taken:
            if a - s >= 0.7:
                spans.append((wall, s, a))
            s = max(s, c)
        if length - 0.3 - s >= 0.7:
            spans.append((wall, s, length - 0.3))
    order = b.rng.permutation(len(spans))
    for i in order[:count]:
        wall, a, c = spans[int(i)]
        w = float(min(c - a - 0.2, b.rng.uniform(0.45, 0.9)))
        h = float(b.rng.uniform(0.4, 0.7))
        s0 = float(b.rng.uniform(a + 0.1, max(a + 0.1, c - 0.1 - w)))
        z0 = float(min(b.rng.uniform(1.35, 1.6), b.room[2] - h - 0.15))
        _picture(b, wall, s0, w, h, z0)
        b.eye_band[wall].append((s0, s0 + w))


_CLUTTER = ("mug", "bowl", "bottle", "book", "plant", "cutting board")


def _clutter_item(b: _Builder, f: _Frame, x: float, y: float, z: float, label: str) -> None:
    rng = b.rng
    c = b.colour((int(rng.integers(60, 230)), int(rng.integers(60, 230)), int(rng.integers(60, 230))), 0.0)
    m = b.mat(TextureKind.PLASTIC, c)
    ff = f.turned(float(rng.uniform(0, math.pi)))
    loc = _Frame(*f.world(x, y, z), ff.yaw)
    if label == "mug":
        prims = [b.prism(loc, (0, 0, 0.05), (0.08, 0.08, 0.1), m, sides=10)]
    elif label == "bowl":
        prims = [b.prism(loc, (0, 0, 0.035), (0.16, 0.16, 0.07), m, sides=12, taper=1.5)]
    elif label == "bottle":
        prims = [
            b.prism(loc, (0, 0, 0.09), (0.07, 0.07, 0.18), m, sides=8),
            b.prism(loc, (0, 0, 0.21), (0.03, 0.03, 0.06), m, sides=8),
        ]
    elif label == "book":
        prims = [
            b.box(
                loc,
                (-0.1, -0.07, 0.0),
                (0.1, 0.07, 0.035),
                b.mat(TextureKind.POSTER, c, (0.2, 0.14)),
                top=b.mat(TextureKind.POSTER, c, (0.2, 0.14)),
            )
        ]
    elif label == "plant":
        pot = b.mat(TextureKind.PLASTIC, (170, 90, 60))
        leaf = b.mat(TextureKind.FABRIC, b.colour((60, 130, 60)), (0.2, 0.2))
        prims = [
            b.prism(loc, (0, 0, 0.06), (0.12, 0.12, 0.12), pot, sides=8, taper=1.2),
            b.prism(loc, (0, 0, 0.2), (0.2, 0.2, 0.16), leaf, sides=7, taper=0.4),
        ]
    else:
        wood = b.mat(TextureKind.WOOD, (190, 150, 100), (0.3, 0.3))
        prims = [b.box(loc, (-0.18, -0.12, 0.0), (0.18, 0.12, 0.02), wood, top=wood)]
    b.node(label, Role.O, prims)


def _scatter_clutter(b: _Builder, capacity: int) -> None:
    n = round(b.cfg.clutter * capacity)
    sizes = {"mug": 0.1, "bowl": 0.18, "bottle": 0.08, "book": 0.22, "plant": 0.22, "cutting board": 0.38}
    for _ in range(n):
        if not b.surfaces:
            return
        label = _CLUTTER[int(b.rng.integers(0, len(_CLUTTER)))]
        surf = b.surfaces[int(b.rng.integers(0, len(b.surfaces)))]
        spot = surf.place(b.rng, sizes[label], sizes[label])
        if spot is not None:
            _clutter_item(b, surf.frame, spot[0], spot[1], surf.z, label)


def _lamp_pendant(b: _Builder, x: float, y: float) -> int:
    h = b.room[2]
    f = _Frame(x, y, 0.0, 0.0)
    cord = b.mat(TextureKind.PLASTIC, (30, 30, 30), key="cord")
    shade = b.mat(TextureKind.FABRIC, b.colour((230, 200, 150)), (0.3, 0.3))
    prims = [
        b.prism(f, (0, 0, h - 0.3), (0.015, 0.015, 0.6), cord, sides=6),
        b.prism(f, (0, 0, h - 0.72), (0.42, 0.42, 0.24), shade, sides=14, taper=0.45),
    ]
    return b.node("lamp", Role.O, prims)


def _table_lamp(b: _Builder, f: _Frame, x: float, y: float, z: float) -> int:
    base = b.mat(TextureKind.PLASTIC, b.colour((90, 90, 100)))
    shade = b.mat(TextureKind.FABRIC, b.colour((235, 220, 190)), (0.3, 0.3))
    prims = [
        b.prism(f, (x, y, z + 0.015), (0.14, 0.14, 0.03), base, sides=10),
        b.prism(f, (x, y, z + 0.18), (0.025, 0.025, 0.3), base, sides=6),
        b.prism(f, (x, y, z + 0.4), (0.3, 0.3, 0.2), shade, sides=12, taper=0.6),
    ]
    return b.node("lamp", Role.O, prims)


def _floor_lamp(b: _Builder, x: float, y: float) -> int:
    f = _Frame(x, y, 0.0, 0.0)
    base = b.mat(TextureKind.METAL, (60, 60, 64), key="lamp-metal")
    shade = b.mat(TextureKind.FABRIC, b.colour((240, 225, 195)), (0.3, 0.3))
    prims = [
        b.prism(f, (0, 0, 0.015), (0.3, 0.3, 0.03), base, sides=12),
        b.prism(f, (0, 0, 0.8), (0.03, 0.03, 1.55), base, sides=6),
        b.prism(f, (0, 0, 1.6), (0.42, 0.42, 0.3), shade, sides=14, taper=0.6),
    ]
    return b.node("lamp", Role.O, prims)


def _table(
    b: _Builder, x: float, y: float, w: float, d: float, h: float, label: str = "table"
) -> tuple[int, _Surface]:
    f = _Frame(x - w / 2, y - d / 2, 0.0, 0.0)
    wood = b.mat(TextureKind.WOOD, b.colour((160, 115, 75)), (0.8, 0.8))
    prims = [b.box(f, (0, 0, h - 0.04), (w, d, h), wood, top=wood)]
    for lx, ly in ((0.05, 0.05), (w - 0.1, 0.05), (0.05, d - 0.1), (w - 0.1, d - 0.1)):
        prims.append(b.box(f, (lx, ly, 0), (lx + 0.05, ly + 0.05, h - 0.04), wood))
    tid = b.node(label, Role.O, prims)
    surf = _Surface(f, 0.05, w - 0.05, 0.05, d - 0.05, h, [])
    b.surfaces.append(surf)
    return tid, surf


def _chair(b: _Builder, x: float, y: float, yaw: float) -> None:
    f = _Frame(x, y, 0.0, yaw)
    wood = b.mat(TextureKind.WOOD, (120, 85, 55), (0.5, 0.5), key="chair-wood")
    prims = [
        b.box(f, (-0.21, -0.21, 0.42), (0.21, 0.21, 0.46), wood, top=wood),
        b.box(f, (-0.21, -0.23, 0.46), (0.21, -0.19, 0.88), wood),
    ]
    for lx, ly in ((-0.2, -0.2), (0.16, -0.2), (-0.2, 0.16), (0.16, 0.16)):
        prims.append(b.box(f, (lx, ly, 0.0), (lx + 0.04, ly + 0.04, 0.42), wood))
    b.node("chair", Role.O, prims)


def _sink_and_faucet(b: _Builder, f: _Frame, x0: float, width: float, z: float, depth: float = 0.6) -> None:
    steel = b.mat(TextureKind.METAL, (165, 168, 172), key="steel")
    basin = b.mat(TextureKind.GLASS, (120, 124, 128), (width - 0.15, depth - 0.18))
    sink = b.node(
        "sink",
        Role.O,
        [b.box(f, (x0 + 0.06, 0.08, z), (x0 + width - 0.06, depth - 0.06, z + 0.02), steel, top=basin)],
    )
    chrome = b.mat(TextureKind.METAL, (200, 202, 206), key="chrome")
    xc = x0 + width / 2
    prims = [
        b.prism(f, (xc, 0.045, z + 0.13), (0.035, 0.035, 0.26), chrome, sides=10),
        b.box(f, (xc - 0.013, 0.03, z + 0.25), (xc + 0.013, 0.2, z + 0.28), chrome),
        b.box(f, (xc + 0.02, 0.03, z + 0.14), (xc + 0.1, 0.055, z + 0.16), chrome),
    ]
    faucet = b.node("foucet / handle", Role.U, prims, sink)
    b.relate(faucet, sink, Text.FAUCET_FLOW)


def _kettle(b: _Builder, f: _Frame, x: float, y: float, z: float) -> int:
    body = b.mat(TextureKind.PLASTIC, b.colour((200, 60, 50), 0.3))
    loc = _Frame(*f.world(x, y, z), f.yaw)
    kettle = b.node(
        "kettle",
        Role.O,
        [
            b.prism(
                loc,
                (0, 0, 0.012),
                (0.19, 0.19, 0.024),
                b.mat(TextureKind.PLASTIC, (40, 40, 40), key="kettle-base"),
                sides=12,
            ),
            b.prism(loc, (0, 0, 0.125), (0.16, 0.16, 0.2), body, sides=12, taper=0.8),
            b.box(loc, (-0.13, -0.03, 0.15), (-0.06, 0.03, 0.18), body),
        ],
    )
    grip = b.mat(TextureKind.PLASTIC, (35, 35, 35), key="kettle-handle")
    h = b.node("handle", Role.U, [b.box(loc, (0.08, -0.015, 0.05), (0.13, 0.015, 0.22), grip)], kettle)
    b.relate(h, kettle, Text.LIFT_POUR)
    return kettle


def _jar(b: _Builder, f: _Frame, x: float, y: float, z: float) -> None:
    glass = b.mat(TextureKind.PLASTIC, b.colour((210, 190, 150)))
    loc = _Frame(*f.world(x, y, z), f.yaw)
    jar = b.node("jar", Role.O, [b.prism(loc, (0, 0, 0.065), (0.1, 0.1, 0.13), glass, sides=10)])
    lid_mat = b.mat(TextureKind.METAL, b.colour((190, 60, 60), 0.3))
    lid = b.node("lid", Role.U, [b.prism(loc, (0, 0, 0.142), (0.108, 0.108, 0.024), lid_mat, sides=10)], jar)
    b.relate(lid, jar, Text.TWIST_LID)


def _microwave(b: _Builder, f: _Frame, x0: float, y0: float, z: float) -> tuple[int, list[int]]:
    w, d, h = 0.5, 0.36, 0.29
    shell = b.mat(TextureKind.PLASTIC, b.colour((225, 225, 225), 0.1))
    panel = b.mat(TextureKind.PANEL, (60, 62, 66), (w, h))
    mw = b.node("microwave", Role.O, [b.box(f, (x0, y0, z), (x0 + w, y0 + d, z + h), shell, front=panel)])
    glass = b.mat(TextureKind.GLASS, (60, 64, 70), (w * 0.66, h))
    door = b.node(
        "door",
        Role.C,
        [
            b.box(
                f,
                (x0 + 0.01, y0 + d, z + 0.01),
                (x0 + w * 0.68, y0 + d + 0.012, z + h - 0.01),
                shell,
                front=glass,
            )
        ],
        mw,
    )
    metal = b.mat(TextureKind.PLASTIC, (40, 40, 40), key="mw-handle")
    handle = b.handle(f, x0 + w * 0.68 - 0.03, z + h / 2, y0 + d + 0.012, 0.16, True, metal, door)
    b.relate(handle, mw, Text.PULL_OPEN, door)
    els = [handle]
    n_buttons = int(np.clip(round(4 * b.cfg.element_density), 2, 8))
    btn = b.mat(TextureKind.PLASTIC, (200, 200, 205), key="button")
    for i in range(n_buttons):
        col, row = i % 2, i // 2
        bx = x0 + w * 0.76 + col * 0.05 + 0.01
        bz = z + h - 0.1 - row * 0.04
        el = b.button(f, bx, bz, y0 + d, btn, mw)
        b.relate(el, mw, Text.PRESS_HEAT)
        els.append(el)
    return mw, els


def _fridge(b: _Builder, f: _Frame, x0: float) -> list[int]:
    w, d, h = 0.75, 0.65, 1.85
    shell = b.mat(TextureKind.PLASTIC, b.colour((235, 236, 238), 0.05))
    doorm = b.mat(TextureKind.METAL, b.colour((215, 218, 222), 0.05), (0.75, 1.2))
    fridge = b.node("refrigerator", Role.O, [b.box(f, (x0, 0.0, 0.0), (x0 + w, d, h), shell)])
    bar = b.mat(TextureKind.METAL, (120, 122, 126), key="fridge-bar")
    els = []
    for z0, z1, hl in ((0.03, 0.66, 0.3), (0.69, h - 0.02, 0.42)):
        door = b.node(
            "door",
            Role.C,
            [b.box(f, (x0 + 0.005, d, z0), (x0 + w - 0.005, d + 0.03, z1), doorm, front=doorm)],
            fridge,
        )
        zc = z1 - hl / 2 - 0.08 if z0 < 0.5 else z0 + hl / 2 + 0.12
        el = b.handle(f, x0 + w - 0.06, zc, d + 0.03, hl, True, bar, door)
        b.relate(el, fridge, Text.PULL_OPEN, door)
        els.append(el)
    return els


def _range(b: _Builder, f: _Frame, x0: float) -> list[int]:
    w, d = 0.6, 0.6
    steel = b.mat(TextureKind.METAL, (175, 178, 182), key="steel")
    dark = b.mat(TextureKind.PLASTIC, (40, 40, 42), key="range-dark")
    glass = b.mat(TextureKind.GLASS, (45, 45, 48), (0.56, 0.56))
    burners = b.mat(TextureKind.BURNERS, (28, 28, 30), (w, d))
    oven = b.node("oven", Role.O, [b.box(f, (x0, 0.0, 0.0), (x0 + w, d, 0.74), steel)])
    door_prim = b.box(f, (x0 + 0.01, d, 0.06), (x0 + w - 0.01, d + 0.025, 0.62), steel, front=glass)
    door = b.node("door", Role.C, [door_prim], oven)
    bar = b.mat(TextureKind.METAL, (205, 205, 208), key="chrome")
    els = [b.handle(f, x0 + w / 2, 0.575, d + 0.025, 0.42, False, bar, door)]
    b.relate(els[0], oven, Text.PULL_OPEN, door)
    stove = b.node(
        "stove",
        Role.O,
        [
            b.box(f, (x0, 0.0, 0.74), (x0 + w, d + 0.02, 0.9), steel, front=dark),
            b.box(f, (x0, 0.0, 0.9), (x0 + w, d, 0.92), dark, top=burners),
        ],
    )
    knob_mat = b.mat(TextureKind.PLASTIC, (20, 20, 20), key="stove-knob")
    for x in (0.09, 0.21, 0.39, 0.51):
        k = b.knob(f, x0 + x, 0.82, d + 0.02, knob_mat, stove, d=0.038)
        b.relate(k, stove, Text.ROTATE_HEAT)
        els.append(k)
    # the oven's own controls sit on its body, between its door and the stove's strip
    k = b.knob(f, x0 + 0.3, 0.68, d, knob_mat, oven, d=0.036)
    b.relate(k, oven, Text.ROTATE_SETTING)
    els.append(k)
    if b.cfg.element_density >= 1.0:
        btn = b.mat(TextureKind.PLASTIC, (200, 200, 205), key="button")
        for x in (0.2, 0.4):
            el = b.button(f, x0 + x, 0.68, d, btn, oven)
            b.relate(el, oven, Text.PRESS_TIMER)
            els.append(el)
    return els


def _room_shell(
    b: _Builder,
    wall_kind: TextureKind,
    wall_rgb: tuple[int, int, int],
    floor_kind: TextureKind,
    floor_rgb: tuple[int, int, int],
) -> None:
    lx, ly, h = b.room
    t = 0.05
    if b.cfg.texture_poor_walls:
        wall_kind = TextureKind.PLAIN
    tile = (0.6, 0.6) if wall_kind is TextureKind.TILES else (0.8, 0.8)
    wall = b.mat(wall_kind, wall_rgb, tile)
    floor = b.mat(floor_kind, floor_rgb, (1.2, 1.2))
    ceiling = b.mat(TextureKind.PLAIN, (245, 245, 243))
    trim = b.mat(TextureKind.WOOD, (110, 80, 55), (1.0, 0.1))
    bg = b.background
    bg.append(
        Primitive(
            Shape.BOX,
            (lx / 2, ly / 2, -t / 2),
            (lx + 2 * t, ly + 2 * t, t),
            material=floor,
            top_material=floor,
        )
    )
    bg.append(
        Primitive(Shape.BOX, (lx / 2, ly / 2, h + t / 2), (lx + 2 * t, ly + 2 * t, t), material=ceiling)
    )
    bg.append(Primitive(Shape.BOX, (lx / 2, -t / 2, h / 2), (lx + 2 * t, t, h), material=wall))
    bg.append(Primitive(Shape.BOX, (lx / 2, ly + t / 2, h / 2), (lx + 2 * t, t, h), material=wall))
    bg.append(Primitive(Shape.BOX, (-t / 2, ly / 2, h / 2), (t, ly, h), material=wall))
    bg.append(Primitive(Shape.BOX, (lx + t / 2, ly / 2, h / 2), (t, ly, h), material=wall))
    for f, length in b.walls.values():
        bg.append(b.box(f, (0.0, 0.0, 0.0), (length, 0.012, 0.08), trim, front=trim))


def _backsplash(b: _Builder, f: _Frame, x0: float, x1: float, z0: float, z1: float) -> None:
    if b.cfg.texture_poor_walls:
        return
    tiles = b.mat(TextureKind.TILES, b.colour((225, 228, 230), 0.05), (0.45, 0.45))
    b.background.append(b.box(f, (x0, 0.0, z0), (x1, 0.008, z1), tiles, front=tiles))


# --------------------------------------------------------------------------------------------------
# layouts


def _counter_run(
    b: _Builder,
    wall: str,
    x_start: float,
    items: list[str],
    style_key: str,
    upper: bool,
    base_rgb: tuple[int, int, int] | None,
) -> tuple[float, dict[str, float], list[tuple[float, float]]]:
    """Base modules (and sink / stove) from x_start along a wall, with countertop and upper cabinets.

    Returns the end of the run, the start of each special item and the free counter spans.
    """
    f, _ = b.walls[wall]
    style_fixed = _cabinet_style(b, style_key, base_rgb) if b.cfg.identical_cabinets else None
    x = x_start
    starts: dict[str, float] = {}
    top_spans: list[tuple[float, float]] = []
    free: list[tuple[float, float]] = []
    group: list[int] = []
    stone = b.mat(TextureKind.MARBLE, b.colour((215, 210, 200), 0.08), (1.2, 1.2))
    for item in items:
        if item == "stove":
            starts["stove"] = x
            els = _range(b, f, x)
            b.view(f, x + 0.3, 0.6, 0.95, els)
            x += 0.6
            continue
        width = 0.8 if item == "sink" else _MODULE_W
        style = style_fixed or _cabinet_style(b, style_key, base_rgb)
        if item == "sink":
            style = dataclasses.replace(style, variant=2)
            starts["sink"] = x
        _, els = _base_module(b, f, x, width, style)
        if item != "sink":
            free.append((x, x + width))
        top_spans.append((x, x + width))
        group += els
        b.view(f, x + width / 2, 0.6, 0.95, els)
        x += width
    spans = []
    for a, c in top_spans:
        if spans and abs(spans[-1][1] - a) < 1e-9:
            spans[-1] = (spans[-1][0], c)
        else:
            spans.append((a, c))
    b.node(
        "countertop",
        Role.O,
        [b.box(f, (a, 0.0, 0.86), (c, 0.62, 0.9), stone, front=stone, top=stone) for a, c in spans],
    )
    if "sink" in starts:
        _sink_and_faucet(b, f, starts["sink"], 0.8, 0.9)
        b.view(f, starts["sink"] + 0.4, 0.3, 1.0, [b.nodes[-1].node_id])
    h = b.room[2]
    z_up0, z_up1 = 1.45, min(2.15, h - 0.1)
    _backsplash(b, f, x_start, x, 0.9, z_up0)
    if upper:
        ux = x_start
        while ux + _MODULE_W <= x + 1e-9:
            if (
                "stove" in starts
                and ux < starts["stove"] + 0.6 - 1e-9
                and ux + _MODULE_W > starts["stove"] + 1e-9
            ):
                ux = starts["stove"] + 0.6
                continue
            style = style_fixed or _cabinet_style(b, style_key, base_rgb)
            _, els = _wall_module(b, f, ux, _MODULE_W, z_up0, z_up1, style)
            b.view(f, ux + 0.3, 0.6, 1.2, els)
            ux += _MODULE_W
        b.eye_band[wall].append((x_start, x))
    surf = _Surface(f, x_start, x, 0.12, 0.58, 0.9, [])
    if "sink" in starts:
        surf.block(starts["sink"], starts["sink"] + 0.8, 0.0, 0.62)
    if "stove" in starts:
        surf.block(starts["stove"], starts["stove"] + 0.6, 0.0, 0.62)
    b.surfaces.append(surf)
    return x, starts, free


def _layout_kitchen(b: _Builder) -> int:
    cfg = b.cfg
    lx, ly, _h = b.room
    cap = _storage_capacity(SceneType.KITCHEN, b.room)
    n = cfg.cabinet_modules or cap
    a = (n + 2) // 3
    c = a + (n - a + 1) // 2
    items = ["cab"] * a + ["sink"] + ["cab"] * (c - a) + ["stove"] + ["cab"] * (n - c)
    _room_shell(
        b,
        TextureKind.WALLPAPER,
        b.colour((225, 220, 205), 0.05),
        TextureKind.TILES,
        b.colour((190, 185, 175), 0.1),
    )
    south, _ = b.walls["south"]
    fridge_els = _fridge(b, south, 0.05)
    b.view(south, 0.05 + 0.375, 0.65, 1.0, fridge_els)
    b.eye_band["south"].append((0.0, 0.85))
    _run_end, _starts, free = _counter_run(b, "south", 0.82, items, "kitchen", True, None)
    counter = b.surfaces[-1]
    # appliances on the counter, each powered from an outlet above it
    powered: list[tuple[int, float]] = []
    if free:
        span = free[int(b.rng.integers(0, len(free)))]
        kx = span[0] + 0.3
        counter.block(kx - 0.14, kx + 0.14, 0.2, 0.5)
        kettle = _kettle(b, south, kx, 0.35, 0.9)
        powered.append((kettle, kx))
        b.view(south, kx, 0.35, 1.0, [b.nodes[-1].node_id])
    mw_spans = [s for s in free if s[1] - s[0] >= 0.55 and not (powered and s[0] <= powered[0][1] <= s[1])]
    if mw_spans:
        span = mw_spans[-1]
        mw, els = _microwave(b, south, span[0] + 0.05, 0.2, 0.9)
        counter.block(span[0] + 0.03, span[0] + 0.57, 0.15, 0.6)
        b.view(south, span[0] + 0.3, 0.5, 1.05, els)
        if cfg.element_density >= 1.0:
            powered.append((mw, span[0] + 0.3))
    spot = counter.place(b.rng, 0.14, 0.14)
    if spot is not None:
        _jar(b, south, spot[0], spot[1], 0.9)
        b.view(south, spot[0], spot[1], 1.0, [b.nodes[-1].node_id])
    for target, s in powered:
        el = _outlet(b, "south", s, 1.15, target)
        b.view(south, s, 0.1, 1.05, [el])
    if cfg.opposite_run:
        nm = int((lx - 0.6) // _MODULE_W)
        _counter_run(b, "north", 0.3, ["cab"] * nm, "kitchen", True, None)
        lamp = _lamp_pendant(b, lx / 2, ly / 2)
    else:
        _table(b, lx / 2, ly - 0.75, 1.2, 0.8, 0.75)
        for dx in (-0.3, 0.3):
            _chair(b, lx / 2 + dx, ly - 0.75 - 0.55, 0.0)
        lamp = _lamp_pendant(b, lx / 2, ly - 0.75)
        b.eye_band["north"].append((lx / 2 - 0.7, lx / 2 + 0.7))
    _room_door(b, "east", (ly - 0.86) / 2, lamp)
    if cfg.west_run:
        _counter_run(
            b, "west", _west_run_span(cfg)[0], ["cab"] * _west_run_modules(cfg), "kitchen", True, None
        )
    else:
        _window(b, "west", (ly - 1.0) / 2, 1.0)
    _hang_pictures(b, cfg.pictures)
    _scatter_clutter(b, 8)
    return lamp


def _layout_livingroom(b: _Builder) -> int:
    cfg = b.cfg
    lx, ly, _h = b.room
    _room_shell(
        b,
        TextureKind.WALLPAPER,
        b.colour((215, 220, 225), 0.05),
        TextureKind.PARQUET,
        b.colour((170, 125, 85), 0.1),
    )
    south, _ = b.walls["south"]
    # TV stand with drawers, TV on it
    sx0 = lx / 2 - 0.8
    style = _cabinet_style(b, "tv-stand")
    stand = b.node(
        "cabinet",
        Role.O,
        [
            b.box(
                south,
                (sx0, 0.0, 0.0),
                (sx0 + 1.6, 0.45, 0.5),
                style.carcass,
                top=_front_material(b, style, 1.6, 0.45),
            )
        ],
    )
    els: list[int] = []
    for i in range(2):
        els += _fronts(b, south, stand, sx0 + i * 0.8, 0.8, 0.45, 0.05, 0.5, [("drawer", 1.0)], style)
    b.view(south, lx / 2, 0.45, 0.6, els)
    screen = b.mat(TextureKind.SCREEN, (20, 20, 22), (1.1, 0.64))
    black = b.mat(TextureKind.PLASTIC, (22, 22, 24), key="tv-black")
    tv = b.node(
        "tv",
        Role.O,
        [
            b.box(south, (lx / 2 - 0.55, 0.15, 0.58), (lx / 2 + 0.55, 0.2, 1.22), black, front=screen),
            b.box(south, (lx / 2 - 0.15, 0.1, 0.5), (lx / 2 + 0.15, 0.3, 0.58), black),
        ],
    )
    btn = b.mat(TextureKind.PLASTIC, (90, 90, 95), key="tv-button")
    power = b.button(south, lx / 2 + 0.45, 0.6, 0.2, btn, tv, w=0.03)
    b.relate(power, tv, Text.PRESS_ON_OFF)
    b.view(south, lx / 2, 0.2, 0.85, [power])
    outlet = _outlet(b, "south", sx0 - 0.25, 0.35, tv)
    b.view(south, sx0, 0.2, 0.6, [outlet])
    b.eye_band["south"].append((lx / 2 - 0.6, lx / 2 + 0.6))
    # sofa on the north wall facing the TV, coffee table with the remote between them
    north, _ = b.walls["north"]
    fabric = b.mat(TextureKind.FABRIC, b.colour((90, 110, 140), 0.3), (0.4, 0.4))
    sofa_w = min(2.0, lx - 2.0)
    s0 = lx / 2 - sofa_w / 2
    b.node(
        "sofa",
        Role.O,
        [
            b.box(north, (s0, 0.0, 0.0), (s0 + sofa_w, 0.9, 0.45), fabric, top=fabric),
            b.box(north, (s0, 0.0, 0.45), (s0 + sofa_w, 0.25, 0.9), fabric),
            b.box(north, (s0, 0.25, 0.45), (s0 + 0.2, 0.9, 0.65), fabric),
            b.box(north, (s0 + sofa_w - 0.2, 0.25, 0.45), (s0 + sofa_w, 0.9, 0.65), fabric),
        ],
    )
    ty = (0.45 + ly - 0.9) / 2
    _, surf = _table(b, lx / 2, ty, 1.0, 0.55, 0.42)
    rx, ry = surf.place(b.rng, 0.18, 0.08) or (0.3, 0.2)
    plastic = b.mat(TextureKind.PLASTIC, (30, 30, 33), key="remote")
    remote = b.node(
        "remote",
        Role.U,
        [
            b.box(
                surf.frame,
                (rx - 0.08, ry - 0.025, 0.42),
                (rx + 0.08, ry + 0.025, 0.44),
                plastic,
                top=b.mat(TextureKind.PANEL, (30, 30, 33), (0.16, 0.05)),
            )
        ],
    )
    b.relate(remote, tv, Text.REMOTE_CONTROL, remote=True)
    b.views.append((surf.frame.world(rx, ry, 0.43), (1.0, 0.0, 0.0), [remote]))
    # east: door + switch controlling the floor lamp in the corner
    lamp = _floor_lamp(b, lx - 0.35, ly - 0.35)
    _room_door(b, "east", 0.4, lamp)
    # west: sideboard with doors and drawers, window with a radiator under it
    west, wl = b.walls["west"]
    n = cfg.cabinet_modules or min(2, _storage_capacity(SceneType.LIVINGROOM, b.room))
    x0 = 0.3
    style = _cabinet_style(b, "sideboard")
    for i in range(n):
        st = style if cfg.identical_cabinets else _cabinet_style(b, "sideboard")
        cab = b.node(
            "cabinet",
            Role.O,
            [
                b.box(
                    west,
                    (x0 + i * 0.6, 0.0, 0.0),
                    (x0 + (i + 1) * 0.6, 0.45, 0.8),
                    st.carcass,
                    top=_front_material(b, st, 0.6, 0.45),
                )
            ],
        )
        els = _fronts(b, west, cab, x0 + i * 0.6, 0.6, 0.45, 0.05, 0.8, [("door", 0.7), ("drawer", 0.3)], st)
        b.view(west, x0 + i * 0.6 + 0.3, 0.45, 0.75, els)
        b.surfaces.append(_Surface(west, x0 + i * 0.6 + 0.05, x0 + (i + 1) * 0.6 - 0.05, 0.05, 0.4, 0.8, []))
    wx = x0 + n * 0.6 + 0.25
    if wx + 1.1 < wl - 0.2:
        _window(b, "west", wx, 1.0)
        _radiator(b, "west", wx + 0.05, 0.9)
    shelf_x0 = s0 + sofa_w + 0.1
    if shelf_x0 + 0.8 <= lx - 0.1:
        b.node("shelf", Role.O, _shelf(b, north, shelf_x0, 0.8))
        b.eye_band["north"].append((shelf_x0, shelf_x0 + 0.8))
    _hang_pictures(b, cfg.pictures)
    _scatter_clutter(b, 6)
    return lamp


def _shelf(b: _Builder, f: _Frame, x0: float, w: float) -> list[Primitive]:
    wood = b.mat(TextureKind.WOOD, b.colour((180, 140, 95)), (0.8, 0.8))
    prims = [
        b.box(f, (x0, 0.0, 0.0), (x0 + 0.02, 0.35, 1.8), wood),
        b.box(f, (x0 + w - 0.02, 0.0, 0.0), (x0 + w, 0.35, 1.8), wood),
    ]
    prims.append(b.box(f, (x0, 0.0, 0.0), (x0 + w, 0.01, 1.8), wood, front=wood))
    for i in range(5):
        z = 0.05 + i * 0.42
        prims.append(b.box(f, (x0 + 0.02, 0.0, z), (x0 + w - 0.02, 0.35, z + 0.025), wood, top=wood))
        if i < 4:
            for k in range(int(b.rng.integers(3, 8))):
                bw = float(b.rng.uniform(0.025, 0.05))
                bh = float(b.rng.uniform(0.2, 0.34))
                bx = x0 + 0.04 + k * 0.1 + float(b.rng.uniform(0, 0.04))
                if bx + bw > x0 + w - 0.04:
                    break
                spine = b.mat(
                    TextureKind.POSTER, b.colour((int(b.rng.integers(40, 220)),) * 3, 0.6), (bw, bh)
                )
                prims.append(
                    b.box(f, (bx, 0.05, z + 0.025), (bx + bw, 0.3, z + 0.025 + bh), spine, front=spine)
                )
    return prims


def _layout_bedroom(b: _Builder) -> int:
    cfg = b.cfg
    _lx, _ly, _h = b.room
    _room_shell(
        b,
        TextureKind.WALLPAPER,
        b.colour((230, 215, 210), 0.05),
        TextureKind.PARQUET,
        b.colour((160, 120, 80), 0.1),
    )
    north, nl = b.walls["north"]
    bx0 = nl / 2 - 0.8
    wood = b.mat(TextureKind.WOOD, b.colour((140, 100, 70)), (1.0, 1.0))
    sheet = b.mat(TextureKind.FABRIC, b.colour((200, 210, 225), 0.2), (0.5, 0.5))
    pillow = b.mat(TextureKind.FABRIC, (240, 240, 240), (0.3, 0.3), key="pillow")
    b.node(
        "bed",
        Role.O,
        [
            b.box(north, (bx0, 0.0, 0.0), (bx0 + 1.6, 2.0, 0.3), wood, front=wood),
            b.box(north, (bx0 + 0.02, 0.05, 0.3), (bx0 + 1.58, 1.98, 0.5), sheet, top=sheet),
            b.box(north, (bx0, 0.0, 0.0), (bx0 + 1.6, 0.06, 0.95), wood, front=wood),
            b.box(north, (bx0 + 0.15, 0.1, 0.5), (bx0 + 0.75, 0.45, 0.62), pillow, top=pillow),
            b.box(north, (bx0 + 0.85, 0.1, 0.5), (bx0 + 1.45, 0.45, 0.62), pillow, top=pillow),
        ],
    )
    lamps = []
    style = _cabinet_style(b, "nightstand")
    for side, x0 in (("left", bx0 - 0.5), ("right", bx0 + 1.65)):
        st = style if cfg.identical_cabinets else _cabinet_style(b, "nightstand")
        ns = b.node(
            "nightstand",
            Role.O,
            [
                b.box(
                    north,
                    (x0, 0.0, 0.0),
                    (x0 + 0.45, 0.4, 0.55),
                    st.carcass,
                    top=_front_material(b, st, 0.45, 0.4),
                )
            ],
        )
        els = _fronts(b, north, ns, x0, 0.45, 0.4, 0.3, 0.55, [("drawer", 1.0)], st)
        lamps.append(_table_lamp(b, north, x0 + 0.22, 0.2, 0.55))
        b.view(north, x0 + 0.22, 0.4, 0.6, els)
        b.surfaces.append(
            _Surface(north, x0 + 0.02, x0 + 0.43, 0.02, 0.38, 0.55, [(x0 + 0.07, x0 + 0.37, 0.05, 0.35)])
        )
        del side
    outlet = _outlet(b, "north", bx0 - 0.5 - 0.15 if bx0 - 0.65 > 0.1 else bx0 + 2.25, 0.35, lamps[0])
    b.view(north, bx0 - 0.6, 0.1, 0.55, [outlet])
    b.eye_band["north"].append((bx0 - 0.5, bx0 + 2.1))
    # south: wardrobe and a dresser
    south, _sl = b.walls["south"]
    wr = b.mat(TextureKind.WOOD, b.colour((200, 180, 150)), (1.2, 2.0))
    wstyle = _Style(
        wr,
        TextureKind.WOOD,
        b.colour((200, 180, 150)),
        None,
        b.mat(TextureKind.METAL, (170, 172, 176), key="handle-metal"),
        False,
        2,
    )
    wardrobe = b.node("wardrobe", Role.O, [b.box(south, (0.2, 0.0, 0.0), (1.4, 0.6, 2.0), wr)])
    els = _fronts(b, south, wardrobe, 0.2, 0.6, 0.6, 0.05, 2.0, [("door", 1.0)], wstyle, hinge_left=True)
    els += _fronts(b, south, wardrobe, 0.8, 0.6, 0.6, 0.05, 2.0, [("door", 1.0)], wstyle, hinge_left=False)
    b.view(south, 0.8, 0.6, 1.05, els)
    b.eye_band["south"].append((0.15, 1.45))
    n = cfg.cabinet_modules or min(2, _storage_capacity(SceneType.BEDROOM, b.room))
    style = _cabinet_style(b, "dresser")
    x0 = 1.6
    for i in range(n):
        st = style if cfg.identical_cabinets else _cabinet_style(b, "dresser")
        cab = b.node(
            "cabinet",
            Role.O,
            [
                b.box(
                    south,
                    (x0 + i * 0.6, 0.0, 0.0),
                    (x0 + (i + 1) * 0.6, 0.48, 0.85),
                    st.carcass,
                    top=_front_material(b, st, 0.6, 0.48),
                )
            ],
        )
        layout = [("drawer", 1.0)] * (4 if cfg.element_density >= 1.0 else 3)
        els = _fronts(b, south, cab, x0 + i * 0.6, 0.6, 0.48, 0.05, 0.85, layout, st)
        b.view(south, x0 + i * 0.6 + 0.3, 0.48, 0.75, els)
        b.surfaces.append(
            _Surface(south, x0 + i * 0.6 + 0.05, x0 + (i + 1) * 0.6 - 0.05, 0.05, 0.43, 0.85, [])
        )
    # east: door and switch (controls the second bedside lamp); west: window, radiator
    _room_door(b, "east", 0.35, lamps[1])
    _west, wl = b.walls["west"]
    _window(b, "west", wl / 2 - 0.5, 1.0)
    _radiator(b, "west", wl / 2 - 0.45, 0.9)
    _hang_pictures(b, cfg.pictures)
    _scatter_clutter(b, 5)
    return lamps[1]


def _layout_bathroom(b: _Builder) -> int:
    cfg = b.cfg
    _lx, _ly, h = b.room
    _room_shell(
        b,
        TextureKind.TILES,
        b.colour((220, 230, 235), 0.05),
        TextureKind.TILES,
        b.colour((150, 150, 155), 0.1),
    )
    south, _sl = b.walls["south"]
    n = cfg.cabinet_modules or min(2, _storage_capacity(SceneType.BATHROOM, b.room))
    x0 = 0.3
    style = _cabinet_style(b, "vanity", (235, 235, 230))
    stone = b.mat(TextureKind.MARBLE, (230, 228, 225), (1.0, 1.0))
    for i in range(n):
        st = style if cfg.identical_cabinets else _cabinet_style(b, "vanity", (235, 235, 230))
        st = dataclasses.replace(st, variant=1)
        _cab, els = _base_module(b, south, x0 + i * 0.6, 0.6, st, depth=0.48, height=0.8)
        b.view(south, x0 + i * 0.6 + 0.3, 0.5, 0.85, els)
    vanity_w = n * 0.6
    b.node(
        "countertop",
        Role.O,
        [b.box(south, (x0, 0.0, 0.8), (x0 + vanity_w, 0.52, 0.84), stone, front=stone, top=stone)],
    )
    _sink_and_faucet(b, south, x0 + vanity_w / 2 - 0.35, 0.7, 0.84, depth=0.52)
    b.view(south, x0 + vanity_w / 2, 0.3, 0.95, [b.nodes[-1].node_id])
    # mirror cabinet above the vanity with a wall lamp above it
    mst = _cabinet_style(b, "mirror", (235, 235, 235))
    mirror_mat = b.mat(TextureKind.GLASS, (150, 165, 175), (0.6, 0.6))
    mx0 = x0 + vanity_w / 2 - 0.3
    mcab = b.node("cabinet", Role.O, [b.box(south, (mx0, 0.0, 1.2), (mx0 + 0.6, 0.14, 1.85), mst.carcass)])
    door = b.node(
        "door",
        Role.C,
        [b.box(south, (mx0 + 0.005, 0.14, 1.205), (mx0 + 0.595, 0.16, 1.845), mirror_mat, front=mirror_mat)],
        mcab,
    )
    knob = b.knob(south, mx0 + 0.55, 1.3, 0.16, mst.handle, door)
    b.relate(knob, mcab, Text.PULL_OPEN, door)
    b.view(south, mx0 + 0.3, 0.5, 1.3, [knob])
    lamp = b.node(
        "lamp",
        Role.O,
        [
            b.prism(
                south,
                (mx0 + 0.3, 0.08, min(2.0, h - 0.2)),
                (0.5, 0.1, 0.08),
                b.mat(TextureKind.PLASTIC, (250, 248, 240)),
                Axis.X,
                8,
            )
        ],
    )
    b.eye_band["south"].append((x0, x0 + vanity_w))
    dryer = b.node(
        "hair dryer",
        Role.O,
        [
            b.box(
                south,
                (x0 + 0.03, 0.3, 0.84),
                (x0 + 0.25, 0.4, 0.92),
                b.mat(TextureKind.PLASTIC, b.colour((60, 60, 160), 0.4)),
            )
        ],
    )
    outlet = _outlet(b, "south", x0 + vanity_w + 0.15, 1.05, dryer)
    b.view(south, x0 + vanity_w, 0.2, 1.0, [outlet])
    b.surfaces.append(
        _Surface(
            south,
            x0 + 0.03,
            x0 + vanity_w - 0.03,
            0.3,
            0.5,
            0.84,
            [
                (x0 + 0.0, x0 + 0.28, 0.28, 0.42),
                (x0 + vanity_w / 2 - 0.35, x0 + vanity_w / 2 + 0.35, 0.0, 0.52),
            ],
        )
    )
    # east: toilet with a flush button
    east, el = b.walls["east"]
    ceramic = b.mat(TextureKind.PLASTIC, (245, 245, 245), key="ceramic")
    tx = el / 2 - 0.2
    toilet = b.node(
        "toilet",
        Role.O,
        [
            b.box(east, (tx, 0.0, 0.0), (tx + 0.4, 0.2, 0.8), ceramic),
            b.prism(east, (tx + 0.2, 0.45, 0.2), (0.38, 0.5, 0.4), ceramic, Axis.Z, 12),
            b.box(east, (tx + 0.02, 0.2, 0.4), (tx + 0.38, 0.68, 0.43), ceramic, top=ceramic),
        ],
    )
    flush = b.node(
        "button",
        Role.U,
        [
            b.box(
                east,
                (tx + 0.12, 0.05, 0.8),
                (tx + 0.28, 0.15, 0.812),
                b.mat(TextureKind.METAL, (200, 200, 205), key="chrome"),
            )
        ],
        toilet,
    )
    b.relate(flush, toilet, Text.PRESS_FLUSH)
    b.view(east, tx + 0.2, 0.3, 0.8, [flush])
    # north: bathtub with a mixer on the wall
    north, nl = b.walls["north"]
    tub_w = min(1.7, nl - 0.9)
    tub = b.node(
        "bathtub",
        Role.O,
        [
            b.box(
                north,
                (nl - tub_w - 0.02, 0.0, 0.0),
                (nl - 0.02, 0.75, 0.55),
                ceramic,
                top=b.mat(TextureKind.GLASS, (225, 228, 230), (tub_w, 0.75)),
            )
        ],
    )
    chrome = b.mat(TextureKind.METAL, (205, 205, 210), key="chrome")
    mx = nl - tub_w / 2
    mixer = b.node(
        "foucet / knob / handle",
        Role.U,
        [
            b.box(north, (mx - 0.1, 0.0, 0.565), (mx + 0.1, 0.05, 0.615), chrome),
            b.prism(north, (mx - 0.1, 0.07, 0.59), (0.05, 0.05, 0.05), chrome, Axis.Y, 10),
            b.prism(north, (mx + 0.1, 0.07, 0.59), (0.05, 0.05, 0.05), chrome, Axis.Y, 10),
        ],
        tub,
    )
    b.relate(mixer, tub, Text.FAUCET_TEMPERATURE)
    b.view(north, mx, 0.4, 0.65, [mixer])
    # west: door with the light switch for the mirror lamp
    _west, wl = b.walls["west"]
    _room_door(b, "west", max(0.3, wl - 1.4), lamp)
    _hang_pictures(b, min(cfg.pictures, 1))
    _scatter_clutter(b, 3)
    return lamp


_LAYOUTS = {
    SceneType.KITCHEN: _layout_kitchen,
    SceneType.LIVINGROOM: _layout_livingroom,
    SceneType.BEDROOM: _layout_bedroom,
    SceneType.BATHROOM: _layout_bathroom,
}


def _merge_views(b: _Builder) -> tuple[PointOfInterest, ...]:
    """Merge views that look the same way at nearby targets of similar height into one point of interest."""
    merged: list[tuple[np.ndarray, np.ndarray, list[int], int]] = []
    for target, facing, ids in b.views:
        t = np.asarray(target, dtype=np.float64)
        fvec = np.asarray(facing, dtype=np.float64)
        for i, (mt, mf, mids, cnt) in enumerate(merged):
            if np.dot(mf, fvec) > 0.99 and np.linalg.norm((mt - t)[:2]) < 0.45 and abs(mt[2] - t[2]) < 0.35:
                merged[i] = ((mt * cnt + t) / (cnt + 1), mf, mids + ids, cnt + 1)
                break
        else:
            merged.append((t, fvec, list(ids), 1))
    return tuple(
        PointOfInterest(
            target_m=(float(t[0]), float(t[1]), float(t[2])),
            facing=(float(f[0]), float(f[1]), float(f[2])),
            node_ids=tuple(sorted(set(ids))),
        )
        for t, f, ids, _ in merged
    )


def generate_scene(cfg: SceneConfig, seed: int) -> Scene:
    """Generate a room and its ground truth from a config and a seed (same inputs → same scene)."""
    rng = np.random.default_rng([int(seed), 0])
    b = _Builder(cfg, rng)
    _LAYOUTS[cfg.scene_type](b)
    lx, ly, h = b.room
    return Scene(
        scene_id=f"synthetic_{cfg.scene_type.value}_s{int(seed)}",
        scene_type=cfg.scene_type,
        seed=int(seed),
        room_size_m=b.room,
        materials=tuple(b.materials),
        background=tuple(b.background),
        nodes=tuple(b.nodes),
        relations=tuple(b.relations),
        points_of_interest=_merge_views(b),
        light_m=(lx / 2, ly / 2, h - 0.3),
    )
