"""The ground-truth scene: nodes (O/C/U) with their solids, relations, and a JSON-serialisable form."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from fslam.msgs.base import Role
from fslam.sources.synthetic.errors import SyntheticError
from fslam.sources.synthetic.geometry import (
    Axis,
    Material,
    Primitive,
    Shape,
    TextureKind,
    build_faces,
    primitive_vertices,
    sample_face_points,
)
from fslam.sources.synthetic.vocab import LABELS, RelationKind, SceneType

__all__ = ["SCENE_SCHEMA", "Node", "PointOfInterest", "Relation", "Scene", "SurfacePoints"]

#: Schema name and version of :meth:`Scene.to_dict`.
SCENE_SCHEMA = ("fslam.synthetic.Scene", 1)

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Node:
    """One ground-truth node.

    Attributes:
        node_id: Stable id, >= 1; the value of this node's pixels in instance masks.
        label: Label from :data:`~fslam.sources.synthetic.vocab.LABELS`.
        role: Object (O), functional carrier (C) or interaction unit (U).
        primitives: The node's solids.
        box_min_m, box_max_m: Axis-aligned box of the solids, world frame, metres.
        parent_id: The local parent (a carrier's object; a unit's carrier or object); None otherwise.
    """

    node_id: int
    label: str
    role: Role
    primitives: tuple[Primitive, ...]
    box_min_m: Vec3
    box_max_m: Vec3
    parent_id: int | None = None

    @property
    def center_m(self) -> Vec3:
        """Centre of the node's box."""
        return tuple((a + b) / 2 for a, b in zip(self.box_min_m, self.box_max_m, strict=True))  # type: ignore[return-value]

    def annot_id(self, scene_id: str) -> str:
        """The annotation id of this node in an exported dataset (unique across scenes)."""
        return f"{scene_id}_{self.role.value}{self.node_id:04d}"


@dataclass(frozen=True)
class Relation:
    """One ground-truth functional relation: an interaction element acting on an object.

    Attributes:
        element_id: The interaction element (U) node.
        object_id: The object (O) node it acts on.
        description: Natural-language relation text (e.g. "pull to open or close").
        kind: Local (element on its object, through ``carrier_id`` if any) or remote (switch → lamp).
        carrier_id: The functional carrier (C) between element and object, if any.
    """

    element_id: int
    object_id: int
    description: str
    kind: RelationKind
    carrier_id: int | None = None


@dataclass(frozen=True)
class PointOfInterest:
    """A place the camera trajectory should look at.

    Attributes:
        target_m: Point to look at, world frame.
        facing: Unit horizontal direction from the target towards where the camera should stand.
        node_ids: The interaction elements this view is meant to show.
    """

    target_m: Vec3
    facing: Vec3
    node_ids: tuple[int, ...]


@dataclass(frozen=True, eq=False)
class SurfacePoints:
    """Points sampled on the scene's surfaces.

    Attributes:
        points_m: (N, 3) float64 world points.
        node_ids: (N,) int32 owning node id (0 for walls, floor and ceiling).
        rgb: (N, 3) uint8 texture colour at each point.
    """

    points_m: np.ndarray
    node_ids: np.ndarray
    rgb: np.ndarray


def _vec(v: Any, key: str, n: int = 3) -> tuple[float, ...]:
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise SyntheticError(f"scene dict: '{key}' must be a list of {n} numbers, got {v!r}")
    try:
        out = tuple(float(x) for x in v)
    except (TypeError, ValueError):
        raise SyntheticError(f"scene dict: '{key}' must be a list of {n} numbers, got {v!r}") from None
    if not all(math.isfinite(x) for x in out):
        raise SyntheticError(f"scene dict: '{key}' must be finite, got {v!r}")
    return out


def _get(d: Mapping[str, Any], key: str, where: str) -> Any:
    try:
        return d[key]
    except (KeyError, TypeError):
        raise SyntheticError(f"scene dict: missing '{where}{key}'") from None


def _prim_to_dict(p: Primitive) -> dict[str, Any]:
    return {
        "shape": p.shape.value,
        "center_m": list(p.center_m),
        "size_m": list(p.size_m),
        "yaw_rad": p.yaw_rad,
        "axis": p.axis.value,
        "sides": p.sides,
        "taper": p.taper,
        "material": p.material,
        "front_material": p.front_material,
        "top_material": p.top_material,
    }


def _prim_from_dict(d: Mapping[str, Any], where: str) -> Primitive:
    try:
        return Primitive(
            shape=Shape(_get(d, "shape", where)),
            center_m=_vec(_get(d, "center_m", where), f"{where}center_m"),  # type: ignore[arg-type]
            size_m=_vec(_get(d, "size_m", where), f"{where}size_m"),  # type: ignore[arg-type]
            yaw_rad=float(_get(d, "yaw_rad", where)),
            axis=Axis(_get(d, "axis", where)),
            sides=int(_get(d, "sides", where)),
            taper=float(_get(d, "taper", where)),
            material=int(_get(d, "material", where)),
            front_material=int(_get(d, "front_material", where)),
            top_material=int(_get(d, "top_material", where)),
        )
    except ValueError as exc:
        raise SyntheticError(f"scene dict: bad primitive at '{where}': {exc}") from None


@dataclass(frozen=True)
class Scene:
    """A generated room with its ground truth.

    World frame: metres, z up, the room spans ``[0, room_size_m[i]]`` on each axis with the floor at z = 0.

    Attributes:
        scene_id: Name of the scene (also the ``scene_id`` of exported annotations).
        scene_type: Kitchen, bathroom, living room or bedroom.
        seed: The seed it was generated from.
        room_size_m: Room extents along x, y, z.
        materials: Surface materials, indexed by the primitives.
        background: Walls, floor, ceiling and wall trim (node id 0 in masks).
        nodes: Ground-truth nodes, ids 1..N in order.
        relations: Ground-truth relations, one per interaction element.
        points_of_interest: Views the trajectory generator visits.
        light_m: Position of the room's point light.
    """

    scene_id: str
    scene_type: SceneType
    seed: int
    room_size_m: Vec3
    materials: tuple[Material, ...]
    background: tuple[Primitive, ...]
    nodes: tuple[Node, ...]
    relations: tuple[Relation, ...]
    points_of_interest: tuple[PointOfInterest, ...]
    light_m: Vec3

    def node(self, node_id: int) -> Node:
        """The node with this id."""
        if not 1 <= node_id <= len(self.nodes):
            raise SyntheticError(f"scene {self.scene_id}: no node with id {node_id}")
        return self.nodes[node_id - 1]

    def nodes_by_role(self, role: Role) -> tuple[Node, ...]:
        """All nodes of a role."""
        return tuple(n for n in self.nodes if n.role is role)

    def relation_of(self, element_id: int) -> Relation | None:
        """The relation whose element is this node, if any."""
        for r in self.relations:
            if r.element_id == element_id:
                return r
        return None

    def surface_points(self, spacing_m: float = 0.01, *, include_background: bool = True) -> SurfacePoints:
        """Sample every surface on a regular grid (deterministic; no randomness involved).

        Args:
            spacing_m: Grid spacing on each face. Face vertices and edges are always included, so each
                node's points span exactly its box.
            include_background: Also sample walls, floor and ceiling (node id 0).
        """
        if not spacing_m > 0:
            raise SyntheticError(f"surface_points: spacing_m must be > 0, got {spacing_m!r}")
        from fslam.sources.synthetic.textures import TextureBank

        owners: list[int] = []
        prims: list[Primitive] = []
        if include_background:
            prims.extend(self.background)
            owners.extend([0] * len(self.background))
        for n in self.nodes:
            prims.extend(n.primitives)
            owners.extend([n.node_id] * len(n.primitives))
        fs = build_faces(prims)
        bank = TextureBank(self.materials, size=128, levels=1)
        pts_list, ids_list, rgb_list = [], [], []
        for f in range(len(fs.faces)):
            pts, st = sample_face_points(fs, f, spacing_m)
            mat = int(fs.material[f])
            pts_list.append(pts)
            ids_list.append(np.full(len(pts), owners[int(fs.owner[f])], dtype=np.int32))
            rgb_list.append(bank.sample(mat, st[:, 0], st[:, 1]))
        return SurfacePoints(
            points_m=np.concatenate(pts_list, axis=0),
            node_ids=np.concatenate(ids_list, axis=0),
            rgb=np.concatenate(rgb_list, axis=0),
        )

    def to_dict(self) -> dict[str, Any]:
        """A plain JSON-serialisable dict (lists, numbers, strings) of the whole scene."""
        return {
            "schema": SCENE_SCHEMA[0],
            "version": SCENE_SCHEMA[1],
            "scene_id": self.scene_id,
            "scene_type": self.scene_type.value,
            "seed": self.seed,
            "room_size_m": list(self.room_size_m),
            "light_m": list(self.light_m),
            "materials": [
                {"kind": m.kind.value, "rgb": list(m.rgb), "seed": m.seed, "tile_m": list(m.tile_m)}
                for m in self.materials
            ],
            "background": [_prim_to_dict(p) for p in self.background],
            "nodes": [
                {
                    "node_id": n.node_id,
                    "label": n.label,
                    "role": n.role.value,
                    "parent_id": n.parent_id,
                    "box_min_m": list(n.box_min_m),
                    "box_max_m": list(n.box_max_m),
                    "primitives": [_prim_to_dict(p) for p in n.primitives],
                }
                for n in self.nodes
            ],
            "relations": [
                {
                    "element_id": r.element_id,
                    "object_id": r.object_id,
                    "carrier_id": r.carrier_id,
                    "description": r.description,
                    "kind": r.kind.value,
                }
                for r in self.relations
            ],
            "points_of_interest": [
                {"target_m": list(p.target_m), "facing": list(p.facing), "node_ids": list(p.node_ids)}
                for p in self.points_of_interest
            ],
        }

    @staticmethod
    def from_dict(d: Mapping[str, Any]) -> Scene:
        """Rebuild a scene from :meth:`to_dict` output.

        Raises:
            SyntheticError: A wrong schema or version, a missing key or a malformed value (named).
        """
        if not isinstance(d, Mapping):
            raise SyntheticError(f"scene dict: expected a mapping, got {type(d).__name__}")
        if d.get("schema") != SCENE_SCHEMA[0]:
            raise SyntheticError(f"scene dict: 'schema' is {d.get('schema')!r}, expected {SCENE_SCHEMA[0]!r}")
        if d.get("version") != SCENE_SCHEMA[1]:
            raise SyntheticError(
                f"scene dict: 'version' {d.get('version')!r} is not supported "
                f"(this fslam reads {SCENE_SCHEMA[1]})"
            )
        try:
            scene_type = SceneType(_get(d, "scene_type", ""))
        except ValueError:
            raise SyntheticError(f"scene dict: unknown 'scene_type' {d.get('scene_type')!r}") from None
        materials = []
        for i, m in enumerate(_get(d, "materials", "")):
            try:
                materials.append(
                    Material(
                        kind=TextureKind(_get(m, "kind", f"materials[{i}].")),
                        rgb=tuple(int(c) for c in _get(m, "rgb", f"materials[{i}].")),  # type: ignore[arg-type]
                        seed=int(_get(m, "seed", f"materials[{i}].")),
                        tile_m=_vec(_get(m, "tile_m", f"materials[{i}]."), f"materials[{i}].tile_m", 2),  # type: ignore[arg-type]
                    )
                )
            except ValueError as exc:
                raise SyntheticError(f"scene dict: bad material 'materials[{i}]': {exc}") from None
        background = tuple(
            _prim_from_dict(p, f"background[{i}].") for i, p in enumerate(_get(d, "background", ""))
        )
        nodes = []
        for i, n in enumerate(_get(d, "nodes", "")):
            w = f"nodes[{i}]."
            label = _get(n, "label", w)
            if label not in LABELS:
                raise SyntheticError(f"scene dict: '{w}label' {label!r} is not in the synthetic vocabulary")
            try:
                role = Role(_get(n, "role", w))
            except ValueError:
                raise SyntheticError(
                    f"scene dict: '{w}role' must be O, C or U, got {n.get('role')!r}"
                ) from None
            node_id = int(_get(n, "node_id", w))
            if node_id != i + 1:
                raise SyntheticError(f"scene dict: '{w}node_id' is {node_id}, expected {i + 1}")
            parent = _get(n, "parent_id", w)
            nodes.append(
                Node(
                    node_id=node_id,
                    label=label,
                    role=role,
                    primitives=tuple(
                        _prim_from_dict(p, f"{w}primitives[{j}].")
                        for j, p in enumerate(_get(n, "primitives", w))
                    ),
                    box_min_m=_vec(_get(n, "box_min_m", w), f"{w}box_min_m"),  # type: ignore[arg-type]
                    box_max_m=_vec(_get(n, "box_max_m", w), f"{w}box_max_m"),  # type: ignore[arg-type]
                    parent_id=None if parent is None else int(parent),
                )
            )
        ids = {n.node_id for n in nodes}
        relations = []
        for i, r in enumerate(_get(d, "relations", "")):
            w = f"relations[{i}]."
            try:
                kind = RelationKind(_get(r, "kind", w))
            except ValueError:
                raise SyntheticError(
                    f"scene dict: '{w}kind' {r.get('kind')!r} is not local or remote"
                ) from None
            carrier = _get(r, "carrier_id", w)
            rel = Relation(
                element_id=int(_get(r, "element_id", w)),
                object_id=int(_get(r, "object_id", w)),
                description=str(_get(r, "description", w)),
                kind=kind,
                carrier_id=None if carrier is None else int(carrier),
            )
            for key in ("element_id", "object_id", "carrier_id"):
                v = getattr(rel, key)
                if v is not None and v not in ids:
                    raise SyntheticError(f"scene dict: '{w}{key}' = {v} names no node")
            relations.append(rel)
        pois = tuple(
            PointOfInterest(
                target_m=_vec(
                    _get(p, "target_m", f"points_of_interest[{i}]."), f"points_of_interest[{i}].target_m"
                ),  # type: ignore[arg-type]
                facing=_vec(
                    _get(p, "facing", f"points_of_interest[{i}]."), f"points_of_interest[{i}].facing"
                ),  # type: ignore[arg-type]
                node_ids=tuple(int(x) for x in _get(p, "node_ids", f"points_of_interest[{i}].")),
            )
            for i, p in enumerate(_get(d, "points_of_interest", ""))
        )
        for key in ("scene_id",):
            if not isinstance(d.get(key), str):
                raise SyntheticError(f"scene dict: '{key}' must be a string")
        return Scene(
            scene_id=d["scene_id"],
            scene_type=scene_type,
            seed=int(_get(d, "seed", "")),
            room_size_m=_vec(_get(d, "room_size_m", ""), "room_size_m"),  # type: ignore[arg-type]
            materials=tuple(materials),
            background=background,
            nodes=tuple(nodes),
            relations=tuple(relations),
            points_of_interest=pois,
            light_m=_vec(_get(d, "light_m", ""), "light_m"),  # type: ignore[arg-type]
        )


def box_of(primitives: tuple[Primitive, ...] | list[Primitive]) -> tuple[Vec3, Vec3]:
    """Axis-aligned box of a set of primitives (world frame)."""
    v = np.concatenate([primitive_vertices(p) for p in primitives], axis=0)
    lo = v.min(axis=0)
    hi = v.max(axis=0)
    return (float(lo[0]), float(lo[1]), float(lo[2])), (float(hi[0]), float(hi[1]), float(hi[2]))
