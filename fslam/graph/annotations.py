"""Ground truth from the OpenFunGraph combined annotation files (FunGraph3D, SceneFun3D; evaluation.md §3.1).

``<Dataset>.annotations.json`` is one JSON list of node records ``{scene_id, annot_id, label, indices}``
(indices into the scene point cloud's vertex array), all scenes mixed; ``<Dataset>.relations.json`` is a
list of ``{scene_id, first_node_annot_id, second_node_annot_id, description}`` (element → object). A scene's
ground truth becomes a :class:`~fslam.graph.model.FunctionalGraph` whose nodes keep their point sets (the
evaluator fits the profile's box to them) and whose edges are the relations, element → object. Node roles
are inferred from the relation topology (HH rule, evaluation.md §1.10 item 4; see :func:`topology_roles`).
"""

from __future__ import annotations

import enum
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fslam.graph.boxes import check_transform, tight_aabb, transform_points
from fslam.graph.errors import GraphError
from fslam.graph.model import LOCAL_EDGE_ROLES, EdgeType, FunctionalGraph, GraphEdge, GraphNode, Role
from fslam.graph.ply import read_ply_xyz

__all__ = [
    "ELEMENT_LABELS",
    "AnnotationRecord",
    "Dataset",
    "DatasetPaths",
    "EmptyIndices",
    "GroundTruthScene",
    "RelationRecord",
    "build_ground_truth",
    "dataset_paths",
    "load_ground_truth",
    "read_annotation_records",
    "read_relation_records",
    "scene_ids",
    "topology_roles",
]

#: The 15 ground-truth labels OpenFunGraph counts as interactive elements (evaluation.md §1.7), verbatim,
#: including the dataset's own spelling "foucet". The evaluator and the synthetic world both use this one
#: definition.
ELEMENT_LABELS: tuple[str, ...] = (
    "button / knob",
    "power strip",
    "light switch",
    "foucet / handle",
    "button",
    "handle",
    "knob",
    "knob / button",
    "foucet / knob / handle",
    "switch panel / electric outlet",
    "remote",
    "electric outlet / power strip",
    "handle / foucet",
    "switch panel",
    "electric outlet",
)


class Dataset(enum.StrEnum):
    """Datasets with OpenFunGraph combined annotation files."""

    FUNGRAPH3D = "FunGraph3D"
    SCENEFUN3D = "SceneFun3D"


class EmptyIndices(enum.StrEnum):
    """What to do with an annotation record whose ``indices`` list is empty."""

    ERROR = "error"
    SKIP = "skip"


@dataclass(frozen=True)
class AnnotationRecord:
    """One node record of ``<Dataset>.annotations.json``.

    Attributes:
        scene_id: Scene (FunGraph3D name such as ``0kitchen``, SceneFun3D visit id such as ``469011``).
        annot_id: Unique id of the record.
        label: Free-text label, compared verbatim.
        indices: Indices into the scene point cloud (int64, read-only). Not part of equality.
        extra: Other keys of the record (e.g. ``verified``). Not part of equality.
    """

    scene_id: str
    annot_id: str
    label: str
    indices: np.ndarray = field(compare=False, repr=False)
    extra: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)


@dataclass(frozen=True)
class RelationRecord:
    """One relation of ``<Dataset>.relations.json``: element (first) → object (second).

    Attributes:
        scene_id: Scene id.
        first_node_annot_id: The interactive element (child).
        second_node_annot_id: The object it acts on (parent).
        description: Relation text ("open", "turn on"), compared verbatim.
        relation_id: Id of the relation when the file has one (HH release), else "".
    """

    scene_id: str
    first_node_annot_id: str
    second_node_annot_id: str
    description: str
    relation_id: str = ""


@dataclass(frozen=True)
class GroundTruthScene:
    """A scene's ground truth.

    Attributes:
        scene_id: Scene id.
        graph: Nodes (with points and tight boxes) and relations as edges, element → object.
        failed_relations: Relations of the scene with an endpoint missing from its annotation records; they
            are excluded from the triplet denominators (OpenFunGraph ``fail_num``).
        skipped_annotations: ``annot_id`` of records dropped for having no points (``EmptyIndices.SKIP``).
        source: Where it was read from (for messages and results).
    """

    scene_id: str
    graph: FunctionalGraph
    failed_relations: tuple[RelationRecord, ...] = ()
    skipped_annotations: tuple[str, ...] = ()
    source: str = ""


def _load_json_list(path: str | Path, what: str) -> tuple[Path, list[Any]]:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise GraphError(f"{p}: no such {what} file") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise GraphError(f"{p}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(doc, list):
        raise GraphError(f"{p}: expected a JSON list of {what} records, got {type(doc).__name__}")
    return p, doc


def _id(value: Any, where: str, key: str) -> str:
    if isinstance(value, bool) or not isinstance(value, (str, int)):
        raise GraphError(f"{where}: '{key}' must be a string or an integer, got {value!r}")
    return str(value)


def _annotation_from(rec: Any, where: str) -> AnnotationRecord:
    if not isinstance(rec, Mapping):
        raise GraphError(f"{where}: expected an object, got {type(rec).__name__}")
    for key in ("scene_id", "annot_id", "label", "indices"):
        if key not in rec:
            raise GraphError(f"{where}: missing key '{key}'")
    annot_id = _id(rec["annot_id"], where, "annot_id")
    label = rec["label"]
    if not isinstance(label, str):
        raise GraphError(f"{where} (annot_id '{annot_id}'): 'label' must be a string, got {label!r}")
    raw = rec["indices"]
    if not isinstance(raw, list) or any(isinstance(i, bool) or not isinstance(i, int) for i in raw):
        raise GraphError(f"{where} (annot_id '{annot_id}'): 'indices' must be a list of integers")
    idx = np.asarray(raw, dtype=np.int64).reshape(-1)
    idx.setflags(write=False)
    extra = {k: v for k, v in rec.items() if k not in ("scene_id", "annot_id", "label", "indices")}
    return AnnotationRecord(_id(rec["scene_id"], where, "scene_id"), annot_id, label, idx, extra)


def _relation_from(rec: Any, where: str) -> RelationRecord:
    if not isinstance(rec, Mapping):
        raise GraphError(f"{where}: expected an object, got {type(rec).__name__}")
    for key in ("scene_id", "first_node_annot_id", "second_node_annot_id", "description"):
        if key not in rec:
            raise GraphError(f"{where}: missing key '{key}'")
    desc = rec["description"]
    if not isinstance(desc, str):
        raise GraphError(f"{where}: 'description' must be a string, got {desc!r}")
    rel_id = rec.get("relation_id", "")
    return RelationRecord(
        _id(rec["scene_id"], where, "scene_id"),
        _id(rec["first_node_annot_id"], where, "first_node_annot_id"),
        _id(rec["second_node_annot_id"], where, "second_node_annot_id"),
        desc,
        "" if rel_id is None else _id(rel_id, where, "relation_id"),
    )


def read_annotation_records(path: str | Path) -> tuple[AnnotationRecord, ...]:
    """Read every record of a combined ``<Dataset>.annotations.json`` (all scenes)."""
    p, doc = _load_json_list(path, "annotation")
    return tuple(_annotation_from(r, f"{p}: record {i}") for i, r in enumerate(doc))


def read_relation_records(path: str | Path) -> tuple[RelationRecord, ...]:
    """Read every relation of a combined ``<Dataset>.relations.json`` (all scenes)."""
    p, doc = _load_json_list(path, "relation")
    return tuple(_relation_from(r, f"{p}: relation {i}") for i, r in enumerate(doc))


def scene_ids(annotations: Sequence[AnnotationRecord]) -> tuple[str, ...]:
    """Scene ids in order of first appearance."""
    return tuple(dict.fromkeys(a.scene_id for a in annotations))


def topology_roles(node_ids: Sequence[str], pairs: Sequence[tuple[str, str]]) -> dict[str, Role]:
    """Roles from relation topology (HH, evaluation.md §1.10 item 4).

    ``pairs`` are (child, parent) relations. Every triple (u, c, o) with relations u→c, c→o and u→o fixes
    u = U, c = C, o = O (triples are visited in sorted order of (u, c, o) and the first role given to a node
    wins). Every other node is O if it is the parent of some relation, else U — including nodes that take
    part in no relation.
    """
    rel = set(pairs)
    parents_of: dict[str, set[str]] = {}
    for child, parent in rel:
        parents_of.setdefault(child, set()).add(parent)
    fixed: dict[str, Role] = {}
    triples = sorted(
        (u, c, o)
        for u, ps in parents_of.items()
        for c in ps
        for o in parents_of.get(c, set())
        if o in ps and len({u, c, o}) == 3
    )
    for u, c, o in triples:
        fixed.setdefault(u, Role.U)
        fixed.setdefault(c, Role.C)
        fixed.setdefault(o, Role.O)
    parent_set = {p for _, p in rel}
    return {n: fixed.get(n, Role.O if n in parent_set else Role.U) for n in node_ids}


def _edge_type(child: Role, parent: Role) -> EdgeType:
    for edge_type, roles in LOCAL_EDGE_ROLES.items():
        if roles == (child, parent):
            return edge_type
    return EdgeType.REMOTE


def build_ground_truth(
    scene_id: str,
    annotations: Sequence[AnnotationRecord],
    relations: Sequence[RelationRecord],
    points: np.ndarray,
    *,
    T_frame_scan: np.ndarray | None = None,
    frame: str = "scan",
    source: str = "",
    empty_indices: EmptyIndices = EmptyIndices.ERROR,
) -> GroundTruthScene:
    """Build one scene's ground truth from dataset-wide records and the scene point cloud.

    Args:
        scene_id: Scene to select (records are filtered by ``scene_id``).
        annotations: Records of any number of scenes.
        relations: Relations of any number of scenes.
        points: The scene cloud (N×3) that ``indices`` address.
        T_frame_scan: Optional 4×4 applied to the cloud first (SceneFun3D: laser scan → video ARKit frame,
            the ``<video>_refined_transform.npy`` matrix).
        frame: Name of the resulting frame.
        source: File names for messages.
        empty_indices: Raise on a record without points, or skip it (its relations then fail).

    Raises:
        GraphError: No record for the scene, a duplicate ``annot_id``, an index out of range, or an empty
            record under ``EmptyIndices.ERROR``.
    """
    where = source or "ground truth"
    cloud = np.asarray(points, dtype=np.float64)
    if cloud.ndim != 2 or cloud.shape[1] != 3:
        raise GraphError(f"{where}: scene point cloud must be N×3, got shape {cloud.shape}")
    if T_frame_scan is not None:
        cloud = transform_points(cloud, check_transform(T_frame_scan, 1.0, f"{where}: scan transform"))
    records = [a for a in annotations if a.scene_id == scene_id]
    if not records:
        raise GraphError(f"{where}: no annotation record has scene_id '{scene_id}'")
    kept: list[AnnotationRecord] = []
    skipped: list[str] = []
    seen: set[str] = set()
    for a in records:
        if a.annot_id in seen:
            raise GraphError(f"{where}: scene '{scene_id}' has annot_id '{a.annot_id}' twice")
        seen.add(a.annot_id)
        if a.indices.size == 0:
            if empty_indices is EmptyIndices.SKIP:
                skipped.append(a.annot_id)
                continue
            raise GraphError(f"{where}: annot_id '{a.annot_id}' (scene '{scene_id}') has no point indices")
        bad = (a.indices < 0) | (a.indices >= cloud.shape[0])
        if np.any(bad):
            first = int(a.indices[np.argmax(bad)])
            raise GraphError(
                f"{where}: annot_id '{a.annot_id}' (scene '{scene_id}') has index {first} outside the "
                f"scene cloud of {cloud.shape[0]} points"
            )
        kept.append(a)
    ids = {a.annot_id for a in kept}
    valid: list[RelationRecord] = []
    failed: list[RelationRecord] = []
    for r in relations:
        if r.scene_id != scene_id:
            continue
        if r.first_node_annot_id in ids and r.second_node_annot_id in ids:
            valid.append(r)
        else:
            failed.append(r)
    roles = topology_roles(
        [a.annot_id for a in kept], [(r.first_node_annot_id, r.second_node_annot_id) for r in valid]
    )
    nodes = []
    for a in kept:
        pts = cloud[a.indices]
        nodes.append(
            GraphNode(a.annot_id, a.label, roles[a.annot_id], tight_aabb(pts, frame), pts, dict(a.extra))
        )
    edges = [
        GraphEdge(
            r.first_node_annot_id,
            r.second_node_annot_id,
            _edge_type(roles[r.first_node_annot_id], roles[r.second_node_annot_id]),
            r.description,
            extra={"relation_id": r.relation_id} if r.relation_id else {},
        )
        for r in valid
    ]
    graph = FunctionalGraph(tuple(nodes), tuple(edges), frame, {"scene_id": scene_id, "source": source})
    return GroundTruthScene(scene_id, graph, tuple(failed), tuple(skipped), source)


def load_ground_truth(
    annotations_path: str | Path,
    relations_path: str | Path,
    scene_id: str,
    points: np.ndarray | str | Path,
    *,
    T_frame_scan: np.ndarray | str | Path | None = None,
    frame: str = "scan",
    empty_indices: EmptyIndices = EmptyIndices.ERROR,
) -> GroundTruthScene:
    """Read the annotation and relation files and build one scene's ground truth.

    Args:
        annotations_path: ``<Dataset>.annotations.json``.
        relations_path: ``<Dataset>.relations.json``.
        scene_id: Scene to select.
        points: The scene cloud as an N×3 array, or a path to a PLY file with it.
        T_frame_scan: Optional 4×4 scan → frame transform, as an array or a ``.npy`` path.
        frame: Name of the resulting frame.
        empty_indices: Policy for records without points.
    """
    annotations = read_annotation_records(annotations_path)
    relations = read_relation_records(relations_path)
    cloud = read_ply_xyz(points) if isinstance(points, (str, Path)) else np.asarray(points)
    T = None
    if isinstance(T_frame_scan, (str, Path)):
        try:
            T = np.load(T_frame_scan)
        except (OSError, ValueError) as exc:
            raise GraphError(f"{T_frame_scan}: cannot read the 4×4 transform ({exc})") from None
    elif T_frame_scan is not None:
        T = np.asarray(T_frame_scan)
    source = f"{annotations_path} + {relations_path}"
    return build_ground_truth(
        str(scene_id),
        annotations,
        relations,
        cloud,
        T_frame_scan=T,
        frame=frame,
        source=source,
        empty_indices=empty_indices,
    )


@dataclass(frozen=True)
class DatasetPaths:
    """Where a dataset's combined files are expected under its root (evaluation.md §3.1)."""

    annotations: Path
    relations: Path
    labels: Path
    label_embeddings: Path
    relation_vocabulary: Path
    relation_embeddings: Path


def _first_existing(*candidates: Path) -> Path:
    for c in candidates:
        if c.exists():
            return c
    return candidates[0]


def dataset_paths(root: str | Path, dataset: Dataset) -> DatasetPaths:
    """The combined files of a dataset root, accepting the file-name variants of the HF cards.

    ``FunGraph.relations.json`` (FunGraph3D card) and ``all_labels_clip.embedding.npy`` are used when the
    names the code expects are absent.
    """
    r = Path(root)
    name = Dataset(dataset).value
    relations = [r / f"{name}.relations.json"]
    if name == Dataset.FUNGRAPH3D.value:
        relations.append(r / "FunGraph.relations.json")
    return DatasetPaths(
        annotations=r / f"{name}.annotations.json",
        relations=_first_existing(*relations),
        labels=r / "all_labels.json",
        label_embeddings=_first_existing(
            r / "all_labels_clip_embeddings.npy", r / "all_labels_clip.embedding.npy"
        ),
        relation_vocabulary=r / "all_edges.json",
        relation_embeddings=r / "all_edges_bert_embeddings.npy",
    )
