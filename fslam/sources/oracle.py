"""Oracle perception for real RGB-D frames: hand-made functional ground-truth boxes projected per frame.

A *functional ground truth* file (format ``fslam.functional_gt`` version 1, JSON) describes a real scene
as a few boxes in the frame of the sequence's ground-truth poses: each node has a label, an O / C / U
role, an optional parent (a drawer's cabinet, a handle's drawer), a centre, a size and a yaw about the
world z axis; relations name an interaction element, the object it acts on and the carrier between
them. :func:`load_functional_gt` reads it, :meth:`FunctionalGroundTruth.to_scene` turns it into the
synthetic world's :class:`~fslam.sources.synthetic.scene.Scene` (one box primitive per node), so the
simulated tagger, LLM and segmenter run on it unchanged, and the OpenFunGraph export of that scene is
the graph ground truth.

:class:`OracleProjector` makes the per-frame instance image: the boxes are rasterised from the frame's
ground-truth pose (nearest box surface wins), and a box pixel is kept only where the *measured* depth
agrees with the box surface within ``depth_tol_m + depth_tol_frac * z``; pixels with invalid depth
(0) are dropped. So a box is masked where something else (a person, the floor behind a slightly too
large box) is in front of or behind it, as a real segmenter would see the object. The simulated
segmenter's noise model then runs on that image.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fslam.config import check_range, setting
from fslam.msgs.base import CameraIntrinsics, Role
from fslam.sources.errors import SourceError

__all__ = [
    "FUNCTIONAL_GT_FORMAT",
    "OFG_DATASET",
    "FunctionalGroundTruth",
    "GtBox",
    "GtRelation",
    "OracleConfig",
    "OracleProjector",
    "describe_gt",
    "export_openfungraph",
    "load_functional_gt",
    "node_point_counts",
    "parse_functional_gt",
]

#: File-name prefix of the OpenFunGraph-format files of a functional ground truth (``TUM.annotations.json``).
OFG_DATASET = "TUM"

#: Format name and version of a functional ground-truth file.
FUNCTIONAL_GT_FORMAT = ("fslam.functional_gt", 1)

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class OracleConfig:
    """The oracle segmenter's depth test (section ``source.oracle``)."""

    depth_tol_m: float = setting(
        0.04,
        "A box pixel counts where |measured depth - box depth| <= this + depth_tol_frac * depth (metres).",
    )
    depth_tol_frac: float = setting(0.02, "Depth-proportional part of the depth-test tolerance.")
    point_spacing_m: float = setting(
        0.01, "Spacing of the box-surface points of the attached OpenFunGraph-format ground truth (metres)."
    )
    hierarchy_relations: bool = setting(
        False,
        "Attached relations also hold the hierarchy (handle -> drawer, drawer -> cabinet, HH style) besides "
        "element -> object (the synthetic world's convention, the default).",
    )

    def __post_init__(self) -> None:
        check_range("source.oracle.depth_tol_m", self.depth_tol_m, lo=0.0, hi=1.0)
        check_range("source.oracle.depth_tol_frac", self.depth_tol_frac, lo=0.0, hi=1.0)
        check_range("source.oracle.point_spacing_m", self.point_spacing_m, lo=1e-3, hi=0.5)


@dataclass(frozen=True)
class GtBox:
    """One hand-placed node.

    Attributes:
        node_id: Name of the node in the file (e.g. ``drawer_2``).
        label: Label from the synthetic vocabulary (``cabinet``, ``drawer``, ``handle`` ...).
        role: O, C or U.
        parent: ``node_id`` of its local parent, or None.
        center_m: Box centre in the world (ground-truth pose) frame, metres.
        size_m: Extents along the box's own x, y, z axes, metres.
        yaw_rad: Rotation of the box about the world z axis.
    """

    node_id: str
    label: str
    role: Role
    parent: str | None
    center_m: Vec3
    size_m: Vec3
    yaw_rad: float

    def corners_m(self) -> np.ndarray:
        """The 8 corners (8×3, world frame)."""
        half = np.asarray(self.size_m) / 2.0
        signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], dtype=np.float64)
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return (signs * half) @ R.T + np.asarray(self.center_m)

    def to_local(self, points_m: np.ndarray) -> np.ndarray:
        """World points in the box's frame (origin at its centre, axes of ``size_m``)."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return (np.asarray(points_m, dtype=np.float64) - np.asarray(self.center_m)) @ R

    def contains(self, points_m: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
        """Which world points lie inside the box grown by ``margin_m`` on every side."""
        local = self.to_local(points_m)
        return np.all(np.abs(local) <= np.asarray(self.size_m) / 2.0 + margin_m, axis=1)


@dataclass(frozen=True)
class GtRelation:
    """An interaction element acting on an object, through a carrier (e.g. handle → cabinet via a drawer)."""

    element: str
    object: str
    description: str
    carrier: str | None = None


@dataclass(frozen=True)
class FunctionalGroundTruth:
    """A hand-made functional ground truth (see the module docstring).

    Attributes:
        scene_id: Scene name (the ``scene_id`` of the exported annotations).
        scene_type: Synthetic scene type whose context the simulated tagger and LLM use.
        frame: Free text naming the world frame of the boxes.
        nodes: The boxes, in file order (node ids 1..N in the scene).
        relations: Functional relations.
        source: The file it was read from.
    """

    scene_id: str
    scene_type: str
    frame: str
    nodes: tuple[GtBox, ...]
    relations: tuple[GtRelation, ...]
    source: str = ""

    def node(self, node_id: str) -> GtBox:
        """The node named ``node_id``."""
        for n in self.nodes:
            if n.node_id == node_id:
                return n
        raise SourceError(f"{self.source or 'functional ground truth'}: no node {node_id!r}")

    def index_of(self, node_id: str) -> int:
        """The 1-based scene id of a node (its position in the file)."""
        return [n.node_id for n in self.nodes].index(node_id) + 1

    def to_scene(self) -> Any:
        """The equivalent synthetic :class:`~fslam.sources.synthetic.scene.Scene` (one box per node)."""
        from fslam.sources.synthetic.geometry import Material, Primitive, Shape, TextureKind
        from fslam.sources.synthetic.scene import Node, Relation, Scene
        from fslam.sources.synthetic.vocab import RelationKind, SceneType

        nodes = []
        for i, b in enumerate(self.nodes, start=1):
            prim = Primitive(Shape.BOX, b.center_m, b.size_m, b.yaw_rad)
            corners = b.corners_m()
            lo, hi = corners.min(axis=0), corners.max(axis=0)
            nodes.append(
                Node(
                    node_id=i,
                    label=b.label,
                    role=b.role,
                    primitives=(prim,),
                    box_min_m=(float(lo[0]), float(lo[1]), float(lo[2])),
                    box_max_m=(float(hi[0]), float(hi[1]), float(hi[2])),
                    parent_id=None if b.parent is None else self.index_of(b.parent),
                )
            )
        relations = tuple(
            Relation(
                element_id=self.index_of(r.element),
                object_id=self.index_of(r.object),
                description=r.description,
                kind=RelationKind.LOCAL,
                carrier_id=None if r.carrier is None else self.index_of(r.carrier),
            )
            for r in self.relations
        )
        all_corners = np.concatenate([b.corners_m() for b in self.nodes], axis=0)
        hi = all_corners.max(axis=0)
        return Scene(
            scene_id=self.scene_id,
            scene_type=SceneType(self.scene_type),
            seed=0,
            room_size_m=(float(hi[0]), float(hi[1]), float(hi[2])),
            materials=(Material(TextureKind.PLAIN, (60, 64, 110), 0),),
            background=(),
            nodes=tuple(nodes),
            relations=relations,
            points_of_interest=(),
            light_m=(float(hi[0]), float(hi[1]), float(hi[2]) + 2.0),
        )


def _vec(d: Mapping[str, Any], key: str, where: str, positive: bool = False) -> Vec3:
    v = d.get(key)
    if not isinstance(v, list) or len(v) != 3 or not all(isinstance(x, (int, float)) for x in v):
        raise SourceError(f"{where}.{key}: expected a list of 3 numbers, got {v!r}")
    out = (float(v[0]), float(v[1]), float(v[2]))
    if not all(math.isfinite(x) for x in out) or (positive and min(out) <= 0):
        raise SourceError(
            f"{where}.{key}: expected finite{' positive' if positive else ''} numbers, got {v!r}"
        )
    return out


def _str(d: Mapping[str, Any], key: str, where: str) -> str:
    v = d.get(key)
    if not isinstance(v, str) or not v:
        raise SourceError(f"{where}.{key}: expected a non-empty string, got {v!r}")
    return v


def parse_functional_gt(data: Any, source: str = "functional ground truth") -> FunctionalGroundTruth:
    """Validate a decoded functional ground-truth document (see :func:`load_functional_gt`)."""
    from fslam.sources.synthetic.vocab import LABELS, SceneType

    if not isinstance(data, dict):
        raise SourceError(f"{source}: expected a JSON object")
    fmt = (data.get("format"), data.get("version"))
    if fmt != FUNCTIONAL_GT_FORMAT:
        raise SourceError(
            f"{source}: format {fmt[0]!r} version {fmt[1]!r}; expected {FUNCTIONAL_GT_FORMAT[0]!r} "
            f"version {FUNCTIONAL_GT_FORMAT[1]}"
        )
    scene_type = _str(data, "scene_type", source)
    if scene_type not in {s.value for s in SceneType}:
        raise SourceError(
            f"{source}: scene_type {scene_type!r} is not one of {', '.join(s.value for s in SceneType)}"
        )
    raw_nodes = data.get("nodes")
    if not isinstance(raw_nodes, list) or not raw_nodes:
        raise SourceError(f"{source}: 'nodes' must be a non-empty list")
    nodes: list[GtBox] = []
    for i, n in enumerate(raw_nodes):
        where = f"{source}: nodes[{i}]"
        if not isinstance(n, dict):
            raise SourceError(f"{where}: expected an object")
        label = _str(n, "label", where)
        if label not in LABELS:
            raise SourceError(f"{where}.label: {label!r} is not in the synthetic vocabulary")
        try:
            role = Role(_str(n, "role", where))
        except ValueError:
            raise SourceError(f"{where}.role: must be O, C or U, got {n.get('role')!r}") from None
        parent = n.get("parent")
        if parent is not None and not isinstance(parent, str):
            raise SourceError(f"{where}.parent: expected a node id or null, got {parent!r}")
        yaw = n.get("yaw_rad", 0.0)
        if not isinstance(yaw, (int, float)) or not math.isfinite(yaw):
            raise SourceError(f"{where}.yaw_rad: expected a finite number, got {yaw!r}")
        nodes.append(
            GtBox(
                node_id=_str(n, "id", where),
                label=label,
                role=role,
                parent=parent,
                center_m=_vec(n, "center_m", where),
                size_m=_vec(n, "size_m", where, positive=True),
                yaw_rad=float(yaw),
            )
        )
    ids = [n.node_id for n in nodes]
    for i, n in enumerate(nodes):
        if ids.count(n.node_id) > 1:
            raise SourceError(f"{source}: nodes[{i}].id {n.node_id!r} is used twice")
        if n.parent is not None and n.parent not in ids:
            raise SourceError(f"{source}: nodes[{i}].parent {n.parent!r} names no node")
    relations: list[GtRelation] = []
    for i, r in enumerate(data.get("relations", [])):
        where = f"{source}: relations[{i}]"
        if not isinstance(r, dict):
            raise SourceError(f"{where}: expected an object")
        carrier = r.get("carrier")
        rel = GtRelation(
            element=_str(r, "element", where),
            object=_str(r, "object", where),
            description=_str(r, "description", where),
            carrier=carrier if isinstance(carrier, str) else None,
        )
        for key in ("element", "object", "carrier"):
            v = getattr(rel, key)
            if v is not None and v not in ids:
                raise SourceError(f"{where}.{key}: {v!r} names no node")
        relations.append(rel)
    return FunctionalGroundTruth(
        scene_id=_str(data, "scene_id", source),
        scene_type=scene_type,
        frame=str(data.get("frame", "")),
        nodes=tuple(nodes),
        relations=tuple(relations),
        source=source,
    )


def load_functional_gt(path: str | Path) -> FunctionalGroundTruth:
    """Read a functional ground-truth file.

    Raises:
        SourceError: The file is missing or not JSON, or a field is missing or malformed (named as
            ``file: nodes[i].key``).
    """
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise SourceError(f"{p}: functional ground-truth file not found (source.functional_gt)") from None
    except OSError as exc:
        raise SourceError(f"{p}: cannot read ({exc.strerror or exc})") from None
    except json.JSONDecodeError as exc:
        raise SourceError(f"{p}: invalid JSON at line {exc.lineno}: {exc.msg}") from None
    return parse_functional_gt(data, str(p))


class OracleProjector:
    """Per-frame instance and role images of the ground-truth boxes, depth-tested against the sensor.

    Args:
        scene: The boxes as a synthetic scene (:meth:`FunctionalGroundTruth.to_scene`).
        camera: Intrinsics of the frames.
        config: Depth-test tolerances.
    """

    def __init__(self, scene: Any, camera: CameraIntrinsics, config: OracleConfig | None = None) -> None:
        from fslam.sources.synthetic.render import ROLE_CODES, RenderConfig, Renderer

        self.cfg = config if config is not None else OracleConfig()
        self.camera = camera
        rc = RenderConfig(
            width=camera.width,
            height=camera.height,
            fx=camera.fx,
            fy=camera.fy,
            cx=camera.cx,
            cy=camera.cy,
            texture_levels=1,
        )
        self._renderer = Renderer(scene, rc)
        roles = np.zeros(len(scene.nodes) + 1, dtype=np.uint8)
        for n in scene.nodes:
            roles[n.node_id] = ROLE_CODES[n.role]
        self._roles = roles

    def box_depth(self, T_world_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Depth of the nearest box surface (H×W float32 metres, 0 = none) and its node id (int32)."""
        depth, instance = self._renderer.geometry(T_world_cam)
        return depth, instance.astype(np.int32)

    def project(self, T_world_cam: np.ndarray, depth_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Instance (H×W int32, 0 = none) and role (H×W uint8) images of the depth-agreeing box pixels.

        Args:
            T_world_cam: Ground-truth camera-to-world pose of the frame.
            depth_m: The frame's measured depth in metres (0 = invalid), registered to the image.
        """
        c = self.camera
        if depth_m.shape != (c.height, c.width):
            raise SourceError(
                f"oracle: depth of shape {depth_m.shape} does not match the camera's {c.height}x{c.width}"
            )
        box_z, instance = self.box_depth(T_world_cam)
        measured = depth_m.astype(np.float32)
        tol = np.float32(self.cfg.depth_tol_m) + np.float32(self.cfg.depth_tol_frac) * box_z
        agree = (measured > 0) & (box_z > 0) & (np.abs(measured - box_z) <= tol)
        instance = np.where(agree, instance, 0).astype(np.int32)
        return instance, self._roles[instance]


def node_point_counts(
    gt: FunctionalGroundTruth, points_m: np.ndarray, margin_m: float = 0.0
) -> dict[str, int]:
    """How many world points fall inside each node's box (grown by ``margin_m``)."""
    return {n.node_id: int(np.count_nonzero(n.contains(points_m, margin_m))) for n in gt.nodes}


def export_openfungraph(
    gt: FunctionalGroundTruth, root: str | Path, point_spacing_m: float = 0.01, *, hierarchy: bool = False
) -> Any:
    """Write the OpenFunGraph-format ground truth of ``gt`` under ``root`` (see ``export_fungraph``).

    The scene cloud is the boxes' surfaces sampled every ``point_spacing_m``; each node's annotation
    indexes the points of its own box; relations are element → object (``TUM.relations.json``), plus
    element → carrier and carrier → object with ``hierarchy``.
    """
    from fslam.sources.synthetic import export_fungraph

    return export_fungraph(
        [gt.to_scene()], Path(root), dataset=OFG_DATASET, point_spacing_m=point_spacing_m, hierarchy=hierarchy
    )


def describe_gt(gt: FunctionalGroundTruth) -> dict[str, Any]:
    """A short description for the log's run metadata."""
    roles: dict[str, int] = {}
    for n in gt.nodes:
        roles[n.role.value] = roles.get(n.role.value, 0) + 1
    return {
        "file": gt.source,
        "scene_id": gt.scene_id,
        "nodes": len(gt.nodes),
        "roles": dict(sorted(roles.items())),
        "relations": len(gt.relations),
    }
