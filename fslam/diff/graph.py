"""Graph diff of two runs: node correspondence, then nodes and edges added, removed or changed.

**Snapshots.** The final ``/map/graph`` snapshot of each run (``final = true``, else the last one), or
with ``at_frame`` the last snapshot at or before that frame (snapshots are written on keyframes). Only
that one message is decoded: the snapshot is chosen on the raw messages' frame index.

**Geometry.** A node's world geometry is recomposed the way ``fslam eval`` and ``fslam export graph``
do it: :func:`fslam.eval.log_eval.node_world_box` under :func:`fslam.eval.log_eval.keyframe_poses` of
the log (the last ``/optimize/poses`` of each keyframe, else the recorded chain). The centroid of an
anchored node is its anchor-frame centroid under the same pose; other nodes keep the world centroid
logged in the snapshot. For a snapshot before the end, only the pose updates applied at or before its
frame (and the keyframes created by then) are used, which is what the mapper itself saw.

**Correspondence.** When one run descends from the other by replay, or both from a common run
(:func:`lineage_relation`), nodes correspond by lineage id (``<role>-<frame>-<det>``, docs/mapper.md).
Otherwise, or with :attr:`MatchMode.GEOMETRY`, a one-to-one assignment (Hungarian,
``scipy.optimize.linear_sum_assignment``) pairs nodes of equal label whose world centroids are at most
``match_dist_m`` apart (default 0.3 m), minimising the summed centroid distance (a role mismatch costs
one more gate distance); a relabelled node therefore shows as removed and added in that mode.

**Changes.** A matched node changes in ``label``, ``role``, ``parent`` (its local parent, through the
correspondence), ``stable`` (promoted to a stable anchor) or ``geometry`` (centroid or any box
coordinate moved by more than ``tol_m``, default 0.05 m). Edges (status ``removed`` left out) are
identified by (child, parent, type) through the correspondence, remote ones by (controller, target,
relation text); a matched edge changes in ``status``, ``retention``, ``relation_text`` or
``collapsed_text``.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fslam.diff.errors import DiffError
from fslam.errors import FslamError
from fslam.log.reader import Log, LogFile
from fslam.log.topics import TopicReader
from fslam.msgs import EdgeStatus, EdgeType, GraphSnapshot, PoseUpdate, TrackingResult

__all__ = [
    "DEFAULT_MATCH_DIST_M",
    "DEFAULT_TOL_M",
    "GRAPH_TOPIC",
    "EdgeChange",
    "EdgeView",
    "FieldChange",
    "GraphDiff",
    "GraphDiffConfig",
    "GraphView",
    "MatchMode",
    "NodeChange",
    "NodeMatch",
    "NodeView",
    "diff_graphs",
    "diff_views",
    "lineage_relation",
    "load_graph",
    "match_nodes",
]

#: Default gate of the geometric node correspondence (metres between world centroids).
DEFAULT_MATCH_DIST_M = 0.3
#: Default geometry tolerance of a matched node (metres, centroid and box coordinates).
DEFAULT_TOL_M = 0.05

GRAPH_TOPIC = "/map/graph"
TRACK_TOPIC = "/track/result"
POSES_TOPIC = "/optimize/poses"
_MAX_CHAIN = 16
_NO_MATCH = 1e9

Vec3 = tuple[float, float, float]


class MatchMode(enum.StrEnum):
    """How nodes of the two runs are put into correspondence."""

    AUTO = "auto"  # lineage when the runs are related by replay, else geometry
    LINEAGE = "lineage"  # equal lineage ids
    GEOMETRY = "geometry"  # equal labels, nearest world centroids within the gate, one-to-one


@dataclass(frozen=True)
class GraphDiffConfig:
    """Options of the graph diff.

    Attributes:
        match: Correspondence mode.
        match_dist_m: Gate of the geometric correspondence (metres between world centroids).
        tol_m: A matched node's geometry changed when its centroid or a box coordinate moved by more.
        at_frame: Compare the last snapshots at or before this frame instead of the final ones.
    """

    match: MatchMode = MatchMode.AUTO
    match_dist_m: float = DEFAULT_MATCH_DIST_M
    tol_m: float = DEFAULT_TOL_M
    at_frame: int | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.match_dist_m) and self.match_dist_m > 0):
            raise DiffError(f"--match-dist {self.match_dist_m}: must be a positive distance in metres")
        if not (math.isfinite(self.tol_m) and self.tol_m >= 0):
            raise DiffError(f"--tol {self.tol_m}: must be a distance in metres, at least 0")
        if self.at_frame is not None and self.at_frame < 0:
            raise DiffError(f"--at-frame {self.at_frame}: must be a frame index, at least 0")


@dataclass(frozen=True)
class NodeView:
    """A snapshot node with its recomposed world geometry.

    Attributes:
        node_id: Lineage id.
        label: Dominant label.
        role: ``O``, ``C`` or ``U``.
        parent: Its local parent node (child → parent edge), empty when none.
        stable: Promoted to a stable anchor.
        anchor_kf: Anchor keyframe (-1 none).
        geom_source: Where its geometry comes from (``GeomSource`` value).
        placed: ``anchor`` (recomposed from the anchor keyframe's latest pose), ``logged`` (the
            snapshot's world geometry) or ``none``.
        centroid: World centroid (None without geometry).
        box_min: World box minimum (None without a box).
        box_max: World box maximum.
    """

    node_id: str
    label: str
    role: str
    parent: str
    stable: bool
    anchor_kf: int
    geom_source: str
    placed: str
    centroid: Vec3 | None
    box_min: Vec3 | None
    box_max: Vec3 | None

    def to_json(self) -> dict[str, Any]:
        """A JSON-serialisable form."""
        return {
            "node_id": self.node_id,
            "label": self.label,
            "role": self.role,
            "parent": self.parent,
            "stable": self.stable,
            "anchor_kf": self.anchor_kf,
            "geom_source": self.geom_source,
            "placed": self.placed,
            "centroid": _vec(self.centroid),
            "box_min": _vec(self.box_min),
            "box_max": _vec(self.box_max),
        }


@dataclass(frozen=True)
class EdgeView:
    """A snapshot edge (child → parent; controller → target for remote).

    Attributes:
        edge_id: Lineage id of the edge.
        src: Child / controller node.
        dst: Parent / target node.
        edge_type: ``O-C``, ``C-U``, ``O-U`` or ``remote``.
        status: ``tentative`` or ``committed``.
        retention: ``ttl`` or ``until_contradicted``.
        relation_text: Relation text.
        collapsed_text: The O-U text a C-U edge collapses to at readout (empty otherwise).
        support: Accumulated support r_t.
    """

    edge_id: str
    src: str
    dst: str
    edge_type: str
    status: str
    retention: str
    relation_text: str
    collapsed_text: str
    support: float

    def to_json(self) -> dict[str, Any]:
        """A JSON-serialisable form."""
        return {
            "edge_id": self.edge_id,
            "src": self.src,
            "dst": self.dst,
            "edge_type": self.edge_type,
            "status": self.status,
            "retention": self.retention,
            "relation_text": self.relation_text,
            "collapsed_text": self.collapsed_text,
            "support": _num(self.support),
        }


@dataclass(frozen=True)
class GraphView:
    """One run's snapshot, ready to compare.

    Attributes:
        path: The log.
        frame: Frame of the snapshot (the end-of-run pseudo-frame for the final one).
        kf_id: Keyframe of the snapshot.
        final: It is the end-of-run snapshot.
        nodes: Nodes by id.
        edges: Edges that are not ``removed``, in snapshot order.
    """

    path: str
    frame: int
    kf_id: int
    final: bool
    nodes: Mapping[str, NodeView]
    edges: tuple[EdgeView, ...]


@dataclass(frozen=True)
class NodeMatch:
    """A pair of corresponding nodes.

    Attributes:
        a: Node of run A.
        b: Node of run B.
        label: A's label.
        distance_m: Distance of their world centroids (None when either has no geometry).
    """

    a: str
    b: str
    label: str
    distance_m: float | None


@dataclass(frozen=True)
class FieldChange:
    """One field that differs between corresponding nodes or edges (values as JSON values)."""

    field: str
    a: Any
    b: Any


@dataclass(frozen=True)
class NodeChange:
    """A matched node that changed.

    Attributes:
        a: Node id in A.
        b: Node id in B.
        label: A's label.
        role: A's role.
        changes: What changed.
        centroid_shift_m: Distance between the world centroids (None without geometry on a side).
        box_shift_m: Largest change of a world box coordinate (None without boxes).
    """

    a: str
    b: str
    label: str
    role: str
    changes: tuple[FieldChange, ...]
    centroid_shift_m: float | None
    box_shift_m: float | None


@dataclass(frozen=True)
class EdgeChange:
    """A matched edge that changed.

    Attributes:
        a: The edge in A.
        b: The edge in B.
        changes: What changed.
    """

    a: EdgeView
    b: EdgeView
    changes: tuple[FieldChange, ...]


@dataclass(frozen=True)
class GraphDiff:
    """The graph diff of two runs (or why it was skipped).

    Attributes:
        available: Both runs have a snapshot to compare.
        reason: Why not, when not available.
        config: The options used.
        mode: The correspondence used (``lineage`` or ``geometry``).
        mode_reason: Why that mode (the replay relation, or that the runs are unrelated).
        a: A's snapshot.
        b: B's snapshot.
        matched: Corresponding nodes.
        added_nodes: Nodes only in B.
        removed_nodes: Nodes only in A.
        changed_nodes: Matched nodes that changed.
        matched_edges: Number of corresponding edges.
        added_edges: Edges only in B.
        removed_edges: Edges only in A.
        changed_edges: Matched edges that changed.
    """

    available: bool
    reason: str = ""
    config: GraphDiffConfig = field(default_factory=GraphDiffConfig)
    mode: MatchMode | None = None
    mode_reason: str = ""
    a: GraphView | None = None
    b: GraphView | None = None
    matched: tuple[NodeMatch, ...] = ()
    added_nodes: tuple[NodeView, ...] = ()
    removed_nodes: tuple[NodeView, ...] = ()
    changed_nodes: tuple[NodeChange, ...] = ()
    matched_edges: int = 0
    added_edges: tuple[EdgeView, ...] = ()
    removed_edges: tuple[EdgeView, ...] = ()
    changed_edges: tuple[EdgeChange, ...] = ()

    @property
    def identical(self) -> bool:
        """No node or edge was added, removed or changed (also when the diff was skipped)."""
        return not (
            self.added_nodes
            or self.removed_nodes
            or self.changed_nodes
            or self.added_edges
            or self.removed_edges
            or self.changed_edges
        )

    def to_json(self, limit: int | None = None) -> dict[str, Any]:
        """A JSON-serialisable form (schema in docs/inspect.md); ``limit`` caps every list."""

        def cap(items: Sequence[Any]) -> list[Any]:
            return list(items if limit is None else items[:limit])

        def side(v: GraphView | None) -> dict[str, Any] | None:
            if v is None:
                return None
            return {
                "path": v.path,
                "frame": v.frame,
                "kf_id": v.kf_id,
                "final": v.final,
                "nodes": len(v.nodes),
                "edges": len(v.edges),
            }

        def change(c: FieldChange) -> dict[str, Any]:
            return {"field": c.field, "a": c.a, "b": c.b}

        return {
            "available": self.available,
            "reason": self.reason,
            "identical": self.identical,
            "mode": None if self.mode is None else self.mode.value,
            "mode_reason": self.mode_reason,
            "match_dist_m": self.config.match_dist_m,
            "tol_m": self.config.tol_m,
            "at_frame": self.config.at_frame,
            "a": side(self.a),
            "b": side(self.b),
            "counts": {
                "nodes_matched": len(self.matched),
                "nodes_added": len(self.added_nodes),
                "nodes_removed": len(self.removed_nodes),
                "nodes_changed": len(self.changed_nodes),
                "edges_matched": self.matched_edges,
                "edges_added": len(self.added_edges),
                "edges_removed": len(self.removed_edges),
                "edges_changed": len(self.changed_edges),
            },
            "matched": [
                {"a": m.a, "b": m.b, "label": m.label, "distance_m": _num(m.distance_m)}
                for m in cap(self.matched)
            ],
            "nodes_added": [n.to_json() for n in cap(self.added_nodes)],
            "nodes_removed": [n.to_json() for n in cap(self.removed_nodes)],
            "nodes_changed": [
                {
                    "a": c.a,
                    "b": c.b,
                    "label": c.label,
                    "role": c.role,
                    "centroid_shift_m": _num(c.centroid_shift_m),
                    "box_shift_m": _num(c.box_shift_m),
                    "changes": [change(x) for x in c.changes],
                }
                for c in cap(self.changed_nodes)
            ],
            "edges_added": [e.to_json() for e in cap(self.added_edges)],
            "edges_removed": [e.to_json() for e in cap(self.removed_edges)],
            "edges_changed": [
                {"a": c.a.to_json(), "b": c.b.to_json(), "changes": [change(x) for x in c.changes]}
                for c in cap(self.changed_edges)
            ],
        }


# -- helpers -----------------------------------------------------------------------------------------
def _num(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _vec(v: Vec3 | None) -> list[float] | None:
    return None if v is None else [float(x) for x in v]


def _finite3(v: Sequence[float]) -> bool:
    return all(math.isfinite(x) for x in v)


def _as_vec(x: Any) -> Vec3:
    return (float(x[0]), float(x[1]), float(x[2]))


# -- loading -----------------------------------------------------------------------------------------
def load_graph(log: Log, at_frame: int | None = None) -> GraphView | None:
    """The snapshot of a run to compare, with world geometry recomposed from its keyframe poses.

    Args:
        log: The run.
        at_frame: The last snapshot at or before this frame; the final snapshot when None.

    Returns:
        The view, or None when the log has no ``/map/graph`` message at all.

    Raises:
        DiffError: ``at_frame`` precedes the log's first snapshot.
    """
    from fslam.eval.log_eval import keyframe_poses, node_world_box

    reader = TopicReader(log, error=DiffError)
    if not reader.has(GRAPH_TOPIC):
        return None
    chosen = None
    first_frame = None
    final_raw = None
    for topic, m in reader.raw([GRAPH_TOPIC]):
        if first_frame is None:
            first_frame = m.sequence
        if at_frame is None:
            final_raw = (topic, m)  # the last one; checked for ``final`` below
        elif m.sequence <= at_frame:
            chosen = (topic, m)
    if first_frame is None:
        return None
    if at_frame is None:
        assert final_raw is not None
        chosen = final_raw
    if chosen is None:
        raise DiffError(
            f"{log.path}: no /map/graph snapshot at or before frame {at_frame} "
            f"(its first snapshot is at frame {first_frame})"
        )
    snap: GraphSnapshot = reader.decode(*chosen)  # a run stopped before its end: its last snapshot
    # only keyframes' tracking results compose keyframe poses: stream the rest past (bounded memory)
    tracks: list[TrackingResult] = []
    if reader.has(TRACK_TOPIC):
        for topic, m in reader.raw([TRACK_TOPIC]):
            t: TrackingResult = reader.decode(topic, m)
            if t.is_keyframe:
                tracks.append(t)
    # a keyframe takes its pose from the last update that has it: drop updates a later one covers
    updates: list[PoseUpdate] = []
    if reader.has(POSES_TOPIC):
        for topic, m in reader.raw([POSES_TOPIC]):
            u: PoseUpdate = reader.decode(topic, m)
            if not snap.final and u.apply_at_frame > snap.frame:
                continue
            ids = set(u.kf_ids)
            updates = [x for x in updates if not ids.issuperset(x.kf_ids)]
            updates.append(u)
    if not snap.final:
        tracks = [t for t in tracks if t.frame <= snap.frame]
    poses = keyframe_poses(tracks, updates)
    edges = tuple(
        EdgeView(
            edge_id=e.edge_id,
            src=e.src,
            dst=e.dst,
            edge_type=e.edge_type.value,
            status=e.status.value,
            retention=e.retention.value,
            relation_text=e.relation_text,
            collapsed_text=e.collapsed_text,
            support=float(e.support),
        )
        for e in snap.edges
        if e.status is not EdgeStatus.REMOVED
    )
    parents: dict[str, str] = {}
    for e in edges:
        if e.edge_type != EdgeType.REMOTE.value:
            parents.setdefault(e.src, e.dst)
    nodes: dict[str, NodeView] = {}
    for n in snap.nodes:
        placed_box = node_world_box(n, poses)
        box_min = box_max = None
        placed = "none"
        if placed_box is not None:
            box, placed = placed_box
            box_min, box_max = _as_vec(box.min_xyz), _as_vec(box.max_xyz)
        centroid: Vec3 | None = None
        pose = poses.get(n.anchor_kf) if n.anchor_kf >= 0 else None
        if placed == "anchor" and pose is not None and _finite3(n.centroid_anchor):
            centroid = _as_vec(pose.apply(np.asarray(n.centroid_anchor, dtype=np.float64)))
        elif _finite3(n.centroid_world):
            centroid = _as_vec(n.centroid_world)
        elif box_min is not None and box_max is not None:
            centroid = _as_vec([(lo + hi) / 2 for lo, hi in zip(box_min, box_max, strict=True)])
        nodes[n.node_id] = NodeView(
            node_id=n.node_id,
            label=n.label,
            role=n.role.value,
            parent=parents.get(n.node_id, ""),
            stable=bool(n.stable),
            anchor_kf=int(n.anchor_kf),
            geom_source=n.geom_source.value,
            placed=placed,
            centroid=centroid,
            box_min=box_min,
            box_max=box_max,
        )
    return GraphView(str(log.path), int(snap.frame), int(snap.kf_id), bool(snap.final), nodes, edges)


# -- lineage -----------------------------------------------------------------------------------------
def _ancestry(log: Log) -> list[tuple[Path, str]]:
    """(resolved path, sha256 or "") of the log and its replay ancestors, nearest first."""
    out: list[tuple[Path, str]] = [(log.path.resolve(), "")]
    by_path = {lf.path.resolve(): lf for lf in log.files}
    info = log.run_info
    here = log.path.resolve()
    for _ in range(_MAX_CHAIN):
        ref = info.replay_of
        if ref is None:
            break
        p = Path(ref.path)
        p = (here.parent / p).resolve() if not p.is_absolute() else p.resolve()
        out.append((p, ref.sha256))
        lf = by_path.get(p)
        if lf is None:
            if not p.is_file():
                break
            try:
                lf = LogFile(p)
            except (FslamError, OSError):  # an unreadable ancestor ends the chain; it is not needed
                break
        info, here = lf.run_info, p
    return out


def lineage_relation(a: Log, b: Log) -> str | None:
    """Why the node ids of ``a`` and ``b`` are comparable, or None when the runs are unrelated.

    They are when both are the same file, when one descends from the other by replay (its
    ``replay_of`` chain names the other's path), or when both descend from one run (equal ancestor
    paths or content hashes).
    """
    ca, cb = _ancestry(a), _ancestry(b)
    pa, pb = ca[0][0], cb[0][0]
    if pa == pb:
        return "a and b are the same log"
    for depth, (p, _) in enumerate(cb[1:], start=1):
        if p == pa:
            return "b is a replay of a" if depth == 1 else f"b descends from a ({depth} replays)"
    for depth, (p, _) in enumerate(ca[1:], start=1):
        if p == pb:
            return "a is a replay of b" if depth == 1 else f"a descends from b ({depth} replays)"
    for p, sha in ca[1:]:
        for q, sha_b in cb[1:]:
            if p == q or (sha and sha == sha_b):
                return f"a and b are replays of {p.name}"
    return None


# -- correspondence ----------------------------------------------------------------------------------
def _distance(x: NodeView, y: NodeView) -> float | None:
    if x.centroid is None or y.centroid is None:
        return None
    return math.dist(x.centroid, y.centroid)


def match_nodes(
    a: Mapping[str, NodeView], b: Mapping[str, NodeView], mode: MatchMode, match_dist_m: float
) -> list[NodeMatch]:
    """Corresponding nodes of two snapshots, ordered by A's node id.

    Args:
        a: A's nodes by id.
        b: B's nodes by id.
        mode: :attr:`MatchMode.LINEAGE` (equal ids) or :attr:`MatchMode.GEOMETRY` (one-to-one, equal
            labels, centroids within ``match_dist_m``, minimum summed distance).
        match_dist_m: The geometric gate.
    """
    if mode is MatchMode.LINEAGE:
        return [NodeMatch(k, k, a[k].label, _distance(a[k], b[k])) for k in sorted(a) if k in b]
    if mode is not MatchMode.GEOMETRY:
        raise DiffError(f"node correspondence mode {mode.value!r} must be resolved to lineage or geometry")
    ia = sorted(k for k, n in a.items() if n.centroid is not None)
    ib = sorted(k for k, n in b.items() if n.centroid is not None)
    if not ia or not ib:
        return []
    from scipy.optimize import linear_sum_assignment

    ca = np.array([a[k].centroid for k in ia], dtype=np.float64)
    cb = np.array([b[k].centroid for k in ib], dtype=np.float64)
    dist = np.linalg.norm(ca[:, None, :] - cb[None, :, :], axis=2)
    labels_a = np.array([a[k].label for k in ia], dtype=object)
    labels_b = np.array([b[k].label for k in ib], dtype=object)
    roles_a = np.array([a[k].role for k in ia], dtype=object)
    roles_b = np.array([b[k].role for k in ib], dtype=object)
    ok = (labels_a[:, None] == labels_b[None, :]) & (dist <= match_dist_m)
    cost = np.where(ok, dist + match_dist_m * (roles_a[:, None] != roles_b[None, :]), _NO_MATCH)
    rows, cols = linear_sum_assignment(cost)
    out = [
        NodeMatch(ia[i], ib[j], a[ia[i]].label, float(dist[i, j]))
        for i, j in zip(rows.tolist(), cols.tolist(), strict=True)
        if ok[i, j]
    ]
    return sorted(out, key=lambda m: m.a)


# -- changes -----------------------------------------------------------------------------------------
def _box_shift(x: NodeView, y: NodeView) -> float | None:
    if x.box_min is None or x.box_max is None or y.box_min is None or y.box_max is None:
        return None
    return max(abs(p - q) for p, q in zip(x.box_min + x.box_max, y.box_min + y.box_max, strict=True))


def _node_changes(
    x: NodeView, y: NodeView, a_to_b: Mapping[str, str], tol_m: float
) -> tuple[list[FieldChange], float | None, float | None]:
    out: list[FieldChange] = []
    if x.label != y.label:
        out.append(FieldChange("label", x.label, y.label))
    if x.role != y.role:
        out.append(FieldChange("role", x.role, y.role))
    mapped_parent = a_to_b.get(x.parent, f"(unmatched {x.parent})") if x.parent else ""
    if mapped_parent != y.parent:
        out.append(FieldChange("parent", x.parent, y.parent))
    if x.stable != y.stable:
        out.append(FieldChange("stable", x.stable, y.stable))
    shift = _distance(x, y)
    box = _box_shift(x, y)
    geometry_changed = (
        (x.centroid is None) != (y.centroid is None)
        or (shift is not None and shift > tol_m)
        or (x.box_min is None) != (y.box_min is None)
        or (box is not None and box > tol_m)
    )
    if geometry_changed:
        out.append(FieldChange("geometry", _vec(x.centroid), _vec(y.centroid)))
    return out, shift, box


_EDGE_FIELDS = ("status", "retention", "relation_text", "collapsed_text")


def _edge_key(e: EdgeView, rename: Mapping[str, str] | None) -> tuple[str, ...] | None:
    src, dst = e.src, e.dst
    if rename is not None:
        if src not in rename or dst not in rename:
            return None
        src, dst = rename[src], rename[dst]
    if e.edge_type == EdgeType.REMOTE.value:
        return (src, dst, e.edge_type, e.relation_text)
    return (src, dst, e.edge_type)


def _resolve_mode(a: Log, b: Log, mode: MatchMode) -> tuple[MatchMode, str]:
    relation = lineage_relation(a, b)
    if mode is MatchMode.LINEAGE:
        return mode, relation or "forced (--match lineage)"
    if mode is MatchMode.GEOMETRY:
        return mode, "forced (--match geometry)"
    if relation is not None:
        return MatchMode.LINEAGE, relation
    return MatchMode.GEOMETRY, "the runs are not related by replay"


def diff_views(
    ga: GraphView, gb: GraphView, mode: MatchMode, config: GraphDiffConfig, mode_reason: str = ""
) -> GraphDiff:
    """The graph diff of two loaded snapshots under a resolved correspondence mode."""
    matches = match_nodes(ga.nodes, gb.nodes, mode, config.match_dist_m)
    a_to_b = {m.a: m.b for m in matches}
    b_matched = set(a_to_b.values())
    changed: list[NodeChange] = []
    for m in matches:
        x, y = ga.nodes[m.a], gb.nodes[m.b]
        fields, shift, box = _node_changes(x, y, a_to_b, config.tol_m)
        if fields:
            changed.append(NodeChange(m.a, m.b, x.label, x.role, tuple(fields), shift, box))
    removed = tuple(ga.nodes[k] for k in sorted(ga.nodes) if k not in a_to_b)
    added = tuple(gb.nodes[k] for k in sorted(gb.nodes) if k not in b_matched)

    edges_b: dict[tuple[str, ...], EdgeView] = {}
    for e in gb.edges:
        key = _edge_key(e, None)
        assert key is not None
        edges_b.setdefault(key, e)
    seen_b: set[tuple[str, ...]] = set()
    removed_edges: list[EdgeView] = []
    changed_edges: list[EdgeChange] = []
    n_matched = 0
    for e in ga.edges:
        key = _edge_key(e, a_to_b)
        other = None if key is None or key in seen_b else edges_b.get(key)
        if other is None or key is None:
            removed_edges.append(e)
            continue
        seen_b.add(key)
        n_matched += 1
        diffs = tuple(
            FieldChange(f, getattr(e, f), getattr(other, f))
            for f in _EDGE_FIELDS
            if getattr(e, f) != getattr(other, f)
        )
        if diffs:
            changed_edges.append(EdgeChange(e, other, diffs))
    added_edges = tuple(e for k, e in edges_b.items() if k not in seen_b)
    return GraphDiff(
        available=True,
        config=config,
        mode=mode,
        mode_reason=mode_reason,
        a=ga,
        b=gb,
        matched=tuple(matches),
        added_nodes=added,
        removed_nodes=removed,
        changed_nodes=tuple(changed),
        matched_edges=n_matched,
        added_edges=added_edges,
        removed_edges=tuple(removed_edges),
        changed_edges=tuple(changed_edges),
    )


def diff_graphs(a: Log, b: Log, config: GraphDiffConfig | None = None) -> GraphDiff:
    """Compare the final (or ``at_frame``) graphs of two runs.

    Returns a :class:`GraphDiff` with ``available = False`` and the reason when a run has no
    ``/map/graph`` snapshot.

    Raises:
        DiffError: ``config.at_frame`` precedes a run's first snapshot.
    """
    cfg = config if config is not None else GraphDiffConfig()
    ga = load_graph(a, cfg.at_frame)
    gb = load_graph(b, cfg.at_frame)
    missing = [str(x.path) for x, g in ((a, ga), (b, gb)) if g is None]
    if ga is None or gb is None:
        return GraphDiff(
            available=False,
            reason=f"no /map/graph snapshot in {' and '.join(missing)}",
            config=cfg,
        )
    mode, why = _resolve_mode(a, b, cfg.match)
    return diff_views(ga, gb, mode, cfg, why)
