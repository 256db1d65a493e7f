"""Cabinet aggregation (reference/mapper.md §11): door and drawer carriers grouped into cabinet nodes.

Not in the paper (mapper.md §16.16); off by default as the reference's policy (``map.cabinet.enabled``),
although the reference's ``main.py`` turns it on. Per frame whose LLM result names a cabinet,
:func:`update_groups` takes the door and drawer carriers that no other object claims (the *members*),
seeds them with the frame's cabinet detections, links adjacent fronts on their world boxes and grows
or merges the persistent groups. Per keyframe, :func:`commit_keyframe` computes the plane normals of
the carriers seen in it, regroups, re-validates the doors' plane support, and turns each group with a
committed seeded member into an aggregate cabinet node (origin ``aggregate``) whose members get a
committed O-C edge "part of" it; aggregates without such a member are deleted. Every decision is a
:class:`~fslam.msgs.NodeEvent` or :class:`~fslam.msgs.EdgeEvent` of the frame.

Aggregate node ids are ``O-agg-<frame:06d>-<n:02d>``: the frame in which the group formed and its
index among the groups formed in that frame. Observed nodes are ``<role>-<frame:06d>-<det:02d>``, so
the two never collide. An aggregate's geometry is world-frame (the mean of its committed members'
world centroids and the union of their world boxes under the current poses), refreshed at every
keyframe and at the end of the run; it is never observed, so association never matches it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol, cast

import numpy as np

from fslam.map.config import CabinetConfig
from fslam.map.consolidation import delete_node
from fslam.map.graph import PersistentEdge
from fslam.map.nodes import FrameObs, NodeTrack
from fslam.map.remote import norm_text, note_node
from fslam.map.state import FrameInput, FrameRecords, MapState
from fslam.msgs import (
    EdgeEvent,
    EdgeEventKind,
    EdgeRetention,
    EdgeStatus,
    EdgeType,
    NodeEvent,
    NodeEventKind,
    NodeObservation,
    RelationEvidence,
    Role,
)

__all__ = [
    "AGGREGATE_ORIGIN",
    "CabinetGroup",
    "CabinetState",
    "adjacency",
    "claim_conflict",
    "commit_keyframe",
    "flush",
    "follow_merges",
    "plane_normal",
    "triggered",
    "update_groups",
]

#: Origin of the aggregate cabinet nodes (consolidation and the label purge leave them alone).
AGGREGATE_ORIGIN = "aggregate"

#: Window of the posterior switch test (the posterior's own stability window).
_SWITCH_WINDOW = 4


@dataclass
class CabinetGroup:
    """A persistent cabinet group; ``group_id`` is also the id of its aggregate node.

    Attributes:
        group_id: ``O-agg-<frame:06d>-<n:02d>``.
        first_frame: Frame in which the group formed.
        members: Member carrier node ids.
        seeded: Members seen inside a cabinet detection at least once.
        committed: Members whose "part of" edge the last keyframe committed.
    """

    group_id: str
    first_frame: int
    members: set[str] = field(default_factory=set)
    seeded: set[str] = field(default_factory=set)
    committed: set[str] = field(default_factory=set)


@dataclass
class CabinetState:
    """The aggregator's state (``MapState.cabinet``).

    Attributes:
        groups: Groups by id.
        normals: Per carrier, its last PCA plane normal: (keyframe, unit normal in that keyframe's
            camera frame, quality 1 − λ0/λ1).
        formed: Per frame, how many groups formed in it (the ``n`` of the next id).
    """

    groups: dict[str, CabinetGroup] = field(default_factory=dict)
    normals: dict[str, tuple[int, np.ndarray, float]] = field(default_factory=dict)
    formed: dict[int, int] = field(default_factory=dict)

    def group_of(self, node_id: str) -> CabinetGroup | None:
        """The group a carrier belongs to (None when none)."""
        for gid in sorted(self.groups):
            if node_id in self.groups[gid].members:
                return self.groups[gid]
        return None


class _Evidence(Protocol):
    """A pair's current 2D evidence (:class:`fslam.map.local_edges.PairEvidence`)."""

    frame: int
    selected: bool
    mask: float
    contain: float


def _cabinet_state(state: MapState) -> CabinetState:
    cs = state.cabinet
    if not isinstance(cs, CabinetState):
        cs = state.cabinet = CabinetState()
    return cs


def _is_cabinet(cfg: CabinetConfig, label: str) -> bool:
    return norm_text(label) in {norm_text(x) for x in cfg.labels}


def _is_member_label(cfg: CabinetConfig, label: str) -> bool:
    return norm_text(label) in {norm_text(x) for x in cfg.member_labels}


def _is_door(cfg: CabinetConfig, label: str) -> bool:
    return norm_text(label) in {norm_text(x) for x in cfg.door_labels}


def _is_aggregate(node: NodeTrack | None) -> bool:
    return node is not None and node.origin == AGGREGATE_ORIGIN


def triggered(cfg: CabinetConfig, frame_result: dict[str, Any]) -> bool:
    """The frame's ``known_tags`` or ``present`` objects name a cabinet label."""
    for tag in frame_result.get("known_tags", ()) or ():
        if _is_cabinet(cfg, str(tag)):
            return True
    for entry in frame_result.get("present", ()) or ():
        if isinstance(entry, dict) and _is_cabinet(cfg, str(entry.get("object", ""))):
            return True
    return False


# ---- events ------------------------------------------------------------------------------------------


def _node_event(
    state: MapState,
    node_id: str,
    kind: NodeEventKind,
    reason: str,
    *,
    other: str = "",
    det_id: int = -1,
    kf_id: int = -1,
) -> NodeEvent:
    node = state.nodes.get(node_id)
    if node is not None:
        label, role = node.label, node.role
    elif node_id in _cabinet_state(state).groups:
        label, role = state.cfg.cabinet.label, Role.O
    else:
        label, role = "", Role.C
    return NodeEvent(node_id, kind, reason, det_id, kf_id, other, label, role)


def _edge_event(
    e: PersistentEdge, kind: EdgeEventKind, reason: str, status: EdgeStatus | None = None
) -> EdgeEvent:
    return EdgeEvent(
        edge_id=e.edge_id,
        src=e.src,
        dst=e.dst,
        edge_type=e.edge_type,
        kind=kind,
        status=status or e.status,
        retention=e.retention,
        reason=reason,
        support=float(e.evidence_score),
        margin=float(e.margin),
        relation_text=e.relation_text,
    )


# ---- geometry ----------------------------------------------------------------------------------------


def plane_normal(points: np.ndarray, min_points: int = 3) -> tuple[np.ndarray, float] | None:
    """The PCA plane normal of a point set and its quality 1 − λ0/λ1 (λ0 ≤ λ1 ≤ λ2), or None.

    The normal is the eigenvector of the smallest covariance eigenvalue, signed so that its largest
    component is positive (determinism). Quality 0 when λ1 is 0 (collinear points).
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) < max(3, min_points):
        return None
    q = p - p.mean(axis=0)
    w, v = np.linalg.eigh(q.T @ q / len(q))
    n = v[:, 0]
    n = n / float(np.linalg.norm(n))
    if n[int(np.argmax(np.abs(n)))] < 0:
        n = -n
    quality = 1.0 - float(w[0]) / float(w[1]) if w[1] > 0 else 0.0
    return n, quality


def _world_normal(state: MapState, cs: CabinetState, node_id: str) -> np.ndarray | None:
    """A carrier's plane normal in the world under the current poses (None: missing or too weak)."""
    entry = cs.normals.get(node_id)
    if entry is None or entry[2] < state.cfg.cabinet.normal_min_quality or entry[0] not in state.poses:
        return None
    n = state.poses.T_world_kf(entry[0])[:3, :3] @ entry[1]
    norm = float(np.linalg.norm(n))
    return n / norm if norm > 0 else None


def _readout(
    state: MapState, node: NodeTrack
) -> tuple[np.ndarray | None, tuple[np.ndarray, np.ndarray] | None]:
    src = state.geom_source(node)
    return node.predict_centroid_world(state.poses, src), node.world_box(state.poses, src)


def _plane_gate(
    cfg: CabinetConfig, c_a: np.ndarray, c_b: np.ndarray, n_a: np.ndarray | None, n_b: np.ndarray | None
) -> tuple[bool, str]:
    """Normals within the angle and centroids within the offset along their mean (missing: pending pass)."""
    if n_a is None or n_b is None:
        return True, "normal pending"
    dot = float(n_a @ n_b)
    angle = math.degrees(math.acos(min(1.0, abs(dot))))
    if angle > cfg.normal_max_angle_deg:
        return False, f"normal angle {angle:.1f}° > {cfg.normal_max_angle_deg:g}°"
    mean = n_a + (n_b if dot >= 0 else -n_b)
    mean = mean / float(np.linalg.norm(mean))
    offset = abs(float((np.asarray(c_a) - np.asarray(c_b)) @ mean))
    if offset > cfg.plane_max_offset_m:
        return False, f"plane offset {offset:.3f} m > {cfg.plane_max_offset_m:g} m"
    return True, f"normal angle {angle:.1f}° offset {offset:.3f} m"


def adjacency(
    cfg: CabinetConfig,
    box_a: tuple[np.ndarray, np.ndarray],
    box_b: tuple[np.ndarray, np.ndarray],
    c_a: np.ndarray,
    c_b: np.ndarray,
    n_a: np.ndarray | None = None,
    n_b: np.ndarray | None = None,
) -> tuple[bool, str]:
    """The front-adjacency test of two world boxes (``_front_adjacency_3d``, mapper.md §11).

    Depth axis d (``depth_axis``, the reference's world z) and planar axes i < j: depth overlap ≥
    min(``depth_overlap_m``, ``depth_overlap_frac`` × the smaller depth extent) and depth gap ≤
    ``depth_gap_m``; then (j overlap ≥ min(``planar_overlap_m``, ``planar_overlap_frac`` × the smaller j
    extent) and i gap ≤ ``planar_gap_m``) or the same with i and j swapped; then the plane gate. An
    overlap is min(max) − max(min) per axis (negative: apart), a gap max(0, −overlap).

    Returns:
        ``(adjacent, why)`` with the numbers of the deciding test.
    """
    lo_a, hi_a = np.asarray(box_a[0], dtype=np.float64), np.asarray(box_a[1], dtype=np.float64)
    lo_b, hi_b = np.asarray(box_b[0], dtype=np.float64), np.asarray(box_b[1], dtype=np.float64)
    ext = np.minimum(hi_a - lo_a, hi_b - lo_b)
    ov = np.minimum(hi_a, hi_b) - np.maximum(lo_a, lo_b)
    gap = np.maximum(0.0, -ov)
    d = cfg.depth_axis
    i, j = (k for k in range(3) if k != d)
    thr_d = min(cfg.depth_overlap_m, cfg.depth_overlap_frac * float(ext[d]))
    if not (ov[d] >= thr_d and gap[d] <= cfg.depth_gap_m):
        return False, f"depth overlap {ov[d]:.3f} m (needs {thr_d:.3f}), gap {gap[d]:.3f} m"

    def planar(along: int, across: int) -> bool:
        thr = min(cfg.planar_overlap_m, cfg.planar_overlap_frac * float(ext[along]))
        return bool(ov[along] >= thr and gap[across] <= cfg.planar_gap_m)

    if not (planar(j, i) or planar(i, j)):
        return False, f"planar overlap {ov[i]:.3f} / {ov[j]:.3f} m, gap {gap[i]:.3f} / {gap[j]:.3f} m"
    ok, why = _plane_gate(cfg, c_a, c_b, n_a, n_b)
    return ok, f"depth overlap {ov[d]:.3f} m, planar gap {gap[i]:.3f} / {gap[j]:.3f} m, {why}"


def _contain(inner: tuple[float, float, float, float], outer: tuple[float, float, float, float]) -> float:
    """The fraction of the ``inner`` pixel box inside ``outer``."""
    area = max(0.0, inner[2] - inner[0]) * max(0.0, inner[3] - inner[1])
    if area <= 0:
        return 0.0
    w = max(0.0, min(inner[2], outer[2]) - max(inner[0], outer[0]))
    h = max(0.0, min(inner[3], outer[3]) - max(inner[1], outer[1]))
    return w * h / area


# ---- claims (which carriers are available) -----------------------------------------------------------


def _claim(
    state: MapState,
    node: NodeTrack,
    evidence: list[RelationEvidence],
    by_det: dict[int, FrameObs],
) -> str:
    """The first non-cabinet object claim on a carrier, in §11's order ('' when it is available).

    A selected O-C 2D edge of this frame; a current strong O-C signal (mask containment ≥
    ``claim_mask`` or box containment ≥ ``claim_box``); the carrier's O-C graph edge; a confident
    posterior parent (stable parent, then top-1); the carrier's semantic owner label. Cabinet parents
    (cabinet labels, aggregates) are no claim. ``evidence`` is the frame's O-C evidence with the
    carrier's observation as the child (δ-allowed pairs only).
    """
    cfg = state.cfg.cabinet
    if evidence:
        strong = []
        for ev in evidence:
            pf = by_det.get(int(ev.parent_det))
            if pf is None:
                continue
            plabel = cast(NodeObservation, pf.obs).label
            if _is_cabinet(cfg, plabel):
                continue
            if ev.selected:
                return f"strong_2d_edge: selected O-C edge to detection {ev.parent_det} ({plabel})"
            mask = float(ev.mask_contain) if math.isfinite(ev.mask_contain) else 0.0
            contain = float(ev.contain) if math.isfinite(ev.contain) else 0.0
            if mask >= cfg.claim_mask or contain >= cfg.claim_box:
                strong.append(
                    f"strong_oc_signal: detection {ev.parent_det} ({plabel}) "
                    f"mask={mask:.2f} box={contain:.2f}"
                )
        if strong:
            return strong[0]
    edge = state.edges.local.get(node.node_id)
    if edge is not None and edge.edge_type is EdgeType.OC:
        parent = state.nodes.get(edge.dst)
        if parent is not None and not _is_aggregate(parent) and not _is_cabinet(cfg, parent.label):
            return f"graph_edge: {edge.status} O-C edge to {edge.dst} ({parent.label})"
    post = state.local_posteriors.get(node.node_id)
    if post is not None:
        c = post.core
        for q in dict.fromkeys(x for x in (post.stable_parent, c.top1) if x):
            parent = state.nodes.get(q)
            if (
                parent is None
                or parent.role is not Role.O
                or _is_aggregate(parent)
                or _is_cabinet(cfg, parent.label)
            ):
                continue
            if (
                c.support(q) >= cfg.claim_min_support
                and c.recent_support(q, cfg.claim_recent_frames) >= cfg.claim_min_recent
                and c.switches(_SWITCH_WINDOW) <= cfg.claim_max_switches
            ):
                return f"posterior: {q} ({parent.label}) support={c.support(q)}"
    if node.owner_label and not _is_cabinet(cfg, node.owner_label):
        return f"owner_label: {node.owner_label}"
    return ""


def claim_conflict(state: MapState, child_id: str, parent_id: str, evidence: _Evidence | None) -> str:
    """Ownership arbitration against a cabinet claim (mapper.md §7.8): the refusal reason, or ''.

    A carrier that is part of an aggregate (its O-C edge points at one) keeps it against a cabinet
    candidate (an aggregate, or a node with a cabinet label, which in fslam is an ordinary node), and
    against any other object unless that object has strong current evidence (selected, or mask /
    box containment ≥ ``claim_mask`` / ``claim_box`` in this frame); such a candidate is accepted, and
    the carrier leaves its group in the frame's cabinet step (the claim).
    """
    cfg = state.cfg.cabinet
    if not cfg.enabled:
        return ""
    cur = state.edges.local.get(child_id)
    if cur is None or cur.edge_type is not EdgeType.OC or cur.dst == parent_id:
        return ""
    if not _is_aggregate(state.nodes.get(cur.dst)):
        return ""
    parent = state.nodes.get(parent_id)
    if parent is None:
        return ""
    if _is_aggregate(parent) or _is_cabinet(cfg, parent.label):
        return f"cabinet: {child_id} is part of {cur.dst}; {parent_id} is a cabinet"
    if evidence is not None and evidence.frame == state.last_frame:
        mask = evidence.mask if math.isfinite(evidence.mask) else 0.0
        if evidence.selected or mask >= cfg.claim_mask or evidence.contain >= cfg.claim_box:
            return ""
    return f"cabinet: {child_id} is part of {cur.dst}; no strong current evidence for {parent_id}"


# ---- membership changes ------------------------------------------------------------------------------


def _remove_member_edge(state: MapState, group_id: str, node_id: str, reason: str, rec: FrameRecords) -> None:
    e = state.edges.local.get(node_id)
    if e is not None and e.dst == group_id:
        del state.edges.local[node_id]
        rec.edge_events.append(_edge_event(e, EdgeEventKind.REMOVE, reason, EdgeStatus.REMOVED))


def _leave(state: MapState, g: CabinetGroup, node_id: str, reason: str, rec: FrameRecords) -> None:
    g.members.discard(node_id)
    g.seeded.discard(node_id)
    g.committed.discard(node_id)
    rec.node_events.append(_node_event(state, node_id, NodeEventKind.CABINET_LEAVE, reason, other=g.group_id))
    _remove_member_edge(state, g.group_id, node_id, f"cabinet_leave: {reason}", rec)


def _qualifies(state: MapState, node_id: str) -> str:
    """Why a node can no longer be a member ('' when it can)."""
    node = state.nodes.get(node_id)
    if node is None:
        return "node gone"
    if node.role is not Role.C or not _is_member_label(state.cfg.cabinet, node.label):
        return f"not a door / drawer carrier ({node.role.value} {node.label})"
    return ""


def _drop_unqualified(state: MapState, cs: CabinetState, rec: FrameRecords) -> None:
    for gid in sorted(cs.groups):
        g = cs.groups[gid]
        for m in sorted(g.members):
            why = _qualifies(state, m)
            if why:
                _leave(state, g, m, why, rec)


def _merge_groups(
    state: MapState,
    cs: CabinetState,
    target: CabinetGroup,
    other: CabinetGroup,
    frame: int,
    rec: FrameRecords,
) -> None:
    target.members |= other.members
    target.seeded |= other.seeded
    del cs.groups[other.group_id]
    rec.node_events.append(
        _node_event(
            state,
            target.group_id,
            NodeEventKind.CABINET_MERGE,
            f"cabinet_merge: members {sorted(other.members)} adjacent to the group",
            other=other.group_id,
        )
    )
    if other.group_id in state.nodes:
        delete_node(state, other.group_id, frame, f"cabinet_merge into {target.group_id}", rec)


def follow_merges(state: MapState, rec: FrameRecords) -> None:
    """Point the groups at the survivors of this frame's node merges (``merge`` events in ``rec``).

    The loser leaves its group; the survivor takes its place when it can be a member and is in no
    other group, keeping the loser's seeded and committed marks. A loser's plane normal is dropped.
    """
    cs = state.cabinet
    if not isinstance(cs, CabinetState):
        return
    for ev in list(rec.node_events):
        if ev.kind is not NodeEventKind.MERGE:
            continue
        survivor, loser = ev.node_id, ev.other
        cs.normals.pop(loser, None)
        g = cs.group_of(loser)
        if g is None:
            continue
        seeded, committed = loser in g.seeded, loser in g.committed
        g.members.discard(loser)
        g.seeded.discard(loser)
        g.committed.discard(loser)
        reason = f"merge {loser}->{survivor}"
        rec.node_events.append(
            _node_event(state, loser, NodeEventKind.CABINET_LEAVE, reason, other=g.group_id)
        )
        if _qualifies(state, survivor) or cs.group_of(survivor) is not None:
            continue
        g.members.add(survivor)
        if seeded:
            g.seeded.add(survivor)
        if committed:
            g.committed.add(survivor)
        rec.node_events.append(
            _node_event(state, survivor, NodeEventKind.CABINET_JOIN, reason, other=g.group_id)
        )


# ---- per frame ---------------------------------------------------------------------------------------


def _find(parent: dict[str, str], x: str) -> str:
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


def update_groups(state: MapState, fin: FrameInput, rec: FrameRecords) -> None:
    """The per-frame grouping (``update_cabinet_groups``, §11), in frames whose LLM result names a cabinet.

    Members are the available door / drawer carriers (:func:`_claim`); a claimed member leaves its
    group. Seeds are members whose 2D box lies at least ``seed_contain`` inside a cabinet detection of
    the frame. Members are linked by :func:`adjacency` on their world boxes (plane normals from the
    last keyframes), and each connected component that has a seed or touches a seeded group joins
    the oldest group it touches (the other touched groups merge into it) or forms a new group.
    """
    cfg = state.cfg.cabinet
    if not cfg.enabled or not triggered(cfg, fin.frame_result):
        return
    cs = _cabinet_state(state)
    _drop_unqualified(state, cs, rec)
    ordered = sorted(fin.observations, key=lambda o: int(cast(NodeObservation, o.obs).det_id))
    obs_of: dict[str, NodeObservation] = {}
    for fo in ordered:
        if fo.node_id and fo.node_id not in obs_of:
            obs_of[fo.node_id] = cast(NodeObservation, fo.obs)
    cab_boxes = [
        (int(o.det_id), o.box_xyxy)
        for o in (cast(NodeObservation, fo.obs) for fo in ordered)
        if _is_cabinet(cfg, o.label)
    ]
    by_det = fin.by_det()
    oc: dict[int, list[RelationEvidence]] = {}
    for ev in fin.evidence:
        if ev.edge_type is EdgeType.OC and ev.gate:
            oc.setdefault(int(ev.child_det), []).append(ev)
    members: list[NodeTrack] = []
    for node in state.sorted_nodes():
        if node.role is not Role.C or _is_aggregate(node) or not _is_member_label(cfg, node.label):
            continue
        o = obs_of.get(node.node_id)
        why = _claim(state, node, oc.get(int(o.det_id), []) if o is not None else [], by_det)
        if why:
            g = cs.group_of(node.node_id)
            if g is not None:
                _leave(state, g, node.node_id, f"claim {why}", rec)
            continue
        members.append(node)
    seeds: dict[str, tuple[int, float]] = {}
    for node in members:
        o = obs_of.get(node.node_id)
        if o is None:
            continue
        best = max(((_contain(o.box_xyxy, box), det) for det, box in cab_boxes), default=(0.0, -1))
        if best[0] >= cfg.seed_contain:
            seeds[node.node_id] = (best[1], best[0])
    geo = {}
    for node in members:
        c, box = _readout(state, node)
        if c is not None and box is not None and np.all(np.isfinite(c)):
            geo[node.node_id] = (c, box, _world_normal(state, cs, node.node_id))
    parent = {n.node_id: n.node_id for n in members}
    links: dict[str, list[tuple[str, str]]] = {}
    ids = [n.node_id for n in members if n.node_id in geo]
    for k, a in enumerate(ids):
        ca, ba, na = geo[a]
        for b in ids[k + 1 :]:
            cb, bb, nb = geo[b]
            ok, why = adjacency(cfg, ba, bb, ca, cb, na, nb)
            if ok:
                parent[_find(parent, a)] = _find(parent, b)
                links.setdefault(a, []).append((b, why))
                links.setdefault(b, []).append((a, why))
    comps: dict[str, list[str]] = {}
    for n in members:
        comps.setdefault(_find(parent, n.node_id), []).append(n.node_id)
    for comp in sorted(comps.values(), key=lambda c: min(c)):
        touched = sorted({g.group_id for m in comp for g in [cs.group_of(m)] if g is not None})
        seeded = any(m in seeds for m in comp)
        if not seeded and not any(cs.groups[t].seeded for t in touched):
            continue
        if touched:
            target = cs.groups[touched[0]]
            for t in touched[1:]:
                _merge_groups(state, cs, target, cs.groups[t], fin.frame, rec)
        else:
            n_formed = cs.formed.get(fin.frame, 0)
            cs.formed[fin.frame] = n_formed + 1
            gid = f"O-agg-{fin.frame:06d}-{n_formed:02d}"
            target = cs.groups[gid] = CabinetGroup(gid, fin.frame)
        for m in sorted(comp):
            seed = seeds.get(m)
            if m not in target.members:
                target.members.add(m)
                if seed is not None:
                    why = f"seed: inside cabinet detection {seed[0]} (contain {seed[1]:.2f})"
                else:
                    nb, detail = sorted(links.get(m, [("", "")]))[0]
                    why = f"adjacent to {nb}: {detail}"
                rec.node_events.append(
                    _node_event(state, m, NodeEventKind.CABINET_JOIN, why, other=target.group_id)
                )
            if seed is not None and m not in target.seeded:
                target.seeded.add(m)
                rec.node_events.append(
                    _node_event(
                        state,
                        m,
                        NodeEventKind.CABINET_SEED,
                        f"inside cabinet detection {seed[0]} (contain {seed[1]:.2f})",
                        other=target.group_id,
                        det_id=seed[0],
                    )
                )


# ---- per keyframe ------------------------------------------------------------------------------------


def _plane_normals(state: MapState, cs: CabinetState, fin: FrameInput) -> None:
    """PCA plane normals of the door / drawer carriers matched in the keyframe's frame."""
    cfg = state.cfg.cabinet
    for fo in sorted(fin.observations, key=lambda o: int(cast(NodeObservation, o.obs).det_id)):
        node = state.nodes.get(fo.node_id) if fo.node_id else None
        if node is None or node.role is not Role.C or not _is_member_label(cfg, node.label):
            continue
        g = node.local_geom(state.geom_source(node))
        if g is None:
            continue
        res = plane_normal(g.points, cfg.normal_min_points)
        if res is not None:
            cs.normals[node.node_id] = (g.kf_id, res[0], res[1])


def _plane_support(state: MapState, cs: CabinetState, g: CabinetGroup) -> dict[str, str]:
    """Plane re-validation: per door member without validated plane support, why (mapper.md §11).

    A door is validated when it has a plane normal of sufficient quality that agrees (plane gate) with
    at least one other member's normal, or when no other member has one.
    """
    cfg = state.cfg.cabinet
    geo = {}
    for m in sorted(g.members):
        node = state.nodes.get(m)
        n = _world_normal(state, cs, m)
        c = _readout(state, node)[0] if node is not None and n is not None else None
        if n is not None and c is not None:
            geo[m] = (c, n)
    out = {}
    for m in sorted(g.members):
        node = state.nodes.get(m)
        if node is None or not _is_door(cfg, node.label):
            continue
        if m not in geo:
            out[m] = "plane normal pending"
            continue
        others = [o for o in sorted(geo) if o != m]
        results = [_plane_gate(cfg, geo[m][0], geo[o][0], geo[m][1], geo[o][1]) for o in others]
        if others and not any(ok for ok, _ in results):
            out[m] = f"plane disagrees with {others[0]}: {results[0][1]}"
    return out


def _aggregate_geometry(
    state: MapState, members: list[str]
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    cents, los, his = [], [], []
    for m in members:
        c, box = _readout(state, state.nodes[m])
        if c is None or box is None or not (np.all(np.isfinite(c)) and np.all(np.isfinite(box[0]))):
            continue
        cents.append(c)
        los.append(box[0])
        his.append(box[1])
    if not cents:
        return None
    return np.mean(cents, axis=0), np.min(los, axis=0), np.max(his, axis=0)


def _place(node: NodeTrack, geom: tuple[np.ndarray, np.ndarray, np.ndarray], frame: int, kf_id: int) -> bool:
    """Set an aggregate's world geometry; True when it changed."""
    c, lo, hi = geom
    old = (node.centroid_world_est, node.box_min_world_est, node.box_max_world_est)
    changed = any(a is None or not np.array_equal(a, b) for a, b in zip(old, (c, lo, hi), strict=True))
    node.centroid_world_est, node.box_min_world_est, node.box_max_world_est = c.copy(), lo.copy(), hi.copy()
    node.diag_world_est = float(np.linalg.norm(hi - lo))
    node.last_seen_frame = frame
    if kf_id >= 0:
        node.last_seen_kf = kf_id
    return changed


def _commit_member(
    state: MapState, agg: NodeTrack, m: str, kf_id: int, frame: int, rec: FrameRecords
) -> None:
    """The member's committed O-C edge "part of" the aggregate (its other O-C edge is replaced)."""
    cfg = state.cfg.cabinet
    member = state.nodes[m]
    text = state.relation_text(EdgeType.OC.value, member.label, agg.label) or cfg.relation_text
    old = state.edges.local.get(m)
    if (
        old is not None
        and old.dst == agg.node_id
        and old.edge_type is EdgeType.OC
        and old.status is EdgeStatus.COMMITTED
        and old.relation_text == text
    ):
        return
    edge = PersistentEdge(
        edge_id=f"{EdgeType.OC.value}:{frame:06d}:cabinet:{m}>{agg.node_id}",
        src=m,
        dst=agg.node_id,
        edge_type=EdgeType.OC,
        relation_text=text,
        status=EdgeStatus.COMMITTED,
        retention=EdgeRetention.TTL,
        committed_kf=kf_id,
        support_count=1,
        evidence_score=1.0,
        first_seen_frame=frame,
        last_seen_frame=frame,
        last_update_source="cabinet_aggregate",
        margin=0.0,
        latest_margin=0.0,
        recent_support_count=0,
        switch_count=0,
    )
    prev = state.edges.force_local(edge)
    new = state.edges.local[m]
    reason = f"cabinet_aggregate: part of {agg.node_id}"
    if prev is not None:
        rec.edge_events.append(
            _edge_event(new, EdgeEventKind.REPLACE, f"{reason}; replaces {prev.dst} ({prev.edge_id})")
        )
    else:
        rec.edge_events.append(_edge_event(new, EdgeEventKind.COMMIT, reason))


def _delete_stale(state: MapState, cs: CabinetState, frame: int, rec: FrameRecords) -> None:
    """Delete aggregates whose group is gone or has no committed seeded member; drop empty groups."""
    for gid in sorted(cs.groups):
        g = cs.groups[gid]
        if not (g.committed & g.seeded) and gid in state.nodes:
            delete_node(
                state,
                gid,
                frame,
                f"cabinet_stale: no committed seeded member (members {sorted(g.members)})",
                rec,
            )
        if not g.members and gid not in state.nodes:
            del cs.groups[gid]
    for node in state.sorted_nodes():
        if _is_aggregate(node) and node.node_id not in cs.groups:
            delete_node(state, node.node_id, frame, "cabinet_stale: no group", rec)


def commit_keyframe(state: MapState, fin: FrameInput, rec: FrameRecords) -> None:
    """The per-keyframe step (aggregator ``commit_keyframe``, mapper.md §1 and §11).

    Plane normals of the carriers matched in the keyframe, a re-run of the grouping, then per group
    the plane re-validation (:func:`_plane_support`): the committed members are its drawers and its
    doors with validated plane support; with at least one committed seeded member the aggregate node is created or updated (mean
    centroid and union box of the committed members, stable) and every committed member gets its
    committed "part of" edge (replacing its other O-C edge); edges into the aggregate from other nodes
    are removed. Aggregates without a committed seeded member are deleted.
    """
    cfg = state.cfg.cabinet
    if not cfg.enabled:
        return
    cs = _cabinet_state(state)
    kf_id, frame = fin.new_kf_id, fin.frame
    _plane_normals(state, cs, fin)
    _drop_unqualified(state, cs, rec)
    update_groups(state, fin, rec)
    for gid in sorted(cs.groups):
        g = cs.groups[gid]
        unsupported = _plane_support(state, cs, g)
        committed = [m for m in sorted(g.members) if m in state.nodes and m not in unsupported]
        geom = _aggregate_geometry(state, committed)
        if not (set(committed) & g.seeded) or geom is None:
            g.committed = set()
            continue
        agg = state.nodes.get(gid)
        members_changed = set(committed) != g.committed
        if agg is None:
            agg = NodeTrack(
                node_id=gid,
                role=Role.O,
                label=cfg.label,
                first_seen_frame=g.first_frame,
                label_counts={cfg.label: 1.0},
                origin=AGGREGATE_ORIGIN,
                stable=True,
            )
            state.nodes[gid] = agg
            _place(agg, geom, frame, kf_id)
            note_node(state, gid)
            rec.node_events.append(
                _node_event(
                    state,
                    gid,
                    NodeEventKind.BIRTH,
                    f"cabinet_aggregate: members {committed} (seeded {sorted(g.seeded & set(committed))})",
                    kf_id=kf_id,
                )
            )
        elif _place(agg, geom, frame, kf_id) or members_changed:
            c = agg.centroid_world_est
            rec.node_events.append(
                _node_event(
                    state,
                    gid,
                    NodeEventKind.AGGREGATE,
                    f"cabinet_aggregate: members {committed}, centroid ({c[0]:.3f}, {c[1]:.3f}, {c[2]:.3f})",
                    kf_id=kf_id,
                )
            )
        g.committed = set(committed)
        for m in committed:
            _commit_member(state, agg, m, kf_id, frame, rec)
        for e in state.edges.children_of(gid):
            if e.src not in g.committed:
                del state.edges.local[e.src]
                why = f" ({unsupported[e.src]})" if e.src in unsupported else ""
                rec.edge_events.append(
                    _edge_event(
                        e,
                        EdgeEventKind.REMOVE,
                        f"cabinet_aggregate: {e.src} is not a committed member of {gid}{why}",
                        EdgeStatus.REMOVED,
                    )
                )
    _delete_stale(state, cs, frame, rec)


def flush(state: MapState, frame: int, rec: FrameRecords) -> None:
    """The end of the run: follow the merges, prune stale aggregates, refresh the others' geometry.

    The geometry is recomputed from the committed members under the final poses, so the aggregates
    agree with their members' anchored geometry in the final snapshot. No aggregate or edge is made.
    """
    cs = state.cabinet
    if not state.cfg.cabinet.enabled or not isinstance(cs, CabinetState):
        return
    follow_merges(state, rec)
    _drop_unqualified(state, cs, rec)
    for g in cs.groups.values():
        g.committed &= g.members
    _delete_stale(state, cs, frame, rec)
    for gid in sorted(cs.groups):
        agg = state.nodes.get(gid)
        geom = _aggregate_geometry(state, sorted(cs.groups[gid].committed))
        if agg is not None and geom is not None and _place(agg, geom, frame, -1):
            c = agg.centroid_world_est
            rec.node_events.append(
                _node_event(
                    state,
                    gid,
                    NodeEventKind.AGGREGATE,
                    "cabinet_flush: geometry under the final poses, "
                    f"centroid ({c[0]:.3f}, {c[1]:.3f}, {c[2]:.3f})",
                )
            )
