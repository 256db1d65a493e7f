"""The reference's policy-gated "temporary final adjustments" (reference/mapper.md §12).

Category-specific clean-ups of the finished graph, none of them in the paper and each behind its own
``map.final.*`` flag (all off by default, as in the reference). :func:`apply` runs the enabled ones at
the end of the run after consolidation, and with ``map.final.realtime`` also after every keyframe
commit, in this order:

1. ``drop_labels``: delete the nodes whose label is in ``dropped_labels``;
2. ``drop_single_frame_cup_handle``: remove handle → cup O-U edges with at most
   ``single_frame_max_support`` support frames;
3. ``merge_drawers``: merge every drawer carrier into one (the consolidation survivor order picks
   it; its origin becomes ``temp_merged_drawer``);
4. ``one_handle_per_carrier``: keep the strongest handle / knob C-U edge of each door / drawer;
5. ``one_cap_per_bottle``: keep the strongest cap edge of each bottle and delete the other caps;
6. ``drop_unsupported_edges``: remove local edges whose parent has no support frame in the child's
   local posterior (edges into cabinet aggregates, which no posterior backs, are kept);
7. ``one_child_per_label``: keep the strongest child edge per (parent, child label) and delete the
   children that are left without any edge;
8. ``push_caps`` (display): show each cap at least ``cap_min_display_m`` from its bottle;
9. ``one_parent_per_child``: the invariant; fslam's edge store keeps one local edge per child by
   construction, so it never finds anything to change;
10. ``display_pointcloud_centroids`` (display): show nodes at the centroid of their geometry points.

"Strongest" is :meth:`PersistentEdge.strength` (committed first, then recent support, support,
margin, latest margin, evidence), ties to the smaller child id. Graph changes go through the edge store
and :func:`~fslam.map.consolidation.delete_node` / :func:`~fslam.map.consolidation.merge_nodes`, each with
an event whose reason starts with ``final <flag>``. The two display clean-ups change no node or edge:
they set display positions (``MapState.final_display``, in the geometry keyframe's frame, so they follow
the poses) that :func:`display_snapshot` writes into a snapshot's ``centroid_world`` and
``centroid_anchor``; boxes, and so evaluation, are untouched. The display positions are computed after
every structural clean-up (items 10 then 8), which gives what the listed order gives, because items 8
and 10 change nothing that 9 reads.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from fslam.map import cabinet
from fslam.map.consolidation import delete_node, merge_nodes, survivor_order
from fslam.map.graph import PersistentEdge
from fslam.map.nodes import NodeTrack, transform
from fslam.map.remote import norm_text
from fslam.map.state import FrameRecords, MapState
from fslam.msgs import (
    EdgeEvent,
    EdgeEventKind,
    EdgeStatus,
    EdgeType,
    GraphSnapshot,
    NodeEvent,
    NodeEventKind,
    Role,
)

__all__ = ["MERGED_DRAWER_ORIGIN", "apply", "display_snapshot", "enabled"]

#: Origin of the drawer node that ``merge_drawers`` keeps (the reference's ``temp_merged_drawer``).
MERGED_DRAWER_ORIGIN = "temp_merged_drawer"

_FLAGS = (
    "drop_labels",
    "drop_single_frame_cup_handle",
    "merge_drawers",
    "one_handle_per_carrier",
    "one_cap_per_bottle",
    "drop_unsupported_edges",
    "one_child_per_label",
    "push_caps",
    "one_parent_per_child",
    "display_pointcloud_centroids",
)

#: A display position: (keyframe whose camera frame holds the point, or -1 for world; the point).
_Display = tuple[int, np.ndarray]


def enabled(state: MapState) -> bool:
    """Some final adjustment is switched on."""
    f = state.cfg.final
    return any(getattr(f, name) for name in _FLAGS)


def _labels(labels: tuple[str, ...]) -> frozenset[str]:
    return frozenset(norm_text(x) for x in labels)


def _has(node: NodeTrack | None, labels: frozenset[str]) -> bool:
    return node is not None and norm_text(node.label) in labels


def _removed(e: PersistentEdge, reason: str) -> EdgeEvent:
    return EdgeEvent(
        edge_id=e.edge_id,
        src=e.src,
        dst=e.dst,
        edge_type=e.edge_type,
        kind=EdgeEventKind.REMOVE,
        status=EdgeStatus.REMOVED,
        retention=e.retention,
        reason=reason,
        support=float(e.evidence_score),
        margin=float(e.margin),
        relation_text=e.relation_text,
    )


def _remove_edge(state: MapState, e: PersistentEdge, reason: str, rec: FrameRecords) -> None:
    if state.edges.local.get(e.src) is e:
        del state.edges.local[e.src]
        rec.edge_events.append(_removed(e, reason))


def _best(edges: list[PersistentEdge]) -> PersistentEdge:
    """The strongest edge, ties to the smaller child id."""
    return max(sorted(edges, key=lambda e: e.src), key=lambda e: e.strength())


# ---- the structural clean-ups ------------------------------------------------------------------------


def _drop_labels(state: MapState, frame: int, rec: FrameRecords) -> None:
    labels = _labels(state.cfg.final.dropped_labels)
    for node in state.sorted_nodes():
        if _has(node, labels):
            delete_node(state, node.node_id, frame, f"final drop_labels: {node.label}", rec)


def _drop_single_frame_cup_handle(state: MapState, rec: FrameRecords) -> None:
    f = state.cfg.final
    cups, handles = _labels(f.cup_labels), _labels(f.handle_labels)
    for child in sorted(state.edges.local):
        e = state.edges.local[child]
        if (
            e.edge_type is EdgeType.OU
            and _has(state.nodes.get(e.src), handles)
            and _has(state.nodes.get(e.dst), cups)
            and e.support_count <= f.single_frame_max_support
        ):
            reason = f"final drop_single_frame_cup_handle: support {e.support_count} ≤ {f.single_frame_max_support}"
            _remove_edge(state, e, reason, rec)


def _merge_drawers(state: MapState, frame: int, rec: FrameRecords) -> None:
    drawers_l = _labels(state.cfg.final.drawer_labels)
    drawers = [
        n
        for n in state.sorted_nodes()
        if n.role is Role.C and n.origin != cabinet.AGGREGATE_ORIGIN and _has(n, drawers_l)
    ]
    if len(drawers) < 2:
        return
    best = drawers[0]
    for n in drawers[1:]:
        best = survivor_order(state, best, n)[0]
    for n in drawers:
        if n is not best:
            merge_nodes(
                state, best.node_id, n.node_id, frame, f"final merge_drawers: into {best.node_id}", rec
            )
    best.origin = MERGED_DRAWER_ORIGIN


def _one_handle_per_carrier(state: MapState, rec: FrameRecords) -> None:
    f = state.cfg.final
    carriers, knobs = _labels(f.carrier_labels), _labels(f.knob_labels)
    for node in state.sorted_nodes():
        if node.role is not Role.C or not _has(node, carriers):
            continue
        kids = [
            e
            for e in state.edges.children_of(node.node_id)
            if e.edge_type is EdgeType.CU and _has(state.nodes.get(e.src), knobs)
        ]
        if len(kids) < 2:
            continue
        best = _best(kids)
        for e in kids:
            if e is not best:
                _remove_edge(state, e, f"final one_handle_per_carrier: {node.node_id} keeps {best.src}", rec)


def _one_cap_per_bottle(state: MapState, frame: int, rec: FrameRecords) -> None:
    f = state.cfg.final
    bottles, caps = _labels(f.bottle_labels), _labels(f.cap_labels)
    for node in state.sorted_nodes():
        if node.node_id not in state.nodes or not _has(node, bottles):
            continue
        kids = [e for e in state.edges.children_of(node.node_id) if _has(state.nodes.get(e.src), caps)]
        if len(kids) < 2:
            continue
        best = _best(kids)
        for e in kids:
            if e is not best:
                reason = f"final one_cap_per_bottle: {node.node_id} keeps {best.src}"
                delete_node(state, e.src, frame, reason, rec)


def _drop_unsupported_edges(state: MapState, rec: FrameRecords) -> None:
    for child in sorted(state.edges.local):
        e = state.edges.local[child]
        parent = state.nodes.get(e.dst)
        if parent is not None and parent.origin == cabinet.AGGREGATE_ORIGIN:
            continue
        post = state.local_posteriors.get(e.src)
        if post is None or post.core.support(e.dst) == 0:
            _remove_edge(state, e, f"final drop_unsupported_edges: no 2D posterior support for {e.dst}", rec)


def _one_child_per_label(state: MapState, frame: int, rec: FrameRecords) -> None:
    for node in state.sorted_nodes():
        if node.node_id not in state.nodes:
            continue
        groups: dict[str, list[PersistentEdge]] = {}
        for e in state.edges.children_of(node.node_id):
            child = state.nodes.get(e.src)
            if child is not None:
                groups.setdefault(norm_text(child.label), []).append(e)
        for label in sorted(groups):
            kids = groups[label]
            if len(kids) < 2:
                continue
            best = _best(kids)
            for e in kids:
                if e is best:
                    continue
                why = f"final one_child_per_label: {node.node_id} keeps {best.src} ({label})"
                _remove_edge(state, e, why, rec)
                if e.src in state.nodes and not state.edges.touching(e.src):
                    delete_node(state, e.src, frame, f"{why}; orphan", rec)


def _one_parent_per_child(state: MapState, rec: FrameRecords) -> None:
    by_child: dict[str, list[PersistentEdge]] = {}
    for key in sorted(state.edges.local):
        e = state.edges.local[key]
        by_child.setdefault(e.src, []).append(e)
    for child in sorted(by_child):
        edges = by_child[child]
        if len(edges) < 2:
            continue
        best = _best(edges)
        for e in edges:
            if e is not best:
                for key, stored in list(state.edges.local.items()):
                    if stored is e:
                        del state.edges.local[key]
                        rec.edge_events.append(
                            _removed(e, f"final one_parent_per_child: {child} keeps {best.dst}")
                        )


# ---- display positions -------------------------------------------------------------------------------


def _world(state: MapState, d: _Display) -> np.ndarray | None:
    kf, p = d
    if kf < 0:
        return p
    if kf not in state.poses:
        return None
    return transform(state.poses.T_world_kf(kf), p.reshape(1, 3))[0]


def _in_frame(state: MapState, kf: int, world: np.ndarray) -> _Display:
    if kf < 0 or kf not in state.poses:
        return (-1, world)
    return (kf, transform(np.linalg.inv(state.poses.T_world_kf(kf)), world.reshape(1, 3))[0])


def _readout(state: MapState, node: NodeTrack) -> tuple[_Display | None, int]:
    """The node's shown position as the snapshot computes it, and its geometry keyframe (-1: world)."""
    src = state.geom_source(node)
    g = node.local_geom(src)
    if g is not None:
        return (g.kf_id, np.asarray(g.centroid, dtype=np.float64).copy()), g.kf_id
    c = node.predict_centroid_world(state.poses, src)
    return ((-1, np.asarray(c, dtype=np.float64)) if c is not None else None), -1


def _displays(state: MapState) -> tuple[dict[str, _Display], dict[str, str]]:
    """The display positions of the two display clean-ups, and why each was set."""
    f = state.cfg.final
    out: dict[str, _Display] = {}
    why: dict[str, str] = {}
    if f.display_pointcloud_centroids:
        for node in state.sorted_nodes():
            g = node.local_geom(state.geom_source(node))
            if g is None or not len(g.points):
                continue
            pts = np.asarray(g.points, dtype=np.float64)
            mean = pts.mean(axis=0)
            if np.array_equal(mean, np.asarray(g.centroid, dtype=np.float64)):
                continue  # a fused centroid is already the centroid of its points
            out[node.node_id] = (g.kf_id, mean)
            why[node.node_id] = f"final display_pointcloud_centroids: centroid of {len(pts)} points"
    if f.push_caps:
        bottles, caps = _labels(f.bottle_labels), _labels(f.cap_labels)
        for node in state.sorted_nodes():
            e = state.edges.local.get(node.node_id)
            if not _has(node, caps) or e is None or not _has(state.nodes.get(e.dst), bottles):
                continue
            bottle = state.nodes[e.dst]
            cap_d, kf = out.get(node.node_id), -1
            if cap_d is None:
                cap_d, kf = _readout(state, node)
            else:
                kf = cap_d[0]
            bot_d = out.get(bottle.node_id) or _readout(state, bottle)[0]
            cap_w = _world(state, cap_d) if cap_d is not None else None
            bot_w = _world(state, bot_d) if bot_d is not None else None
            if cap_w is None or bot_w is None:
                continue
            d = cap_w - bot_w
            dist = float(np.linalg.norm(d))
            if dist >= f.cap_min_display_m:
                continue
            direction = d / dist if dist > 1e-12 else np.array([0.0, 0.0, 1.0])
            out[node.node_id] = _in_frame(state, kf, bot_w + direction * f.cap_min_display_m)
            why[node.node_id] = (
                f"final push_caps: {dist:.3f} m from bottle {bottle.node_id}, shown at {f.cap_min_display_m:g} m"
            )
    return out, why


def _set_displays(state: MapState, rec: FrameRecords) -> None:
    new, why = _displays(state)
    old = state.final_display if isinstance(state.final_display, dict) else {}
    for nid in sorted(new):
        prev = old.get(nid)
        if prev is not None and prev[0] == new[nid][0] and np.array_equal(prev[1], new[nid][1]):
            continue
        node = state.nodes[nid]
        shown = _readout(state, node)[0]
        w_new, w_old = _world(state, new[nid]), _world(state, shown) if shown is not None else None
        moved = float(np.linalg.norm(w_new - w_old)) if w_new is not None and w_old is not None else math.nan
        rec.node_events.append(
            NodeEvent(
                nid,
                NodeEventKind.DISPLAY,
                f"{why[nid]}; moved {moved:.4f} m",
                -1,
                new[nid][0],
                "",
                node.label,
                node.role,
            )
        )
    state.final_display = new or None


def _t3(v: np.ndarray | None) -> tuple[float, float, float]:
    if v is None:
        return (math.nan, math.nan, math.nan)
    return (float(v[0]), float(v[1]), float(v[2]))


def display_snapshot(state: MapState, snap: GraphSnapshot) -> GraphSnapshot:
    """The snapshot with the display positions of the final adjustments (unchanged when there are none).

    Only ``centroid_world`` (under the current poses) and ``centroid_anchor`` (the same point in the
    node's anchor keyframe) of the nodes with a display position change.
    """
    disp = state.final_display
    if not isinstance(disp, dict) or not disp:
        return snap
    nodes = []
    for n in snap.nodes:
        d = disp.get(n.node_id)
        w = _world(state, d) if d is not None else None
        if w is None:
            nodes.append(n)
            continue
        anchor = n.centroid_anchor
        if n.anchor_kf >= 0 and n.anchor_kf in state.poses:
            anchor = _t3(_in_frame(state, n.anchor_kf, w)[1])
        nodes.append(replace(n, centroid_world=_t3(w), centroid_anchor=anchor))
    return replace(snap, nodes=tuple(nodes))


# ---- the entry point ---------------------------------------------------------------------------------


def apply(state: MapState, frame: int, rec: FrameRecords) -> None:
    """Run the enabled final adjustments (module docstring order); nothing when none is enabled."""
    f = state.cfg.final
    if not enabled(state):
        return
    if f.drop_labels:
        _drop_labels(state, frame, rec)
    if f.drop_single_frame_cup_handle:
        _drop_single_frame_cup_handle(state, rec)
    if f.merge_drawers:
        _merge_drawers(state, frame, rec)
    if f.one_handle_per_carrier:
        _one_handle_per_carrier(state, rec)
    if f.one_cap_per_bottle:
        _one_cap_per_bottle(state, frame, rec)
    if f.drop_unsupported_edges:
        _drop_unsupported_edges(state, rec)
    if f.one_child_per_label:
        _one_child_per_label(state, frame, rec)
    if f.one_parent_per_child:
        _one_parent_per_child(state, rec)
    if f.push_caps or f.display_pointcloud_centroids:
        _set_displays(state, rec)
    if state.cfg.cabinet.enabled:
        cabinet.follow_merges(state, rec)
