"""Readout of the persistent graph: snapshots, the O-U collapse for evaluation, keyframe signatures.

Snapshots keep the internal O-C-U hierarchy (each C-U edge carries the text of the U → O relation it
collapses to, :meth:`fslam.graph.model.FunctionalGraph.collapse_ocu`) and every node's geometry in its
anchor keyframe, plus the world geometry under the poses of the snapshot's frame; evaluation and export
rebuild world geometry from the latest optimised anchor poses (``fslam.eval.log_eval``). The signature of a keyframe is the
functional place signature and its graphlets (mapper.md §13.1–13.2), consumed by the loop stage.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

import numpy as np

from fslam.map.graph import PersistentEdge
from fslam.map.nodes import AnchorGeom, NodeTrack
from fslam.map.state import MapState
from fslam.msgs import (
    EdgeType,
    GeomSource,
    GraphSnapshot,
    KeyframeSignature,
    Role,
    SignatureEdge,
    SnapshotEdge,
    SnapshotNode,
)

__all__ = ["graphlets", "keyframe_signature", "snapshot"]

_NAN3 = (math.nan, math.nan, math.nan)


def _t3(v: np.ndarray | None) -> tuple[float, float, float]:
    if v is None:
        return _NAN3
    return (float(v[0]), float(v[1]), float(v[2]))


#: Corner selectors of :func:`fslam.map.nodes.box_corners` (0 = minimum, 1 = maximum), built once.
_CORNER_IDX = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)]) == 0


def _world_readout(
    state: MapState, node: NodeTrack, source: GeomSource
) -> tuple[np.ndarray | None, tuple[np.ndarray, np.ndarray] | None]:
    """``(predict_centroid_world, world_box)`` of a node: the same operations as those methods."""
    g = node.local_geom(source)
    if g is not None:
        T = state.poses.T_world_kf(g.kf_id)
        R, t = T[:3, :3].T, T[:3, 3]
        lo = np.asarray(g.box_min, dtype=np.float64)
        hi = np.asarray(g.box_max, dtype=np.float64)
        corners = np.where(_CORNER_IDX, lo, hi).reshape(-1, 3) @ R + t
        centroid = (np.asarray(g.centroid, dtype=np.float64).reshape(-1, 3) @ R + t)[0]
        return centroid, (corners.min(axis=0), corners.max(axis=0))
    c = node.centroid_world_est
    centroid = np.asarray(c, dtype=np.float64) if c is not None else None
    if node.box_min_world_est is not None and node.box_max_world_est is not None:
        return centroid, (node.box_min_world_est, node.box_max_world_est)
    if c is not None:
        return centroid, (c, c)
    return centroid, None


def _value(v: np.ndarray | None) -> tuple[str, tuple[int, ...], bytes] | None:
    """An array by its exact value (dtype, shape, bytes), for the snapshot cache's input key."""
    if v is None:
        return None
    a = np.asarray(v)
    return (a.dtype.str, a.shape, a.tobytes())


def _input_key(
    state: MapState, node: NodeTrack, source: GeomSource, g: AnchorGeom | None
) -> tuple[object, ...]:
    """Everything :func:`_snapshot_node` reads of a node, by value: equal keys give equal messages."""
    lg = node.local_geom(source)
    if lg is not None:
        T = state.poses.T_world_kf(lg.kf_id)
        world: tuple[object, ...] = (
            0,
            _value(lg.centroid),
            _value(lg.box_min),
            _value(lg.box_max),
            _value(T),
        )
    else:
        world = (
            1,
            _value(node.centroid_world_est),
            _value(node.box_min_world_est),
            _value(node.box_max_world_est),
        )
    anchor = None if g is None else (g.kf_id, _value(g.centroid), _value(g.box_min), _value(g.box_max))
    return (
        node.node_id,
        node.label,
        node.role,
        source,
        node.obs_count,
        node.stable,
        node.first_seen_frame,
        node.last_seen_frame,
        anchor,
        world,
    )


def _snapshot_node(state: MapState, node: NodeTrack, cache: _SnapshotCache | None = None) -> SnapshotNode:
    source = state.geom_source(node)
    anchored = node.stable and node.anchor is not None and node.anchor.kf_id in state.poses
    g = node.anchor if anchored else None
    hit = cache.nodes.get(node.node_id) if cache is not None else None
    inputs = _input_key(state, node, source, g) if cache is not None else None
    if cache is not None and hit is not None and hit[0] == inputs:
        # the same inputs: the world readout and every field would come out the same
        cache.next_nodes[node.node_id] = hit
        return hit[2]
    centroid, box = _world_readout(state, node, source)
    args = (
        node.node_id,
        node.label,
        node.role,
        g.kf_id if g is not None else -1,
        source,
        _t3(g.centroid if g is not None else None),
        _t3(g.box_min if g is not None else None),
        _t3(g.box_max if g is not None else None),
        _t3(centroid),
        _t3(box[0] if box is not None else None),
        _t3(box[1] if box is not None else None),
        node.obs_count,
        node.stable,
        node.first_seen_frame,
        node.last_seen_frame,
    )
    if cache is None:
        return SnapshotNode(*args)
    # the floats by their bytes: a reused message must not turn -0.0 into 0.0 or change a NaN
    key = (
        args[:5],
        args[11:],
        struct.pack("18d", *args[5], *args[6], *args[7], *args[8], *args[9], *args[10]),
    )
    msg = hit[2] if hit is not None and hit[1] == key else SnapshotNode(*args)
    cache.next_nodes[node.node_id] = (inputs, key, msg)
    return msg


@dataclass
class _SnapshotCache:
    """The previous snapshot's node and edge messages, reused where their content is unchanged.

    Messages are immutable, so a snapshot may share them with the last one; building one is the
    larger part of a snapshot's cost. A node's entry is (its inputs by value, the message's fields,
    the message): equal inputs skip the world readout, equal fields the message. Kept in
    ``state.snapshot_cache``.
    """

    nodes: dict[str, tuple[object, object, SnapshotNode]] = field(default_factory=dict)
    edges: dict[tuple[str, str], tuple[PersistentEdge, str, SnapshotEdge]] = field(default_factory=dict)
    next_nodes: dict[str, tuple[object, object, SnapshotNode]] = field(default_factory=dict)
    next_edges: dict[tuple[str, str], tuple[PersistentEdge, str, SnapshotEdge]] = field(default_factory=dict)

    def advance(self) -> None:
        self.nodes, self.next_nodes = self.next_nodes, {}
        self.edges, self.next_edges = self.next_edges, {}


def _snapshot_edge(
    state: MapState,
    e: PersistentEdge,
    cache: _SnapshotCache,
    slot: tuple[str, str],
    texts: dict[tuple[str, str, str], str],
) -> SnapshotEdge:
    collapsed = _collapsed_text(state, e, texts)
    hit = cache.edges.get(slot)
    if hit is not None and hit[0] is e and hit[1] == collapsed:
        msg = hit[2]
    else:
        msg = SnapshotEdge(
            e.edge_id,
            e.src,
            e.dst,
            e.edge_type,
            e.status,
            e.retention,
            float(e.evidence_score),
            float(e.margin),
            e.relation_text,
            e.committed_kf,
            e.first_seen_frame,
            e.last_seen_frame,
            collapsed,
        )
    cache.next_edges[slot] = (e, collapsed, msg)
    return msg


def _collapsed_text(
    state: MapState, e: PersistentEdge, texts: dict[tuple[str, str, str], str] | None = None
) -> str:
    if e.edge_type is not EdgeType.CU:
        return ""
    oc = state.edges.local.get(e.dst)
    if oc is None or oc.edge_type is not EdgeType.OC:
        return ""
    unit, obj = state.nodes.get(e.src), state.nodes.get(oc.dst)
    if unit is None or obj is None:
        return ""
    key = (EdgeType.OU.value, unit.label, obj.label)
    if texts is None:
        return state.relation_text(*key) or e.relation_text
    text = texts.get(key)
    if text is None:
        text = texts[key] = state.relation_text(*key)
    return text or e.relation_text


def snapshot(state: MapState, frame: int, stamp_ns: int, kf_id: int, *, final: bool) -> GraphSnapshot:
    """The whole graph now: every node (unpromoted ones included, as the reference exports them) and edge."""
    cache = state.snapshot_cache
    if not isinstance(cache, _SnapshotCache):
        cache = state.snapshot_cache = _SnapshotCache()
    nodes = tuple(_snapshot_node(state, n, cache) for n in state.sorted_nodes())
    store = state.edges
    texts: dict[tuple[str, str, str], str] = {}  # the relation texts cannot change during a snapshot
    edges = tuple(
        [_snapshot_edge(state, store.local[k], cache, ("local", k), texts) for k in sorted(store.local)]
        + [_snapshot_edge(state, store.remote[k], cache, ("remote", k), texts) for k in sorted(store.remote)]
    )
    cache.advance()
    return GraphSnapshot(frame, stamp_ns, kf_id, final, nodes, edges)


def graphlets(
    ids: list[str], centroids: np.ndarray, eligible: list[int], max_graphlets: int
) -> tuple[np.ndarray, np.ndarray]:
    """Each eligible node with its 2 nearest eligible neighbours (ties by id), de-duplicated (§13.2).

    Returns:
        ``(triples, shapes)``: G×3 int32 indices into ``ids`` and G×3 float64 sorted side lengths
        divided by the perimeter.
    """
    triples: list[tuple[int, int, int]] = []
    shapes: list[tuple[float, float, float]] = []
    if len(eligible) < 3 or max_graphlets <= 0:
        return np.zeros((0, 3), np.int32), np.zeros((0, 3), np.float64)
    order = sorted(eligible, key=lambda i: ids[i])
    seen: set[frozenset[int]] = set()
    P = centroids[order]
    for a_pos, a in enumerate(order):
        d = np.linalg.norm(P - P[a_pos], axis=1)
        cand = sorted((float(d[j]), ids[order[j]], order[j]) for j in range(len(order)) if j != a_pos)
        tri = frozenset((a, cand[0][2], cand[1][2]))
        if tri in seen:
            continue
        seen.add(tri)
        i, j, k = sorted(tri, key=lambda x: ids[x])
        sides = sorted(
            (
                float(np.linalg.norm(centroids[i] - centroids[j])),
                float(np.linalg.norm(centroids[j] - centroids[k])),
                float(np.linalg.norm(centroids[i] - centroids[k])),
            )
        )
        per = sum(sides) + 1e-9
        triples.append((i, j, k))
        shapes.append((sides[0] / per, sides[1] / per, sides[2] / per))
        if len(triples) >= max_graphlets:
            break
    return np.array(triples, np.int32).reshape(-1, 3), np.array(shapes, np.float64).reshape(-1, 3)


def keyframe_signature(
    state: MapState, frame: int, stamp_ns: int, kf_id: int, visible: list[str]
) -> KeyframeSignature:
    """The functional place signature of a keyframe from the nodes matched in its frame (§13.1–13.2).

    As the reference: every matched node is visible (no stability filter), centroids are the tracking-time
    world EMAs, functional edges are child → parent from the hierarchy among visible nodes, and U nodes
    are graphlet-eligible only when they are connected.
    """
    vis = sorted({v for v in visible if v in state.nodes})
    nodes = [state.nodes[v] for v in vis]
    index = {v: i for i, v in enumerate(vis)}
    cent = np.array(
        [n.centroid_world_est if n.centroid_world_est is not None else _NAN3 for n in nodes], np.float64
    ).reshape(-1, 3)
    h = state.edges.hierarchy()
    full = [c for c in h.chains_uco if all(x in index for x in c)]
    edges: list[SignatureEdge] = []
    seen: set[tuple[int, int]] = set()

    def add(child: str, parent: str, kind: EdgeType) -> None:
        key = (index[child], index[parent])
        if key not in seen:
            seen.add(key)
            edges.append(SignatureEdge(key[0], key[1], kind))

    chains = full or [c for c in h.chains_uco if sum(x in index for x in c) >= 2]
    connected_u: set[str] = set()
    for u, c, o in chains:
        if u in index and c in index:
            add(u, c, EdgeType.CU)
            connected_u.add(u)
        if c in index and o in index:
            add(c, o, EdgeType.OC)
    for u, o in h.direct_uo:
        if u in index and o in index:
            add(u, o, EdgeType.OU)
            connected_u.add(u)
    eligible = [
        i
        for i, n in enumerate(nodes)
        if np.all(np.isfinite(cent[i])) and (n.role is not Role.U or n.node_id in connected_u)
    ]
    tri, shapes = graphlets(vis, cent, eligible, state.cfg.graphlet_max)
    return KeyframeSignature(
        frame,
        stamp_ns,
        kf_id,
        tuple(vis),
        tuple(n.label for n in nodes),
        tuple(n.role for n in nodes),
        cent,
        tuple(edges),
        tri,
        shapes,
    )
