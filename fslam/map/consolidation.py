"""Duplicate consolidation, node deletion, orphan-unit pruning and label purges (reference/mapper.md §10).

None of this is in the paper (mapper.md §16.16); it is the reference's clean-up of the node set. The
schedule (mapper.md §1) calls :func:`consolidate` every ``map.consolidation.every_kf`` keyframes and at
the end of the run, :func:`prune_orphans` with it, and :func:`purge_labels` every frame and keyframe.
:func:`delete_node` and :func:`merge_nodes` are the only ways a node leaves the map: they rewrite or
remove every reference to it (edges, local and remote posteriors, the competition ledgers, the remote
backlog, the recent-observation ring) and say so in node and edge events.
"""

from __future__ import annotations

import heapq
import itertools
from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from fslam.graph.model import LOCAL_EDGE_ROLES
from fslam.map.graph import PersistentEdge
from fslam.map.nodes import NodeTrack
from fslam.map.posterior import PosteriorCore
from fslam.map.remote import (
    blocked_labels,
    forget_node,
    norm_text,
    note_node,
)
from fslam.map.state import FrameRecords, MapState, PairLedger
from fslam.msgs import (
    EdgeEvent,
    EdgeEventKind,
    EdgeStatus,
    EdgeType,
    GeomSource,
    NodeEvent,
    NodeEventKind,
    Role,
)

__all__ = [
    "PairGeometry",
    "consolidate",
    "delete_node",
    "merge_nodes",
    "node_quality",
    "pair_geometry",
    "prune_orphans",
    "purge_labels",
    "survivor_order",
]

#: Node origins that never take part in consolidation (synthetic cabinet aggregates, mapper.md §11).
_AGGREGATE_ORIGINS = frozenset({"aggregate"})


# --------------------------------------------------------------------------------------------------
# node quality


def _degrees(state: MapState, node_id: str) -> tuple[int, int]:
    return state.edges.degree(node_id)


def node_quality(state: MapState, node: NodeTrack) -> float:
    """The reference's node quality score (mapper.md §10.1), used by consolidation and arbitration.

    geometry source (3.5 fused / 3.0 stable / 2.0 provisional / 1.5 candidate / 0.5 world box / 0.2
    world centroid) + 1 if stable + 0.005·min(primary points, 1500) + 0.003·min(fused points, 1500) +
    0.002·min(candidate points, 1500) + 0.2·min(obs, 10) + 0.1·min(visible, 10) + min(best view, 2) +
    2·min(committed degree, 4) + 0.3·min(tentative degree, 4) + 1.5 if it has a committed edge.
    Primary points are the stable anchor's support count, fused points the fused local point set.
    """
    cc = state.cfg.consolidation
    geom = {
        GeomSource.STABLE_ANCHOR_FUSED: cc.quality_fused,
        GeomSource.STABLE_ANCHOR: cc.quality_stable_anchor,
        GeomSource.PROVISIONAL_ANCHOR: cc.quality_provisional,
        GeomSource.CANDIDATE_ANCHOR: cc.quality_candidate,
        GeomSource.WORLD_BBOX: cc.quality_world_bbox,
        GeomSource.WORLD_CENTROID: cc.quality_world_centroid,
    }.get(state.geom_source(node), 0.0)
    cap = cc.quality_points_cap
    primary = node.anchor.n_points if node.anchor is not None else 0
    fused = len(node.anchor.points) if node.anchor is not None and node.fused else 0
    cand = node.candidate.n_points if node.candidate is not None else 0
    ccap = cc.quality_count_cap
    committed, tentative = _degrees(state, node.node_id)
    dcap = cc.quality_degree_cap
    return float(
        geom
        + (cc.quality_stable_bonus if node.stable else 0.0)
        + cc.quality_w_primary * min(primary, cap)
        + cc.quality_w_fused * min(fused, cap)
        + cc.quality_w_candidate * min(cand, cap)
        + cc.quality_w_obs * min(node.obs_count, ccap)
        + cc.quality_w_visible * min(node.visible_count, ccap)
        + min(node.best_view_score, cc.quality_view_cap)
        + cc.quality_w_committed * min(committed, dcap)
        + cc.quality_w_tentative * min(tentative, dcap)
        + (cc.quality_committed_bonus if committed else 0.0)
    )


# --------------------------------------------------------------------------------------------------
# events and reference scrubbing


def _edge_event(edge: PersistentEdge, kind: EdgeEventKind, status: EdgeStatus, reason: str) -> EdgeEvent:
    return EdgeEvent(
        edge_id=edge.edge_id,
        src=edge.src,
        dst=edge.dst,
        edge_type=edge.edge_type,
        kind=kind,
        status=status,
        retention=edge.retention,
        reason=reason,
        support=float(edge.evidence_score),
        margin=float(edge.margin),
        relation_text=edge.relation_text,
    )


def _node_event(node: NodeTrack, kind: NodeEventKind, reason: str, other: str = "") -> NodeEvent:
    return NodeEvent(
        node_id=node.node_id,
        kind=kind,
        reason=reason,
        det_id=-1,
        kf_id=-1,
        other=other,
        label=node.label,
        role=node.role,
    )


def _rekey_ledger(table: PairLedger, loser: str, survivor: str | None) -> None:
    """Move the loser's ledger counts onto the survivor (counts add), or drop them (``survivor`` None)."""
    for a, b in table.keys_of(loser):
        n = table.pop((a, b))
        other = b if a == loser else a
        if survivor is None or other == survivor:
            continue
        key = (survivor, other) if survivor < other else (other, survivor)
        table[key] = table.get(key, 0) + n


def _rewrite_ids(state: MapState, old: str, new: str) -> None:
    """Point the backlog, the recent-observation ring and loss winners at ``new`` ('' to forget)."""
    # plain assignments: the visiting order does not matter, so nothing is sorted
    for entries in state.backlog.values():
        for entry in entries:
            if entry.src_node == old:
                entry.src_node = new
            if entry.dst_node == old:
                entry.dst_node = new
    for matches in [state.frame_matches, *(m for _, m in state.recent_obs)]:
        for det in [d for d, nid in matches.items() if nid == old]:
            if new:
                matches[det] = new
            else:
                del matches[det]
    for n in state.nodes.values():
        if n.last_loss_winner == old:
            n.last_loss_winner = new


def _remote_pairs(state: MapState) -> list[tuple[str, tuple[str, str]]]:
    out = []
    for key in sorted(state.remote_posteriors):
        p = state.remote_posteriors[key]
        c = p.core
        for pair in sorted(set(c.scores) | set(c.support_frames) | set(p.origins) | set(p.priors)):
            out.append((key, pair))
    return out


def _drop_remote_pair(state: MapState, key: str, pair: tuple[str, str]) -> None:
    post = state.remote_posteriors[key]
    post.core.drop(pair)
    post.origins.pop(pair, None)
    post.priors.pop(pair, None)
    if post.stable_pair == pair:
        post.stable_pair = None


# --------------------------------------------------------------------------------------------------
# deletion


def delete_node(state: MapState, node_id: str, frame: int, reason: str, rec: FrameRecords) -> None:
    """Remove a node and every reference to it.

    Its edges (REMOVE events), its own local posterior and its entries as a parent in the others,
    every remote posterior pair it is part of (a stable pair that contained it is forgotten), its
    competition-ledger entries, its backlog endpoints (cleared, so label resolution may retry), the
    ring entries that point at it; then a DELETE event. ``frame`` is the frame of the decision.
    """
    from fslam.map import local_edges  # imported here: local_edges imports this module

    node = state.nodes.get(node_id)
    if node is None:
        return
    for e in state.edges.remove_node(node_id):
        rec.edge_events.append(
            _edge_event(e, EdgeEventKind.REMOVE, EdgeStatus.REMOVED, f"node_deleted {reason}")
        )
    state.local_posteriors.pop(node_id, None)
    local_edges.forget_fresh(state, node_id)
    for child in sorted(state.local_posteriors):
        lp = state.local_posteriors[child]
        before = (lp.version, lp.core.version)
        lp.drop_parent(node_id)
        if (lp.version, lp.core.version) != before:
            local_edges.note_changed(state, child)
    for key, pair in _remote_pairs(state):
        if node_id in pair:
            _drop_remote_pair(state, key, pair)
    _rekey_ledger(state.competition, node_id, None)
    _rekey_ledger(state.parent_competition, node_id, None)
    _rewrite_ids(state, node_id, "")
    del state.nodes[node_id]
    forget_node(state, node_id)
    rec.node_events.append(_node_event(node, NodeEventKind.DELETE, reason))


# --------------------------------------------------------------------------------------------------
# merging


def _merge_core(dst: PosteriorCore[str], src: PosteriorCore[str]) -> None:
    for k in sorted(src.scores):
        dst.scores[k] = dst.scores.get(k, 0.0) + src.scores[k]
    for k in sorted(src.support_frames):
        dst.support_frames[k] = sorted(set(dst.support_frames.get(k, [])) | set(src.support_frames[k]))
    for k in sorted(src.last_u):
        dst.last_u[k] = max(dst.last_u.get(k, 0.0), src.last_u[k])
    dst.last_update_frame = max(dst.last_update_frame, src.last_update_frame)
    dst.rank()


def _merge_stats(state: MapState, s: NodeTrack, lo: NodeTrack) -> None:
    """Counts and histograms add, observed frames union, first/last seen and best view by min/max."""
    s.obs_count += lo.obs_count
    s.visible_count += lo.visible_count
    for table_s, table_l in ((s.label_counts, lo.label_counts), (s.subtype_counts, lo.subtype_counts)):
        for k in sorted(table_l):
            table_s[k] = table_s.get(k, 0.0) + table_l[k]
    for k in sorted(lo.reject_counts):
        s.reject_counts[k] = s.reject_counts.get(k, 0) + lo.reject_counts[k]
    s.observed_frames = deque(
        sorted(set(s.observed_frames) | set(lo.observed_frames)), maxlen=s.observed_frames.maxlen
    )
    s.first_seen_frame = min(s.first_seen_frame, lo.first_seen_frame)
    if lo.last_seen_frame > s.last_seen_frame:
        # the recent-box prior belongs to the latest sighting, whichever node had it
        s.last_box, s.last_T_world_cam = lo.last_box, lo.last_T_world_cam
        s.last_camera, s.last_depth = lo.last_camera, lo.last_depth
        s.last_seen_frame = lo.last_seen_frame
    s.last_seen_kf = max(s.last_seen_kf, lo.last_seen_kf)
    if lo.best_view_score > s.best_view_score:
        s.best_view_score, s.best_view_frame = lo.best_view_score, lo.best_view_frame
    if s.centroid_world_est is None and lo.centroid_world_est is not None:
        s.centroid_world_est = lo.centroid_world_est.copy()
    if s.box_min_world_est is None and lo.box_min_world_est is not None and lo.box_max_world_est is not None:
        s.box_min_world_est = lo.box_min_world_est.copy()
        s.box_max_world_est = lo.box_max_world_est.copy()
        s.diag_world_est = lo.diag_world_est
    s.parent_competition_losses += lo.parent_competition_losses
    if not s.last_loss_winner and lo.last_loss_winner:
        s.last_loss_winner, s.last_loss_margin = lo.last_loss_winner, lo.last_loss_margin
    if not s.owner_label:
        s.owner_label = lo.owner_label
    s.label = s.dominant_label(state.cfg.assoc.label_dominance)


def merge_nodes(
    state: MapState, survivor: str, loser: str, frame: int, reason: str, rec: FrameRecords
) -> None:
    """Merge ``loser`` into ``survivor`` (mapper.md §10.1 step 6) and delete the loser.

    The statistics merge into the survivor, whose geometry and anchors are kept. Every reference is
    rewritten: edges through :meth:`EdgeStore.rewire` (the stronger edge wins a clash, self-loops
    drop; REPLACE events for moved edges, REMOVE for vanished ones); the loser's local posterior is
    merged into the survivor's (scores add, frames union) and the loser is renamed to the survivor
    as a parent everywhere; remote posterior pairs are renamed (a pair that becomes a self-loop is
    dropped); the ledgers, the backlog and the ring point at the survivor. One MERGE event on the
    survivor with ``other`` = the loser. ``frame`` is the frame of the decision.
    """
    from fslam.map import local_edges  # imported here: local_edges imports this module

    if survivor == loser or survivor not in state.nodes or loser not in state.nodes:
        return
    s, lo = state.nodes[survivor], state.nodes[loser]
    _merge_stats(state, s, lo)

    before = state.edges.touching(loser)
    state.edges.rewire(loser, survivor)
    why = f"merge {loser}->{survivor}"
    if s.role is not lo.role:
        # a cross-role merge (the IoU path) would leave local edges whose roles no longer fit their type
        for child in sorted(state.edges.local):
            e = state.edges.local[child]
            want = LOCAL_EDGE_ROLES.get(e.edge_type)
            roles = (state.nodes[e.src].role, state.nodes[e.dst].role) if survivor in (e.src, e.dst) else want
            if want is not None and roles != want:
                del state.edges.local[child]
    for e in before:
        moved = state.edges.last_with_id(e.edge_id)
        if moved is not None and moved.src != loser and moved.dst != loser:
            rec.edge_events.append(_edge_event(moved, EdgeEventKind.REPLACE, moved.status, why))
        else:
            rec.edge_events.append(_edge_event(e, EdgeEventKind.REMOVE, EdgeStatus.REMOVED, why))

    lp = state.local_posteriors.pop(loser, None)
    local_edges.forget_fresh(state, loser)
    if lp is not None:
        sp = state.local_posteriors.get(survivor)
        if sp is None:
            lp.child_id = survivor
            state.local_posteriors[survivor] = lp
        else:
            _merge_core(sp.core, lp.core)
            sp.fallback |= lp.fallback
            if not sp.stable_parent and lp.stable_parent:
                sp.stable_parent, sp.stable_source = lp.stable_parent, lp.stable_source
            sp.version += 1
        local_edges.note_fresh(state, survivor)
    for child in sorted(state.local_posteriors):
        p = state.local_posteriors[child]
        before = (p.version, p.core.version)
        p.core.rename(loser, survivor)
        if loser in p.fallback:
            p.fallback.discard(loser)
            p.fallback.add(survivor)
            p.version += 1
        if p.stable_parent == loser:
            p.stable_parent = survivor
            p.version += 1
        if (p.version, p.core.version) != before:
            local_edges.note_changed(state, child)
    if survivor in state.local_posteriors:
        state.local_posteriors[survivor].drop_parent(survivor)
        local_edges.note_changed(state, survivor)
    local_edges.note_seen(state, survivor)  # its label may have changed

    for key, pair in _remote_pairs(state):
        if loser not in pair:
            continue
        new = (survivor if pair[0] == loser else pair[0], survivor if pair[1] == loser else pair[1])
        post = state.remote_posteriors[key]
        if new[0] == new[1]:
            _drop_remote_pair(state, key, pair)
            continue
        post.core.rename(pair, new)
        if pair in post.origins:
            post.origins.setdefault(new, post.origins.pop(pair))
        if pair in post.priors:
            post.priors[new] = max(post.priors.get(new, 0.0), post.priors.pop(pair))
        if post.stable_pair == pair:
            post.stable_pair = new

    _rekey_ledger(state.competition, loser, survivor)
    _rekey_ledger(state.parent_competition, loser, survivor)
    _rewrite_ids(state, loser, survivor)
    del state.nodes[loser]
    forget_node(state, loser)
    note_node(state, survivor)
    rec.node_events.append(_node_event(s, NodeEventKind.MERGE, reason, other=loser))


# --------------------------------------------------------------------------------------------------
# consolidation


@dataclass(frozen=True)
class PairGeometry:
    """World EMA box geometry of a node pair (mapper.md §10.1 step 2).

    Attributes:
        iou: 3D IoU of the two boxes.
        overlap: Intersection over the smaller box's volume.
        dist_m: Distance between the world EMA centroids.
        half_diag_m: The smaller of the two half-diagonals.
    """

    iou: float
    overlap: float
    dist_m: float
    half_diag_m: float


def pair_geometry(a: NodeTrack, b: NodeTrack) -> PairGeometry | None:
    """The pair's world-EMA geometry, or None when either node has no world box."""
    boxes = []
    for n in (a, b):
        if n.box_min_world_est is None or n.box_max_world_est is None:
            return None
        boxes.append(
            (
                np.asarray(n.box_min_world_est, dtype=np.float64),
                np.asarray(n.box_max_world_est, dtype=np.float64),
            )
        )
    (amin, amax), (bmin, bmax) = boxes
    inter = float(np.prod(np.clip(np.minimum(amax, bmax) - np.maximum(amin, bmin), 0.0, None)))
    va = float(np.prod(np.clip(amax - amin, 0.0, None)))
    vb = float(np.prod(np.clip(bmax - bmin, 0.0, None)))
    union = va + vb - inter
    iou = inter / union if union > 0.0 else 0.0
    overlap = inter / min(va, vb) if min(va, vb) > 0.0 else 0.0

    def centre(n: NodeTrack, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        if n.centroid_world_est is not None:
            return np.asarray(n.centroid_world_est, dtype=np.float64)
        return 0.5 * (lo + hi)

    dist = float(np.linalg.norm(centre(a, amin, amax) - centre(b, bmin, bmax)))
    half = min(0.5 * float(np.linalg.norm(amax - amin)), 0.5 * float(np.linalg.norm(bmax - bmin)))
    return PairGeometry(iou, overlap, dist, half)


@dataclass(frozen=True)
class _NodeBox:
    """A node's share of :func:`pair_geometry` and its observed frames, computed once per pass."""

    frames: frozenset[int]
    lo: np.ndarray | None
    hi: np.ndarray | None
    volume: float
    centre: np.ndarray | None
    half_diag: float


def _node_box(n: NodeTrack) -> _NodeBox:
    frames = frozenset(n.observed_frames)
    if n.box_min_world_est is None or n.box_max_world_est is None:
        return _NodeBox(frames, None, None, 0.0, None, 0.0)
    lo = np.asarray(n.box_min_world_est, dtype=np.float64)
    hi = np.asarray(n.box_max_world_est, dtype=np.float64)
    centre = (
        np.asarray(n.centroid_world_est, dtype=np.float64)
        if n.centroid_world_est is not None
        else 0.5 * (lo + hi)
    )
    volume = float(np.prod(np.clip(hi - lo, 0.0, None)))
    return _NodeBox(frames, lo, hi, volume, centre, 0.5 * float(np.linalg.norm(hi - lo)))


def _pair_geometry(a: _NodeBox, b: _NodeBox) -> PairGeometry | None:
    """:func:`pair_geometry` from the nodes' cached terms (the same operations, the same values)."""
    if a.lo is None or a.hi is None or b.lo is None or b.hi is None:
        return None
    inter = float(np.prod(np.clip(np.minimum(a.hi, b.hi) - np.maximum(a.lo, b.lo), 0.0, None)))
    va, vb = a.volume, b.volume
    union = va + vb - inter
    iou = inter / union if union > 0.0 else 0.0
    overlap = inter / min(va, vb) if min(va, vb) > 0.0 else 0.0
    dist = float(np.linalg.norm(a.centre - b.centre))  # type: ignore[operator]
    return PairGeometry(iou, overlap, dist, min(a.half_diag, b.half_diag))


#: Slack of the vectorised pre-test of the merge geometry, far above its rounding error.
_GEOM_EPS = 1e-9


def _certain_rejects(
    lo: np.ndarray,
    hi: np.ndarray,
    centre: np.ndarray,
    role: np.ndarray,
    i: np.ndarray,
    j: np.ndarray,
    iou_merge: float,
    eps: float,
) -> np.ndarray:
    """Pairs (i, j) of world boxes that fail both merge paths by more than ``eps``: IoU at most
    ``iou_merge - eps``, and a different role or centres farther apart than the smaller half-diagonal."""
    with np.errstate(all="ignore"):
        inter = np.prod(np.clip(np.minimum(hi[i], hi[j]) - np.maximum(lo[i], lo[j]), 0.0, None), axis=1)
        vol = np.prod(np.clip(hi - lo, 0.0, None), axis=1)
        union = vol[i] + vol[j] - inter
        iou = np.where(union > 0.0, inter / np.where(union > 0.0, union, 1.0), 0.0)
        half = 0.5 * np.sqrt(((hi - lo) ** 2).sum(axis=1))
        half_pair = np.minimum(half[i], half[j])
        dist = np.sqrt(((centre[i] - centre[j]) ** 2).sum(axis=1))
        far = dist >= half_pair + eps * (1.0 + half_pair)
        return (iou <= iou_merge - eps) & ((role[i] != role[j]) | far)


def _certain_geometry_rejects(state: MapState, pairs: list[tuple[str, str]]) -> set[tuple[str, str]]:
    """Ledger pairs whose world EMA boxes fail both merge paths by more than :data:`_GEOM_EPS`.

    One vectorised pass over the ledger at the start of :func:`consolidate`: IoU at most
    ``iou_merge`` and (different roles, or the centroid distance at least the smaller half-diagonal).
    NumPy's batched sums may round differently from :func:`pair_geometry`, so only pairs clear of both
    thresholds by the slack are returned; the rest, and every pair of a node that a merge changes
    later in the pass, are tested exactly. A pair with a node without a world box has no geometry
    and is returned too.
    """
    nodes = state.nodes
    rows: dict[str, int] = {}
    boxed: list[NodeTrack] = []
    no_box: set[str] = set()
    for nid in sorted({nid for pair in pairs for nid in pair}):
        if nid not in nodes:
            continue
        n = nodes[nid]
        if n.box_min_world_est is None or n.box_max_world_est is None:
            no_box.add(nid)
        else:
            rows[nid] = len(boxed)
            boxed.append(n)
    out = {p for p in pairs if p[0] in no_box or p[1] in no_box} if no_box else set()
    both = [p for p in pairs if p[0] in rows and p[1] in rows]
    if not both:
        return out
    lo = np.array([np.asarray(n.box_min_world_est, dtype=np.float64) for n in boxed]).reshape(-1, 3)
    hi = np.array([np.asarray(n.box_max_world_est, dtype=np.float64) for n in boxed]).reshape(-1, 3)
    centre = np.array(
        [
            np.asarray(n.centroid_world_est, dtype=np.float64)
            if n.centroid_world_est is not None
            else 0.5 * (lo[k] + hi[k])
            for k, n in enumerate(boxed)
        ]
    ).reshape(-1, 3)
    role = np.array([n.role.value for n in boxed])
    i = np.array([rows[p[0]] for p in both])
    j = np.array([rows[p[1]] for p in both])
    reject = _certain_rejects(lo, hi, centre, role, i, j, state.cfg.consolidation.iou_merge, _GEOM_EPS)
    out.update(p for p, r in zip(both, reject.tolist(), strict=True) if r)
    return out


def _has_committed(state: MapState, node_id: str) -> bool:
    return _degrees(state, node_id)[0] > 0


def survivor_order(state: MapState, a: NodeTrack, b: NodeTrack) -> tuple[NodeTrack, NodeTrack]:
    """(survivor, loser) by the reference's priority (mapper.md §10.1 step 3).

    The node with a committed edge; then the stable one; then the higher quality when the gap is at
    least ``survivor_quality_gap``; then more observations; then the earlier birth; then the smaller id.
    """
    ca, cb = _has_committed(state, a.node_id), _has_committed(state, b.node_id)
    if ca != cb:
        return (a, b) if ca else (b, a)
    if a.stable != b.stable:
        return (a, b) if a.stable else (b, a)
    qa, qb = node_quality(state, a), node_quality(state, b)
    if abs(qa - qb) >= state.cfg.consolidation.survivor_quality_gap:
        return (a, b) if qa > qb else (b, a)
    if a.obs_count != b.obs_count:
        return (a, b) if a.obs_count > b.obs_count else (b, a)
    if a.first_seen_frame != b.first_seen_frame:
        return (a, b) if a.first_seen_frame < b.first_seen_frame else (b, a)
    return (a, b) if a.node_id < b.node_id else (b, a)


def _carrier_gate(state: MapState, survivor: NodeTrack, loser: NodeTrack, g: PairGeometry) -> str:
    """Why the C-C safety gate refuses the merge ('' when it passes), mapper.md §10.1 step 5."""
    cc = state.cfg.consolidation
    if g.dist_m > cc.carrier_max_dist_m:
        return f"carrier_gate dist={g.dist_m:.3f}"
    if g.iou < cc.carrier_min_iou and g.overlap < cc.carrier_min_overlap:
        return f"carrier_gate iou={g.iou:.3f} overlap={g.overlap:.3f}"
    if node_quality(state, loser) >= node_quality(state, survivor):
        return "carrier_gate loser_quality"
    if _has_committed(state, loser.node_id):
        return "carrier_gate loser_committed_edge"
    for e in state.edges.children_of(loser.node_id):
        if e.status is EdgeStatus.COMMITTED:
            return "carrier_gate loser_committed_child"
        if e.status is EdgeStatus.TENTATIVE and e.evidence_score > 0.0:
            return "carrier_gate loser_tentative_child"
    return ""


def _ball_pairs(points: np.ndarray, radius: np.ndarray, p: float) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs ``(i, j)``, ``i ≠ j``, of the points ``j`` within ``radius[i]`` of point ``i``
    (Minkowski ``p`` norm), through a k-d tree."""
    n = len(points)
    hits = cKDTree(points).query_ball_point(points, radius, p=p, return_sorted=False)
    sizes = np.fromiter((len(h) for h in hits), dtype=np.int64, count=n)
    j = np.fromiter(itertools.chain.from_iterable(hits), dtype=np.int64, count=int(sizes.sum()))
    i = np.repeat(np.arange(n, dtype=np.int64), sizes)
    keep = i != j
    return i[keep], j[keep]


def _near_pairs(state: MapState) -> tuple[list[str], np.ndarray, list[str]]:
    """A superset of the node pairs whose world EMA geometry the pre-test of
    :func:`_certain_geometry_rejects` keeps, without looking at the ledger.

    The pre-test keeps a pair when its IoU may exceed ``iou_merge`` (> 0: the boxes intersect, so
    on every axis the box centres are closer than the sum of the half extents, at most twice the
    larger one's) or its centroid distance may be below the smaller half-diagonal (each centroid lies
    in the other's ball of its half-diagonal). Both are ball queries of a k-d tree, with a slack far
    above rounding. Returns (node ids, pair codes ``i · n + j`` into them, ids of nodes whose
    geometry is not finite, which the caller treats apart).
    """
    ids = [
        nid
        for nid, n in state.nodes.items()
        if n.box_min_world_est is not None and n.box_max_world_est is not None
    ]
    if not ids:
        return [], np.zeros(0, dtype=np.int64), []
    nodes = [state.nodes[nid] for nid in ids]
    lo = np.array([n.box_min_world_est for n in nodes], dtype=np.float64).reshape(-1, 3)
    hi = np.array([n.box_max_world_est for n in nodes], dtype=np.float64).reshape(-1, 3)
    c = 0.5 * (lo + hi)
    has_c = [k for k, n in enumerate(nodes) if n.centroid_world_est is not None]
    if has_c:
        c[has_c] = np.array([nodes[k].centroid_world_est for k in has_c], dtype=np.float64).reshape(-1, 3)
    role = np.array([n.role.value for n in nodes])
    finite = np.isfinite(lo).all(axis=1) & np.isfinite(hi).all(axis=1) & np.isfinite(c).all(axis=1)
    odd = [ids[k] for k in np.flatnonzero(~finite).tolist()]
    if odd:
        keep = np.flatnonzero(finite)
        ids = [ids[k] for k in keep.tolist()]
        lo, hi, c, role = lo[keep], hi[keep], c[keep], role[keep]
    if len(ids) < 2:
        return ids, np.zeros(0, dtype=np.int64), odd
    n, slack = len(ids), 1e-6
    half_ext = np.clip(0.5 * (hi - lo), 0.0, None).max(axis=1)
    i, j = _ball_pairs(0.5 * (lo + hi), 2.0 * half_ext * (1.0 + slack) + slack, np.inf)
    meet = ((lo[i] <= hi[j] + slack) & (lo[j] <= hi[i] + slack)).all(axis=1)
    boxes = np.minimum(i, j)[meet] * n + np.maximum(i, j)[meet]
    radius = 0.5 * np.sqrt(((hi - lo) ** 2).sum(axis=1)) * (1.0 + slack) + slack
    i, j = _ball_pairs(c, radius, 2.0)
    mutual = np.sqrt(((c[i] - c[j]) ** 2).sum(axis=1)) <= radius[j]
    balls = np.minimum(i, j)[mutual] * n + np.maximum(i, j)[mutual]
    codes = np.unique(np.concatenate([boxes, balls]))
    # the pre-test itself, with a slack a hundred times its own: what it keeps, this keeps
    i, j = codes // n, codes % n
    reject = _certain_rejects(lo, hi, c, role, i, j, state.cfg.consolidation.iou_merge, 100.0 * _GEOM_EPS)
    return ids, codes[~reject], odd


#: Ledger pairs per node above which the spatial search is cheaper than the pre-test of every ledger
#: pair (both give the same pairs; measured: about 30 µs per node against 1.5 µs per ledger pair).
_SPATIAL_PAIRS_PER_NODE = 24


def _possible_pairs(state: MapState) -> set[tuple[str, str]]:
    """A superset of the ledger pairs (both nodes present) that the pre-test does not reject.

    Every other ledger pair fails both merge paths for certain, so :func:`consolidate` visits it
    only to mark it as seen. The ledger holds every projectable same-role pair of every frame and
    grows without bound; once it holds :data:`_SPATIAL_PAIRS_PER_NODE` pairs per node (and with a
    positive IoU threshold) the pairs come from a spatial search over the nodes
    (:func:`_near_pairs`) looked up in the ledger, otherwise from the pre-test of every ledger pair.
    """
    ledger = state.competition
    cc = state.cfg.consolidation
    if (
        cc.iou_merge - _GEOM_EPS <= 0.0
        or not isinstance(ledger, PairLedger)
        or len(ledger) < _SPATIAL_PAIRS_PER_NODE * len(state.nodes)
    ):
        pairs = sorted(ledger)
        present = [p for p in pairs if p[0] in state.nodes and p[1] in state.nodes]
        return set(present) - _certain_geometry_rejects(state, present)
    ids, codes, odd = _near_pairs(state)
    n = len(ids)
    known = ledger.keys()  # one view: membership tests at dict speed
    out: set[tuple[str, str]] = set()
    for a, b in zip((codes // n).tolist(), (codes % n).tolist(), strict=True):
        x, y = ids[a], ids[b]
        key = (x, y) if x < y else (y, x)
        if key in known:
            out.add(key)
    for nid in odd:  # non-finite geometry: the pre-test keeps every pair with a boxed node
        for key in ledger.keys_of(nid):
            if key[0] in state.nodes and key[1] in state.nodes:
                out.add(key)
    return out - _certain_geometry_rejects(state, sorted(out))


def consolidate(state: MapState, frame: int, rec: FrameRecords) -> list[tuple[str, str, str]]:
    """Merge competition duplicates (mapper.md §10.1); returns (survivor, loser, path) per merge.

    For every ledger pair with a competition count ≥ 1 (neither a cabinet aggregate): reject it if
    the two nodes were ever co-visible (share an observed frame); on the world EMA boxes, merge when
    the 3D IoU exceeds ``iou_merge`` (``iou_merge``) or, for a same-role pair only, when the centroid
    distance is below the smaller half-diagonal (``distance_prune``); pick the survivor by
    :func:`survivor_order`; a C-C pair must also pass the carrier safety gate. Pairs are visited in
    key order; a pair whose node was merged earlier in the pass is seen through the survivor, once.

    Only the pairs that can merge are visited (:func:`_possible_pairs`, then every pair of a node
    once a merge touches it); the rest of the ledger is seen implicitly, in key order: a pair that is
    not visited is one that the full scan would have marked as seen and rejected.
    """
    cc = state.cfg.consolidation
    if not cc.enabled:
        return []
    ledger = state.competition
    merged_into: dict[str, str] = {}
    visited: set[tuple[str, str]] = set()
    out: list[tuple[str, str, str]] = []

    def resolve(n: str) -> str:
        while n in merged_into:
            n = merged_into[n]
        return n

    boxes: dict[str, _NodeBox] = {}

    def box(n: NodeTrack) -> _NodeBox:
        hit = boxes.get(n.node_id)
        if hit is None:
            hit = boxes[n.node_id] = _node_box(n)
        return hit

    possible = _possible_pairs(state)
    queue = sorted(possible)  # a heap: sorted is one
    queued = set(queue)
    done: set[tuple[str, str]] = set()  # pairs visited explicitly
    # the ledger keys of each node a merge touched, as they were before its first merge (a key
    # changes only through a merge of one of its nodes, so this is the pass's starting ledger)
    touched: dict[str, tuple[int, set[tuple[str, str]]]] = {}

    def in_start_ledger(k: tuple[str, str]) -> bool:
        ta, tb = touched.get(k[0]), touched.get(k[1])
        if ta is None and tb is None:
            return k in ledger
        first = ta if tb is None or (ta is not None and ta[0] <= tb[0]) else tb
        return k in first[1]

    def seen(k: tuple[str, str], raw: tuple[str, str]) -> bool:
        # the full scan marks every pair of the starting ledger before ``raw`` as seen, explicitly
        # or (a pair not visited here) as a certain reject
        if k in visited:
            return True
        return k < raw and k not in done and in_start_ledger(k)

    def touch(nid: str, raw: tuple[str, str]) -> None:
        if nid in touched:
            return
        keys = set(ledger.keys_of(nid)) if isinstance(ledger, PairLedger) else {k for k in ledger if nid in k}
        # the node's later pairs of the starting ledger (an earlier merge may have added some)
        later = [k for k in keys if k > raw and k not in queued and in_start_ledger(k)]
        touched[nid] = (len(touched), keys)
        for k in later:
            queued.add(k)
            heapq.heappush(queue, k)

    changed: set[str] = set()  # survivors of this pass, whose geometry the pre-test did not see
    while queue:
        raw = heapq.heappop(queue)
        done.add(raw)
        a_id, b_id = raw
        if a_id in merged_into or b_id in merged_into:
            a_id, b_id = resolve(a_id), resolve(b_id)
            key = (a_id, b_id) if a_id < b_id else (b_id, a_id)
        else:
            key = raw  # ledger keys are ordered pairs already
        if a_id == b_id or a_id not in state.nodes or b_id not in state.nodes or seen(key, raw):
            continue
        visited.add(key)
        if key not in possible and a_id not in changed and b_id not in changed:
            continue
        count = ledger.get(key, 0)  # merges move counts onto the survivor's pairs
        if count < 1:
            continue
        a, b = state.nodes[key[0]], state.nodes[key[1]]
        if a.origin in _AGGREGATE_ORIGINS or b.origin in _AGGREGATE_ORIGINS:
            continue
        ba, bb = box(a), box(b)
        if not ba.frames.isdisjoint(bb.frames):
            continue
        g = _pair_geometry(ba, bb)
        if g is None:
            continue
        if g.iou > cc.iou_merge:
            path = "iou_merge"
        elif a.role is b.role and g.dist_m < g.half_diag_m:
            path = "distance_prune"
        else:
            continue
        survivor, loser = survivor_order(state, a, b)
        if survivor.role is Role.C and loser.role is Role.C and _carrier_gate(state, survivor, loser, g):
            continue
        reason = f"{path} iou={g.iou:.3f} dist={g.dist_m:.3f} half_diag={g.half_diag_m:.3f} count={count}"
        touch(survivor.node_id, raw)
        touch(loser.node_id, raw)
        merge_nodes(state, survivor.node_id, loser.node_id, frame, reason, rec)
        merged_into[loser.node_id] = survivor.node_id
        boxes.pop(survivor.node_id, None)  # the merge changed its frames (and maybe its box)
        boxes.pop(loser.node_id, None)
        changed.add(survivor.node_id)
        out.append((survivor.node_id, loser.node_id, path))
    return out


# --------------------------------------------------------------------------------------------------
# orphan units and purges


def prune_orphans(state: MapState, frame: int, rec: FrameRecords) -> list[str]:
    """Delete stale orphan units that lost parent competitions (mapper.md §10.2); returns their ids.

    A unit goes when it has no edge that is committed and no remote edge at all (which subsumes the
    reference's "no strong remote edge"), at least ``orphan_min_losses`` parent-competition losses,
    it was last seen ``orphan_stale_frames`` or more frames before the newest frame of the
    recent-observation ring, its last loss margin is ≥ ``orphan_loss_margin``, and the node it lost to
    still exists with a quality ≥ ``orphan_quality_gap`` above its own. The reference also spares
    cabinet members; cabinet groups are not part of :class:`MapState`.
    """
    cc = state.cfg.consolidation
    if not cc.orphan_prune:
        return []
    newest = state.recent_obs[-1][0] if state.recent_obs else frame
    pruned = []
    for node in state.sorted_nodes():
        if node.role is not Role.U or node.node_id not in state.nodes:
            continue
        # cheap tests first: most units never lost a parent competition
        if node.parent_competition_losses < cc.orphan_min_losses:
            continue
        touching = state.edges.touching(node.node_id)
        if any(e.status is EdgeStatus.COMMITTED for e in touching):
            continue
        if any(e.edge_type is EdgeType.REMOTE for e in touching):
            continue
        if node.parent_competition_losses < cc.orphan_min_losses:
            continue
        if newest - node.last_seen_frame < cc.orphan_stale_frames:
            continue
        if node.last_loss_margin < cc.orphan_loss_margin:
            continue
        winner = state.nodes.get(node.last_loss_winner)
        if winner is None:
            continue
        gap = node_quality(state, winner) - node_quality(state, node)
        if gap < cc.orphan_quality_gap:
            continue
        reason = (
            f"orphan_u_prune losses={node.parent_competition_losses} margin={node.last_loss_margin:.3f} "
            f"winner={winner.node_id} quality_gap={gap:.3f} stale={newest - node.last_seen_frame}"
        )
        delete_node(state, node.node_id, frame, reason, rec)
        pruned.append(node.node_id)
    return pruned


def purge_labels(state: MapState, frame: int, rec: FrameRecords) -> list[str]:
    """Purge standard-origin nodes with a skip label and remote relations naming one (mapper.md §10.3).

    Nodes go through :func:`delete_node`; remote posteriors whose source or target label is a skip
    label are dropped together with their backlog entries. Returns the deleted node ids.
    """
    blocked = blocked_labels(state.cfg.skip_labels)
    if not blocked:
        return []
    gone = []
    for node in state.sorted_nodes():
        if node.origin == "standard" and norm_text(node.label) in blocked:
            delete_node(state, node.node_id, frame, f"purge_label {node.label}", rec)
            gone.append(node.node_id)
    for key in sorted(state.remote_posteriors):
        post = state.remote_posteriors[key]
        if post.src_label in blocked or post.dst_label in blocked:
            del state.remote_posteriors[key]
    for key in sorted(state.backlog):
        if any(e.src_label in blocked or e.dst_label in blocked for e in state.backlog[key]):
            state.backlog[key] = [
                e for e in state.backlog[key] if e.src_label not in blocked and e.dst_label not in blocked
            ]
            if not state.backlog[key]:
                del state.backlog[key]
    return gone
