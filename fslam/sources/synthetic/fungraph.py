"""Export synthetic scenes as OpenFunGraph / FunGraph3D ground truth, and load such ground truth back.

Layout written under ``root`` (the OpenFunGraph evaluator's layout, evaluation reference §3.1):

* ``<dataset>.annotations.json``: one list of ``{scene_id, annot_id, label, indices}`` records, all scenes
  mixed; ``indices`` point into the vertex array of the scene's point cloud.
* ``<dataset>.relations.json``: one list of ``{scene_id, first_node_annot_id, second_node_annot_id,
  description, relation_id}``; first = the interaction element, second = the object it acts on.
* ``all_labels.json`` and ``all_edges.json``: the label and relation-text vocabularies (no embeddings:
  those need the CLIP / BERT weights).
* ``scans/<scene_id>.ply``: the scene point cloud (binary PLY, float x y z, uchar red green blue).

The loader reads the same files (including real FunGraph3D / SceneFun3D_Graph releases, whose clouds may
also live at ``<root>/<scene_id>/<scene_id>.ply``) and derives each node's tight axis-aligned box from its
points.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fslam.graph import ply as graph_ply
from fslam.graph.errors import GraphError
from fslam.msgs.base import Role
from fslam.sources.synthetic.errors import SyntheticError
from fslam.sources.synthetic.scene import Scene
from fslam.sources.synthetic.vocab import INTERACTION_ELEMENT_LABELS

__all__ = [
    "FunGraphExport",
    "FunGraphGT",
    "GTNode",
    "GTRelation",
    "export_fungraph",
    "load_fungraph",
    "read_ply_xyz",
    "write_ply",
]


@dataclass(frozen=True)
class FunGraphExport:
    """Paths written by :func:`export_fungraph`."""

    root: Path
    annotations: Path
    relations: Path
    labels: Path
    edges: Path
    scans: tuple[Path, ...]


@dataclass(frozen=True, eq=False)
class GTNode:
    """One ground-truth annotation record with its points' tight axis-aligned box (metres)."""

    scene_id: str
    annot_id: str
    label: str
    indices: np.ndarray
    box_min_m: tuple[float, float, float]
    box_max_m: tuple[float, float, float]

    @property
    def is_element(self) -> bool:
        """Whether the OpenFunGraph 15-label rule counts this node as an interactive element."""
        return self.label in INTERACTION_ELEMENT_LABELS


@dataclass(frozen=True)
class GTRelation:
    """One ground-truth relation: element (first) → object (second) with its description."""

    scene_id: str
    first_node_annot_id: str
    second_node_annot_id: str
    description: str
    relation_id: str | None = None


@dataclass(frozen=True, eq=False)
class FunGraphGT:
    """Ground truth as loaded from an annotation root.

    Attributes:
        nodes: Annotation records of the selected scenes.
        relations: Relations of the selected scenes.
        labels: The label vocabulary (``all_labels.json``).
        edges: The relation-text vocabulary (``all_edges.json``), or None if absent.
        points_m: Scene id → (N, 3) float64 cloud that ``indices`` refer to.
    """

    nodes: tuple[GTNode, ...]
    relations: tuple[GTRelation, ...]
    labels: tuple[str, ...]
    edges: tuple[str, ...] | None
    points_m: dict[str, np.ndarray]

    def node(self, annot_id: str) -> GTNode:
        """The record with this annotation id."""
        for n in self.nodes:
            if n.annot_id == annot_id:
                return n
        raise SyntheticError(f"no annotation record with annot_id {annot_id!r}")


def write_ply(path: Path, points_m: np.ndarray, rgb: np.ndarray) -> None:
    """Write a binary little-endian PLY point cloud (float x y z, uchar red green blue)."""
    n = len(points_m)
    rec = np.empty(
        n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
    )
    rec["x"], rec["y"], rec["z"] = points_m[:, 0], points_m[:, 1], points_m[:, 2]
    rec["red"], rec["green"], rec["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment fslam synthetic world\n"
        f"element vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(rec.tobytes())


def read_ply_xyz(path: Path) -> np.ndarray:
    """The (N, 3) float64 vertex positions of a PLY file (:func:`fslam.graph.ply.read_ply_xyz`)."""
    try:
        return graph_ply.read_ply_xyz(path)
    except GraphError as exc:
        raise SyntheticError(str(exc)) from None


def export_fungraph(
    scenes: Sequence[Scene],
    root: Path,
    *,
    dataset: str = "Synthetic",
    point_spacing_m: float = 0.01,
    hierarchy: bool = False,
) -> FunGraphExport:
    """Write scenes as an OpenFunGraph-format ground-truth root.

    Args:
        scenes: Scenes with distinct ``scene_id``.
        root: Output directory (created).
        dataset: File-name prefix (``FunGraph3D`` for the real dataset).
        point_spacing_m: Grid spacing of the sampled scene clouds.
        hierarchy: Also write HH-style hierarchy edges element → carrier and carrier → object (with
            the element's description) next to the element → object relation.
    """
    ids = [s.scene_id for s in scenes]
    if len(set(ids)) != len(ids):
        raise SyntheticError(f"export_fungraph: duplicate scene ids in {ids}")
    root = Path(root)
    (root / "scans").mkdir(parents=True, exist_ok=True)
    annotations: list[dict[str, Any]] = []
    relations: list[dict[str, Any]] = []
    labels: set[str] = set()
    edges: set[str] = set()
    scans = []
    for scene in scenes:
        sp = scene.surface_points(point_spacing_m)
        scan = root / "scans" / f"{scene.scene_id}.ply"
        write_ply(scan, sp.points_m, sp.rgb)
        scans.append(scan)
        order = np.argsort(sp.node_ids, kind="stable")
        sorted_ids = sp.node_ids[order]
        for node in scene.nodes:
            lo, hi = np.searchsorted(sorted_ids, [node.node_id, node.node_id + 1])
            idx = np.sort(order[lo:hi])
            annotations.append(
                {
                    "scene_id": scene.scene_id,
                    "annot_id": node.annot_id(scene.scene_id),
                    "label": node.label,
                    "indices": idx.tolist(),
                }
            )
            labels.add(node.label)
        k = 0

        def add(first: int, second: int, text: str, sc: Scene = scene) -> None:
            nonlocal k
            relations.append(
                {
                    "scene_id": sc.scene_id,
                    "first_node_annot_id": sc.node(first).annot_id(sc.scene_id),
                    "second_node_annot_id": sc.node(second).annot_id(sc.scene_id),
                    "description": text,
                    "relation_id": f"{sc.scene_id}_R{k:04d}",
                }
            )
            edges.add(text)
            k += 1

        for rel in scene.relations:
            add(rel.element_id, rel.object_id, rel.description)
            if hierarchy and rel.carrier_id is not None:
                add(rel.element_id, rel.carrier_id, rel.description)
        if hierarchy:
            for node in scene.nodes:
                if node.role is Role.C and node.parent_id is not None:
                    texts = [r.description for r in scene.relations if r.carrier_id == node.node_id]
                    add(node.node_id, node.parent_id, texts[0] if texts else "part of")
    ann_path = root / f"{dataset}.annotations.json"
    rel_path = root / f"{dataset}.relations.json"
    lab_path = root / "all_labels.json"
    edge_path = root / "all_edges.json"
    ann_path.write_text(json.dumps(annotations))
    rel_path.write_text(json.dumps(relations, indent=1))
    lab_path.write_text(json.dumps(sorted(labels), indent=1))
    edge_path.write_text(json.dumps(sorted(edges), indent=1))
    return FunGraphExport(root, ann_path, rel_path, lab_path, edge_path, tuple(scans))


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except OSError as exc:
        raise SyntheticError(f"{path}: cannot read: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise SyntheticError(f"{path}: invalid JSON at line {exc.lineno}: {exc.msg}") from None


def _field(rec: Any, key: str, path: Path, i: int) -> Any:
    if not isinstance(rec, dict) or key not in rec:
        raise SyntheticError(f"{path}: record {i} has no '{key}'")
    return rec[key]


def load_fungraph(root: Path, *, dataset: str = "Synthetic", scene_id: str | None = None) -> FunGraphGT:
    """Load OpenFunGraph-format ground truth (the files :func:`export_fungraph` writes).

    Args:
        root: The dataset root.
        dataset: File-name prefix of the annotation and relation files.
        scene_id: Keep only this scene (default: all scenes in the annotation file).

    Raises:
        SyntheticError: A missing or malformed file, a record without a required field, or indices
            outside the scene cloud (the message names the file and the record).
    """
    root = Path(root)
    ann_path = root / f"{dataset}.annotations.json"
    rel_path = root / f"{dataset}.relations.json"
    ann = _read_json(ann_path)
    rels = _read_json(rel_path)
    if not isinstance(ann, list) or not isinstance(rels, list):
        raise SyntheticError(f"{ann_path} and {rel_path} must each hold a JSON list")
    labels = _read_json(root / "all_labels.json")
    edges = _read_json(root / "all_edges.json") if (root / "all_edges.json").exists() else None
    clouds: dict[str, np.ndarray] = {}
    nodes = []
    for i, rec in enumerate(ann):
        sid = str(_field(rec, "scene_id", ann_path, i))
        if scene_id is not None and sid != scene_id:
            continue
        if sid not in clouds:
            for cand in (root / "scans" / f"{sid}.ply", root / sid / f"{sid}.ply"):
                if cand.exists():
                    clouds[sid] = read_ply_xyz(cand)
                    break
            else:
                raise SyntheticError(
                    f"{root}: no point cloud for scene {sid!r} (scans/{sid}.ply or {sid}/{sid}.ply)"
                )
        pts = clouds[sid]
        idx = np.asarray(_field(rec, "indices", ann_path, i), dtype=np.int64)
        if idx.ndim != 1 or len(idx) == 0:
            raise SyntheticError(f"{ann_path}: record {i} ({rec.get('annot_id')!r}) has no indices")
        if idx.min() < 0 or idx.max() >= len(pts):
            raise SyntheticError(
                f"{ann_path}: record {i} ({rec.get('annot_id')!r}) has indices outside the "
                f"{len(pts)}-point cloud"
            )
        sel = pts[idx]
        lo, hi = sel.min(axis=0), sel.max(axis=0)
        nodes.append(
            GTNode(
                scene_id=sid,
                annot_id=str(_field(rec, "annot_id", ann_path, i)),
                label=str(_field(rec, "label", ann_path, i)),
                indices=idx,
                box_min_m=(float(lo[0]), float(lo[1]), float(lo[2])),
                box_max_m=(float(hi[0]), float(hi[1]), float(hi[2])),
            )
        )
    relations = []
    for i, rec in enumerate(rels):
        sid = str(_field(rec, "scene_id", rel_path, i))
        if scene_id is not None and sid != scene_id:
            continue
        relations.append(
            GTRelation(
                scene_id=sid,
                first_node_annot_id=str(_field(rec, "first_node_annot_id", rel_path, i)),
                second_node_annot_id=str(_field(rec, "second_node_annot_id", rel_path, i)),
                description=str(_field(rec, "description", rel_path, i)),
                relation_id=rec.get("relation_id"),
            )
        )
    return FunGraphGT(
        nodes=tuple(nodes),
        relations=tuple(relations),
        labels=tuple(str(x) for x in labels),
        edges=None if edges is None else tuple(str(x) for x in edges),
        points_m=clouds,
    )
