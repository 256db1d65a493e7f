"""Remote relations: label-level candidates promoted to instance-level endpoint pairs (paper supplementary
§ Remote Relations; reference/mapper.md §9).

Per frame, in the mapper's order (mapper.md §1, steps 7–10): :func:`update_remote_posteriors` scores every
observed candidate whose endpoints were associated to two distinct nodes with the support ω of the paper
and accumulates it into the pair posterior of its relation key; :func:`resolve_backlog` keeps the
candidates that could not be promoted in a bounded cache and injects them once their endpoints resolve
uniquely; :func:`refresh_tentative_remote_edges` writes the leading pair of each relation as a tentative
edge (reference safeguard, option ``map.remote.tentative``); :func:`process_templates` treats scene-level
remote templates as weak priors. Per keyframe, :func:`commit_remote_edges` turns every stable pair into a
committed remote edge; nothing else commits a remote edge.

Remote edges point controller → target (``src`` = the ``from_object`` node). Their ids derive from the
evidence that first supported the pair, ``remote:<frame>:<from_det>><to_det>``.
"""

from __future__ import annotations

import bisect
import heapq
import math
import re
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import numpy as np

from fslam.map.config import RemoteConfig
from fslam.map.graph import PersistentEdge
from fslam.map.nodes import FrameObs, NodeTrack, geom_maturity
from fslam.map.posterior import PosteriorCore, RemotePairPosterior
from fslam.map.state import (
    BacklogEntry,
    FrameInput,
    FrameRecords,
    MapState,
    RemoteTemplate,
)
from fslam.msgs import (
    EdgeEvent,
    EdgeEventKind,
    EdgeRetention,
    EdgeStatus,
    EdgeType,
    RemoteEvidence,
    RemotePosteriorUpdate,
)

__all__ = [
    "blocked_labels",
    "commit_remote_edges",
    "distance_prior",
    "endpoint_maturity",
    "forget_node",
    "norm_text",
    "note_node",
    "process_templates",
    "refresh_tentative_remote_edges",
    "relation_key",
    "remote_support",
    "resolve_backlog",
    "template_spatial_score",
    "tentative_distance_score",
    "update_remote_posteriors",
]

Pair = tuple[str, str]

_SPACES = re.compile(r"[\s_\-]+")

#: Relation texts whose endpoints touch (D_ρ prefers nearby endpoints), mapper.md §9.1.
_CONTACT = frozenset({"attached to", "mounted on", "mounted to"})
#: Control and power relations (D_ρ allows a larger separation).
_CONTROL = frozenset({"provide power", "provides power", "controls", "control", "switches"})

#: Keys of ``frame_result`` that may hold an atlas with remote relations (mapper.md §9.5).
_ATLAS_KEYS = ("scene_atlas", "atlas", "remote_atlas")
_ATLAS_LISTS = ("remote_relations", "remote_relation_candidates")


# --------------------------------------------------------------------------------------------------
# labels and keys


def norm_text(text: str) -> str:
    """Lower case, ``_`` / ``-`` / whitespace runs as one space, stripped (the observation labels' form)."""
    return _SPACES.sub(" ", str(text).lower()).strip()


def relation_key(src_label: str, relation: str, dst_label: str) -> str:
    """The label-level relation key ``src|relation|dst`` (normalised)."""
    return f"{norm_text(src_label)}|{norm_text(relation)}|{norm_text(dst_label)}"


def blocked_labels(skip_labels: Iterable[str]) -> frozenset[str]:
    """The normalised labels whose nodes and remote relations are purged (``map.skip_labels``)."""
    return frozenset(norm_text(s) for s in skip_labels)


class _LabelIndex:
    """Normalised node label → node ids, for template pairing and backlog resolution.

    Kept in ``state.label_index``. A node's label changes only when it is observed (association's
    track update) or merged (consolidation), so the index is brought up to date from each frame's
    observations (:func:`_labels`) and by consolidation (:func:`note_node_label`,
    :func:`forget_node_label`); it is rebuilt from every node when its size disagrees with the node
    table (nodes made or removed elsewhere).
    """

    def __init__(self) -> None:
        self.groups: dict[str, set[str]] = {}
        self.of: dict[str, str] = {}
        self.version = 0
        self._matching: dict[tuple[str, int], tuple[int, list[str]]] = {}

    def put(self, node_id: str, label: str) -> None:
        old = self.of.get(node_id)
        if old == label:
            return
        if old is not None:
            self._remove(node_id, old)
        self.of[node_id] = label
        group = self.groups.get(label)
        if group is None:
            group = self.groups[label] = set()
            self.version += 1
        group.add(node_id)

    def drop(self, node_id: str) -> None:
        old = self.of.pop(node_id, None)
        if old is not None:
            self._remove(node_id, old)

    def _remove(self, node_id: str, label: str) -> None:
        group = self.groups[label]
        group.discard(node_id)
        if not group:
            del self.groups[label]
            self.version += 1

    def rebuild(self, nodes: Mapping[str, NodeTrack]) -> None:
        self.groups.clear()
        self.of.clear()
        self.version += 1
        for node_id, n in nodes.items():
            self.put(node_id, norm_text(n.label))

    def exact(self, label: str) -> list[str]:
        """Ids of the nodes whose normalised label is ``label``, sorted."""
        return sorted(self.groups.get(label, ()))

    def matching_labels(self, template_label: str, min_len: int) -> list[str]:
        """The indexed labels that match a template label (:func:`_label_matches`)."""
        key = (template_label, min_len)
        hit = self._matching.get(key)
        if hit is None or hit[0] != self.version:
            labels = sorted(g for g in self.groups if _label_matches(template_label, g, min_len))
            hit = self._matching[key] = (self.version, labels)
        return hit[1]

    def matching(self, template_label: str, min_len: int) -> list[str]:
        """Ids of the nodes whose label matches a template label, sorted."""
        ids: list[str] = []
        for g in self.matching_labels(template_label, min_len):
            ids.extend(self.groups[g])
        ids.sort()
        return ids


def _labels(state: MapState, fin: FrameInput | None = None) -> _LabelIndex:
    """The label index, brought up to date with this frame's observed nodes."""
    index = state.label_index
    if not isinstance(index, _LabelIndex):
        index = state.label_index = _LabelIndex()
    if fin is not None:
        for fo in fin.observations:
            node = state.nodes.get(fo.node_id) if fo.node_id else None
            if node is not None:
                index.put(node.node_id, norm_text(node.label))
    if len(index.of) != len(state.nodes):
        index.rebuild(state.nodes)
    return index


def note_node(state: MapState, node_id: str) -> None:
    """Re-index a node that changed outside an observation (a merge survivor): label, template pairs."""
    index = state.label_index
    node = state.nodes.get(node_id)
    if isinstance(index, _LabelIndex) and node is not None:
        index.put(node_id, norm_text(node.label))
    pairs = state.template_pairs
    if isinstance(pairs, _TemplatePairs):
        pairs.dirty.add(node_id)


def forget_node(state: MapState, node_id: str) -> None:
    """Drop a removed node from the label index and the template pairs."""
    index = state.label_index
    if isinstance(index, _LabelIndex):
        index.drop(node_id)
    pairs = state.template_pairs
    if isinstance(pairs, _TemplatePairs):
        pairs._remove(node_id)
        pairs.dirty.discard(node_id)


# --------------------------------------------------------------------------------------------------
# the support ω (paper § Remote Relations)


def distance_prior(cfg: RemoteConfig, relation: str, dist_m: float | None) -> float:
    """The relation-aware distance prior D_ρ(d) (mapper.md §9.1); 0 when the distance is unknown."""
    if dist_m is None or not math.isfinite(dist_m):
        return 0.0
    rel = norm_text(relation)
    if rel in _CONTACT:
        return 1.0 - min(dist_m / cfg.dist_contact_m, 1.0)
    if rel in _CONTROL:
        return 1.0 - min(abs(dist_m - cfg.dist_control_m) / cfg.dist_control_width_m, 1.0)
    return 1.0 - min(dist_m / cfg.dist_generic_m, 1.0)


def remote_support(
    cfg: RemoteConfig,
    *,
    relation: str,
    s_src: float,
    s_dst: float,
    covisible: bool,
    m_src: float,
    m_dst: float,
    dist_m: float | None,
) -> float:
    """ω = λ_det + λ_conf·min(s_s, s_d) + λ_cov·I_t + λ_mat·(m_s + m_d)/2 + λ_dist·D_ρ(d)."""
    return (
        cfg.w_det
        + cfg.w_conf * min(float(s_src), float(s_dst))
        + cfg.w_cov * float(bool(covisible))
        + cfg.w_mat * 0.5 * (float(m_src) + float(m_dst))
        + cfg.w_dist * distance_prior(cfg, relation, dist_m)
    )


def _committed_nodes(state: MapState) -> set[str]:
    """Every node with a committed edge (from the edge store's index)."""
    return state.edges.committed_nodes()


def endpoint_maturity(state: MapState, node: NodeTrack, committed: set[str] | None = None) -> float:
    """Endpoint maturity of the tentative and template gates (mapper.md §9.3).

    min(1, 0.55·min(1, obs/6) + 0.35·min(1, span of observed frames/8) + 0.2·[has a committed edge]).
    ``committed`` is :func:`_committed_nodes` of the state when the caller already has it; without
    it the edge store's committed-degree index answers.
    """
    has_committed = (
        state.edges.has_committed(node.node_id) if committed is None else node.node_id in committed
    )
    rc = state.cfg.remote
    frames = list(node.observed_frames)
    span = (max(frames) - min(frames)) if frames else max(0, node.last_seen_frame - node.first_seen_frame)
    value = (
        rc.endpoint_obs_w * min(1.0, node.obs_count / rc.endpoint_obs_norm)
        + rc.endpoint_span_w * min(1.0, span / rc.endpoint_span_norm)
        + rc.endpoint_committed_w * float(has_committed)
    )
    return min(1.0, value)


def _est_distance(a: NodeTrack, b: NodeTrack) -> float | None:
    if a.centroid_world_est is None or b.centroid_world_est is None:
        return None
    d = float(np.linalg.norm(np.asarray(a.centroid_world_est) - np.asarray(b.centroid_world_est)))
    return d if math.isfinite(d) else None


def tentative_distance_score(cfg: RemoteConfig, dist_m: float | None) -> float:
    """The distance score of the tentative gate (mapper.md §9.3), on the world EMA centroids.

    0.5 at d ≤ 0, 0.4 below ``tentative_dist_near_m``, 1 − 0.5·d/knee up to the knee, then linearly down
    to 0 at twice the knee; 0 when the distance is unknown.
    """
    if dist_m is None:
        return 0.0
    knee = cfg.tentative_dist_knee_m
    if dist_m <= 0.0:
        return 0.5
    if dist_m < cfg.tentative_dist_near_m:
        return 0.4
    if dist_m <= knee:
        return 1.0 - 0.5 * dist_m / knee
    if dist_m <= 2.0 * knee:
        return 0.5 - 0.5 * (dist_m - knee) / knee
    return 0.0


# --------------------------------------------------------------------------------------------------
# posteriors and records


def _posterior(
    state: MapState, key: str, relation: str, src_label: str, dst_label: str
) -> RemotePairPosterior:
    post = state.remote_posteriors.get(key)
    if post is None:
        post = RemotePairPosterior(key, norm_text(relation), norm_text(src_label), norm_text(dst_label))
        state.remote_posteriors[key] = post
    return post


def _pairs(post: RemotePairPosterior) -> list[Pair]:
    c = post.core
    return sorted(set(c.scores) | set(c.support_frames) | set(post.origins) | set(post.priors))


def _pair_margin(core: PosteriorCore[Pair], pair: Pair) -> float:
    """Score of ``pair`` minus the best other score (the posterior margin when the pair leads)."""
    others = [v for k, v in core.scores.items() if k != pair]
    return core.scores.get(pair, 0.0) - (max(others) if others else 0.0)


def _update_record(
    post: RemotePairPosterior, omega: Mapping[Pair, float], source: str
) -> RemotePosteriorUpdate:
    c = post.core
    pairs = sorted(set(c.scores) | set(omega))
    index = {p: i for i, p in enumerate(pairs)}
    return RemotePosteriorUpdate(
        relation_key=post.relation_key,
        relation_text=post.relation_text,
        src_ids=tuple(p[0] for p in pairs),
        dst_ids=tuple(p[1] for p in pairs),
        omega=np.array([float(omega.get(p, 0.0)) for p in pairs], dtype=np.float64),
        scores=np.array([float(c.scores.get(p, 0.0)) for p in pairs], dtype=np.float64),
        support_frames=np.array([c.support(p) for p in pairs], dtype=np.int32),
        top1=index.get(c.top1, -1) if c.top1 is not None else -1,
        margin=float(c.margin),
        stable=index.get(post.stable_pair, -1) if post.stable_pair is not None else -1,
        source=source,
    )


def _edge_event(
    edge: PersistentEdge,
    kind: EdgeEventKind,
    reason: str,
    status: EdgeStatus | None = None,
) -> EdgeEvent:
    return EdgeEvent(
        edge_id=edge.edge_id,
        src=edge.src,
        dst=edge.dst,
        edge_type=EdgeType.REMOTE,
        kind=kind,
        status=status if status is not None else edge.status,
        retention=edge.retention,
        reason=reason,
        support=float(edge.evidence_score),
        margin=float(edge.margin),
        relation_text=edge.relation_text,
    )


def _evidence_edge_id(frame: int, from_det: int, to_det: int) -> str:
    return f"remote:{frame:06d}:{from_det}>{to_det}"


def _store_key(src: str, relation_text: str, dst: str) -> str:
    return f"{src}|{relation_text}|{dst}"


# --------------------------------------------------------------------------------------------------
# observed candidates


def _endpoint(state: MapState, by_det: Mapping[int, FrameObs], det: int) -> FrameObs | None:
    fo = by_det.get(int(det))
    if fo is None or not fo.node_id or fo.node_id not in state.nodes:
        return None
    return fo


def _is_blocked(state: MapState, *labels: str) -> bool:
    blocked = blocked_labels(state.cfg.skip_labels)
    return any(norm_text(x) in blocked for x in labels)


def update_remote_posteriors(state: MapState, fin: FrameInput, rec: FrameRecords) -> None:
    """Score the frame's observed remote candidates and update each relation's pair posterior (§9.1–9.2).

    A candidate counts when both its detections were associated to two distinct nodes and neither label
    is a skip label. d is the distance between the two *current observation* world centroids; I_t is 1
    when both endpoint nodes were matched in this frame, which holds for every observed candidate
    (mapper.md §16.12). The maximum ω is kept per pair, then the posterior of each relation key is
    updated once.
    """
    rc = state.cfg.remote
    if not rc.enabled or not fin.remote:
        return
    by_det = fin.by_det()
    seen = {fo.node_id for fo in fin.observations if fo.node_id}
    omega: dict[str, dict[Pair, float]] = {}
    origin: dict[str, dict[Pair, str]] = {}
    meta: dict[str, RemoteEvidence] = {}
    for ev in fin.remote:
        if _is_blocked(state, ev.from_label, ev.to_label):
            continue
        fs, fd = (
            _endpoint(state, by_det, ev.from_det),
            _endpoint(state, by_det, ev.to_det),
        )
        if fs is None or fd is None or fs.node_id == fd.node_id:
            continue
        pair = (fs.node_id, fd.node_id)
        d = float(np.linalg.norm(np.asarray(fs.centroid_world) - np.asarray(fd.centroid_world)))
        w = remote_support(
            rc,
            relation=ev.relation_text,
            s_src=ev.from_score,
            s_dst=ev.to_score,
            covisible=pair[0] in seen and pair[1] in seen,
            m_src=geom_maturity(state.geom_source(state.nodes[pair[0]])),
            m_dst=geom_maturity(state.geom_source(state.nodes[pair[1]])),
            dist_m=d if math.isfinite(d) else None,
        )
        key = relation_key(ev.from_label, ev.relation_text, ev.to_label)
        bucket = omega.setdefault(key, {})
        if pair not in bucket or w > bucket[pair]:
            bucket[pair] = w
            origin.setdefault(key, {})[pair] = _evidence_edge_id(fin.frame, ev.from_det, ev.to_det)
        meta.setdefault(key, ev)
    for key in sorted(omega):
        ev = meta[key]
        post = _posterior(state, key, ev.relation_text, ev.from_label, ev.to_label)
        for pair, eid in sorted(origin[key].items()):
            post.origins.setdefault(pair, eid)
        post.update(
            fin.frame,
            omega[key],
            decay=rc.decay,
            min_support=rc.min_support_frames,
            stable_margin=rc.stable_margin,
            max_switches=rc.max_switches,
        )
        rec.remote_updates.append(_update_record(post, omega[key], "observed"))


# --------------------------------------------------------------------------------------------------
# the unresolved backlog (§9.4)


def _push_backlog(state: MapState, entry: BacklogEntry) -> None:
    rc = state.cfg.remote
    bucket = state.backlog.setdefault(entry.relation_key, [])
    bucket.append(entry)
    while len(bucket) > rc.backlog_per_key:
        bucket.pop(0)
    while sum(len(b) for b in state.backlog.values()) > rc.backlog_total:
        largest = sorted(state.backlog, key=lambda k: (-len(state.backlog[k]), k))[0]
        state.backlog[largest].pop(0)
        if not state.backlog[largest]:
            del state.backlog[largest]


def _record_backlog(state: MapState, fin: FrameInput) -> None:
    """Cache the frame's candidates that could not be promoted to a pair of distinct nodes."""
    by_det = fin.by_det()
    for ev in fin.remote:
        if _is_blocked(state, ev.from_label, ev.to_label):
            continue
        fs, fd = (
            _endpoint(state, by_det, ev.from_det),
            _endpoint(state, by_det, ev.to_det),
        )
        if fs is not None and fd is not None and fs.node_id != fd.node_id:
            continue  # scored with ω by update_remote_posteriors; caching it would count the frame twice
        _push_backlog(
            state,
            BacklogEntry(
                frame=fin.frame,
                relation_key=relation_key(ev.from_label, ev.relation_text, ev.to_label),
                relation_text=norm_text(ev.relation_text),
                src_label=norm_text(ev.from_label),
                dst_label=norm_text(ev.to_label),
                src_node=fs.node_id if fs is not None else "",
                dst_node=fd.node_id if fd is not None else "",
                confidence=float(ev.evidence),
                from_det=int(ev.from_det),
                to_det=int(ev.to_det),
            ),
        )


def _label_candidates(state: MapState, label: str, index: _LabelIndex | None = None) -> list[str]:
    """Nodes with exactly this label that are stable or have enough observations (mapper.md §9.4)."""
    rc = state.cfg.remote
    nodes = state.nodes
    ids = (index if index is not None else _labels(state)).exact(label)
    return [i for i in ids if nodes[i].stable or nodes[i].obs_count >= rc.backlog_min_obs]


def _backlog_pairs(
    state: MapState,
    entry: BacklogEntry,
    cands: Callable[[str], list[str]] | None = None,
) -> list[Pair]:
    find = cands if cands is not None else (lambda label: _label_candidates(state, label))
    srcs = [entry.src_node] if entry.src_node in state.nodes else find(entry.src_label)
    dsts = [entry.dst_node] if entry.dst_node in state.nodes else find(entry.dst_label)
    return [(s, d) for s in srcs for d in dsts if s != d]


def resolve_backlog(state: MapState, fin: FrameInput, rec: FrameRecords) -> None:
    """Record this frame's unresolved remote evidence, expire old entries, resolve unique ones (§9.4).

    Each observed candidate is offered to the backlog; those already promoted to a pair of distinct
    nodes were scored with ω this frame and are not cached. Per key at most ``backlog_per_key`` entries
    are kept and ``backlog_total`` in all (overflow drops the oldest entry of the largest bucket). An
    entry older than ``backlog_ttl_frames`` expires; otherwise its endpoints are its stored nodes or,
    for a missing one, every node with exactly its label that is stable or has ``backlog_min_obs``
    observations. Exactly one (source, target) pair injects max(confidence, ``backlog_min_score``) into
    the relation's posterior at the entry's *original* frame, without decay; several pairs keep it.
    """
    rc = state.cfg.remote
    if not (rc.enabled and rc.backlog):
        return
    _record_backlog(state, fin)
    index = _labels(state, fin)
    # the loop changes posteriors only, never a node, so the candidates of a label hold for the call
    found: dict[str, list[str]] = {}

    def cands(label: str) -> list[str]:
        hit = found.get(label)
        if hit is None:
            hit = found[label] = _label_candidates(state, label, index)
        return hit

    injected: dict[str, dict[Pair, float]] = {}
    for key in sorted(state.backlog):
        kept: list[BacklogEntry] = []
        for entry in state.backlog[key]:
            if fin.frame - entry.frame > rc.backlog_ttl_frames:
                rec.backlog_expired += 1
                continue
            pairs = _backlog_pairs(state, entry, cands)
            if len(pairs) != 1:
                kept.append(entry)
                continue
            pair = pairs[0]
            score = max(entry.confidence, rc.backlog_min_score)
            post = _posterior(state, key, entry.relation_text, entry.src_label, entry.dst_label)
            if entry.from_det >= 0 and entry.to_det >= 0:
                post.origins.setdefault(pair, _evidence_edge_id(entry.frame, entry.from_det, entry.to_det))
            post.inject(entry.frame, pair, score)
            bucket = injected.setdefault(key, {})
            bucket[pair] = bucket.get(pair, 0.0) + score
            rec.backlog_resolved.append(key)
        if kept:
            state.backlog[key] = kept
        else:
            del state.backlog[key]
    for key in sorted(injected):
        rec.remote_updates.append(_update_record(state.remote_posteriors[key], injected[key], "backlog"))


# --------------------------------------------------------------------------------------------------
# edge writes


def _relation_edges(state: MapState, post: RemotePairPosterior) -> list[PersistentEdge]:
    """The remote edges of a relation: its relation text on a pair its posterior knows."""
    out = []
    for pair in _pairs(post):
        e = state.edges.remote.get(_store_key(pair[0], post.relation_text, pair[1]))
        if e is not None:
            out.append(e)
    return out


def _shared_recent_frame(a: NodeTrack, b: NodeTrack, frame: int, window: int) -> bool:
    lo = frame - window + 1
    return bool({f for f in a.observed_frames if f >= lo} & {f for f in b.observed_frames if f >= lo})


def _write_tentative(
    state: MapState, edge: PersistentEdge, post: RemotePairPosterior, rec: FrameRecords
) -> None:
    """Write a tentative remote edge unless a committed one holds the pair (mapper.md §9.3).

    Another pair's tentative edge of the same relation is replaced only when the new edge has more
    support or a margin at least ``tentative_replace_margin`` above it; otherwise nothing is written.
    """
    rc = state.cfg.remote
    key = edge.remote_key()
    existing = state.edges.remote.get(key)
    if existing is not None and existing.status is EdgeStatus.COMMITTED:
        return
    rivals = [
        e for e in _relation_edges(state, post) if e.status is EdgeStatus.TENTATIVE and e.remote_key() != key
    ]
    for r in rivals:
        if not (
            edge.support_count > r.support_count or edge.margin >= r.margin + rc.tentative_replace_margin
        ):
            return
    for r in rivals:
        del state.edges.remote[r.remote_key()]
        rec.edge_events.append(
            _edge_event(
                r,
                EdgeEventKind.REMOVE,
                f"remote_tentative_replaced_by {edge.edge_id}",
                EdgeStatus.REMOVED,
            )
        )
    res = state.edges.upsert_remote(edge)
    if rivals:
        kind, reason = (
            EdgeEventKind.REPLACE,
            f"{edge.last_update_source} replaces {rivals[0].edge_id}",
        )
    else:
        kind, reason = EdgeEventKind.TENTATIVE, edge.last_update_source
    rec.edge_events.append(_edge_event(res.edge, kind, reason))


def _posterior_edge(
    post: RemotePairPosterior,
    pair: Pair,
    frame: int,
    *,
    status: EdgeStatus,
    committed_kf: int,
    source: str,
    recent_window: int,
) -> PersistentEdge:
    """The edge of a posterior pair.

    ``last_seen_frame`` is the frame of the write, so a TTL edge lives while its gates pass and
    expires ``map.local.ttl_frames`` after its last refresh.
    """
    c = post.core
    sf = c.support_frames.get(pair, [])
    return PersistentEdge(
        edge_id=post.origins.get(pair, f"remote:{frame:06d}:{pair[0]}>{pair[1]}"),
        src=pair[0],
        dst=pair[1],
        edge_type=EdgeType.REMOTE,
        relation_text=post.relation_text,
        status=status,
        retention=EdgeRetention.TTL,
        committed_kf=committed_kf,
        support_count=c.support(pair),
        evidence_score=float(c.scores.get(pair, 0.0)),
        first_seen_frame=min(sf) if sf else frame,
        last_seen_frame=frame,
        last_update_source=source,
        margin=float(_pair_margin(c, pair)),
        latest_margin=float(c.latest_margin),
        recent_support_count=c.recent_support(pair, recent_window),
        switch_count=c.switches(c.history_size),
    )


def refresh_tentative_remote_edges(state: MapState, fin: FrameInput, rec: FrameRecords) -> None:
    """Write each relation's top-1 pair as a tentative TTL edge when it passes the gates (§9.3).

    Gates: support ≥ ``tentative_min_support``, ≤ ``max_switches`` top-1 switches over the history,
    margin ≥ ``tentative_margin``; both endpoints exist with min endpoint maturity ≥
    ``tentative_maturity``; the distance score of their world EMA centroids ≥ ``tentative_dist``; and
    a frame in which both were observed within the last ``tentative_covis_frames`` frames.
    """
    rc = state.cfg.remote
    if not (rc.enabled and rc.tentative):
        return
    for key in sorted(state.remote_posteriors):
        post = state.remote_posteriors[key]
        c = post.core
        pair = c.top1
        if pair is None or pair[0] == pair[1]:
            continue
        if (
            c.support(pair) < rc.tentative_min_support
            or c.switches(c.history_size) > rc.max_switches
            or c.margin < rc.tentative_margin
        ):
            continue
        src, dst = state.nodes.get(pair[0]), state.nodes.get(pair[1])
        if src is None or dst is None:
            continue
        if min(endpoint_maturity(state, src), endpoint_maturity(state, dst)) < rc.tentative_maturity:
            continue
        if tentative_distance_score(rc, _est_distance(src, dst)) < rc.tentative_dist:
            continue
        if not _shared_recent_frame(src, dst, fin.frame, rc.tentative_covis_frames):
            continue
        edge = _posterior_edge(
            post,
            pair,
            fin.frame,
            status=EdgeStatus.TENTATIVE,
            committed_kf=-1,
            source="remote_tentative",
            recent_window=rc.tentative_covis_frames,
        )
        _write_tentative(state, edge, post, rec)


def commit_remote_edges(state: MapState, kf_id: int, frame: int, rec: FrameRecords) -> None:
    """Upsert every relation's (sticky) stable pair as a committed remote edge (§9.2).

    It runs at every commit pass: every frame by default (the paper), every keyframe only with
    ``map.commit_keyframes_only`` (the reference).

    This is the only place a remote edge becomes committed (mapper.md §1, §7.7).
    """
    rc = state.cfg.remote
    if not rc.enabled:
        return
    for key in sorted(state.remote_posteriors):
        post = state.remote_posteriors[key]
        pair = post.stable_pair
        if pair is None or pair[0] == pair[1] or pair[0] not in state.nodes or pair[1] not in state.nodes:
            continue
        edge = _posterior_edge(
            post,
            pair,
            frame,
            status=EdgeStatus.COMMITTED,
            committed_kf=kf_id,
            source="remote_stable_commit",
            recent_window=rc.tentative_covis_frames,
        )
        old = state.edges.remote.get(edge.remote_key())
        res = state.edges.upsert_remote(edge)
        if old is None or old.status is not EdgeStatus.COMMITTED:
            # a refresh of an edge already committed is on /map/remote_posterior, not an event
            rec.edge_events.append(_edge_event(res.edge, EdgeEventKind.COMMIT, "remote_stable_commit"))


# --------------------------------------------------------------------------------------------------
# templates (§9.5)


def _template_entries(frame_result: Mapping[str, Any]) -> list[Mapping[str, Any]]:
    out: list[Mapping[str, Any]] = []
    direct = frame_result.get("remote_relation_candidates")
    if isinstance(direct, list):
        out.extend(x for x in direct if isinstance(x, Mapping))
    for k in _ATLAS_KEYS:
        atlas = frame_result.get(k)
        if not isinstance(atlas, Mapping):
            continue
        for name in _ATLAS_LISTS:
            items = atlas.get(name)
            if isinstance(items, list):
                out.extend(x for x in items if isinstance(x, Mapping))
    return out


def _distance_range(rc: RemoteConfig, item: Mapping[str, Any]) -> tuple[float, float]:
    prior = item.get("distance_prior")
    lo, hi = 0.0, rc.template_max_m
    if isinstance(prior, Mapping):
        try:
            lo = float(prior.get("min_m", lo))
            hi = float(prior.get("max_m", hi))
        except (TypeError, ValueError):
            lo, hi = 0.0, rc.template_max_m
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo < 0.0 or hi <= 0.0 or hi < lo:
        return 0.0, rc.template_max_m
    return lo, hi


def _update_templates(state: MapState, fin: FrameInput) -> None:
    """Count this frame's listed remote relations as templates (support +1 per frame listed)."""
    rc = state.cfg.remote
    listed: dict[str, tuple[str, str, str, tuple[float, float]]] = {}
    for item in _template_entries(fin.frame_result):
        src, dst, rel = (
            item.get("from_object"),
            item.get("to_object"),
            item.get("relation", ""),
        )
        if not isinstance(src, str) or not isinstance(dst, str) or not isinstance(rel, str):
            continue
        s, d, r = norm_text(src), norm_text(dst), norm_text(rel)
        if not s or not d or s == d:
            continue
        listed.setdefault(f"{s}->{d}:{r}", (s, d, r, _distance_range(rc, item)))
    for key in sorted(listed):
        s, d, r, (lo, hi) = listed[key]
        t = state.templates.get(key)
        if t is None:
            state.templates[key] = RemoteTemplate(key, s, d, r, 1, fin.frame, lo, hi)
        else:
            t.support += 1
            t.last_seen_frame = fin.frame
            t.min_m, t.max_m = lo, hi
    while len(state.templates) > rc.template_capacity:
        oldest = sorted(state.templates.values(), key=lambda t: (t.last_seen_frame, t.key))[0]
        del state.templates[oldest.key]


def _label_matches(template_label: str, node_label: str, min_len: int) -> bool:
    """Exact match, or one label contains the other and the contained one has ≥ ``min_len`` characters."""
    n = norm_text(node_label)
    if n == template_label:
        return True
    short, long_ = (template_label, n) if len(template_label) <= len(n) else (n, template_label)
    return len(short) >= min_len and short in long_


def template_spatial_score(
    state: MapState,
    template: RemoteTemplate,
    src: NodeTrack,
    dst: NodeTrack,
    frame: int,
    maturity: dict[str, float] | None = None,
) -> tuple[float, float]:
    """(spatial score, mean endpoint maturity) of a template candidate pair (mapper.md §9.5).

    score = 0.55·D + 0.20·maturity + 0.15·min(1, co-observed frames in the window / 4)
    + 0.10·min(1, mean best view), where D is 1 inside [min_m, max_m], d/min_m below it and
    1 − (d − max_m)/max_m above it (clamped to [0, 1]; 0 when the distance is unknown).
    """
    rc = state.cfg.remote
    if maturity is None:
        maturity = {n.node_id: endpoint_maturity(state, n) for n in (src, dst)}
    mat = 0.5 * (maturity[src.node_id] + maturity[dst.node_id])
    lo = frame - rc.template_covis_window + 1
    co = len({f for f in src.observed_frames if f >= lo} & {f for f in dst.observed_frames if f >= lo})
    view = 0.5 * (src.best_view_score + dst.best_view_score)
    return _spatial_score(rc, template, mat, _est_distance(src, dst), co, view), mat


def _spatial_score(
    rc: RemoteConfig,
    template: RemoteTemplate,
    mat: float,
    d: float | None,
    co: int,
    view: float,
) -> float:
    """The template spatial score from its terms (:func:`template_spatial_score`)."""
    if d is None:
        dterm = 0.0
    elif d < template.min_m:
        dterm = d / template.min_m
    elif d > template.max_m:
        dterm = 1.0 - (d - template.max_m) / template.max_m
    else:
        dterm = 1.0
    dterm = min(1.0, max(0.0, dterm))
    return (
        rc.template_w_dist * dterm
        + rc.template_w_mat * mat
        + rc.template_w_covis * min(1.0, co / rc.template_covis_norm)
        + rc.template_w_view * min(1.0, view)
    )


Cell = tuple[int, int, int]
Candidate = tuple[float, str, str, str]


class _TemplatePairs:
    """The template candidate pairs of :func:`process_templates`, kept across frames (mapper.md §9.5).

    The reference scores every (source, target) node pair of every template on every frame. A pair's
    score depends on the two nodes (maturity, best view, world EMA centroid, observed frames), the
    template's distance range and, through the co-observation term, the frame. A node changes only
    when it is observed or merged, or when it gains or loses its last committed edge; and a node
    whose observed frames all lie before the co-observation window ("cold") adds 0 co-observations
    to any pair. So the score of a pair of two cold, unchanged nodes is constant: those pairs are
    scored once, when the second of them turns cold, and kept (``ranked``, in candidate order, only
    the pairs that pass the gates). Every frame scores afresh the pairs with a node observed within
    the window ("hot"). With co-observation 0 a pair can reach ``template_spatial`` only within
    ``reach`` of a template's maximum distance; a spatial grid of the cold nodes per label finds the
    partners within it, so a frame costs in proportion to its hot nodes, not to the map. When the
    weights do not allow this bound (``reach`` None) every pair is scored every frame.

    Kept in ``state.template_pairs``; node changes outside an observation come from
    :func:`note_node` / :func:`forget_node` and the edge store's committed-degree flips, and the whole
    cache is rebuilt when the number of nodes it tracks disagrees with the node table.
    """

    def __init__(self, cfg: RemoteConfig) -> None:
        self.cfg = cfg
        w_fixed = cfg.template_w_mat + cfg.template_w_view
        weights = (
            cfg.template_w_dist,
            cfg.template_w_mat,
            cfg.template_w_covis,
            cfg.template_w_view,
        )
        # co = 0: score ≤ w_dist·D + w_mat + w_view, so D ≥ (spatial − w_mat − w_view) / w_dist is needed
        self.delta: float | None = None
        if min(weights) >= 0.0 and cfg.template_w_dist > 0.0 and w_fixed < cfg.template_spatial - 1e-9:
            self.delta = (cfg.template_spatial - w_fixed) / cfg.template_w_dist
        self.cell_m = 2.0 * cfg.template_max_m
        self.hot: set[str] = set()
        self.cold: set[str] = set()
        self.due: dict[str, int] = {}
        self.expiry: list[tuple[int, str]] = []
        self.grid: dict[str, dict[Cell, set[str]]] = {}
        self.place: dict[str, tuple[str, Cell | None]] = {}
        self.scores: dict[tuple[str, str, str], float] = {}
        self.by_node: dict[str, set[tuple[str, str, str]]] = {}
        self.ranked: list[Candidate] = []
        self.built: dict[str, tuple[str, str, float, float]] = {}
        self.dirty: set[str] = set()
        self.frame = -(10**18)

    # ---- geometry of the bound -----------------------------------------------------------------
    def reach(self, t: RemoteTemplate) -> float | None:
        """Distance beyond which a pair with no co-observation cannot pass (None: no such bound)."""
        if self.delta is None:
            return None
        return t.max_m * (2.0 - self.delta) * (1.0 + 1e-6) + 1e-6

    def _cell(self, n: NodeTrack) -> Cell | None:
        c = n.centroid_world_est
        if c is None:
            return None
        x, y, z = (float(v) for v in np.asarray(c, dtype=np.float64).reshape(3))
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            return None
        k = self.cell_m
        return (math.floor(x / k), math.floor(y / k), math.floor(z / k))

    def _near(self, labels: list[str], n: NodeTrack, reach: float) -> list[str]:
        """Cold nodes with one of ``labels`` whose cell lies within ``reach`` of ``n``'s cell."""
        cell = self._cell(n)
        if cell is None:
            return []
        r = math.ceil(reach / self.cell_m)
        out: list[str] = []
        for label in labels:
            grid = self.grid.get(label)
            if not grid:
                continue
            if len(grid) <= (2 * r + 1) ** 3:
                for (i, j, k), ids in grid.items():
                    if abs(i - cell[0]) <= r and abs(j - cell[1]) <= r and abs(k - cell[2]) <= r:
                        out.extend(ids)
                continue
            for di in range(-r, r + 1):
                for dj in range(-r, r + 1):
                    for dk in range(-r, r + 1):
                        ids = grid.get((cell[0] + di, cell[1] + dj, cell[2] + dk))
                        if ids:
                            out.extend(ids)
        return out

    # ---- node bookkeeping -----------------------------------------------------------------------
    def _window_lo(self, frame: int) -> int:
        return frame - self.cfg.template_covis_window + 1

    def _classify(self, state: MapState, node_id: str, frame: int, terms: _Terms) -> None:
        """Put a node in the hot or the cold set by its observed frames (re-scoring a cold one)."""
        self._remove(node_id)
        n = state.nodes[node_id]
        frames = n.observed_frames
        last = max(frames) if frames else None
        if last is not None and last >= self._window_lo(frame):
            self.hot.add(node_id)
            due = last + self.cfg.template_covis_window
            if self.due.get(node_id) != due:
                self.due[node_id] = due
                heapq.heappush(self.expiry, (due, node_id))
            return
        self.cold.add(node_id)
        label = norm_text(n.label)
        cell = self._cell(n)
        self.place[node_id] = (label, cell)
        if cell is not None:
            self.grid.setdefault(label, {}).setdefault(cell, set()).add(node_id)
        self._score_cold(state, node_id, terms)

    def _remove(self, node_id: str) -> None:
        """Forget a node: its hot/cold membership, its grid cell and its cached pairs."""
        self.hot.discard(node_id)
        self.due.pop(node_id, None)
        if node_id in self.cold:
            self.cold.discard(node_id)
            label, cell = self.place.pop(node_id)
            if cell is not None:
                grid = self.grid[label]
                grid[cell].discard(node_id)
                if not grid[cell]:
                    del grid[cell]
                if not grid:
                    del self.grid[label]
        for key in self.by_node.pop(node_id, ()):
            self._drop_pair(key)

    def _drop_pair(self, key: tuple[str, str, str]) -> None:
        score = self.scores.pop(key, None)
        if score is None:
            return
        tkey, s_id, d_id = key
        item = (-score, tkey, s_id, d_id)
        i = bisect.bisect_left(self.ranked, item)
        if i < len(self.ranked) and self.ranked[i] == item:
            del self.ranked[i]
        for nid in (s_id, d_id):
            keys = self.by_node.get(nid)
            if keys is not None:
                keys.discard(key)

    def _keep_pair(self, tkey: str, s_id: str, d_id: str, score: float) -> None:
        key = (tkey, s_id, d_id)
        self.scores[key] = score
        bisect.insort(self.ranked, (-score, tkey, s_id, d_id))
        self.by_node.setdefault(s_id, set()).add(key)
        self.by_node.setdefault(d_id, set()).add(key)

    def _score_cold(self, state: MapState, node_id: str, terms: _Terms) -> None:
        """Score a node that just turned cold against every cold partner, for every template."""
        rc = self.cfg
        n = state.nodes[node_id]
        label = self.place[node_id][0]
        index = _labels(state)
        for tkey in self.built:
            t = state.templates[tkey]
            reach = self.reach(t)
            if _label_matches(t.src_label, label, rc.template_min_substring):
                dst_labels = index.matching_labels(t.dst_label, rc.template_min_substring)
                partners = self._cold_partners(state, dst_labels, n, reach)
                for d_id in partners:
                    self._try_cold(state, t, node_id, d_id, terms)
            if _label_matches(t.dst_label, label, rc.template_min_substring):
                src_labels = index.matching_labels(t.src_label, rc.template_min_substring)
                for s_id in self._cold_partners(state, src_labels, n, reach):
                    self._try_cold(state, t, s_id, node_id, terms)

    def _cold_partners(
        self, state: MapState, labels: list[str], n: NodeTrack, reach: float | None
    ) -> list[str]:
        if reach is not None:
            return self._near(labels, n, reach)
        index = _labels(state)
        return [i for label in labels for i in index.groups.get(label, ()) if i in self.cold]

    def _try_cold(self, state: MapState, t: RemoteTemplate, s_id: str, d_id: str, terms: _Terms) -> None:
        if s_id == d_id or (t.key, s_id, d_id) in self.scores:
            return
        score = _pair_score(state, self.cfg, t, s_id, d_id, terms)
        if score is not None:
            self._keep_pair(t.key, s_id, d_id, score)

    def _build_template(self, state: MapState, t: RemoteTemplate, terms: _Terms) -> None:
        """(Re)score every cold pair of a template."""
        self._drop_template(t.key)
        rc = self.cfg
        index = _labels(state)
        reach = self.reach(t)
        dst_labels = index.matching_labels(t.dst_label, rc.template_min_substring)
        for s_id in index.matching(t.src_label, rc.template_min_substring):
            if s_id not in self.cold:
                continue
            for d_id in self._cold_partners(state, dst_labels, state.nodes[s_id], reach):
                self._try_cold(state, t, s_id, d_id, terms)
        self.built[t.key] = (t.src_label, t.dst_label, t.min_m, t.max_m)

    def _drop_template(self, tkey: str) -> None:
        self.built.pop(tkey, None)
        for key in [k for k in self.scores if k[0] == tkey]:
            self._drop_pair(key)

    def rebuild(self, state: MapState, frame: int, terms: _Terms) -> None:
        """Forget everything and classify every node (templates are scored again by :meth:`sync`)."""
        self.__init__(self.cfg)  # type: ignore[misc]
        for node_id in sorted(state.nodes):
            self._classify(state, node_id, frame, terms)

    def sync(self, state: MapState, fin: FrameInput, terms: _Terms) -> None:
        """Bring the hot/cold split, the grid and the cold pairs up to ``fin.frame``."""
        frame = fin.frame
        blocked = blocked_labels(state.cfg.skip_labels)
        live = {
            k: t
            for k, t in state.templates.items()
            if norm_text(t.src_label) not in blocked and norm_text(t.dst_label) not in blocked
        }
        for tkey in [k for k in self.built if k not in live]:
            self._drop_template(tkey)
        self.dirty |= state.edges.take_committed_flips()
        if frame >= self.frame:
            observed = {fo.node_id for fo in fin.observations if fo.node_id and fo.node_id in state.nodes}
            for node_id in sorted(observed | {d for d in self.dirty if d in state.nodes}):
                self._classify(state, node_id, frame, terms)
            self.dirty.clear()
        if frame < self.frame or len(self.hot) + len(self.cold) != len(state.nodes):
            # frames went back, or nodes came or went outside the tracked paths: start over
            self.rebuild(state, frame, terms)
        self.frame = frame
        lo = self._window_lo(frame)
        while self.expiry and self.expiry[0][0] <= frame:
            due, node_id = heapq.heappop(self.expiry)
            if self.due.get(node_id) != due or node_id not in self.hot:
                continue
            frames = state.nodes[node_id].observed_frames
            if not frames or max(frames) < lo:
                self._classify(state, node_id, frame, terms)
        for tkey in sorted(live):
            t = live[tkey]
            if self.built.get(tkey) != (t.src_label, t.dst_label, t.min_m, t.max_m):
                self._build_template(state, t, terms)

    # ---- this frame's candidates ----------------------------------------------------------------
    def candidates(self, state: MapState, fin: FrameInput, index: _LabelIndex) -> list[Candidate]:
        """Every candidate (score, template, source, target) of the frame, best first (up to top-k)."""
        rc = self.cfg
        terms = _Terms(fin.frame - rc.template_covis_window + 1)
        self.sync(state, fin, terms)
        out: list[Candidate] = list(self.ranked[: rc.template_top_k])
        out = [(-c[0], c[1], c[2], c[3]) for c in out]
        hot = self.hot
        for tkey in sorted(self.built):
            t = state.templates[tkey]
            reach = self.reach(t)
            src_labels = index.matching_labels(t.src_label, rc.template_min_substring)
            dst_labels = index.matching_labels(t.dst_label, rc.template_min_substring)
            hot_src = [i for label in src_labels for i in index.groups.get(label, ()) if i in hot]
            hot_dst = [i for label in dst_labels for i in index.groups.get(label, ()) if i in hot]
            for s_id in hot_src:
                for d_id in hot_dst:
                    self._fresh(state, t, s_id, d_id, terms, out)
                for d_id in self._cold_partners(state, dst_labels, state.nodes[s_id], reach):
                    self._fresh(state, t, s_id, d_id, terms, out)
            for d_id in hot_dst:
                for s_id in self._cold_partners(state, src_labels, state.nodes[d_id], reach):
                    self._fresh(state, t, s_id, d_id, terms, out)
        return out

    def _fresh(
        self,
        state: MapState,
        t: RemoteTemplate,
        s_id: str,
        d_id: str,
        terms: _Terms,
        out: list[Candidate],
    ) -> None:
        if s_id == d_id:
            return
        score = _pair_score(state, self.cfg, t, s_id, d_id, terms)
        if score is not None:
            out.append((score, t.key, s_id, d_id))


class _Terms:
    """Per-node terms of :func:`template_spatial_score` for one frame (window start ``lo``)."""

    def __init__(self, lo: int) -> None:
        self.lo = lo
        self.memo: dict[str, tuple[float, set[int], float, np.ndarray | None]] = {}

    def get(self, state: MapState, node_id: str) -> tuple[float, set[int], float, np.ndarray | None]:
        hit = self.memo.get(node_id)
        if hit is None:
            n = state.nodes[node_id]
            c = None if n.centroid_world_est is None else np.asarray(n.centroid_world_est)
            recent = {f for f in n.observed_frames if f >= self.lo}
            hit = self.memo[node_id] = (
                endpoint_maturity(state, n),
                recent,
                n.best_view_score,
                c,
            )
        return hit


def _pair_score(
    state: MapState,
    rc: RemoteConfig,
    t: RemoteTemplate,
    s_id: str,
    d_id: str,
    terms: _Terms,
) -> float | None:
    """The spatial score of a template pair when it passes both gates, else None.

    The same operations as :func:`template_spatial_score` on the memoised node terms.
    """
    m_s, f_s, v_s, c_s = terms.get(state, s_id)
    m_d, f_d, v_d, c_d = terms.get(state, d_id)
    mat = 0.5 * (m_s + m_d)
    if mat < rc.template_maturity:
        return None
    dist: float | None = None
    if c_s is not None and c_d is not None:
        dist = float(np.linalg.norm(c_s - c_d))
        if not math.isfinite(dist):
            dist = None
    score = _spatial_score(rc, t, mat, dist, len(f_s & f_d), 0.5 * (v_s + v_d))
    return score if score >= rc.template_spatial else None


def process_templates(state: MapState, fin: FrameInput, rec: FrameRecords) -> None:
    """Scene-level remote templates as weak priors (paper § Remote Relations; mapper.md §9.5).

    Templates come from ``remote_relation_candidates`` and any ``scene_atlas`` / ``atlas`` /
    ``remote_atlas`` remote relations of ``frame_result`` (key ``src->dst:rel``, support +1 per frame
    listed, at most ``template_capacity``, least recently seen evicted). Every frame, each template's
    node pairs (labels equal, or one containing the other with ≥ ``template_min_substring``
    characters) with mean endpoint maturity ≥ ``template_maturity`` and spatial score ≥
    ``template_spatial`` are candidates; the best ``template_top_k`` are kept.

    A kept candidate is accumulated into its relation's posterior as a weak prior: its score is raised
    to ``template_prior_w`` × its best spatial score so far, with no support frame and no history
    entry, so a template alone never makes a pair stable (the paper). With ``tentative`` on, a
    candidate with score ≥ ``template_write`` is also written as a tentative TTL edge (the reference,
    source ``remote_atlas_spatial``, support = the template's). The reference also queues candidates in
    [template_spatial, template_write) for LLaVA verification whose result it never uses
    (mapper.md §17.10); that queue is not built.
    """
    rc = state.cfg.remote
    if not (rc.enabled and rc.templates):
        return
    _update_templates(state, fin)
    index = _labels(state, fin)
    pairs = state.template_pairs
    if not isinstance(pairs, _TemplatePairs) or pairs.cfg is not rc:
        pairs = state.template_pairs = _TemplatePairs(rc)
    cands = pairs.candidates(state, fin, index)
    cands.sort(key=lambda c: (-c[0], c[1], c[2], c[3]))
    priors: dict[str, dict[Pair, float]] = {}
    for score, tkey, s_id, d_id in cands[: rc.template_top_k]:
        t = state.templates[tkey]
        pair = (s_id, d_id)
        key = relation_key(t.src_label, t.relation_text, t.dst_label)
        existing_post = state.remote_posteriors.get(key)
        target = rc.template_prior_w * score
        add = target - (existing_post.priors.get(pair, 0.0) if existing_post is not None else 0.0)
        if add > 0.0:
            post = _posterior(state, key, t.relation_text, t.src_label, t.dst_label)
            post.priors[pair] = target
            post.core.scores[pair] = post.core.scores.get(pair, 0.0) + add
            post.core.rank()
            priors.setdefault(key, {})[pair] = add
        if rc.tentative and score >= rc.template_write:
            edge = PersistentEdge(
                edge_id=f"remote:{fin.frame:06d}:atlas:{s_id}>{d_id}",
                src=s_id,
                dst=d_id,
                edge_type=EdgeType.REMOTE,
                relation_text=t.relation_text,
                status=EdgeStatus.TENTATIVE,
                retention=EdgeRetention.TTL,
                committed_kf=-1,
                support_count=t.support,
                evidence_score=float(score),
                first_seen_frame=fin.frame,
                last_seen_frame=fin.frame,
                last_update_source="remote_atlas_spatial",
                margin=0.0,
                latest_margin=0.0,
                recent_support_count=0,
                switch_count=0,
            )
            existing = state.edges.remote.get(edge.remote_key())
            if existing is None or existing.status is not EdgeStatus.COMMITTED:
                res = state.edges.upsert_remote(edge)
                rec.edge_events.append(_edge_event(res.edge, EdgeEventKind.TENTATIVE, "remote_atlas_spatial"))
    for key in sorted(priors):
        rec.remote_updates.append(_update_record(state.remote_posteriors[key], priors[key], "template"))
