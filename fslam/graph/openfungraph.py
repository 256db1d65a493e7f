"""OpenFunGraph-style JSON export and import of a :class:`~fslam.graph.model.FunctionalGraph`.

OpenFunGraph stores a prediction as an object list, a part list and an edge list of index tuples
``(slot0, slot1, slot2, relation_text[, confidence])`` (evaluation.md §2.2): a local edge is
``(object index, part index, -1)``, a remote edge ``(object index of the element, -1, object index of the
target)``. This module writes the same structure as one JSON document (``docs/evaluation.md`` describes it
field by field)::

    {"format": "fslam.openfungraph", "version": 1, "frame": "world", "meta": {...},
     "objects": [{"node_id": "O0001", "order": 0, "label": "cabinet", "role": "O",
                  "bbox_min": [x, y, z], "bbox_max": [x, y, z]}, ...],
     "parts":   [{"node_id": "U0003", "label": "handle", "role": "U", ...}, ...],
     "edges":   [[0, 0, -1, "open", 0.93], [2, -1, 1, "turn on", 0.7], ...],
     "edge_records": [{"src": "U0003", "dst": "O0001", "edge_type": "O-U", "status": "committed", ...}]}

Placement: the part list holds the U nodes that are the child of a local edge and never the target of a
remote edge; every other node (O, C, remote-only U such as a remote control) is in the object list, as in
OpenFunGraph where remotes and switches live in the object list. Edge slots then follow one rule for every
edge: the element is ``parts[slot1]`` if ``slot1 ≥ 0`` else ``objects[slot0]``; the object is
``objects[slot2]`` if ``slot2 ≥ 0`` else ``objects[slot0]``. This gives OpenFunGraph's two shapes
(local ``[o, p, -1]``, remote ``[e, -1, t]``, which also carries O-C edges whose carrier is in the object
list) plus ``[-1, p, t]`` for a remote edge whose controller is an attached part. ``edge_records`` (parallel
to ``edges``) keeps the edge type, status and evidence, so import is lossless; without it, import infers
types from the roles (O-U / C-U for the local shape, O-C for a C → O pair, remote otherwise) and marks
every edge committed.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fslam.graph.boxes import AABB
from fslam.graph.errors import GraphError
from fslam.graph.model import (
    LOCAL_EDGE_ROLES,
    EdgeStatus,
    EdgeType,
    FunctionalGraph,
    GraphEdge,
    GraphNode,
    Role,
)

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "from_openfungraph_dict",
    "read_openfungraph_json",
    "to_openfungraph_dict",
    "write_openfungraph_json",
]

FORMAT_NAME = "fslam.openfungraph"
FORMAT_VERSION = 1


def _node_record(node: GraphNode, order: int, include_points: bool) -> dict[str, Any]:
    rec: dict[str, Any] = {
        "node_id": node.node_id,
        "order": order,
        "label": node.label,
        "role": node.role.value,
        "bbox_min": list(node.box.min_xyz),
        "bbox_max": list(node.box.max_xyz),
    }
    if include_points and node.points is not None:
        rec["points"] = node.points.tolist()
    if node.extra:
        rec["extra"] = dict(node.extra)
    return rec


def _edge_record(edge: GraphEdge) -> dict[str, Any]:
    rec: dict[str, Any] = {
        "src": edge.src,
        "dst": edge.dst,
        "edge_type": edge.edge_type.value,
        "relation_text": edge.relation_text,
        "status": edge.status.value,
        "support_count": edge.support_count,
        "evidence_score": edge.evidence_score,
        "committed_kf": edge.committed_kf,
    }
    if edge.extra:
        rec["extra"] = dict(edge.extra)
    return rec


def _part_ids(graph: FunctionalGraph, edges: Sequence[GraphEdge]) -> set[str]:
    local_children = {e.src for e in edges if e.edge_type is not EdgeType.REMOTE}
    remote_targets = {e.dst for e in edges if e.edge_type is EdgeType.REMOTE}
    return {
        n.node_id
        for n in graph.nodes
        if n.role is Role.U and n.node_id in local_children and n.node_id not in remote_targets
    }


def to_openfungraph_dict(
    graph: FunctionalGraph, *, committed_only: bool = False, include_points: bool = False
) -> dict[str, Any]:
    """Render a graph as an OpenFunGraph-style JSON document (a plain dict).

    Args:
        graph: The graph.
        committed_only: Write only committed edges (for consumers that read ``edges`` without
            ``edge_records``); by default every edge is written and its status is in ``edge_records``.
        include_points: Also write each node's point set (``points``, N×3 lists).
    """
    edges = graph.select_edges(committed_only=committed_only)
    parts = _part_ids(graph, edges)
    objects_out: list[dict[str, Any]] = []
    parts_out: list[dict[str, Any]] = []
    obj_index: dict[str, int] = {}
    part_index: dict[str, int] = {}
    for order, node in enumerate(graph.nodes):
        if node.node_id in parts:
            part_index[node.node_id] = len(parts_out)
            parts_out.append(_node_record(node, order, include_points))
        else:
            obj_index[node.node_id] = len(objects_out)
            objects_out.append(_node_record(node, order, include_points))
    slots: list[list[Any]] = []
    for e in edges:
        if e.src in part_index:
            if e.edge_type is EdgeType.REMOTE:
                triple = [-1, part_index[e.src], obj_index[e.dst]]
            else:
                triple = [obj_index[e.dst], part_index[e.src], -1]
        else:
            triple = [obj_index[e.src], -1, obj_index[e.dst]]
        slots.append([*triple, e.relation_text, e.evidence_score])
    return {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "frame": graph.frame,
        "meta": dict(graph.meta),
        "objects": objects_out,
        "parts": parts_out,
        "edges": slots,
        "edge_records": [_edge_record(e) for e in edges],
    }


def write_openfungraph_json(
    graph: FunctionalGraph,
    path: str | Path,
    *,
    committed_only: bool = False,
    include_points: bool = False,
) -> Path:
    """Write :func:`to_openfungraph_dict` to ``path`` as UTF-8 JSON; returns the path."""
    out = Path(path)
    doc = to_openfungraph_dict(graph, committed_only=committed_only, include_points=include_points)
    out.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    return out


def _num3(value: Any, where: str) -> tuple[float, float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise GraphError(f"{where}: expected 3 numbers, got {value!r}")
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
            raise GraphError(f"{where}: expected finite numbers, got {value!r}")
        out.append(float(v))
    return (out[0], out[1], out[2])


def _parse_node(rec: Any, where: str, default_id: str, default_role: Role, frame: str) -> GraphNode:
    if not isinstance(rec, Mapping):
        raise GraphError(f"{where}: expected an object, got {type(rec).__name__}")
    node_id = rec.get("node_id", default_id)
    label = rec.get("label", "")
    if not isinstance(node_id, str) or not node_id:
        raise GraphError(f"{where}: 'node_id' must be a non-empty string, got {node_id!r}")
    if not isinstance(label, str):
        raise GraphError(f"{where} ('{node_id}'): 'label' must be a string, got {label!r}")
    for key in ("bbox_min", "bbox_max"):
        if key not in rec:
            raise GraphError(f"{where} ('{node_id}'): missing key '{key}'")
    role_raw = rec.get("role", default_role.value)
    try:
        role = Role(role_raw)
    except ValueError:
        raise GraphError(f"{where} ('{node_id}'): 'role' {role_raw!r} is not one of O, C, U") from None
    box = AABB(
        _num3(rec["bbox_min"], f"{where}.bbox_min"), _num3(rec["bbox_max"], f"{where}.bbox_max"), frame
    )
    points = rec.get("points")
    extra = rec.get("extra", {})
    if not isinstance(extra, Mapping):
        raise GraphError(f"{where} ('{node_id}'): 'extra' must be an object")
    try:
        return GraphNode(node_id, label, role, box, None if points is None else np.asarray(points), extra)
    except (ValueError, TypeError) as exc:
        raise GraphError(f"{where} ('{node_id}'): {exc}") from None


def _slot(value: Any, size: int, where: str, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise GraphError(f"{where}: {name} must be an integer, got {value!r}")
    if value < -1 or value >= size:
        raise GraphError(f"{where}: {name} = {value} is out of range (list has {size} entries)")
    return value


def _infer_type(src: GraphNode, dst: GraphNode, local_shape: bool) -> EdgeType:
    pair = (src.role, dst.role)
    for edge_type, roles in LOCAL_EDGE_ROLES.items():
        if roles == pair and (local_shape or edge_type is EdgeType.OC):
            return edge_type
    return EdgeType.REMOTE


def from_openfungraph_dict(doc: Mapping[str, Any], *, source: str = "<dict>") -> FunctionalGraph:
    """Build a graph from an OpenFunGraph-style JSON document (inverse of :func:`to_openfungraph_dict`).

    Objects without ``role`` are O, parts without ``role`` are U; missing ``node_id`` become ``obj<i>`` /
    ``part<i>``. Without ``edge_records`` edge types are inferred from the roles and every edge is committed.

    Args:
        doc: The parsed document.
        source: Name of the file (used in error messages).

    Raises:
        GraphError: A missing key, a bad value, or an edge slot out of range; the message names the file,
            the list and the index.
    """
    if not isinstance(doc, Mapping):
        raise GraphError(f"{source}: expected a JSON object at the top level")
    fmt = doc.get("format", FORMAT_NAME)
    if fmt != FORMAT_NAME:
        raise GraphError(f"{source}: 'format' is {fmt!r}, expected {FORMAT_NAME!r}")
    version = doc.get("version", FORMAT_VERSION)
    if version != FORMAT_VERSION:
        raise GraphError(f"{source}: 'version' {version!r} is not supported (expected {FORMAT_VERSION})")
    frame = doc.get("frame", "world")
    if not isinstance(frame, str):
        raise GraphError(f"{source}: 'frame' must be a string")
    lists = {}
    for key in ("objects", "parts", "edges"):
        value = doc.get(key, [])
        if not isinstance(value, list):
            raise GraphError(f"{source}: '{key}' must be a list")
        lists[key] = value
    objects = [
        _parse_node(r, f"{source}: objects[{i}]", f"obj{i}", Role.O, frame)
        for i, r in enumerate(lists["objects"])
    ]
    parts = [
        _parse_node(r, f"{source}: parts[{i}]", f"part{i}", Role.U, frame)
        for i, r in enumerate(lists["parts"])
    ]
    records = doc.get("edge_records")
    if records is not None and (not isinstance(records, list) or len(records) != len(lists["edges"])):
        raise GraphError(
            f"{source}: 'edge_records' must be a list as long as 'edges' ({len(lists['edges'])})"
        )
    edges: list[GraphEdge] = []
    for i, slots in enumerate(lists["edges"]):
        where = f"{source}: edges[{i}]"
        if not isinstance(slots, list) or len(slots) < 4:
            raise GraphError(
                f"{where}: expected [slot0, slot1, slot2, relation_text(, confidence)], got {slots!r}"
            )
        s0 = _slot(slots[0], len(objects), where, "slot0 (object list)")
        s1 = _slot(slots[1], len(parts), where, "slot1 (part list)")
        s2 = _slot(slots[2], len(objects), where, "slot2 (object list)")
        relation = slots[3]
        if not isinstance(relation, str):
            raise GraphError(f"{where}: relation text must be a string, got {relation!r}")
        confidence = slots[4] if len(slots) > 4 else 0.0
        if isinstance(confidence, bool) or not isinstance(confidence, (int, float)):
            raise GraphError(f"{where}: confidence must be a number, got {confidence!r}")
        if s1 >= 0:
            element = parts[s1]
        elif s0 >= 0:
            element = objects[s0]
        else:
            raise GraphError(f"{where}: no element (slot0 and slot1 are both -1)")
        if s2 >= 0:
            target = objects[s2]
        elif s0 >= 0 and s1 >= 0:
            target = objects[s0]
        else:
            raise GraphError(f"{where}: no object (slot2 is -1 and the edge is not of the local shape)")
        if records is None:
            edges.append(
                GraphEdge(
                    element.node_id,
                    target.node_id,
                    _infer_type(element, target, local_shape=s2 < 0),
                    relation,
                    EdgeStatus.COMMITTED,
                    evidence_score=float(confidence),
                )
            )
            continue
        rec = records[i]
        rwhere = f"{source}: edge_records[{i}]"
        if not isinstance(rec, Mapping):
            raise GraphError(f"{rwhere}: expected an object")
        if rec.get("src") != element.node_id or rec.get("dst") != target.node_id:
            raise GraphError(
                f"{rwhere}: src/dst {rec.get('src')!r} -> {rec.get('dst')!r} disagree with the slots "
                f"of edges[{i}] ({element.node_id!r} -> {target.node_id!r})"
            )
        try:
            edges.append(
                GraphEdge(
                    element.node_id,
                    target.node_id,
                    rec.get("edge_type", EdgeType.REMOTE.value),
                    rec.get("relation_text", relation),
                    rec.get("status", EdgeStatus.COMMITTED.value),
                    support_count=rec.get("support_count", 0),
                    evidence_score=rec.get("evidence_score", float(confidence)),
                    committed_kf=rec.get("committed_kf", -1),
                    extra=rec.get("extra", {}),
                )
            )
        except (TypeError, ValueError) as exc:
            raise GraphError(f"{rwhere}: {exc}") from None
    meta = doc.get("meta", {})
    if not isinstance(meta, Mapping):
        raise GraphError(f"{source}: 'meta' must be an object")
    nodes = objects + parts
    raw_orders = [
        r.get("order") if isinstance(r, Mapping) else None for r in lists["objects"] + lists["parts"]
    ]
    orders = [o for o in raw_orders if isinstance(o, int) and not isinstance(o, bool)]
    if len(orders) == len(nodes) and sorted(orders) == list(range(len(nodes))):
        nodes = [n for _, n in sorted(zip(orders, nodes, strict=True), key=lambda p: p[0])]
    try:
        return FunctionalGraph(tuple(nodes), tuple(edges), frame, meta)
    except GraphError as exc:
        raise GraphError(f"{source}: {exc}") from None


def read_openfungraph_json(path: str | Path) -> FunctionalGraph:
    """Read a graph written by :func:`write_openfungraph_json` (or any document of that shape)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise GraphError(f"{p}: no such file") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise GraphError(f"{p}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    return from_openfungraph_dict(doc, source=str(p))
