"""Why a node or a loop decision is the way it is: histories read back from a log's decision channels.

:func:`node_history` gathers a node's whole life: the observation that created it, every association
row in which it was a candidate (every term, the gate, the winner and the competitors), its life-cycle
events (anchor candidates, promotions, fusion, re-anchoring, merges, deletion), the edges that touch it
with their commit reasons, the local edge posteriors it takes part in and its remote posteriors.
:func:`loop_history` gathers the loop decisions of a query keyframe: its candidates by stream, their
geometric verification, the consistency gate and the pose update the accepted loops produced.

Only the channels needed are read. The map, loop and optimize channels live in the small chunk lane;
from the mid lane, only the ``/lift/observations`` message of the node's birth frame is decoded. No
image, depth, mask, pointmap or feature chunk is ever decompressed. Map messages are pre-filtered on
their encoded bytes (a protobuf string field holds a node id verbatim), so only the messages that
mention the node are decoded.

Both results are frozen dataclasses with a ``to_dict()`` whose schema is documented in
``docs/inspect.md``: enums become their value (``AssocGate`` its name), NaN and infinite numbers ``null``.
"""

from __future__ import annotations

import dataclasses
import difflib
import enum
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fslam import msgs
from fslam.inspect.errors import InspectError
from fslam.log.reader import Log, RawMessage
from fslam.log.topics import TopicReader
from fslam.msgs import (
    AssocGate,
    AssociationBlock,
    AssociationSet,
    CandidateStream,
    EdgeEventKind,
    EdgePosteriorSet,
    EdgeRetention,
    EdgeStatus,
    EdgeType,
    GeomSource,
    GraphSnapshot,
    LoopCandidates,
    LoopGateSet,
    MapEvents,
    NodeEventKind,
    ObservationSet,
    PoseUpdate,
    RemotePosteriorSet,
    Role,
    TopologyRetrieval,
    TrackingResult,
    VerificationResult,
)

__all__ = [
    "AsCandidate",
    "AssociationRow",
    "Birth",
    "CandidateRow",
    "EdgeEventRow",
    "EdgeSummary",
    "GateRow",
    "LoopFactor",
    "LoopHistory",
    "Merge",
    "NodeEventRow",
    "NodeFate",
    "NodeHistory",
    "NodeState",
    "Observation",
    "PairResult",
    "PairTerms",
    "ParentPosteriorRow",
    "PoseCorrection",
    "PosteriorRow",
    "RemoteRow",
    "SnapshotEdgeRow",
    "VerificationRow",
    "loop_history",
    "node_history",
]

EVENTS_TOPIC = "/map/events"
ASSOCIATION_TOPIC = "/map/association"
POSTERIOR_TOPIC = "/map/edge_posterior"
REMOTE_TOPIC = "/map/remote_posterior"
GRAPH_TOPIC = "/map/graph"
OBSERVATIONS_TOPIC = "/lift/observations"
CANDIDATES_TOPIC = "/loop/candidates"
VERIFICATION_TOPIC = "/loop/verification"
GATE_TOPIC = "/optimize/loops"
POSES_TOPIC = "/optimize/poses"
TOPOLOGY_TOPIC = "/loop/topology"
TRACK_TOPIC = "/track/result"

_NODE_TOPICS = (EVENTS_TOPIC, ASSOCIATION_TOPIC, POSTERIOR_TOPIC, REMOTE_TOPIC, GRAPH_TOPIC)
_LOOP_TOPICS = (CANDIDATES_TOPIC, VERIFICATION_TOPIC, GATE_TOPIC, POSES_TOPIC, TOPOLOGY_TOPIC)
_LINEAGE = re.compile(r"^[OCU]-(?P<frame>\d+)-(?P<det>\d+)$")


# -- JSON --------------------------------------------------------------------------------------------
def _jsonable(v: Any) -> Any:
    """Dataclasses, enums, tuples and numpy scalars as JSON values (NaN and infinities as None)."""
    if isinstance(v, bool) or v is None or isinstance(v, str):
        return v
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, AssocGate):
        return v.name
    if isinstance(v, enum.Enum):
        return v.value
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return f if math.isfinite(f) else None
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: _jsonable(getattr(v, f.name)) for f in dataclasses.fields(v)}
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (tuple, list)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return [_jsonable(x) for x in v.tolist()]
    return v


def _finite(x: float) -> bool:
    return math.isfinite(x)


# -- node history records ------------------------------------------------------------------------------
class PairResult(enum.StrEnum):
    """What an association pair meant for the node."""

    WON = "won"  # the stage's assignment gave the observation to this node
    LOST = "lost"  # valid, but the assignment gave the observation or the node to another pair
    GATED = "gated"  # a gate refused the pair (``gate`` says which)


@dataclass(frozen=True)
class PairTerms:
    """One (observation, node) cell of an ``AssociationBlock``: every term as the log holds it.

    Terms a pair never reached are NaN (``null`` in JSON); see docs/mapper.md § Association.

    Attributes:
        node_id: The column's node.
        stage: 1 or 2.
        gate: The pair's :class:`~fslam.msgs.AssocGate`.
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
    """

    node_id: str
    stage: int
    gate: AssocGate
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


def _pair(b: AssociationBlock, i: int, j: int) -> PairTerms:
    return PairTerms(
        node_id=b.node_ids[j],
        stage=int(b.stage),
        gate=AssocGate(int(b.gate[i, j])),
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
    )


@dataclass(frozen=True)
class AssociationRow:
    """One association row (an observation) in which the node was a candidate column.

    Attributes:
        frame: Frame.
        role: Role of the block.
        stage: 1 or 2.
        det_id: The observation's detection id.
        label: The observation's label ('' when the frame has no record for it).
        result: won, lost or gated.
        pair: The node's cell.
        winner: Node the stage's assignment gave the observation ('' none).
        winner_score: Its score (NaN none).
        competitors: The row's other valid cells (finite score), best first.
        n_columns: Columns of the block.
        outcome: The observation's final outcome (``matched`` / ``new``; '' without a record).
        final_node: The node the observation finally updated (a newborn for ``new``).
        reason: The record's reason (``stage1``, ``stage2`` or the gate of a birth).
    """

    frame: int
    role: Role
    stage: int
    det_id: int
    label: str
    result: PairResult
    pair: PairTerms
    winner: str
    winner_score: float
    competitors: tuple[PairTerms, ...]
    n_columns: int
    outcome: str
    final_node: str
    reason: str


@dataclass(frozen=True)
class Observation:
    """The lifted observation (``/lift/observations``) that created a node.

    Attributes:
        frame: Frame.
        det_id: Detection id.
        label: Label.
        raw_label: The tagger's label before normalisation.
        role: Role.
        score: Detection score.
        box_xyxy: 2D box (pixels).
        touches_border: The mask touches the image border.
        mask_area_px: Mask area.
        n_points: 3D support points kept.
        centroid_cam: Centroid in the camera frame (metres).
        view_score: q (paper Eq. 2).
        mean_confidence: Mean point confidence.
        subtype: Subtype.
        owner_mode: Owner mode of a unit.
        allowed_parents: Allowed parent labels.
        preferred_parents: Preferred parent labels.
    """

    frame: int
    det_id: int
    label: str
    raw_label: str
    role: Role
    score: float
    box_xyxy: tuple[float, float, float, float]
    touches_border: bool
    mask_area_px: int
    n_points: int
    centroid_cam: tuple[float, float, float]
    view_score: float
    mean_confidence: float
    subtype: str
    owner_mode: str
    allowed_parents: tuple[str, ...]
    preferred_parents: tuple[str, ...]


@dataclass(frozen=True)
class Birth:
    """How the node was born.

    Attributes:
        frame: Birth frame.
        kf_id: The frame's keyframe.
        det_id: The observation that created it.
        label: Its label at birth.
        role: Its role.
        reason: Why no existing node took the observation (the ``birth`` event's reason).
        observation: The observation (None when the log has no ``/lift/observations`` for the frame).
        candidates: The observation's row in that frame's association blocks: every node it did not
            match, with gate and terms.
    """

    frame: int
    kf_id: int
    det_id: int
    label: str
    role: Role
    reason: str
    observation: Observation | None
    candidates: tuple[PairTerms, ...]


@dataclass(frozen=True)
class NodeEventRow:
    """A life-cycle event of the node (``/map/events``).

    Attributes:
        frame: Frame of the event (the end-of-run pseudo-frame for the end of the run).
        frame_kf: The frame's keyframe.
        kind: What happened.
        det_id: Observation involved (-1 none).
        kf_id: Keyframe involved (the anchor for promote / re-anchor; -1 none).
        other: The other node of a merge.
        label: The node's label after the event.
        reason: The rule and the numbers.
    """

    frame: int
    frame_kf: int
    kind: NodeEventKind
    det_id: int
    kf_id: int
    other: str
    label: str
    reason: str


@dataclass(frozen=True)
class Merge:
    """A merge: ``absorbed`` was merged into ``survivor`` (which keeps its id)."""

    frame: int
    survivor: str
    absorbed: str
    reason: str


@dataclass(frozen=True)
class EdgeEventRow:
    """An event of an edge that touches the node (local: child → parent; remote: controller → target)."""

    frame: int
    edge_id: str
    kind: EdgeEventKind
    status: EdgeStatus
    retention: EdgeRetention
    edge_type: EdgeType
    src: str
    dst: str
    reason: str
    support: float
    margin: float
    relation_text: str


@dataclass(frozen=True)
class EdgeSummary:
    """One edge's events, summarised.

    Attributes:
        edge_id: Edge lineage id.
        edge_type: O-C, C-U, O-U or remote.
        src: Child / controller at its last event.
        dst: Parent / target at its last event.
        first_frame: Frame of its first event.
        last_frame: Frame of its last event.
        n_events: Events.
        commit_frame: Frame of its first ``commit`` event (None never committed).
        commit_reason: That event's reason.
        last_kind: Kind of its last event.
        last_status: Status after its last event.
        final_status: Status in the final snapshot ('' not there).
        relation_text: Relation text at its last event.
    """

    edge_id: str
    edge_type: EdgeType
    src: str
    dst: str
    first_frame: int
    last_frame: int
    n_events: int
    commit_frame: int | None
    commit_reason: str
    last_kind: EdgeEventKind
    last_status: EdgeStatus
    final_status: str
    relation_text: str


@dataclass(frozen=True)
class PosteriorRow:
    """The node's own local parent posterior after one frame's update (it is the child)."""

    frame: int
    parents: tuple[str, ...]
    u: tuple[float, ...]
    r: tuple[float, ...]
    support_frames: tuple[int, ...]
    top1: str
    top2: str
    margin: float
    latest_margin: float
    stable_parent: str
    stable: bool
    commit_ready: bool
    switches: int
    ambiguity: int


@dataclass(frozen=True)
class ParentPosteriorRow:
    """The node as a candidate parent in another child's posterior, after one frame's update.

    Attributes:
        frame: Frame.
        child: The child.
        u: This frame's support u_t for the node.
        r: Accumulated support r_t for the node.
        support_frames: Support frames of the node.
        top1: The child's top-1 parent.
        stable_parent: The child's stable parent.
        commit_ready: The child's posterior is commit-ready.
    """

    frame: int
    child: str
    u: float
    r: float
    support_frames: int
    top1: str
    stable_parent: str
    commit_ready: bool


@dataclass(frozen=True)
class RemoteRow:
    """One endpoint pair involving the node in a remote relation posterior, after one frame's update.

    Attributes:
        frame: Frame.
        relation_key: ``src label|relation|dst label``.
        relation_text: ρ.
        source: ``observed``, ``backlog`` or ``template``.
        side: ``src`` (controller) or ``dst`` (target): the node's end.
        partner: The other endpoint.
        omega: This frame's ω_t.
        score: Accumulated support.
        support_frames: Support frames.
        top1: The pair leads the relation.
        stable: The pair is the relation's stable pair.
        margin: The relation's top-1 margin.
    """

    frame: int
    relation_key: str
    relation_text: str
    source: str
    side: str
    partner: str
    omega: float
    score: float
    support_frames: int
    top1: bool
    stable: bool
    margin: float


@dataclass(frozen=True)
class SnapshotEdgeRow:
    """An edge of a snapshot that touches the node."""

    edge_id: str
    edge_type: EdgeType
    src: str
    dst: str
    status: EdgeStatus
    retention: EdgeRetention
    support: float
    margin: float
    relation_text: str
    committed_kf: int


@dataclass(frozen=True)
class NodeState:
    """The node in the last ``/map/graph`` snapshot that holds it.

    Attributes:
        frame: Snapshot frame.
        kf_id: Snapshot keyframe.
        final: The end-of-run snapshot.
        label: Dominant label.
        role: Role.
        anchor_kf: Anchor keyframe (-1 none).
        geom_source: Geometry source.
        stable: Promoted to a stable anchor.
        n_obs: Observations.
        first_frame: Birth frame.
        last_frame: Last observed frame.
        centroid_world: World centroid under the snapshot's poses.
        box_min_world: World box minimum.
        box_max_world: World box maximum.
        edges: The snapshot's edges that touch the node.
    """

    frame: int
    kf_id: int
    final: bool
    label: str
    role: Role
    anchor_kf: int
    geom_source: GeomSource
    stable: bool
    n_obs: int
    first_frame: int
    last_frame: int
    centroid_world: tuple[float, float, float]
    box_min_world: tuple[float, float, float]
    box_max_world: tuple[float, float, float]
    edges: tuple[SnapshotEdgeRow, ...]


class NodeFate(enum.StrEnum):
    """How the node ends."""

    ALIVE = "alive"  # in the final snapshot
    MERGED = "merged"  # merged into another node
    DELETED = "deleted"
    NOT_IN_FINAL = "not_in_final"  # the final snapshot lacks it, with no merge or delete event
    NO_FINAL_SNAPSHOT = "no_final_snapshot"  # the log has no final snapshot (stopped or truncated)


@dataclass(frozen=True)
class NodeHistory:
    """A node's whole life, read back from a log.

    Attributes:
        log: The log's path.
        node_id: The node.
        role: Its role (None when nothing names it).
        label: Its last known label.
        fate: How it ends.
        birth: Its birth (None without a ``birth`` event, e.g. an id known only from a snapshot).
        events: Its life-cycle events, in frame order (merges and deletion included).
        associations: Every association row in which it was a candidate, in frame, role, stage and row
            order.
        merges: Nodes merged into it.
        merged_into: The merge that absorbed it (None if it was not merged).
        merge_chain: The survivors it was merged into, in order (the last one is where it went).
        deleted: Its ``delete`` event (None if not deleted).
        edge_events: Every event of every edge that touched it at some event (also the events after a
            merge rewired the edge to another node).
        edges: Those edges, summarised (first commit and its reason), in order of first event.
        posterior: Its own local parent posterior over time (as the child).
        posterior_as_parent: Its entries in other children's posteriors over time.
        remote: Its remote pair posteriors over time.
        state: The last snapshot that holds it.
        final_frame: Frame of the log's final snapshot (None without one).
    """

    log: str
    node_id: str
    role: Role | None
    label: str
    fate: NodeFate
    birth: Birth | None
    events: tuple[NodeEventRow, ...]
    associations: tuple[AssociationRow, ...]
    merges: tuple[Merge, ...]
    merged_into: Merge | None
    merge_chain: tuple[str, ...]
    deleted: NodeEventRow | None
    edge_events: tuple[EdgeEventRow, ...]
    edges: tuple[EdgeSummary, ...]
    posterior: tuple[PosteriorRow, ...]
    posterior_as_parent: tuple[ParentPosteriorRow, ...]
    remote: tuple[RemoteRow, ...]
    state: NodeState | None
    final_frame: int | None

    def counts(self) -> dict[str, int]:
        """Association rows by result (``won``, ``lost``, ``gated``)."""
        out = {r.value: 0 for r in PairResult}
        for a in self.associations:
            out[a.result.value] += 1
        return out

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable form (schema in docs/inspect.md § fslam why)."""
        d = _jsonable(self)
        return {"kind": "node", **d, "association_counts": self.counts()}


# -- loop history records ------------------------------------------------------------------------------
@dataclass(frozen=True)
class VerificationRow:
    """Geometric verification of one (query, candidate) pair (``/loop/verification``)."""

    frame: int
    kf_match: int
    accepted: bool
    n_matches: int
    n_inliers: int
    inlier_frac: float
    reason: str
    detail: str


@dataclass(frozen=True)
class GateRow:
    """The pose graph's consistency-gate decision on a verified loop (``/optimize/loops``)."""

    frame: int
    kf_query: int
    kf_match: int
    added: bool
    reason: str
    trans_discrepancy_m: float
    rot_discrepancy_rad: float
    path_m: float


@dataclass(frozen=True)
class CandidateRow:
    """A loop candidate of the query keyframe with its verification and gate decision.

    Attributes:
        kf_id: Candidate keyframe.
        stream: Proposing stream.
        score: The stream's score.
        s_g: S_G (NaN when not computed).
        s_ft: S_FT (NaN when not computed).
        rank: Rank within its stream.
        verification: Its verification (None when it was not verified).
        gate: The gate decision (None when it did not reach the gate).
        s_f: S_F of a topology candidate (NaN for a visual one, and when the log has no
            ``/loop/topology``).
        graphlets: A topology candidate's best graphlet matches (those with w > 0), from
            ``/loop/topology``; empty for a visual candidate.
    """

    kf_id: int
    stream: CandidateStream
    score: float
    s_g: float
    s_ft: float
    rank: int
    verification: VerificationRow | None
    gate: GateRow | None
    s_f: float = math.nan
    graphlets: tuple[msgs.GraphletMatch, ...] = ()


@dataclass(frozen=True)
class LoopFactor:
    """A loop factor of the query keyframe in the pose graph.

    Attributes:
        kf_query: Query keyframe.
        kf_match: Candidate keyframe.
        weight: Its weight in the first update that holds it.
        final_weight: Its weight in the last update that holds it.
    """

    kf_query: int
    kf_match: int
    weight: float
    final_weight: float


@dataclass(frozen=True)
class PoseCorrection:
    """The ``/optimize/poses`` update the query's accepted loops produced.

    Attributes:
        frame: Frame the optimiser ran in.
        apply_at_frame: First frame that sees the poses.
        n_loop_factors: Loop factors in the graph.
        iterations: Optimiser iterations.
        error_before: Graph error before.
        error_after: Graph error after.
        factors: The query's loop factors.
        kf_shift_m: How far the update moved the query keyframe (from the previous update's pose, or its
            tracking pose); 0 when a changed-keyframes update leaves it out because an earlier update
            holds it unchanged; NaN when no update holds it.
        kf_shift_rad: The rotation of that move.
    """

    frame: int
    apply_at_frame: int
    n_loop_factors: int
    iterations: int
    error_before: float
    error_after: float
    factors: tuple[LoopFactor, ...]
    kf_shift_m: float
    kf_shift_rad: float


@dataclass(frozen=True)
class AsCandidate:
    """The keyframe as a candidate of another query.

    Attributes:
        frame: Frame of the query.
        query_kf: Query keyframe.
        stream: Proposing stream.
        score: The stream's score.
        rank: Rank within the stream.
        accepted: Its verification accepted it (None not verified).
        reason: The verification's reason ('' not verified).
        added: The gate added it (None did not reach the gate).
    """

    frame: int
    query_kf: int
    stream: CandidateStream
    score: float
    rank: int
    accepted: bool | None
    reason: str
    added: bool | None


@dataclass(frozen=True)
class TopologySummary:
    """How the functional-topology retrieval of a query keyframe ran (``/loop/topology``).

    Attributes:
        n_query_graphlets: Query graphlets compared.
        n_keyframes: Keyframes in the topology index.
        n_scored: Keyframes whose scores were computed (the rest were pruned by the inverted index).
        skipped: Why the retrieval did not run (the deficit gate), '' when it ran.
    """

    n_query_graphlets: int
    n_keyframes: int
    n_scored: int
    skipped: str


@dataclass(frozen=True)
class LoopHistory:
    """The loop decisions of one query keyframe.

    Attributes:
        log: The log's path.
        kf_id: Query keyframe.
        frame: Frame of its ``/loop/candidates`` message.
        candidates: Its candidates (stream, then rank order) with verification and gate.
        extra_verifications: Verifications of pairs that are not among the candidates.
        extra_gates: Gate decisions on pairs that are not among the candidates.
        pose_update: The update its accepted loops produced (None when none was added).
        as_candidate: Where it was a candidate of other queries.
        topology: The functional-topology retrieval of the query (``/loop/topology``): query
            graphlets compared, keyframes in the index, keyframes scored, and why it was skipped
            ('' when it ran); None when the log has none for this keyframe.
    """

    log: str
    kf_id: int
    frame: int
    candidates: tuple[CandidateRow, ...]
    extra_verifications: tuple[VerificationRow, ...]
    extra_gates: tuple[GateRow, ...]
    pose_update: PoseCorrection | None
    as_candidate: tuple[AsCandidate, ...]
    topology: TopologySummary | None = None

    def streams(self) -> dict[str, int]:
        """Candidates per stream."""
        out: dict[str, int] = {}
        for c in self.candidates:
            out[c.stream.value] = out.get(c.stream.value, 0) + 1
        return out

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable form (schema in docs/inspect.md § fslam why)."""
        return {"kind": "loop", **_jsonable(self), "streams": self.streams()}


# -- node history --------------------------------------------------------------------------------------
def _observation(o: msgs.NodeObservation, frame: int) -> Observation:
    return Observation(
        frame=frame,
        det_id=o.det_id,
        label=o.label,
        raw_label=o.raw_label,
        role=o.role,
        score=o.score,
        box_xyxy=(float(o.box_xyxy[0]), float(o.box_xyxy[1]), float(o.box_xyxy[2]), float(o.box_xyxy[3])),
        touches_border=o.touches_border,
        mask_area_px=o.mask_area_px,
        n_points=o.n_points,
        centroid_cam=(float(o.centroid_cam[0]), float(o.centroid_cam[1]), float(o.centroid_cam[2])),
        view_score=o.view_score,
        mean_confidence=o.mean_confidence,
        subtype=o.subtype,
        owner_mode=o.owner_mode,
        allowed_parents=tuple(o.allowed_parents),
        preferred_parents=tuple(o.preferred_parents),
    )


def _association_rows(a: AssociationSet, node_id: str) -> list[AssociationRow]:
    records = {(r.role, r.det_id): r for r in a.records}
    rows = []
    for b in a.blocks:
        if node_id not in b.node_ids:
            continue
        j = b.node_ids.index(node_id)
        for i in range(len(b.obs_det_ids)):
            det = int(b.obs_det_ids[i])
            pair = _pair(b, i, j)
            col = int(b.assigned[i])
            if col == j:
                result = PairResult.WON
            elif pair.gate is AssocGate.LOST:
                result = PairResult.LOST
            else:
                result = PairResult.GATED
            others = [
                _pair(b, i, k) for k in range(len(b.node_ids)) if k != j and _finite(float(b.score[i, k]))
            ]
            others.sort(key=lambda p: (-p.score, p.node_id))
            rec = records.get((b.role, det))
            rows.append(
                AssociationRow(
                    frame=a.frame,
                    role=b.role,
                    stage=int(b.stage),
                    det_id=det,
                    label=rec.label if rec else "",
                    result=result,
                    pair=pair,
                    winner=b.node_ids[col] if col >= 0 else "",
                    winner_score=float(b.score[i, col]) if col >= 0 else math.nan,
                    competitors=tuple(others),
                    n_columns=len(b.node_ids),
                    outcome=rec.outcome.value if rec else "",
                    final_node=rec.node_id if rec else "",
                    reason=rec.reason if rec else "",
                )
            )
    return rows


def _birth_candidates(a: AssociationSet | None, role: Role, det_id: int) -> tuple[PairTerms, ...]:
    if a is None:
        return ()
    out = []
    for b in a.blocks:
        if b.role != role:
            continue
        rows = np.flatnonzero(np.asarray(b.obs_det_ids) == det_id)
        for i in rows.tolist():
            out.extend(_pair(b, i, k) for k in range(len(b.node_ids)))
    return tuple(out)


def _state(s: GraphSnapshot, node_id: str) -> NodeState | None:
    n = next((x for x in s.nodes if x.node_id == node_id), None)
    if n is None:
        return None
    edges = tuple(
        SnapshotEdgeRow(
            e.edge_id,
            e.edge_type,
            e.src,
            e.dst,
            e.status,
            e.retention,
            e.support,
            e.margin,
            e.relation_text,
            e.committed_kf,
        )
        for e in s.edges
        if node_id in (e.src, e.dst)
    )
    return NodeState(
        frame=s.frame,
        kf_id=s.kf_id,
        final=s.final,
        label=n.label,
        role=n.role,
        anchor_kf=n.anchor_kf,
        geom_source=n.geom_source,
        stable=n.stable,
        n_obs=n.n_obs,
        first_frame=n.first_frame,
        last_frame=n.last_frame,
        centroid_world=n.centroid_world,
        box_min_world=n.box_min_world,
        box_max_world=n.box_max_world,
        edges=edges,
    )


def _edge_summaries(events: Sequence[EdgeEventRow], final: GraphSnapshot | None) -> tuple[EdgeSummary, ...]:
    final_status = {e.edge_id: e.status.value for e in final.edges} if final is not None else {}
    by_id: dict[str, list[EdgeEventRow]] = {}
    for e in events:
        by_id.setdefault(e.edge_id, []).append(e)
    out = []
    for eid, evs in by_id.items():
        commit = next((e for e in evs if e.kind is EdgeEventKind.COMMIT), None)
        last = evs[-1]
        out.append(
            EdgeSummary(
                edge_id=eid,
                edge_type=last.edge_type,
                src=last.src,
                dst=last.dst,
                first_frame=evs[0].frame,
                last_frame=last.frame,
                n_events=len(evs),
                commit_frame=commit.frame if commit else None,
                commit_reason=commit.reason if commit else "",
                last_kind=last.kind,
                last_status=last.status,
                final_status=final_status.get(eid, ""),
                relation_text=last.relation_text,
            )
        )
    return tuple(out)


def _unknown_node(log: Log, node_id: str, known: set[str]) -> InspectError:
    close = difflib.get_close_matches(node_id, sorted(known), n=5, cutoff=0.6)
    hint = f"; close matches: {', '.join(close)}" if close else ""
    return InspectError(
        f"{log.path}: no node {node_id!r} (not on /map/events, /map/association, the posteriors or any "
        f"/map/graph snapshot; the log knows {len(known)} node ids{hint})"
    )


def node_history(log: Log, node_id: str) -> NodeHistory:
    """Everything the log records about one node.

    Args:
        log: An opened log (overlays resolved).
        node_id: The node's lineage id (``U-000123-04``); an id that only appears in snapshots is
            accepted too.

    Raises:
        InspectError: The log has no mapper output, or no such node (the message lists close matches).
    """
    reader = TopicReader(log, error=InspectError)
    if not any(reader.has(t) for t in _NODE_TOPICS):
        raise InspectError(
            f"{log.path}: no mapper channels (/map/events, /map/association, /map/graph ...); "
            "the log has no map stage output"
        )
    needle = node_id.encode()
    m_id = _LINEAGE.match(node_id)
    first_possible = int(m_id["frame"]) if m_id else -1

    events: list[MapEvents] = []
    assoc: list[AssociationSet] = []
    posts: list[EdgePosteriorSet] = []
    remotes: list[RemotePosteriorSet] = []
    last_graph: RawMessage | None = None
    last_with_node: RawMessage | None = None
    for topic, m in reader.raw(_NODE_TOPICS):
        if topic == EVENTS_TOPIC:
            events.append(reader.decode(topic, m))  # all of them: merge chains and the known ids
        elif topic == GRAPH_TOPIC:
            last_graph = m
            if needle in m.data:
                last_with_node = m
        elif needle not in m.data or m.sequence < first_possible:
            continue
        elif topic == ASSOCIATION_TOPIC:
            assoc.append(reader.decode(topic, m))
        elif topic == POSTERIOR_TOPIC:
            posts.append(reader.decode(topic, m))
        else:
            remotes.append(reader.decode(topic, m))
    last_snapshot: GraphSnapshot | None = reader.decode(GRAPH_TOPIC, last_graph) if last_graph else None
    final = last_snapshot if last_snapshot is not None and last_snapshot.final else None
    with_node: GraphSnapshot | None = None
    if last_with_node is not None:
        with_node = (
            last_snapshot if last_with_node is last_graph else reader.decode(GRAPH_TOPIC, last_with_node)
        )

    node_events: list[NodeEventRow] = []
    edge_events: list[EdgeEventRow] = []
    absorbed_by: dict[str, Merge] = {}
    known: set[str] = set()
    birth_event: tuple[NodeEventRow, Role] | None = None
    role: Role | None = None
    for e in events:
        for n in e.nodes:
            known.add(n.node_id)
            if n.kind is NodeEventKind.MERGE and n.other:
                absorbed_by.setdefault(n.other, Merge(e.frame, n.node_id, n.other, n.reason))
            if n.node_id != node_id:
                continue
            row = NodeEventRow(e.frame, e.kf_id, n.kind, n.det_id, n.kf_id, n.other, n.label, n.reason)
            node_events.append(row)
            role = n.role
            if n.kind is NodeEventKind.BIRTH and birth_event is None:
                birth_event = (row, n.role)
    # every event of every edge that ever touched the node, also after a merge rewired it elsewhere
    touching = {x.edge_id for e in events for x in e.edges if node_id in (x.src, x.dst)}
    for e in events:
        for x in e.edges:
            if x.edge_id in touching:
                edge_events.append(
                    EdgeEventRow(
                        e.frame,
                        x.edge_id,
                        x.kind,
                        x.status,
                        x.retention,
                        x.edge_type,
                        x.src,
                        x.dst,
                        x.reason,
                        x.support,
                        x.margin,
                        x.relation_text,
                    )
                )
    if final is not None:
        known.update(n.node_id for n in final.nodes)

    associations = [row for a in assoc for row in _association_rows(a, node_id)]
    posterior: list[PosteriorRow] = []
    as_parent: list[ParentPosteriorRow] = []
    for p in posts:
        for u in p.updates:
            if u.child == node_id:
                posterior.append(
                    PosteriorRow(
                        frame=p.frame,
                        parents=tuple(u.parents),
                        u=tuple(float(x) for x in u.u),
                        r=tuple(float(x) for x in u.r),
                        support_frames=tuple(int(x) for x in u.support_frames),
                        top1=u.top1,
                        top2=u.top2,
                        margin=u.margin,
                        latest_margin=u.latest_margin,
                        stable_parent=u.stable_parent,
                        stable=u.stable,
                        commit_ready=u.commit_ready,
                        switches=u.switches,
                        ambiguity=u.ambiguity,
                    )
                )
            elif node_id in u.parents:
                k = u.parents.index(node_id)
                as_parent.append(
                    ParentPosteriorRow(
                        frame=p.frame,
                        child=u.child,
                        u=float(u.u[k]),
                        r=float(u.r[k]),
                        support_frames=int(u.support_frames[k]),
                        top1=u.top1,
                        stable_parent=u.stable_parent,
                        commit_ready=u.commit_ready,
                    )
                )
    remote: list[RemoteRow] = []
    for rs in remotes:
        for u in rs.updates:
            for k, (s, d) in enumerate(zip(u.src_ids, u.dst_ids, strict=True)):
                if node_id not in (s, d):
                    continue
                remote.append(
                    RemoteRow(
                        frame=rs.frame,
                        relation_key=u.relation_key,
                        relation_text=u.relation_text,
                        source=u.source,
                        side="src" if s == node_id else "dst",
                        partner=d if s == node_id else s,
                        omega=float(u.omega[k]),
                        score=float(u.scores[k]),
                        support_frames=int(u.support_frames[k]),
                        top1=k == u.top1,
                        stable=k == u.stable,
                        margin=u.margin,
                    )
                )
    state = _state(with_node, node_id) if with_node is not None else None
    in_assoc = bool(associations) or any(r.node_id == node_id for a in assoc for r in a.records)
    if not (node_events or edge_events or in_assoc or posterior or as_parent or remote or state):
        raise _unknown_node(log, node_id, known)

    birth: Birth | None = None
    if birth_event is not None:
        ev, brole = birth_event
        observation = None
        if reader.has(OBSERVATIONS_TOPIC):
            for topic, m in reader.raw([OBSERVATIONS_TOPIC]):
                if m.sequence < ev.frame:
                    continue
                if m.sequence == ev.frame:
                    obs_set: ObservationSet = reader.decode(topic, m)
                    o = next((x for x in obs_set.observations if x.det_id == ev.det_id), None)
                    observation = _observation(o, ev.frame) if o is not None else None
                break
        birth_assoc = next((a for a in assoc if a.frame == ev.frame), None)
        birth = Birth(
            frame=ev.frame,
            kf_id=ev.frame_kf,
            det_id=ev.det_id,
            label=ev.label,
            role=brole,
            reason=ev.reason,
            observation=observation,
            candidates=_birth_candidates(birth_assoc, brole, ev.det_id),
        )

    merged_into = absorbed_by.get(node_id)
    chain: list[str] = []
    cur = node_id
    while (
        cur in absorbed_by and absorbed_by[cur].survivor not in chain and absorbed_by[cur].survivor != node_id
    ):
        cur = absorbed_by[cur].survivor
        chain.append(cur)
    merges = tuple(
        Merge(ev.frame, node_id, ev.other, ev.reason) for ev in node_events if ev.kind is NodeEventKind.MERGE
    )
    deleted = next((ev for ev in node_events if ev.kind is NodeEventKind.DELETE), None)
    in_final = final is not None and any(n.node_id == node_id for n in final.nodes)
    if in_final:
        fate = NodeFate.ALIVE
    elif merged_into is not None:
        fate = NodeFate.MERGED
    elif deleted is not None:
        fate = NodeFate.DELETED
    elif final is None:
        fate = NodeFate.NO_FINAL_SNAPSHOT
    else:
        fate = NodeFate.NOT_IN_FINAL

    if role is None and state is not None:
        role = state.role
    if role is None and associations:
        role = associations[0].role
    if state is not None:
        label = state.label
    elif node_events:
        label = node_events[-1].label
    else:
        label = next((r.label for a in assoc for r in a.records if r.node_id == node_id), "")
    return NodeHistory(
        log=str(log.path),
        node_id=node_id,
        role=role,
        label=label,
        fate=fate,
        birth=birth,
        events=tuple(node_events),
        associations=tuple(associations),
        merges=merges,
        merged_into=merged_into,
        merge_chain=tuple(chain),
        deleted=deleted,
        edge_events=tuple(edge_events),
        edges=_edge_summaries(edge_events, final),
        posterior=tuple(posterior),
        posterior_as_parent=tuple(as_parent),
        remote=tuple(remote),
        state=state,
        final_frame=final.frame if final is not None else None,
    )


# -- loop history --------------------------------------------------------------------------------------
def _rotation(T: np.ndarray) -> np.ndarray:
    R = np.asarray(T, dtype=np.float64)[:3, :3]
    det = float(np.linalg.det(R))
    return R / np.cbrt(det) if det > 0 else R


def _shift(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    dt = float(np.linalg.norm(np.asarray(T_b)[:3, 3] - np.asarray(T_a)[:3, 3]))
    c = (float(np.trace(_rotation(T_a).T @ _rotation(T_b))) - 1.0) / 2.0
    return dt, float(math.acos(max(-1.0, min(1.0, c))))


def _pose_of(update: PoseUpdate, kf: int) -> np.ndarray | None:
    if kf not in update.kf_ids:
        return None
    return np.asarray(update.T_world_kf[update.kf_ids.index(kf)])


def _pairs(update: PoseUpdate) -> list[tuple[int, int]]:
    lp = np.asarray(update.loop_pairs).reshape(-1, 2)
    return [(int(a), int(b)) for a, b in lp.tolist()]


def _holds(update: PoseUpdate, wanted: set[tuple[int, int]]) -> bool:
    """The update has a loop factor on one of the pairs (in either order)."""
    return any(p in wanted or p[::-1] in wanted for p in _pairs(update))


def _pose_correction(
    reader: TopicReader, kf: int, added: Sequence[GateRow], updates: Sequence[PoseUpdate]
) -> PoseCorrection | None:
    if not added:
        return None
    wanted = {(g.kf_query, g.kf_match) for g in added}
    start = min(g.frame for g in added)
    idx = next((i for i, u in enumerate(updates) if u.frame >= start and _holds(u, wanted)), None)
    if idx is None:
        return None
    up = updates[idx]

    def weight(u: PoseUpdate, pair: tuple[int, int]) -> float:
        for k, p in enumerate(_pairs(u)):
            if p in (pair, pair[::-1]):
                return float(np.asarray(u.loop_weights)[k])
        return math.nan

    factors = []
    for pair in sorted(wanted):
        w = weight(up, pair)
        if not _finite(w):
            continue
        last = next((u for u in reversed(updates) if _finite(weight(u, pair))), up)
        factors.append(LoopFactor(pair[0], pair[1], w, weight(last, pair)))
    after = _pose_of(up, kf)
    before = next((p for u in reversed(updates[:idx]) if (p := _pose_of(u, kf)) is not None), None)
    if after is None and before is not None:
        # A changed-keyframes update (PoseUpdate v2) leaves out a keyframe whose pose did not change.
        after = before
    if after is not None and before is None and reader.has(TRACK_TOPIC):
        for t in reader.read(TRACK_TOPIC):
            tr: TrackingResult = t
            if tr.is_keyframe and tr.new_kf_id == kf:
                before = np.asarray(tr.T_world_cam)
                break
    shift_m, shift_rad = (
        _shift(before, after) if after is not None and before is not None else (math.nan,) * 2
    )
    return PoseCorrection(
        frame=up.frame,
        apply_at_frame=up.apply_at_frame,
        n_loop_factors=up.n_loop_factors,
        iterations=up.iterations,
        error_before=up.error_before,
        error_after=up.error_after,
        factors=tuple(factors),
        kf_shift_m=shift_m,
        kf_shift_rad=shift_rad,
    )


def loop_history(log: Log, kf_id: int) -> LoopHistory:
    """The loop decisions of a query keyframe.

    Args:
        log: An opened log (overlays resolved).
        kf_id: The query keyframe.

    Raises:
        InspectError: The log has no ``/loop/candidates`` channel, or the keyframe was never a loop
            query (the message lists the nearest query keyframes).
    """
    reader = TopicReader(log, error=InspectError)
    if not reader.has(CANDIDATES_TOPIC):
        raise InspectError(f"{log.path}: no /loop/candidates channel; the log has no loop stage output")
    cands: list[LoopCandidates] = []
    verifs: list[VerificationResult] = []
    gates: list[LoopGateSet] = []
    updates: list[PoseUpdate] = []
    topos: list[TopologyRetrieval] = []
    for topic, m in reader.raw(_LOOP_TOPICS):
        msg = reader.decode(topic, m)
        {
            CANDIDATES_TOPIC: cands,
            VERIFICATION_TOPIC: verifs,
            GATE_TOPIC: gates,
            POSES_TOPIC: updates,
            TOPOLOGY_TOPIC: topos,
        }[topic].append(msg)
    mine = [c for c in cands if c.query_kf == kf_id]
    if not mine:
        queries = sorted({c.query_kf for c in cands})
        near = sorted(queries, key=lambda q: (abs(q - kf_id), q))[:5]
        what = (
            f"query keyframes {queries[0]}–{queries[-1]} ({len(queries)})"
            if queries
            else "no query keyframes"
        )
        raise InspectError(
            f"{log.path}: keyframe {kf_id} was never a loop query (no /loop/candidates message for it); "
            f"the log has {what}" + (f"; nearest: {', '.join(map(str, sorted(near)))}" if near else "")
        )
    query = mine[0]
    ver_rows = [
        VerificationRow(
            v.frame, r.kf_match, r.accepted, r.n_matches, r.n_inliers, r.inlier_frac, r.reason, r.detail
        )
        for v in verifs
        if v.query_kf == kf_id
        for r in v.results
        if r.kf_query == kf_id
    ]
    gate_rows = [
        GateRow(
            g.frame,
            d.kf_query,
            d.kf_match,
            d.added,
            d.reason,
            d.trans_discrepancy_m,
            d.rot_discrepancy_rad,
            d.path_m,
        )
        for g in gates
        for d in g.decisions
        if d.kf_query == kf_id
    ]
    ver_by = {}
    for v in ver_rows:
        ver_by.setdefault(v.kf_match, v)
    gate_by = {}
    for g in gate_rows:
        gate_by.setdefault(g.kf_match, g)
    order = {s: i for i, s in enumerate(CandidateStream)}
    topo = next((t for t in topos if t.query_kf == kf_id), None)
    topo_by = {t.kf_id: t for t in topo.candidates} if topo is not None else {}

    def topo_terms(c: msgs.LoopCandidate) -> tuple[float, tuple[msgs.GraphletMatch, ...]]:
        t = topo_by.get(c.kf_id)
        if c.stream is CandidateStream.VISUAL or t is None:
            return math.nan, ()
        return t.s_f, tuple(t.matches)

    rows = tuple(
        CandidateRow(
            c.kf_id,
            c.stream,
            c.score,
            c.s_g,
            c.s_ft,
            c.rank,
            ver_by.get(c.kf_id),
            gate_by.get(c.kf_id),
            *topo_terms(c),
        )
        for c in sorted(query.candidates, key=lambda c: (order[c.stream], c.rank, c.kf_id))
    )
    listed = {c.kf_id for c in query.candidates}
    ver_as: dict[int, msgs.Verification] = {}
    for vr in verifs:
        for r in vr.results:
            if r.kf_match == kf_id:
                ver_as.setdefault(r.kf_query, r)
    gate_as: dict[int, msgs.LoopGateDecision] = {}
    for gs in gates:
        for d in gs.decisions:
            if d.kf_match == kf_id:
                gate_as.setdefault(d.kf_query, d)
    as_candidate = []
    for c in cands:
        for x in c.candidates:
            if x.kf_id != kf_id or c.query_kf == kf_id:
                continue
            v, g = ver_as.get(c.query_kf), gate_as.get(c.query_kf)
            as_candidate.append(
                AsCandidate(
                    frame=c.frame,
                    query_kf=c.query_kf,
                    stream=x.stream,
                    score=x.score,
                    rank=x.rank,
                    accepted=v.accepted if v is not None else None,
                    reason=v.reason if v is not None else "",
                    added=g.added if g is not None else None,
                )
            )
    return LoopHistory(
        log=str(log.path),
        kf_id=kf_id,
        frame=query.frame,
        candidates=rows,
        extra_verifications=tuple(v for v in ver_rows if v.kf_match not in listed),
        extra_gates=tuple(g for g in gate_rows if g.kf_match not in listed),
        pose_update=_pose_correction(reader, kf_id, [g for g in gate_rows if g.added], updates),
        as_candidate=tuple(as_candidate),
        topology=None
        if topo is None
        else TopologySummary(topo.n_query_graphlets, topo.n_keyframes, topo.n_scored, topo.skipped),
    )
