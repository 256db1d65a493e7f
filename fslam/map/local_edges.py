"""Local relations: per-frame support, the temporal edge posterior, tentative and committed edges.

The paper (§ Temporal Functional-Edge Posterior and Graph Commitment) lifts the frame's detection-level
evidence B_t to node pairs through association, u_t(v_o ← v_u) = max η over the observations mapped to
the pair (Eq. 4), accumulates r_t = Σ u_s and commits v_o* = argmax r_t once it has sufficient support
and consistent recent best selections (Eq. 5); each child keeps one parent. ``reference/mapper.md`` §7
makes the commit rule concrete and adds owner modes, tentative, low-shot and rehydrated edges and
ownership arbitration; each is a named option of :class:`~fslam.map.config.LocalConfig`.

Schedule (mapper.md §1): every frame :func:`update_local_posteriors`, :func:`refresh_tentative_local_edges`,
:func:`prune_tentative`, :func:`rehydrate_oc_edges`; every keyframe :func:`commit_local_edges`. Edges
point child → parent. Every write, replacement, removal and refusal is an :class:`~fslam.msgs.EdgeEvent`
in ``rec.edge_events``; every posterior update a :class:`~fslam.msgs.LocalPosteriorUpdate` in
``rec.local_updates``.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import cast

import numpy as np

from fslam.map import cabinet
from fslam.map.config import EvidenceMode, LocalConfig
from fslam.map.consolidation import node_quality
from fslam.map.graph import PersistentEdge
from fslam.map.nodes import FrameObs, NodeTrack
from fslam.map.posterior import LocalParentPosterior, PosteriorCore
from fslam.map.state import FrameInput, FrameRecords, MapState
from fslam.msgs import (
    EdgeEvent,
    EdgeEventKind,
    EdgeRetention,
    EdgeStatus,
    EdgeType,
    LocalPosteriorUpdate,
    NodeObservation,
    RelationEvidence,
    Role,
)

__all__ = [
    "PREFER_CARRIER",
    "PairEvidence",
    "commit_local_edges",
    "forget_fresh",
    "note_changed",
    "note_fresh",
    "note_seen",
    "prune_tentative",
    "refresh_tentative_local_edges",
    "rehydrate_oc_edges",
    "update_local_posteriors",
]

#: The owner mode of a unit listed under a carrier (mapper.md §7.2).
PREFER_CARRIER = "prefer_carrier"

#: Window of the posterior's own switch test (``LocalParentPosterior.update``), reused by §7.5–7.6.
_SWITCH_WINDOW = 4

#: (child role, parent role) of each local edge type.
_EDGE_ROLES: dict[EdgeType, tuple[Role, Role]] = {
    EdgeType.OC: (Role.C, Role.O),
    EdgeType.CU: (Role.U, Role.C),
    EdgeType.OU: (Role.U, Role.O),
}


#: The edge type of each (child role, parent role), the inverse of :data:`_EDGE_ROLES`.
_EDGE_TYPE_OF: dict[tuple[Role, Role], EdgeType] = {roles: et for et, roles in _EDGE_ROLES.items()}


def _edge_type(child: Role, parent: Role) -> EdgeType | None:
    return _EDGE_TYPE_OF.get((child, parent))


def _finite(x: float) -> float:
    return float(x) if math.isfinite(x) else 0.0


def _edge_id(et: EdgeType, frame: int, child_det: int, parent_det: int) -> str:
    return f"{et.value}:{frame:06d}:{child_det}>{parent_det}"


@dataclass
class PairEvidence:
    """One frame's evidence for a (child node, parent node) pair: the maximum over its 2D edges.

    Attributes:
        parent: Parent node id.
        edge_type: O-C, C-U or O-U.
        frame: Frame of the evidence.
        child_det: Child detection of the edge with the largest support.
        parent_det: Its parent detection.
        eta: max η (paper Eq. 4).
        raw: max of the reference score before the bypass and owner penalties (mapper.md §7.1);
            -1 in the paper evidence mode, which never reads it.
        assign: max assignment strength.
        selected: Any edge of the pair was selected by the 2D rules.
        pass_thr: Any edge passed the box-containment threshold.
        mask: max mask containment (NaN read as 0).
        contain: max box containment.
        relation_text: Relation text of the edge with the largest support.
    """

    parent: str
    edge_type: EdgeType
    frame: int
    child_det: int
    parent_det: int
    eta: float = 0.0
    raw: float = 0.0
    assign: float = 0.0
    selected: bool = False
    pass_thr: bool = False
    mask: float = 0.0
    contain: float = 0.0
    relation_text: str = ""

    def strong(self, cfg: LocalConfig) -> bool:
        """Selected, or mask containment ≥ τ_mask, or box containment ≥ τ_box (mapper.md §3, §7.2)."""
        return self.selected or self.mask >= cfg.preferred_tau_mask or self.contain >= cfg.preferred_tau_box

    def evidence_strength(self, cfg: LocalConfig) -> float:
        """Edge-evidence strength of the low-shot rule (mapper.md §7.5)."""
        if self.selected or self.pass_thr or self.mask >= cfg.preferred_tau_mask:
            return 1.0
        if self.contain >= cfg.preferred_tau_box:
            return cfg.lowshot_contain_strength
        return 0.0

    def status_strength(self, cfg: LocalConfig) -> float:
        """max(assignment strength, edge-evidence strength)."""
        return max(self.assign, self.evidence_strength(cfg))


@dataclass
class _Child:
    """A matched U/C child node of this frame: its candidate parents and owner context."""

    node_id: str
    role: Role
    obs: NodeObservation
    cands: dict[str, PairEvidence] = field(default_factory=dict)
    preferred: set[str] = field(default_factory=set)
    fallback: set[str] = field(default_factory=set)


# ---- per-frame evidence (§7.1) ----------------------------------------------------------------------


def _box_area(b: tuple[float, float, float, float]) -> float:
    return max(0.0, b[2] - b[0]) * max(0.0, b[3] - b[1])


def _parent_geom(cfg: LocalConfig, child: FrameObs, parent: FrameObs) -> float:
    """G^p: the mean of the 2D overlap (intersection / smaller box) and the 3D containment term."""
    terms: list[float] = []
    cb = cast(NodeObservation, child.obs).box_xyxy
    pb = cast(NodeObservation, parent.obs).box_xyxy
    ac, ap = _box_area(cb), _box_area(pb)
    if ac > 0 and ap > 0:
        inter = _box_area((max(cb[0], pb[0]), max(cb[1], pb[1]), min(cb[2], pb[2]), min(cb[3], pb[3])))
        terms.append(inter / min(ac, ap))
    c = np.asarray(child.centroid_world, dtype=np.float64)
    lo = np.asarray(parent.box_min_world, dtype=np.float64)
    hi = np.asarray(parent.box_max_world, dtype=np.float64)
    # element-wise float comparisons in Python: the same IEEE values as the array expressions
    cl, lol, hil = c.tolist(), lo.tolist(), hi.tolist()
    if all(map(math.isfinite, cl)) and all(map(math.isfinite, lol)) and all(map(math.isfinite, hil)):
        e = cfg.geom_box_expand_m
        if all(x >= a - e for x, a in zip(cl, lol, strict=True)) and all(
            x <= b + e for x, b in zip(cl, hil, strict=True)
        ):
            terms.append(1.0)
        else:
            ext = float(np.linalg.norm(hi - lo))
            d = float(np.linalg.norm(c - np.asarray(parent.centroid_world, dtype=np.float64)))
            terms.append(max(0.0, 1.0 - min(1.0, d / ext)) if ext > 0 else 0.0)
    if not terms:
        return 0.0
    # np.mean of one or two floats, without the array round trip
    return terms[0] if len(terms) == 1 else (terms[0] + terms[1]) / 2


def _frame_children(state: MapState, fin: FrameInput) -> dict[str, _Child]:
    """Every matched U/C child node of the frame with its filtered candidate parents (mapper.md §7.1).

    Built once per frame: the first call after association stores the result in
    ``state.local_children`` and later calls with the same frame input reuse it (nothing in between
    changes a node; the result is only read).
    """
    cached = state.local_children
    if cached is not None and cached[0] is fin:
        return cached[1]
    children = _build_frame_children(state, fin)
    state.local_children = (fin, children)
    return children


def _build_frame_children(state: MapState, fin: FrameInput) -> dict[str, _Child]:
    cfg = state.cfg.local
    children: dict[str, _Child] = {}
    for fo in sorted(fin.observations, key=lambda o: int(cast(NodeObservation, o.obs).det_id)):
        track = state.nodes.get(fo.node_id) if fo.node_id else None
        if track is not None and track.role in (Role.C, Role.U) and fo.node_id not in children:
            children[fo.node_id] = _Child(fo.node_id, track.role, cast(NodeObservation, fo.obs))
    by_det = fin.by_det()
    for ev in fin.evidence:
        cf, pf = by_det.get(int(ev.child_det)), by_det.get(int(ev.parent_det))
        if cf is None or pf is None or not cf.node_id or not pf.node_id or cf.node_id == pf.node_id:
            continue
        child, parent = children.get(cf.node_id), state.nodes.get(pf.node_id)
        if child is None or parent is None or not ev.gate:
            continue
        if _EDGE_ROLES.get(ev.edge_type) != (child.role, parent.role):
            continue
        allowed = cast(NodeObservation, cf.obs).allowed_parents
        if allowed and parent.label not in allowed:
            continue
        _add_evidence(cfg, child, parent.node_id, ev, cf, pf, fin.frame)
    for child in children.values():
        _classify(state, child)
    return children


def _add_evidence(
    cfg: LocalConfig,
    child: _Child,
    parent_id: str,
    ev: RelationEvidence,
    cf: FrameObs,
    pf: FrameObs,
    frame: int,
) -> None:
    mask, contain = _finite(ev.mask_contain), _finite(ev.contain)
    eta = _finite(ev.eta)
    paper = cfg.evidence is EvidenceMode.PAPER
    # the reference score (and its G^p) is read only in the reference evidence mode
    raw = (
        -1.0
        if paper
        else cfg.w_selected * float(ev.selected)
        + cfg.w_mask * mask
        + cfg.w_box * contain
        + cfg.w_visible
        + cfg.w_geom * _parent_geom(cfg, cf, pf)
    )
    key = eta if paper else raw
    pe = child.cands.get(parent_id)
    if pe is None:
        pe = child.cands[parent_id] = PairEvidence(
            parent_id, ev.edge_type, frame, int(ev.child_det), int(ev.parent_det), eta=-1.0, raw=-1.0
        )
    best = pe.eta if paper else pe.raw
    if key > best:
        pe.child_det, pe.parent_det, pe.relation_text = (
            int(ev.child_det),
            int(ev.parent_det),
            ev.relation_text,
        )
    pe.eta, pe.raw = max(pe.eta, eta), max(pe.raw, raw)
    pe.assign = max(pe.assign, _finite(ev.assign_strength))
    pe.selected = pe.selected or bool(ev.selected)
    pe.pass_thr = pe.pass_thr or bool(ev.pass_thr)
    pe.mask, pe.contain = max(pe.mask, mask), max(pe.contain, contain)


def _classify(state: MapState, child: _Child) -> None:
    """Split the candidates into preferred and fallback parents by label (mapper.md §7.2)."""
    if child.role is Role.C:
        child.preferred = set(child.cands)
        return
    pref, fb = set(child.obs.preferred_parents), set(child.obs.fallback_parents)
    for p in sorted(child.cands):
        label = state.nodes[p].label
        if label in fb and label not in pref:
            child.fallback.add(p)
        elif not pref or label in pref:
            child.preferred.add(p)


def _recent_ok(cfg: LocalConfig, post: LocalParentPosterior | None, p: str) -> bool:
    if post is None:
        return False
    c = post.core
    w = cfg.preferred_recent_window
    return c.recent_support(p, w) >= cfg.preferred_min_recent and c.switches(w) <= cfg.preferred_max_switches


def _viable(state: MapState, cfg: LocalConfig, child: _Child, post: LocalParentPosterior | None) -> set[str]:
    """The child's viable preferred parents among this frame's candidates (mapper.md §7.2)."""
    if child.role is Role.C:
        return set(child.cands)
    out = set()
    carrier_only = child.obs.owner_mode == PREFER_CARRIER
    for p in sorted(child.preferred):
        if carrier_only and state.nodes[p].role is not Role.C:
            continue
        if child.cands[p].strong(cfg) or _recent_ok(cfg, post, p):
            out.add(p)
    return out


def _pool(cfg: LocalConfig, child: _Child, viable: set[str]) -> tuple[set[str], set[str]]:
    """(parents fed to this frame's update, parents dropped from the posterior) (mapper.md §7.2)."""
    everyone = set(child.cands)
    if not cfg.owner_modes:
        return everyone, set()
    if child.role is Role.U and child.obs.owner_mode:
        if child.obs.owner_mode == PREFER_CARRIER and viable:
            return set(viable), set(child.fallback)
        if child.fallback:
            return set(child.fallback), set()
    return (set(child.preferred) or everyone), set()


def _owner_penalty(cfg: LocalConfig, post: LocalParentPosterior | None, p: str) -> float:
    if post is None or not post.stable_parent or post.stable_parent == p:
        return 0.0
    return 1.0 if post.core.support(post.stable_parent) >= cfg.owner_full_support else cfg.owner_weak_factor


def _bypass(state: MapState, cfg: LocalConfig, child: _Child, viable: set[str], p: str) -> float:
    # a viable preferred parent that is p itself (prefer_object) is not bypassed
    hit = cfg.owner_modes and child.role is Role.U and state.nodes[p].role is Role.O and bool(viable - {p})
    return 1.0 if hit else 0.0


def _u_values(
    state: MapState,
    cfg: LocalConfig,
    child: _Child,
    post: LocalParentPosterior | None,
    viable: set[str],
) -> dict[str, float]:
    """u_t per candidate parent: max η (paper) or the penalised reference score."""
    out: dict[str, float] = {}
    for p in sorted(child.cands):
        pe = child.cands[p]
        if cfg.evidence is EvidenceMode.PAPER:
            out[p] = max(0.0, pe.eta)
        else:
            pen = cfg.w_bypass * _bypass(state, cfg, child, viable, p) + cfg.w_owner * _owner_penalty(
                cfg, post, p
            )
            out[p] = max(0.0, pe.raw - pen)
    return out


def _frame_support(
    state: MapState, cfg: LocalConfig, child: _Child, post: LocalParentPosterior | None
) -> tuple[dict[str, float], set[str]]:
    """This frame's support of the active pool (u > 0 only) and the parents to drop."""
    viable = _viable(state, cfg, child, post)
    u_all = _u_values(state, cfg, child, post, viable)
    pool, drop = _pool(cfg, child, viable)
    return {p: u_all[p] for p in sorted(pool) if u_all[p] > 0.0}, drop


# ---- posterior freshness ------------------------------------------------------------------------


def _freshest(post: LocalParentPosterior) -> int:
    """The newest frame among a posterior's update, support frames and stored evidence."""
    c = post.core
    f = c.last_update_frame
    for frames in c.support_frames.values():
        if frames:
            f = max(f, max(frames))
    for pe in post.last_evidence.values():
        if isinstance(pe, PairEvidence):
            f = max(f, pe.frame)
    return f


def note_fresh(state: MapState, child_id: str, frame: int | None = None) -> None:
    """Record that ``child_id``'s posterior may hold support or evidence as new as ``frame``.

    ``frame`` None recomputes the bound from the posterior itself (after a merge). Every change that
    adds support frames or evidence to a local posterior calls this; deletions call
    :func:`forget_fresh`.
    """
    post = state.local_posteriors.get(child_id)
    if post is None:
        forget_fresh(state, child_id)
        return
    f = _freshest(post) if frame is None else max(frame, state.local_fresh.get(child_id, frame))
    state.local_fresh[child_id] = f
    state.local_live.add(child_id)
    _commits(state).dirty.add(child_id)


def forget_fresh(state: MapState, child_id: str) -> None:
    """Drop a removed posterior from the freshness index (and its last commit)."""
    state.local_fresh.pop(child_id, None)
    state.local_live.discard(child_id)
    _commits(state).forget(child_id)


def _live_posteriors(state: MapState, frame: int) -> list[str]:
    """The children whose posterior has support or evidence within ``ttl_frames`` of ``frame``, sorted.

    No other posterior can write or propose an edge this frame: a tentative write needs a support
    frame of its parent at or after ``frame − ttl_frames`` and a low-shot candidate evidence that
    recent (:func:`_write_tentative`, :func:`_lowshot_candidate`), so visiting only these gives
    what visiting every posterior gives. The index is rebuilt from the posteriors when their number
    disagrees with it (posteriors made outside this module).
    """
    posts = state.local_posteriors
    if len(state.local_fresh) != len(posts):
        state.local_fresh.clear()
        state.local_live.clear()
        for cid in posts:
            note_fresh(state, cid)
    limit = frame - state.cfg.local.ttl_frames
    fresh = state.local_fresh
    stale = [cid for cid in state.local_live if fresh.get(cid, limit - 1) < limit]
    state.local_live.difference_update(stale)
    return sorted(cid for cid in state.local_live if cid in posts)


# ---- posterior update (§7.3–7.4) --------------------------------------------------------------------


def update_local_posteriors(state: MapState, fin: FrameInput, rec: FrameRecords) -> None:
    """Update the parent posterior of every matched U/C child node of the frame (mapper.md §7.1–7.4).

    Children without evidence are updated too (their scores decay and their top-1 history grows).
    With ``temporal_posterior`` off, the frame's best relation of each child is committed instead.
    """
    cfg = state.cfg.local
    children = _frame_children(state, fin)
    if not cfg.temporal_posterior:
        _commit_single_frame(state, fin, rec, children)
        return
    pairs: list[tuple[str, str]] = []
    for cid in sorted(children):
        child = children[cid]
        post = state.local_posteriors.get(cid)
        u, drop = _frame_support(state, cfg, child, post)
        if post is None:
            post = state.local_posteriors[cid] = LocalParentPosterior(
                cid, PosteriorCore(history_size=cfg.history, window_by_updates=cfg.recent_window_updates)
            )
        for p in sorted(drop):
            if p in post.core.scores or p in post.core.support_frames:
                post.drop_parent(p)
            post.last_evidence.pop(p, None)
        for p in u:
            if cfg.owner_modes and p in child.fallback:
                post.fallback.add(p)
            else:
                post.fallback.discard(p)
            post.last_evidence[p] = child.cands[p]
        post.owner_mode = child.obs.owner_mode
        note_fresh(state, cid, fin.frame)
        post.update(
            fin.frame,
            u,
            decay=cfg.decay,
            min_support=cfg.min_support_frames,
            recent_frames=cfg.recent_frames,
            stable_margin=cfg.stable_margin,
            latest_margin_div=cfg.latest_margin_div,
            max_switches=cfg.max_switches,
        )
        # every pair of parents in one posterior competes (§7.4); counted in one batch below
        pairs.extend(itertools.combinations(sorted(post.core.scores), 2))
        rec.local_updates.append(_posterior_record(cfg, post, u))
    if pairs:
        state.competition.bump(pairs)  # ``note_competition`` of each pair (distinct, ordered keys)
    _commits(state).seen.update(fo.node_id for fo in fin.observations if fo.node_id)


def _posterior_record(
    cfg: LocalConfig, post: LocalParentPosterior, u: dict[str, float]
) -> LocalPosteriorUpdate:
    c = post.core
    parents = tuple(sorted(set(c.scores) | set(u)))
    return LocalPosteriorUpdate(
        child=post.child_id,
        parents=parents,
        u=np.array([u.get(p, 0.0) for p in parents], dtype=np.float64),
        r=np.array([c.scores.get(p, 0.0) for p in parents], dtype=np.float64),
        support_frames=np.array([c.support(p) for p in parents], dtype=np.int32),
        top1=c.top1 or "",
        top2=c.top2 or "",
        margin=c.margin,
        latest_margin=c.latest_margin,
        stable_parent=post.stable_parent,
        stable=post.stable_now,
        commit_ready=_commit_ready(cfg, post),
        switches=c.switches(_SWITCH_WINDOW),
        ambiguity=post.ambiguity,
    )


def _commit_ready(cfg: LocalConfig, post: LocalParentPosterior) -> bool:
    return post.commit_ready(margin=cfg.unresolved_margin, frames=cfg.unresolved_frames)


# ---- edges and events -------------------------------------------------------------------------------


def _emit(
    rec: FrameRecords,
    edge: PersistentEdge,
    kind: EdgeEventKind,
    reason: str,
    status: EdgeStatus | None = None,
) -> None:
    rec.edge_events.append(
        EdgeEvent(
            edge_id=edge.edge_id,
            src=edge.src,
            dst=edge.dst,
            edge_type=edge.edge_type,
            kind=kind,
            status=status or edge.status,
            retention=edge.retention,
            reason=reason,
            support=edge.evidence_score,
            margin=edge.margin,
            relation_text=edge.relation_text,
        )
    )


def _relation_text(state: MapState, et: EdgeType, child: str, parent: str, fallback: str) -> str:
    return state.relation_text(str(et), state.nodes[child].label, state.nodes[parent].label) or fallback


def _posterior_edge(
    state: MapState,
    post: LocalParentPosterior,
    p: str,
    et: EdgeType,
    *,
    status: EdgeStatus,
    retention: EdgeRetention,
    committed_kf: int,
    source: str,
) -> PersistentEdge:
    """The edge child → ``p`` from the posterior's statistics, its id from the pair's latest evidence."""
    cfg = state.cfg.local
    c = post.core
    frames = c.support_frames.get(p) or [c.last_update_frame]
    others = [s for q, s in c.scores.items() if q != p]
    score = c.scores.get(p, 0.0)
    pe = post.last_evidence.get(p)
    if isinstance(pe, PairEvidence):
        edge_id, text = _edge_id(et, pe.frame, pe.child_det, pe.parent_det), pe.relation_text
    else:
        edge_id, text = f"{et.value}:{frames[-1]:06d}:{post.child_id}>{p}", ""
    return PersistentEdge(
        edge_id=edge_id,
        src=post.child_id,
        dst=p,
        edge_type=et,
        relation_text=_relation_text(state, et, post.child_id, p, text),
        status=status,
        retention=retention,
        committed_kf=committed_kf,
        support_count=c.support(p),
        evidence_score=score,
        first_seen_frame=frames[0],
        last_seen_frame=frames[-1],
        last_update_source=source,
        margin=score - (max(others) if others else 0.0),
        latest_margin=c.latest_margin,
        recent_support_count=c.recent_support(p, cfg.recent_frames),
        switch_count=c.switches(_SWITCH_WINDOW),
    )


def _upsert(state: MapState, rec: FrameRecords, edge: PersistentEdge, reason: str) -> None:
    """Upsert by the store's rank rules (mapper.md §8.2) and log what happened."""
    old = state.edges.local.get(edge.src)
    res = state.edges.upsert_local(edge)
    if res.action == "added":
        _emit(rec, res.edge, EdgeEventKind.TENTATIVE, reason)
    elif res.action == "merged":
        if res.edge != old:
            _emit(rec, res.edge, EdgeEventKind.TENTATIVE, reason)
    elif res.action == "replaced":
        prev = cast(PersistentEdge, res.previous)
        _emit(rec, res.edge, EdgeEventKind.REPLACE, f"{reason}; replaces {prev.dst} ({prev.edge_id})")
    else:
        _emit(
            rec,
            edge,
            EdgeEventKind.BLOCKED,
            f"{reason}: the existing {res.edge.status} edge to {res.edge.dst} ranks higher",
        )


def _force(state: MapState, rec: FrameRecords, edge: PersistentEdge, reason: str) -> None:
    """Set the child's edge regardless of rank (commits, low-shot survivors, the ablation) and log it."""
    old = state.edges.local.get(edge.src)
    prev = state.edges.force_local(edge)
    new = state.edges.local[edge.src]
    kind = EdgeEventKind.COMMIT if new.status is EdgeStatus.COMMITTED else EdgeEventKind.TENTATIVE
    if prev is not None:
        _emit(rec, new, EdgeEventKind.REPLACE, f"{reason}; replaces {prev.dst} ({prev.edge_id})")
    elif old is None or new.status is not old.status or new.retention is not old.retention:
        # support refreshes of an unchanged edge are on /map/edge_posterior, not events
        _emit(rec, new, kind, reason)


# ---- the ablation: commit the best single-frame relation ---------------------------------------------


def _commit_single_frame(
    state: MapState, fin: FrameInput, rec: FrameRecords, children: dict[str, _Child]
) -> None:
    """ "w/o temporal edge posterior": each child's largest u_t of this frame is committed at once."""
    cfg = state.cfg.local
    kf = fin.new_kf_id if fin.new_kf_id >= 0 else fin.kf_id
    for cid in sorted(children):
        child = children[cid]
        u, _ = _frame_support(state, cfg, child, None)
        if not u:
            continue
        ranked = sorted(u.items(), key=lambda kv: (-kv[1], kv[0]))
        p, best = ranked[0]
        latest = best - (ranked[1][1] if len(ranked) > 1 else 0.0)
        pe = child.cands[p]
        edge = PersistentEdge(
            edge_id=_edge_id(pe.edge_type, fin.frame, pe.child_det, pe.parent_det),
            src=cid,
            dst=p,
            edge_type=pe.edge_type,
            relation_text=_relation_text(state, pe.edge_type, cid, p, pe.relation_text),
            status=EdgeStatus.COMMITTED,
            retention=EdgeRetention.TTL,
            committed_kf=kf,
            support_count=1,
            evidence_score=best,
            first_seen_frame=fin.frame,
            last_seen_frame=fin.frame,
            last_update_source="single_frame_commit",
            margin=latest,
            latest_margin=latest,
            recent_support_count=1,
            switch_count=0,
        )
        _force(state, rec, edge, "single_frame_commit")


# ---- ownership (§7.8) and owner skip rules -----------------------------------------------------------


def _role(state: MapState, node_id: str) -> Role | None:
    t = state.nodes.get(node_id)
    return t.role if t is not None else None


def _recent_carriers(
    state: MapState, cfg: LocalConfig, post: LocalParentPosterior, *, preferred: bool
) -> bool:
    """A carrier parent with ≥ preferred_min_recent support in the recent window (a non-fallback one)."""
    c = post.core
    for p in sorted(c.scores):
        if _role(state, p) is not Role.C or (preferred and p in post.fallback):
            continue
        if c.recent_support(p, cfg.preferred_recent_window) >= cfg.preferred_min_recent and (
            not preferred or c.switches(cfg.preferred_recent_window) <= cfg.preferred_max_switches
        ):
            return True
    return False


def _skip_ou(state: MapState, cfg: LocalConfig, post: LocalParentPosterior, child: _Child | None) -> bool:
    """U → O candidates are skipped under a viable preferred carrier or a recent viable carrier (§7.5)."""
    if not cfg.owner_modes or _role(state, post.child_id) is not Role.U:
        return False
    mode = child.obs.owner_mode if child is not None else post.owner_mode
    if mode == PREFER_CARRIER:
        if child is not None and _viable(state, cfg, child, post):
            return True
        if child is None and _recent_carriers(state, cfg, post, preferred=True):
            return True
    return _recent_carriers(state, cfg, post, preferred=False)


def _arbitrate(
    state: MapState,
    cfg: LocalConfig,
    post: LocalParentPosterior,
    et: EdgeType,
    child: _Child | None,
    parent: str = "",
) -> str:
    """Ownership arbitration (mapper.md §7.8): why an O-U or a cabinet member's O-C claim is refused."""
    if et is EdgeType.OC and parent and state.cfg.cabinet.enabled:
        pe = child.cands.get(parent) if child is not None else post.last_evidence.get(parent)
        return cabinet.claim_conflict(
            state, post.child_id, parent, pe if isinstance(pe, PairEvidence) else None
        )
    if not cfg.ownership_arbitration or et is not EdgeType.OU:
        return ""
    if child is not None:
        for p in sorted(child.cands):
            pe = child.cands[p]
            if pe.edge_type is EdgeType.CU and pe.strong(cfg):
                return f"ownership: strong C-U evidence to {p} this frame"
    cur = state.edges.local.get(post.child_id)
    if cur is not None and cur.edge_type is EdgeType.CU:
        return f"ownership: C-U edge to {cur.dst}"
    c = post.core
    for q in (post.stable_parent, c.top1):
        if (
            q
            and _role(state, q) is Role.C
            and c.support(q) >= cfg.tentative_min_support
            and c.recent_support(q, cfg.preferred_recent_window) >= cfg.preferred_min_recent
        ):
            return f"ownership: carrier {q} claims the unit"
    return ""


# ---- tentative edges (§7.5) -------------------------------------------------------------------------


def _active_parent(
    state: MapState, cfg: LocalConfig, post: LocalParentPosterior, child: _Child | None
) -> str | None:
    """The active parent of a posterior (``_select_active_local_parent_candidate``), or None."""
    c = post.core
    top = c.top1
    crole = _role(state, post.child_id)
    if top is None or crole is None or c.switches(_SWITCH_WINDOW) > cfg.tentative_max_switches:
        return None
    top_recent = c.recent_support(top, cfg.recent_frames)
    skip_ou: bool | None = None  # decided at the first O-U candidate (the test reads, never writes)
    best: tuple[tuple[int, float, float, int, bool], str] | None = None
    for p in sorted(c.scores):
        prole = _role(state, p)
        et = _EDGE_TYPE_OF.get((crole, prole)) if prole is not None else None
        if et is None:
            continue
        if et is EdgeType.OU:
            if skip_ou is None:
                skip_ou = _skip_ou(state, cfg, post, child)
            if skip_ou:
                continue
        sup, recent = c.support(p), c.recent_support(p, cfg.recent_frames)
        if sup < cfg.tentative_min_support or recent < cfg.tentative_min_recent:
            continue
        assign = child.cands[p].assign if child is not None and p in child.cands else 0.0
        if p == top:
            ok = c.margin >= cfg.tentative_margin or assign > 0 or c.top2 is None
        else:
            window = max(cfg.tentative_alt_window, cfg.stable_margin)
            ok = (top_recent < cfg.tentative_min_recent or recent > top_recent) and (
                c.scores[top] - c.scores[p] <= window or assign > 0
            )
        key = (recent, assign, c.scores[p], sup, p == top)
        if ok and (best is None or key > best[0]):
            best = (key, p)
    return best[1] if best is not None else None


def refresh_tentative_local_edges(state: MapState, fin: FrameInput, rec: FrameRecords) -> None:
    """Tentative TTL edges from the posteriors' active parents, else low-shot edges (mapper.md §7.5)."""
    cfg = state.cfg.local
    if not cfg.temporal_posterior:
        return
    children = _frame_children(state, fin)
    lowshot: list[_LowShot] = []
    for cid in _live_posteriors(state, fin.frame):
        post = state.local_posteriors[cid]
        if cid not in state.nodes:
            continue
        child = children.get(cid)
        p = _active_parent(state, cfg, post, child)
        if p is not None:
            if cfg.tentative:
                _write_tentative(state, fin, rec, post, child, p)
        elif cfg.lowshot:
            ls = _lowshot_candidate(state, cfg, post, child, fin.frame, rec)
            if ls is not None:
                lowshot.append(ls)
    for ls in _arbitrate_siblings(state, cfg, lowshot, rec):
        _write_lowshot(state, cfg, rec, ls, children.get(ls.child))


def _write_tentative(
    state: MapState,
    fin: FrameInput,
    rec: FrameRecords,
    post: LocalParentPosterior,
    child: _Child | None,
    p: str,
    reason: str = "tentative_posterior",
) -> None:
    cfg = state.cfg.local
    frames = post.core.support_frames.get(p)
    # an edge whose last evidence is already past the TTL would be pruned in this same frame
    if not frames or frames[-1] < fin.frame - cfg.ttl_frames:
        return
    et = cast(EdgeType, _edge_type(state.nodes[post.child_id].role, state.nodes[p].role))
    edge = _posterior_edge(
        state,
        post,
        p,
        et,
        status=EdgeStatus.TENTATIVE,
        retention=EdgeRetention.TTL,
        committed_kf=-1,
        source=reason,
    )
    old = state.edges.local.get(post.child_id)
    if (
        old is not None
        and old.status is EdgeStatus.TENTATIVE
        and old.dst != p
        and edge.recent_support_count <= old.recent_support_count
        and edge.support_count <= old.support_count
        and edge.margin < old.margin + cfg.tentative_replace_margin
    ):
        _emit(rec, edge, EdgeEventKind.BLOCKED, f"{reason}: does not beat the tentative edge to {old.dst}")
        return
    why = _arbitrate(state, cfg, post, et, child, p)
    if why:
        _emit(rec, edge, EdgeEventKind.BLOCKED, f"{reason}: {why}")
        return
    _upsert(state, rec, edge, reason)


# ---- low-shot edges and sibling arbitration ----------------------------------------------------------


@dataclass(frozen=True)
class _LowShot:
    child: str
    parent: str
    edge: PersistentEdge
    evidence: PairEvidence
    score: float


def _lowshot_min_strength(cfg: LocalConfig, et: EdgeType) -> float:
    return {EdgeType.OC: cfg.lowshot_oc, EdgeType.CU: cfg.lowshot_cu, EdgeType.OU: cfg.lowshot_ou}[et]


def _lowshot_candidate(
    state: MapState,
    cfg: LocalConfig,
    post: LocalParentPosterior,
    child: _Child | None,
    frame: int,
    rec: FrameRecords,
) -> _LowShot | None:
    """A single-frame edge to the top-1 with strong evidence (mapper.md §7.5), or None.

    The top-1's latest evidence may come from an earlier frame (never co-visible siblings are never
    candidates in the same frame), but not from before the TTL window.
    """
    c = post.core
    p = c.top1
    pe = post.last_evidence.get(p) if p is not None else None
    if p is None or not isinstance(pe, PairEvidence) or p not in state.nodes:
        return None
    if pe.frame < frame - cfg.ttl_frames:
        return None
    et = pe.edge_type
    if _edge_type(state.nodes[post.child_id].role, state.nodes[p].role) is not et:
        return None
    if c.support(p) < (cfg.lowshot_ou_min_support if et is EdgeType.OU else 1):
        return None
    strength = pe.status_strength(cfg)
    if strength < _lowshot_min_strength(cfg, et):
        return None
    if child is not None:
        n_strong = sum(1 for q in child.cands.values() if q.edge_type is et and q.strong(cfg))
        if n_strong > cfg.lowshot_max_strong_parents:
            return None
        viable = _viable(state, cfg, child, post)
        if _bypass(state, cfg, child, viable, p) > 0:
            return None
    elif et is EdgeType.OU and _skip_ou(state, cfg, post, None):
        return None
    if _owner_penalty(cfg, post, p) > 0:
        return None
    edge = _posterior_edge(
        state,
        post,
        p,
        et,
        status=EdgeStatus.TENTATIVE,
        retention=EdgeRetention.UNTIL_CONTRADICTED,
        committed_kf=-1,
        source="lowshot",
    )
    risk = _sibling_risk(state, cfg, post.child_id, p)
    if risk is not None:
        sib, gap = risk
        _note_loss(state, post.child_id, sib, gap)
        _emit(
            rec,
            edge,
            EdgeEventKind.BLOCKED,
            f"lowshot: sibling-duplicate risk with {sib} (quality gap {gap:.2f})",
        )
        return None
    quality = node_quality(state, state.nodes[post.child_id])
    w = cfg.sibling_w_signal
    signal = min(
        1.0, w[0] * pe.selected + w[1] * pe.pass_thr + w[2] * (pe.assign > 0) + w[3] * pe.strong(cfg)
    )
    score = (
        cfg.sibling_w_strength * strength
        + signal
        + cfg.sibling_w_quality * min(quality / 10.0, 1.0)
        + cfg.sibling_w_support * min(edge.support_count, 3)
        + cfg.sibling_w_recent * min(edge.recent_support_count, 3)
        + cfg.sibling_w_margin * min(edge.margin, 2.0)
        + cfg.sibling_w_latest * min(edge.latest_margin, 1.0)
        - cfg.sibling_w_switch * edge.switch_count
    )
    return _LowShot(post.child_id, p, edge, pe, score)


def _covisible(a: NodeTrack, b: NodeTrack) -> bool:
    return bool(set(a.observed_frames) & set(b.observed_frames))


def _note_loss(state: MapState, loser: str, winner: str, margin: float) -> None:
    t = state.nodes[loser]
    t.parent_competition_losses += 1
    t.last_loss_margin = float(margin)
    t.last_loss_winner = winner
    state.note_competition(winner, loser, parent=True)


def _arbitrate_siblings(
    state: MapState, cfg: LocalConfig, cands: list[_LowShot], rec: FrameRecords
) -> list[_LowShot]:
    """Unstable-sibling arbitration of low-shot candidates (mapper.md §7.5); returns the survivors."""
    if not cfg.sibling_arbitration:
        return cands
    groups: dict[tuple[str, str, str, str], list[_LowShot]] = {}
    for ls in cands:
        t = state.nodes[ls.child]
        groups.setdefault((ls.parent, ls.edge.edge_type.value, t.role.value, t.label), []).append(ls)
    out: list[_LowShot] = []
    for key in sorted(groups):
        members = sorted(groups[key], key=lambda m: (-m.score, m.child))
        tracks = [state.nodes[m.child] for m in members]
        names = {m.child for m in members}
        committed_sibling = any(
            e.status is EdgeStatus.COMMITTED
            and e.src not in names
            and e.src in state.nodes
            and state.nodes[e.src].role.value == key[2]
            and state.nodes[e.src].label == key[3]
            for e in state.edges.children_of(key[0])
        )
        if (
            len(members) == 1
            or any(_covisible(a, b) for a, b in itertools.combinations(tracks, 2))
            or committed_sibling
            or members[0].score - members[1].score < cfg.sibling_margin
        ):
            out.extend(members)
            continue
        best = members[0]
        out.append(best)
        for m in members[1:]:
            gap = best.score - m.score
            _note_loss(state, m.child, best.child, gap)
            _emit(
                rec,
                m.edge,
                EdgeEventKind.BLOCKED,
                f"lowshot: unstable sibling of {best.child} (gap {gap:.2f})",
            )
    return sorted(out, key=lambda m: m.child)


def _write_lowshot(
    state: MapState, cfg: LocalConfig, rec: FrameRecords, ls: _LowShot, child: _Child | None
) -> None:
    old = state.edges.local.get(ls.child)
    if old is not None and old.status is EdgeStatus.COMMITTED and old.dst == ls.parent:
        return  # already committed to this parent: a low-shot write adds nothing
    if old is not None and old.dst != ls.parent:
        if old.status is EdgeStatus.COMMITTED:
            _emit(rec, ls.edge, EdgeEventKind.BLOCKED, f"lowshot: committed edge to {old.dst}")
            return
        if old.margin >= ls.edge.margin and not ls.evidence.selected:
            _emit(rec, ls.edge, EdgeEventKind.BLOCKED, f"lowshot: tentative edge to {old.dst} has the margin")
            return
    why = _arbitrate(state, cfg, state.local_posteriors[ls.child], ls.edge.edge_type, child, ls.parent)
    if why:
        _emit(rec, ls.edge, EdgeEventKind.BLOCKED, f"lowshot: {why}")
        return
    _force(state, rec, ls.edge, "lowshot")


def _sibling_risk(state: MapState, cfg: LocalConfig, cid: str, p: str) -> tuple[str, float] | None:
    """A committed, never co-visible same-role same-label sibling under ``p`` that looks like a duplicate."""
    me = state.nodes[cid]
    q_me: float | None = None
    for e in state.edges.children_of(p):
        sib = state.nodes.get(e.src)
        if e.src == cid or e.status is not EdgeStatus.COMMITTED or sib is None:
            continue
        if sib.role is not me.role or sib.label != me.label or _covisible(sib, me):
            continue
        if q_me is None:
            q_me = node_quality(state, state.nodes[cid])
        gap = node_quality(state, sib) - q_me
        if gap >= cfg.sibling_quality_gap or (gap >= 0 and _close(state, cfg, me, sib)):
            return sib.node_id, gap
    return None


def _readout(state: MapState, t: NodeTrack) -> tuple[np.ndarray | None, tuple[np.ndarray, np.ndarray] | None]:
    src = state.geom_source(t)
    return t.predict_centroid_world(state.poses, src), t.world_box(state.poses, src)


def _close(state: MapState, cfg: LocalConfig, a: NodeTrack, b: NodeTrack) -> bool:
    """Centroids within the role's distance, or 3D overlap / IoU above their thresholds (§7.5)."""
    ca, ba = _readout(state, a)
    cb, bb = _readout(state, b)
    if (
        ca is not None
        and cb is not None
        and float(np.linalg.norm(ca - cb)) <= cfg.sibling_close_m.get(a.role)
    ):
        return True
    if ba is None or bb is None:
        return False
    inter = float(np.prod(np.clip(np.minimum(ba[1], bb[1]) - np.maximum(ba[0], bb[0]), 0.0, None)))
    va, vb = float(np.prod(ba[1] - ba[0])), float(np.prod(bb[1] - bb[0]))
    if min(va, vb) > 0 and inter / min(va, vb) >= cfg.sibling_close_overlap:
        return True
    union = va + vb - inter
    return union > 0 and inter / union >= cfg.sibling_close_iou


# ---- rehydration (§7.6), TTL prune, commit (§7.7) -----------------------------------------------------


def rehydrate_oc_edges(state: MapState, fin: FrameInput, rec: FrameRecords) -> None:
    """Recreate missing O-C edges of carriers from their posteriors as tentative TTL edges (§7.6)."""
    cfg = state.cfg.local
    if not cfg.temporal_posterior or not cfg.rehydrate_oc:
        return
    children = _frame_children(state, fin)
    for cid in _live_posteriors(state, fin.frame):
        if _role(state, cid) is not Role.C or cid in state.edges.local:
            continue
        post = state.local_posteriors[cid]
        c = post.core
        active = _active_parent(state, cfg, post, children.get(cid))
        p = active or (post.stable_parent if post.stable_parent in c.scores else "") or c.top1
        if not p or _role(state, p) is not Role.O:
            continue
        if (
            c.support(p) < cfg.tentative_min_support
            or c.recent_support(p, cfg.recent_frames) < cfg.tentative_min_recent
            or c.switches(_SWITCH_WINDOW) > cfg.max_switches
            or not (active is not None or c.margin >= cfg.tentative_margin or c.top2 is None)
        ):
            continue
        _write_tentative(state, fin, rec, post, children.get(cid), p, reason="rehydrate_oc")


def prune_tentative(state: MapState, frame: int, rec: FrameRecords) -> None:
    """Drop tentative TTL edges whose last evidence is older than ``ttl_frames`` (mapper.md §8.2).

    Committed and ``until_contradicted`` edges are kept. The store's prune covers remote edges too.
    """
    ttl = state.cfg.local.ttl_frames
    for e in state.edges.prune_ttl(frame, ttl):
        _emit(
            rec,
            e,
            EdgeEventKind.EXPIRE,
            f"ttl: last evidence at frame {e.last_seen_frame} < {frame} - {ttl}",
            status=EdgeStatus.REMOVED,
        )


def commit_local_edges(state: MapState, kf_id: int, frame: int, rec: FrameRecords) -> None:
    """Commit every commit-ready stable parent (mapper.md §7.7), replacing the child's previous edge.

    ``frame`` is the frame of the commit pass: every frame by default (the paper commits a relation
    once its posterior is ready), every keyframe with ``map.commit_keyframes_only`` (the reference).
    Commits happen only here.

    Only the children whose decision may differ from the last call are visited (:class:`_Commits`);
    the others would write the edge they wrote then, which changes nothing and logs nothing.
    """
    cfg = state.cfg.local
    if not cfg.temporal_posterior:
        return
    commits = _commits(state)
    for cid in commits.todo(state):
        post = state.local_posteriors[cid]
        p = post.stable_parent
        if not p or not _commit_ready(cfg, post):
            commits.record(state, cid, post)
            continue
        crole, prole = _role(state, cid), _role(state, p)
        et = _edge_type(crole, prole) if crole is not None and prole is not None else None
        if et is None:
            commits.record(state, cid, post)
            continue
        edge = _posterior_edge(
            state,
            post,
            p,
            et,
            status=EdgeStatus.COMMITTED,
            retention=EdgeRetention.TTL,
            committed_kf=kf_id,
            source="stable_commit",
        )
        why = ""
        if et is EdgeType.OU and cfg.owner_modes:
            if post.stable_source != "fallback" and post.owner_mode == PREFER_CARRIER:
                why = "skip U→O: prefer_carrier unit with a non-fallback object parent"
            elif post.stable_source == "fallback" and _recent_carriers(state, cfg, post, preferred=True):
                why = "skip U→O: a recent viable preferred carrier exists"
        why = why or _arbitrate(state, cfg, post, et, None, p)
        if why:
            _emit(rec, edge, EdgeEventKind.BLOCKED, f"stable_commit: {why} (frame {frame})")
            commits.record(state, cid, post, blocked=True)
            continue
        _force(state, rec, edge, "stable_commit")
        if post.stable_since_kf < 0:
            post.stable_since_kf = kf_id
        commits.record(state, cid, post, et=et)


#: Per child: (posterior, its version, its core's version, the committed edge as stored or None, the
#: stable parent, the (edge type, child label, parent label) key of its relation text or None, refused).
_Decision = tuple[
    LocalParentPosterior, int, int, PersistentEdge | None, str, tuple[str, str, str] | None, bool
]


class _Commits:
    """The last decision of :func:`commit_local_edges` per child, and what could change it since.

    A decision is a function of the child's posterior, the edge stored for the child, the labels of
    the child and its stable parent with their relation text, and the two nodes' roles; committing
    the same edge again over itself writes and logs nothing. So a child is decided again only when
    its posterior changed (``dirty``: an update, a merge, a dropped parent), its stored edge was
    written (the edge store's journal), it or its parent was observed or merged (``seen``: labels),
    the relation text of its label pair changed, or its commit was refused (a refusal is logged on
    every call). Everything is decided again when the decisions do not cover the posteriors one to
    one (posteriors made elsewhere). Kept in ``state.local_commits``.
    """

    def __init__(self) -> None:
        self.decisions: dict[str, _Decision] = {}
        self.by_parent: dict[str, set[str]] = {}
        self.by_text: dict[tuple[str, str, str], set[str]] = {}
        self.texts: dict[tuple[str, str, str], str] = {}
        self.blocked: set[str] = set()
        self.dirty: set[str] = set()
        self.seen: set[str] = set()

    def todo(self, state: MapState) -> list[str]:
        """The children to decide again, sorted (all of them when the decisions are incomplete)."""
        posts = state.local_posteriors
        changed = state.edges.take_changed_local()
        new = sum(1 for c in self.dirty if c in posts and c not in self.decisions)
        if len(self.decisions) + new != len(posts):
            out = set(posts)
        else:
            out = self.dirty | self.blocked | changed
            for n in self.seen:
                out.add(n)
                out |= self.by_parent.get(n, set())
            for key, cids in self.by_text.items():
                text = state.relation_text(*key)
                if text != self.texts.get(key):
                    self.texts[key] = text
                    out |= cids
        self.dirty.clear()
        self.seen.clear()
        return sorted(c for c in out if c in posts)

    def forget(self, cid: str) -> None:
        """Drop the decision of a child (its posterior is gone, or it is decided again)."""
        old = self.decisions.pop(cid, None)
        self.blocked.discard(cid)
        if old is None:
            return
        kids = self.by_parent.get(old[4])
        if kids is not None:
            kids.discard(cid)
            if not kids:
                del self.by_parent[old[4]]
        if old[5] is not None:
            users = self.by_text.get(old[5])
            if users is not None:
                users.discard(cid)
                if not users:
                    del self.by_text[old[5]]
                    self.texts.pop(old[5], None)

    def record(
        self,
        state: MapState,
        cid: str,
        post: LocalParentPosterior,
        *,
        et: EdgeType | None = None,
        blocked: bool = False,
    ) -> None:
        """Remember the decision just taken for ``cid`` (``et`` set when an edge was committed)."""
        self.forget(cid)
        p = post.stable_parent
        edge = state.edges.local.get(cid) if et is not None else None
        key = None
        if et is not None:
            key = (str(et), state.nodes[cid].label, state.nodes[p].label)
            self.by_text.setdefault(key, set()).add(cid)
            self.texts.setdefault(key, state.relation_text(*key))
        self.by_parent.setdefault(p, set()).add(cid)
        if blocked:
            self.blocked.add(cid)
        self.decisions[cid] = (post, post.version, post.core.version, edge, p, key, blocked)


def _commits(state: MapState) -> _Commits:
    commits = state.local_commits
    if not isinstance(commits, _Commits):
        commits = state.local_commits = _Commits()
    return commits


def note_changed(state: MapState, child_id: str) -> None:
    """A child's posterior changed outside an update (a merge, a dropped parent)."""
    _commits(state).dirty.add(child_id)


def note_seen(state: MapState, node_id: str) -> None:
    """A node's label may have changed outside an observation (a merge survivor)."""
    _commits(state).seen.add(node_id)
