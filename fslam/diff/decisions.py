"""The first divergent decision of two runs, and the config keys that differ between them.

The decision channels of both runs are scanned in frame order, in lockstep:

| channel | decisions (kind) | identity | compared outcome |
|---|---|---|---|
| ``/map/association`` records | ``association``, ``birth`` | (role, detection id) | outcome, node, stage |
| ``/map/events`` node events | ``birth``, ``promotion``, ``anchor``, ``merge``, ``deletion``, ``node_update`` | (event group, node; a merge's absorbed node) | event kind and keyframe; a merge's survivor |
| ``/map/events`` edge events | ``edge_commit``, ``remote_commit``, ``edge_update`` | local: the child; remote: (controller, target, text) | the frame's events of it: parent, type, event kind, status |
| ``/loop/verification`` | ``loop_verification`` | (query, match keyframe) | accepted |
| ``/optimize/loops`` | ``loop_acceptance`` | (query, match keyframe) | added |

A frame whose messages on these channels are byte-identical in both runs holds no divergent decision
and is not decoded. In the first frame where some decision's outcome differs, or a decision exists
in one run only, the earliest such decision (channel order above, then position in the channel) is
reported: its frame, stage and kind, its subject, both runs' outcomes and numbers side by side (an
association's candidate row from the ``AssociationBlock`` matrices: O, d, τ, D, L, T, C_par, P, the
adjustment, S and the gate; an edge's local or remote posterior at that frame; a node event's reason;
a loop's verification or gate numbers). Scores alone never make a divergence: only the decision does.
Node ids are compared as they are (lineage ids), which is meaningful when one run is a replay of the
other; for unrelated runs the first divergence is usually an observation present in one run only.
"""

from __future__ import annotations

import enum
import fnmatch
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fslam.config import migrate_moved_keys
from fslam.diff.errors import DiffError
from fslam.errors import ConfigError
from fslam.log.reader import Log, RawMessage
from fslam.log.topics import TopicReader
from fslam.msgs import (
    AssocGate,
    AssociationOutcome,
    AssociationSet,
    EdgeEventKind,
    EdgePosteriorSet,
    EdgeStatus,
    EdgeType,
    LoopGateSet,
    MapEvents,
    NodeEventKind,
    RemotePosteriorSet,
    VerificationResult,
)

__all__ = [
    "DECISION_TOPICS",
    "CandidateTerms",
    "ConfigChange",
    "DecisionDiff",
    "DecisionKind",
    "DecisionSide",
    "DecisionStage",
    "DivergentDecision",
    "config_changes",
    "first_divergent_decision",
    "flatten_config",
]

ASSOCIATION_TOPIC = "/map/association"
EVENTS_TOPIC = "/map/events"
VERIFICATION_TOPIC = "/loop/verification"
GATE_TOPIC = "/optimize/loops"
EDGE_POSTERIOR_TOPIC = "/map/edge_posterior"
REMOTE_POSTERIOR_TOPIC = "/map/remote_posterior"
#: The channels whose decisions are compared, in the order a frame's decisions are taken.
DECISION_TOPICS: tuple[str, ...] = (ASSOCIATION_TOPIC, EVENTS_TOPIC, VERIFICATION_TOPIC, GATE_TOPIC)
_TERM_TOPICS: tuple[str, ...] = (EDGE_POSTERIOR_TOPIC, REMOTE_POSTERIOR_TOPIC)
_MISSING = object()


class DecisionStage(enum.StrEnum):
    """The stage that took a decision."""

    MAP = "map"
    LOOP = "loop"
    OPTIMIZE = "optimize"


class DecisionKind(enum.StrEnum):
    """What kind of decision diverged."""

    ASSOCIATION = "association"  # which node an observation updated
    BIRTH = "birth"  # an observation became a new node (in one run, or a birth event)
    PROMOTION = "promotion"  # promote / promote_reject of a node's anchor
    ANCHOR = "anchor"  # anchor candidate, provisional support, fusion, auxiliary anchor, re-anchoring
    MERGE = "merge"  # which node absorbed another
    DELETION = "deletion"  # a node was deleted
    NODE_UPDATE = "node_update"  # any other node event (cabinet groups, display adjustments)
    EDGE_COMMIT = "edge_commit"  # a local edge was committed (to which parent)
    REMOTE_COMMIT = "remote_commit"  # a remote edge was committed
    EDGE_UPDATE = "edge_update"  # a tentative write, replacement, removal, expiry or block of an edge
    LOOP_VERIFICATION = "loop_verification"  # a loop candidate passed geometric verification or not
    LOOP_ACCEPTANCE = "loop_acceptance"  # the consistency gate added a verified loop or refused it


_NODE_KIND: Mapping[NodeEventKind, tuple[DecisionKind, str]] = {
    NodeEventKind.BIRTH: (DecisionKind.BIRTH, "birth"),
    NodeEventKind.PROMOTE: (DecisionKind.PROMOTION, "promotion"),
    NodeEventKind.PROMOTE_REJECT: (DecisionKind.PROMOTION, "promotion"),
    NodeEventKind.CANDIDATE: (DecisionKind.ANCHOR, "candidate"),
    NodeEventKind.PROVISIONAL: (DecisionKind.ANCHOR, "provisional"),
    NodeEventKind.FUSE: (DecisionKind.ANCHOR, "fuse"),
    NodeEventKind.FUSE_REJECT: (DecisionKind.ANCHOR, "fuse"),
    NodeEventKind.AUX_ANCHOR: (DecisionKind.ANCHOR, "aux_anchor"),
    NodeEventKind.REANCHOR: (DecisionKind.ANCHOR, "reanchor"),
    NodeEventKind.MERGE: (DecisionKind.MERGE, "merge"),
    NodeEventKind.DELETE: (DecisionKind.DELETION, "delete"),
}


# -- records -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CandidateTerms:
    """One (observation, node) cell of an ``AssociationBlock``; NaN terms become None in JSON.

    Attributes:
        overlap: O (effective).
        dist_m: d (metres).
        tau_m: τ (stage 1) or τ_b (stage 2).
        dist_term: D.
        label_term: L.
        subtype_term: T.
        parent_term: C_par.
        penalty: P.
        adjust: Post-hoc adjustment.
        score: S.
        gate: The pair's ``AssocGate`` name.
        assigned: The stage's assignment chose this pair.
    """

    overlap: float
    dist_m: float
    tau_m: float
    dist_term: float
    label_term: float
    subtype_term: float
    parent_term: float
    penalty: float
    adjust: float
    score: float
    gate: str
    assigned: bool

    def to_json(self) -> dict[str, Any]:
        """A JSON-serialisable form."""
        return _jsonable(
            {
                "O": self.overlap,
                "d_m": self.dist_m,
                "tau_m": self.tau_m,
                "D": self.dist_term,
                "L": self.label_term,
                "T": self.subtype_term,
                "C_par": self.parent_term,
                "P": self.penalty,
                "adjust": self.adjust,
                "S": self.score,
                "gate": self.gate,
                "assigned": self.assigned,
            }
        )


@dataclass(frozen=True)
class CandidateRow:
    """A candidate node of the diverging observation, in both runs.

    Attributes:
        stage: Association stage (1 or 2).
        node_id: The candidate node.
        a: Its terms in A (None: not a candidate there).
        b: Its terms in B.
    """

    stage: int
    node_id: str
    a: CandidateTerms | None
    b: CandidateTerms | None


@dataclass(frozen=True)
class DecisionSide:
    """One run's side of a divergent decision.

    Attributes:
        outcome: The decision in words (``matched U-000007-01 (stage 1)``, ``commit → C-000008-00``...).
        fields: The record's fields and numbers (reason, scores, keyframes ...).
        posterior: For edge decisions: the local or remote posterior of the child / pair at that frame.
    """

    outcome: str
    fields: Mapping[str, Any]
    posterior: Mapping[str, Any] | None = None

    def to_json(self) -> dict[str, Any]:
        """A JSON-serialisable form."""
        return {
            "outcome": self.outcome,
            "fields": _jsonable(dict(self.fields)),
            "posterior": None if self.posterior is None else _jsonable(dict(self.posterior)),
        }


@dataclass(frozen=True)
class DivergentDecision:
    """The first decision on which two runs differ.

    Attributes:
        frame: Frame (the end-of-run pseudo-frame for the end-of-run step).
        stage: The stage that took it.
        kind: What kind of decision.
        subject: What it concerns: ``{"type": "observation", "role", "det_id", "label"}``,
            ``{"type": "node", "node_id"}``, ``{"type": "merge", "absorbed"}``,
            ``{"type": "edge", "child"}``, ``{"type": "remote", "src", "dst", "relation"}``
            or ``{"type": "loop", "kf_query", "kf_match"}``.
        a: A's decision (None: A took no such decision in this frame).
        b: B's decision.
        candidates: For association decisions: the observation's candidate rows in both runs.
        others_in_frame: Further decisions of the same frame that differ.
    """

    frame: int
    stage: DecisionStage
    kind: DecisionKind
    subject: Mapping[str, Any]
    a: DecisionSide | None
    b: DecisionSide | None
    candidates: tuple[CandidateRow, ...] = ()
    others_in_frame: int = 0

    def describe(self) -> str:
        """The subject in words."""
        s = self.subject
        t = s.get("type")
        if t == "observation":
            return f"observation {s['role']} det {s['det_id']} ({s['label']})"
        if t == "node":
            return f"node {s['node_id']}"
        if t == "merge":
            return f"merge of node {s['absorbed']}"
        if t == "edge":
            return f"local edge of child {s['child']}"
        if t == "remote":
            return f"remote {s['src']} —{s['relation']}→ {s['dst']}"
        if t == "loop":
            return f"loop kf {s['kf_query']} ↔ kf {s['kf_match']}"
        return str(dict(s))

    def to_json(self) -> dict[str, Any]:
        """A JSON-serialisable form."""
        return {
            "frame": self.frame,
            "stage": self.stage.value,
            "kind": self.kind.value,
            "subject": _jsonable(dict(self.subject)),
            "description": self.describe(),
            "a": None if self.a is None else self.a.to_json(),
            "b": None if self.b is None else self.b.to_json(),
            "candidates": [
                {
                    "stage": c.stage,
                    "node_id": c.node_id,
                    "a": None if c.a is None else c.a.to_json(),
                    "b": None if c.b is None else c.b.to_json(),
                }
                for c in self.candidates
            ],
            "others_in_frame": self.others_in_frame,
        }


@dataclass(frozen=True)
class ConfigChange:
    """A config key whose resolved value differs.

    Attributes:
        key: Dotted key (``map.assoc.mode``).
        a: Value in A (None also when the key is absent there).
        b: Value in B.
        only_in: ``"a"`` or ``"b"`` when the key exists in one run only, else None.
    """

    key: str
    a: Any
    b: Any
    only_in: str | None = None


@dataclass(frozen=True)
class DecisionDiff:
    """The decision scan of two runs.

    Attributes:
        first: The first divergent decision, None when every compared decision agrees.
        topics: The decision channels compared (present in at least one run and not ignored).
        frames_compared: Frames read up to the first divergence (or to the end).
        frames_decoded: Frames whose messages differed in bytes and were decoded.
        config_changes: Config keys that differ between the runs.
    """

    first: DivergentDecision | None
    topics: tuple[str, ...]
    frames_compared: int
    frames_decoded: int
    config_changes: tuple[ConfigChange, ...] = field(default_factory=tuple)

    @property
    def identical(self) -> bool:
        """No decision diverges."""
        return self.first is None

    def to_json(self) -> dict[str, Any]:
        """A JSON-serialisable form (schema in docs/inspect.md)."""
        return {
            "identical": self.identical,
            "topics": list(self.topics),
            "frames_compared": self.frames_compared,
            "frames_decoded": self.frames_decoded,
            "first": None if self.first is None else self.first.to_json(),
            "config_changes": [
                {"key": c.key, "a": _jsonable(c.a), "b": _jsonable(c.b), "only_in": c.only_in}
                for c in self.config_changes
            ],
        }


# -- helpers -----------------------------------------------------------------------------------------
def _jsonable(v: Any) -> Any:
    """Enums, tuples, numpy values as JSON values (NaN and infinities as None)."""
    if isinstance(v, bool) or v is None or isinstance(v, str):
        return v
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, enum.Enum):
        return v.value
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, Mapping):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (tuple, list)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return [_jsonable(x) for x in v.tolist()]
    return str(v)


def flatten_config(cfg: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """A nested config as ``{dotted key: value}`` (tables flattened, lists kept as values)."""
    out: dict[str, Any] = {}
    for k, v in cfg.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten_config(v, key + "."))
        else:
            out[key] = v
    return out


def config_changes(a: Mapping[str, Any], b: Mapping[str, Any]) -> tuple[ConfigChange, ...]:
    """The dotted keys whose values differ between two resolved configs, sorted by key.

    Keys that moved between fslam versions (:data:`fslam.config.MOVED_KEYS`) are compared at their new
    place, so an older log's config does not differ from a newer one's by a key's location alone.
    """
    fa, fb = flatten_config(_migrated(a, "A")), flatten_config(_migrated(b, "B"))
    out = []
    for k in sorted(set(fa) | set(fb)):
        x, y = fa.get(k, _MISSING), fb.get(k, _MISSING)
        if x != y:
            only = "b" if x is _MISSING else "a" if y is _MISSING else None
            out.append(ConfigChange(k, None if x is _MISSING else x, None if y is _MISSING else y, only))
    return tuple(out)


def _migrated(config: Mapping[str, Any], side: str) -> Mapping[str, Any]:
    try:
        return migrate_moved_keys(config, source=f"run {side}'s recorded config")
    except ConfigError:  # a recorded config with both places set: compare it as recorded
        return config


@dataclass(frozen=True)
class _Item:
    """One decision of one run in one frame."""

    rank: int
    pos: int
    kind: DecisionKind
    stage: DecisionStage
    key: tuple[Any, ...]
    value: tuple[Any, ...]
    subject: Mapping[str, Any]
    outcome: str
    fields: Mapping[str, Any]


def _fmt(x: float) -> str:
    return "—" if not math.isfinite(x) else f"{x:.3f}"


def _association_items(a: AssociationSet) -> list[_Item]:
    out = []
    for pos, r in enumerate(a.records):
        new = r.outcome is AssociationOutcome.NEW
        outcome = (
            f"new node {r.node_id} ({r.reason})"
            if new
            else f"matched {r.node_id} (stage {r.stage}, S={_fmt(r.score)})"
        )
        out.append(
            _Item(
                rank=0,
                pos=pos,
                kind=DecisionKind.BIRTH if new else DecisionKind.ASSOCIATION,
                stage=DecisionStage.MAP,
                key=("association", r.role.value, int(r.det_id)),
                value=(r.outcome.value, r.node_id, int(r.stage)),
                subject={
                    "type": "observation",
                    "role": r.role.value,
                    "det_id": int(r.det_id),
                    "label": r.label,
                },
                outcome=outcome,
                fields={
                    "outcome": r.outcome.value,
                    "node_id": r.node_id,
                    "stage": int(r.stage),
                    "score": float(r.score),
                    "runner_up": r.runner_up,
                    "runner_up_score": float(r.runner_up_score),
                    "reason": r.reason,
                },
            )
        )
    return out


def _event_items(ev: MapEvents) -> list[_Item]:
    out = []
    for pos, n in enumerate(ev.nodes):
        kind, group = _NODE_KIND.get(n.kind, (DecisionKind.NODE_UPDATE, n.kind.value))
        if kind is DecisionKind.MERGE:
            key: tuple[Any, ...] = ("merge", n.other)
            value: tuple[Any, ...] = (n.node_id, int(n.kf_id))
            subject: dict[str, Any] = {"type": "merge", "absorbed": n.other}
            outcome = f"merged into {n.node_id}"
        else:
            key = (group, n.node_id) if kind is not DecisionKind.NODE_UPDATE else (group, n.node_id, n.other)
            value = (n.kind.value, int(n.kf_id))
            subject = {"type": "node", "node_id": n.node_id}
            outcome = n.kind.value + (f" (kf {n.kf_id})" if n.kf_id >= 0 else "")
        out.append(
            _Item(
                rank=1,
                pos=pos,
                kind=kind,
                stage=DecisionStage.MAP,
                key=key,
                value=value,
                subject=subject,
                outcome=outcome,
                fields={
                    "event": n.kind.value,
                    "node_id": n.node_id,
                    "reason": n.reason,
                    "det_id": int(n.det_id),
                    "kf_id": int(n.kf_id),
                    "other": n.other,
                    "label": n.label,
                    "role": n.role.value,
                },
            )
        )
    groups: dict[tuple[Any, ...], list[Any]] = {}
    for e in ev.edges:
        if e.edge_type is EdgeType.REMOTE:
            groups.setdefault(("remote", e.src, e.dst, e.relation_text), []).append(e)
        else:
            groups.setdefault(("edge", e.src), []).append(e)
    for pos, (key, events) in enumerate(groups.items()):
        remote = key[0] == "remote"
        commits = [
            e
            for e in events
            if e.status is EdgeStatus.COMMITTED and e.kind in (EdgeEventKind.COMMIT, EdgeEventKind.REPLACE)
        ]
        if commits:
            kind = DecisionKind.REMOTE_COMMIT if remote else DecisionKind.EDGE_COMMIT
        else:
            kind = DecisionKind.EDGE_UPDATE
        main = commits[-1] if commits else events[-1]
        if remote:
            value: tuple[Any, ...] = tuple((e.kind.value, e.status.value) for e in events)
            subject: dict[str, Any] = {
                "type": "remote",
                "src": main.src,
                "dst": main.dst,
                "relation": main.relation_text,
            }
            outcome = "; ".join(f"{e.kind.value} ({e.status.value})" for e in events)
        else:
            value = tuple((e.dst, e.edge_type.value, e.kind.value, e.status.value) for e in events)
            subject = {"type": "edge", "child": main.src}
            outcome = "; ".join(
                f"{e.kind.value} → {e.dst} ({e.edge_type.value}, {e.status.value})" for e in events
            )
        out.append(
            _Item(
                rank=2,
                pos=pos,
                kind=kind,
                stage=DecisionStage.MAP,
                key=key,
                value=value,
                subject=subject,
                outcome=outcome,
                fields={
                    "event": main.kind.value,
                    "edge_id": main.edge_id,
                    "src": main.src,
                    "dst": main.dst,
                    "edge_type": main.edge_type.value,
                    "status": main.status.value,
                    "retention": main.retention.value,
                    "reason": main.reason,
                    "support": float(main.support),
                    "margin": float(main.margin),
                    "relation_text": main.relation_text,
                    "events": len(events),
                },
            )
        )
    return out


def _verification_items(v: VerificationResult) -> list[_Item]:
    return [
        _Item(
            rank=3,
            pos=pos,
            kind=DecisionKind.LOOP_VERIFICATION,
            stage=DecisionStage.LOOP,
            key=("verify", int(r.kf_query), int(r.kf_match)),
            value=(bool(r.accepted),),
            subject={"type": "loop", "kf_query": int(r.kf_query), "kf_match": int(r.kf_match)},
            outcome="accepted" if r.accepted else f"rejected ({r.reason})",
            fields={
                "accepted": bool(r.accepted),
                "reason": r.reason,
                "n_matches": int(r.n_matches),
                "n_inliers": int(r.n_inliers),
                "inlier_frac": float(r.inlier_frac),
                "detail": r.detail,
            },
        )
        for pos, r in enumerate(v.results)
    ]


def _gate_items(g: LoopGateSet) -> list[_Item]:
    return [
        _Item(
            rank=4,
            pos=pos,
            kind=DecisionKind.LOOP_ACCEPTANCE,
            stage=DecisionStage.OPTIMIZE,
            key=("gate", int(d.kf_query), int(d.kf_match)),
            value=(bool(d.added),),
            subject={"type": "loop", "kf_query": int(d.kf_query), "kf_match": int(d.kf_match)},
            outcome="added" if d.added else f"refused ({d.reason})",
            fields={
                "added": bool(d.added),
                "reason": d.reason,
                "trans_discrepancy_m": float(d.trans_discrepancy_m),
                "rot_discrepancy_rad": float(d.rot_discrepancy_rad),
                "path_m": float(d.path_m),
            },
        )
        for pos, d in enumerate(g.decisions)
    ]


def _items(reader: TopicReader, raws: Mapping[str, RawMessage]) -> list[_Item]:
    out: list[_Item] = []
    for topic, extract in (
        (ASSOCIATION_TOPIC, _association_items),
        (EVENTS_TOPIC, _event_items),
        (VERIFICATION_TOPIC, _verification_items),
        (GATE_TOPIC, _gate_items),
    ):
        m = raws.get(topic)
        if m is not None:
            out.extend(extract(reader.decode(topic, m)))  # type: ignore[operator]
    return out


def _keyed(items: Sequence[_Item]) -> dict[tuple[Any, ...], _Item]:
    """Items by key, repeated keys numbered by occurrence."""
    out: dict[tuple[Any, ...], _Item] = {}
    seen: dict[tuple[Any, ...], int] = {}
    for it in items:
        n = seen.get(it.key, 0)
        seen[it.key] = n + 1
        out[(*it.key, n)] = it
    return out


def _frames(reader: TopicReader, topics: Sequence[str]) -> Iterator[tuple[int, dict[str, RawMessage]]]:
    """(frame, {logical topic: raw message}) in frame order."""
    frame: int | None = None
    group: dict[str, RawMessage] = {}
    for topic, m in reader.raw(topics):
        if frame is not None and m.sequence != frame:
            yield frame, group
            group = {}
        frame = m.sequence
        group[topic] = m
    if frame is not None:
        yield frame, group


def _lockstep(
    fa: Iterator[tuple[int, dict[str, RawMessage]]], fb: Iterator[tuple[int, dict[str, RawMessage]]]
) -> Iterator[tuple[int, dict[str, RawMessage], dict[str, RawMessage]]]:
    """Both runs' frames merged by frame index (an absent side is empty)."""
    xa, xb = next(fa, None), next(fb, None)
    while xa is not None or xb is not None:
        if xb is None or (xa is not None and xa[0] < xb[0]):
            assert xa is not None
            yield xa[0], xa[1], {}
            xa = next(fa, None)
        elif xa is None or xb[0] < xa[0]:
            yield xb[0], {}, xb[1]
            xb = next(fb, None)
        else:
            yield xa[0], xa[1], xb[1]
            xa, xb = next(fa, None), next(fb, None)


def _candidate_terms(
    reader: TopicReader, raw: RawMessage | None, role: str, det_id: int
) -> dict[tuple[int, str], CandidateTerms]:
    if raw is None:
        return {}
    s: AssociationSet = reader.decode(ASSOCIATION_TOPIC, raw)
    out: dict[tuple[int, str], CandidateTerms] = {}
    for b in s.blocks:
        if b.role.value != role:
            continue
        rows = np.flatnonzero(np.asarray(b.obs_det_ids) == det_id)
        if rows.size == 0:
            continue
        i = int(rows[0])
        chosen = int(b.assigned[i]) if len(b.assigned) > i else -1
        for j, node in enumerate(b.node_ids):
            out[(int(b.stage), node)] = CandidateTerms(
                overlap=float(b.overlap[i, j]),
                dist_m=float(b.dist_m[i, j]),
                tau_m=float(b.tau_m[i, j]),
                dist_term=float(b.dist_term[i, j]),
                label_term=float(b.label_term[i, j]),
                subtype_term=float(b.subtype_term[i, j]),
                parent_term=float(b.parent_term[i, j]),
                penalty=float(b.penalty[i, j]),
                adjust=float(b.adjust[i, j]),
                score=float(b.score[i, j]),
                gate=AssocGate(int(b.gate[i, j])).name,
                assigned=chosen == j,
            )
    return out


def _local_posterior(reader: TopicReader, raw: RawMessage | None, child: str) -> dict[str, Any] | None:
    if raw is None:
        return None
    s: EdgePosteriorSet = reader.decode(EDGE_POSTERIOR_TOPIC, raw)
    for u in s.updates:
        if u.child == child:
            return {
                "child": u.child,
                "parents": list(u.parents),
                "u": u.u,
                "r": u.r,
                "support_frames": u.support_frames,
                "top1": u.top1,
                "top2": u.top2,
                "margin": u.margin,
                "latest_margin": u.latest_margin,
                "stable_parent": u.stable_parent,
                "stable": u.stable,
                "commit_ready": u.commit_ready,
                "switches": u.switches,
                "ambiguity": u.ambiguity,
            }
    return None


def _remote_posterior(
    reader: TopicReader, raw: RawMessage | None, src: str, dst: str, relation: str
) -> dict[str, Any] | None:
    if raw is None:
        return None
    s: RemotePosteriorSet = reader.decode(REMOTE_POSTERIOR_TOPIC, raw)
    for u in s.updates:
        pairs = list(zip(u.src_ids, u.dst_ids, strict=True))
        if u.relation_text == relation and (src, dst) in pairs:
            return {
                "relation_key": u.relation_key,
                "pairs": [list(p) for p in pairs],
                "omega": u.omega,
                "scores": u.scores,
                "support_frames": u.support_frames,
                "top1": u.top1,
                "margin": u.margin,
                "stable": u.stable,
                "source": u.source,
            }
    return None


def _side(item: _Item | None, reader: TopicReader, raws: Mapping[str, RawMessage]) -> DecisionSide | None:
    if item is None:
        return None
    posterior = None
    s = item.subject
    if s.get("type") == "edge":
        posterior = _local_posterior(reader, raws.get(EDGE_POSTERIOR_TOPIC), str(s["child"]))
    elif s.get("type") == "remote":
        posterior = _remote_posterior(
            reader, raws.get(REMOTE_POSTERIOR_TOPIC), str(s["src"]), str(s["dst"]), str(s["relation"])
        )
    return DecisionSide(item.outcome, item.fields, None if posterior is None else _jsonable(posterior))


def _kind(x: _Item | None, y: _Item | None) -> DecisionKind:
    kinds = {i.kind for i in (x, y) if i is not None}
    if DecisionKind.BIRTH in kinds and DecisionKind.ASSOCIATION in kinds:
        return DecisionKind.BIRTH  # one run matched the observation, the other made a node of it
    for commit in (DecisionKind.EDGE_COMMIT, DecisionKind.REMOTE_COMMIT):
        if commit in kinds:
            return commit  # one run committed the edge, the other only updated it (or did nothing)
    return next(i.kind for i in (x, y) if i is not None)


def _divergence(
    frame: int,
    items_a: list[_Item],
    items_b: list[_Item],
    ra: TopicReader,
    rb: TopicReader,
    raws_a: Mapping[str, RawMessage],
    raws_b: Mapping[str, RawMessage],
) -> DivergentDecision | None:
    ka, kb = _keyed(items_a), _keyed(items_b)
    differing = [k for k in ka.keys() | kb.keys() if k not in ka or k not in kb or ka[k].value != kb[k].value]
    if not differing:
        return None

    def order(k: tuple[Any, ...]) -> tuple[int, int, int]:
        x, y = ka.get(k), kb.get(k)
        ranks = [i.rank for i in (x, y) if i is not None]
        pos = [i.pos for i in (x, y) if i is not None]
        return min(ranks), min(pos), 0 if x is not None else 1

    first = min(differing, key=order)
    x, y = ka.get(first), kb.get(first)
    ref = x if x is not None else y
    assert ref is not None
    candidates: tuple[CandidateRow, ...] = ()
    if ref.subject.get("type") == "observation":
        role, det = str(ref.subject["role"]), int(ref.subject["det_id"])
        ta = _candidate_terms(ra, raws_a.get(ASSOCIATION_TOPIC), role, det)
        tb = _candidate_terms(rb, raws_b.get(ASSOCIATION_TOPIC), role, det)
        candidates = tuple(
            CandidateRow(stage, node, ta.get((stage, node)), tb.get((stage, node)))
            for stage, node in sorted(ta.keys() | tb.keys())
        )
    return DivergentDecision(
        frame=frame,
        stage=ref.stage,
        kind=_kind(x, y),
        subject=ref.subject,
        a=_side(x, ra, raws_a),
        b=_side(y, rb, raws_b),
        candidates=candidates,
        others_in_frame=len(differing) - 1,
    )


def first_divergent_decision(a: Log, b: Log, *, ignore: Sequence[str] = ()) -> DecisionDiff:
    """Scan both runs' decision channels in frame order and return the first decision that differs.

    Args:
        a: First run.
        b: Second run.
        ignore: fnmatch patterns of topics to leave out (as ``fslam diff --ignore``).
    """

    def keep(topic: str) -> bool:
        return not any(fnmatch.fnmatchcase(topic, p) for p in ignore)

    ra, rb = TopicReader(a, error=DiffError), TopicReader(b, error=DiffError)
    topics = tuple(t for t in DECISION_TOPICS if keep(t) and (ra.has(t) or rb.has(t)))
    read = (*topics, *(t for t in _TERM_TOPICS if keep(t)))
    changes = config_changes(a.run_info.config, b.run_info.config)
    compared = decoded = 0
    for frame, raws_a, raws_b in _lockstep(_frames(ra, read), _frames(rb, read)):
        compared += 1
        bytes_a = {t: raws_a[t].data for t in topics if t in raws_a}
        bytes_b = {t: raws_b[t].data for t in topics if t in raws_b}
        if bytes_a == bytes_b:
            continue
        decoded += 1
        found = _divergence(frame, _items(ra, raws_a), _items(rb, raws_b), ra, rb, raws_a, raws_b)
        if found is not None:
            return DecisionDiff(found, topics, compared, decoded, changes)
    return DecisionDiff(None, topics, compared, decoded, changes)
