"""Map-stage messages: association matrices, life-cycle and edge events, posteriors, snapshots, signatures.

Node ids are lineage ids derived from the node's birth: ``<role>-<frame>-<det_id>`` (``U-000123-04``),
so the same log and config give the same ids and two replays can be compared node by node. Edge ids
are derived the same way from the frame and detections of the evidence that created them.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from fslam.msgs.base import Role, Value, message
from fslam.msgs.perceive import EdgeType

__all__ = [
    "AssocGate",
    "AssociationBlock",
    "AssociationOutcome",
    "AssociationRecord",
    "AssociationSet",
    "EdgeEvent",
    "EdgeEventKind",
    "EdgePosteriorSet",
    "EdgeRetention",
    "EdgeStatus",
    "GeomSource",
    "GraphSnapshot",
    "KeyframeSignature",
    "LocalPosteriorUpdate",
    "MapEvents",
    "NodeEvent",
    "NodeEventKind",
    "RemotePosteriorSet",
    "RemotePosteriorUpdate",
    "SignatureEdge",
    "SnapshotEdge",
    "SnapshotNode",
]


class AssocGate(enum.IntEnum):
    """Which gate an (observation, node) pair failed; stored as int8 in :class:`AssociationBlock`."""

    PASSED = 0
    NO_CENTROID = 1  # the node has no predicted centroid
    NO_BOX = 2  # the node does not project into the frame
    MIN_IOU = 3  # projected IoU below the policy minimum
    LABEL = 4  # hard label gate (alias similarity < 0.8 without the overlap bypass)
    OVERLAP = 5  # effective overlap O <= 0
    DISTANCE = 6  # d > τ (stage 1) or d > τ_b (stage 2)
    PARENT_CONFLICT = 7  # C_par below the conflict threshold against a stable historical parent
    NOT_CANDIDATE = 8  # stage 2: the node is not newborn-like, or already assigned
    LOST = 9  # passed every gate but the assignment gave the observation or the node to another pair


class AssociationOutcome(enum.StrEnum):
    """What happened to one observation in association."""

    MATCHED = "matched"
    NEW = "new"


@dataclass(frozen=True, eq=False)
class AssociationBlock(Value):
    """The candidate matrix of one role and stage: every term of every (observation, node) pair.

    Rows are observations (``obs_det_ids``), columns nodes (``node_ids``); every matrix is n×m float32
    except ``gate`` (int8 :class:`AssocGate`). Terms of pairs that failed an early gate are NaN.

    Attributes:
        role: Role of the block.
        stage: 1 (projection-based) or 2 (distance-only, newborn-like nodes).
        obs_det_ids: n int32 detection ids.
        node_ids: m node ids.
        overlap: O (effective, after the continuity rescue).
        dist_m: d, observation centroid to predicted node centroid (metres, world).
        tau_m: τ (effective) in stage 1, τ_b in stage 2.
        dist_term: D = max(0, 1 − d/τ).
        label_term: L.
        subtype_term: T.
        parent_term: C_par (0 when not evaluated).
        penalty: P.
        adjust: Post-hoc adjustment (carrier re-rank penalty, multi-anchor bonus).
        score: S (NaN for gated pairs).
        gate: int8 :class:`AssocGate`.
        assigned: n int32 column of the pair the assignment chose (-1 none).
    """

    role: Role
    stage: int
    obs_det_ids: np.ndarray
    node_ids: tuple[str, ...]
    overlap: np.ndarray
    dist_m: np.ndarray
    tau_m: np.ndarray
    dist_term: np.ndarray
    label_term: np.ndarray
    subtype_term: np.ndarray
    parent_term: np.ndarray
    penalty: np.ndarray
    adjust: np.ndarray
    score: np.ndarray
    gate: np.ndarray
    assigned: np.ndarray


@dataclass(frozen=True, eq=False)
class AssociationRecord(Value):
    """The outcome for one observation.

    Attributes:
        det_id: Detection id.
        role: Its role.
        label: Its label.
        outcome: matched or new.
        node_id: The node it updated (the newborn node for ``new``).
        stage: 1 or 2 for a match, 0 for a birth.
        score: Score of the match (NaN for a birth).
        runner_up: Best other valid candidate (empty when none).
        runner_up_score: Its score (NaN when none).
        reason: Why: ``stage1``, ``stage2``, or the gate that blocked the best candidate of a birth.
    """

    det_id: int
    role: Role
    label: str
    outcome: AssociationOutcome
    node_id: str
    stage: int
    score: float
    runner_up: str
    runner_up_score: float
    reason: str


@message(version=2)
@dataclass(frozen=True, eq=False)
class AssociationSet(Value):
    """All association decisions of a frame: the candidate matrices and the per-observation outcomes."""

    frame: int
    stamp_ns: int
    blocks: tuple[AssociationBlock, ...]
    records: tuple[AssociationRecord, ...]


class NodeEventKind(enum.StrEnum):
    """Node life-cycle events."""

    BIRTH = "birth"
    CANDIDATE = "candidate"  # the anchor candidate changed
    PROVISIONAL = "provisional"  # a keyframe joined the provisional support
    PROMOTE = "promote"  # candidate → stable anchor
    PROMOTE_REJECT = "promote_reject"  # promotion was tried and refused (reason)
    FUSE = "fuse"  # a keyframe was fused into the stable geometry
    FUSE_REJECT = "fuse_reject"
    AUX_ANCHOR = "aux_anchor"
    REANCHOR = "reanchor"
    MERGE = "merge"  # ``other`` was merged into this node
    DELETE = "delete"
    CABINET_JOIN = "cabinet_join"  # the carrier joined the cabinet group ``other`` (mapper.md §11)
    CABINET_SEED = "cabinet_seed"  # a member of group ``other`` lies inside a cabinet detection
    CABINET_LEAVE = "cabinet_leave"  # the carrier left the cabinet group ``other`` (reason: the claim)
    CABINET_MERGE = "cabinet_merge"  # cabinet group ``other`` was merged into this group
    AGGREGATE = "aggregate"  # an aggregate cabinet node's members or geometry changed
    DISPLAY = "display"  # a final adjustment moved the node's display position (mapper.md §12)


class EdgeStatus(enum.StrEnum):
    """Life-cycle state of an edge."""

    TENTATIVE = "tentative"
    COMMITTED = "committed"
    REMOVED = "removed"


class EdgeRetention(enum.StrEnum):
    """How a tentative edge is aged out (mapper.md §8.2)."""

    TTL = "ttl"
    UNTIL_CONTRADICTED = "until_contradicted"


class EdgeEventKind(enum.StrEnum):
    """Edge events."""

    TENTATIVE = "tentative"  # a tentative edge was written or refreshed
    COMMIT = "commit"
    REPLACE = "replace"  # the child's edge moved to another parent (``reason`` says why)
    REMOVE = "remove"
    EXPIRE = "expire"  # TTL prune
    BLOCKED = "blocked"  # ownership arbitration or a skip rule refused it


class GeomSource(enum.StrEnum):
    """Where a node's geometry comes from (mapper.md §4, in priority order)."""

    STABLE_ANCHOR_FUSED = "stable_anchor_fused"
    STABLE_ANCHOR = "stable_anchor"
    PROVISIONAL_ANCHOR = "provisional_anchor"
    CANDIDATE_ANCHOR = "candidate_anchor"
    WORLD_BBOX = "world_bbox"
    WORLD_CENTROID = "world_centroid"
    NONE = "none"


@dataclass(frozen=True, eq=False)
class NodeEvent(Value):
    """A node life-cycle event.

    Attributes:
        node_id: The node.
        kind: What happened.
        reason: The rule and numbers behind it.
        det_id: Observation involved (-1 none).
        kf_id: Keyframe involved (the anchor for promote / re-anchor; -1 none).
        other: The other node of a merge (the absorbed one), empty otherwise.
        label: The node's label after the event.
        role: The node's role.
    """

    node_id: str
    kind: NodeEventKind
    reason: str
    det_id: int
    kf_id: int
    other: str
    label: str
    role: Role


@dataclass(frozen=True, eq=False)
class EdgeEvent(Value):
    """An edge event. Local edges point child → parent, remote ones controller → target.

    Attributes:
        edge_id: Lineage id of the edge.
        src: Child / controller node.
        dst: Parent / target node.
        edge_type: O-C, C-U, O-U or remote.
        kind: What happened.
        status: The edge's status after the event.
        retention: ttl or until_contradicted.
        reason: The rule behind it (``stable_commit``, ``tentative_posterior``, ``lowshot``, ...).
        support: Accumulated support r_t.
        margin: Margin over the runner-up.
        relation_text: Relation text.
    """

    edge_id: str
    src: str
    dst: str
    edge_type: EdgeType
    kind: EdgeEventKind
    status: EdgeStatus
    retention: EdgeRetention
    reason: str
    support: float
    margin: float
    relation_text: str


@message(version=1)
@dataclass(frozen=True, eq=False)
class MapEvents(Value):
    """Node life-cycle and edge events of a frame (or of the end of the run)."""

    frame: int
    stamp_ns: int
    kf_id: int
    nodes: tuple[NodeEvent, ...]
    edges: tuple[EdgeEvent, ...]


@dataclass(frozen=True, eq=False)
class LocalPosteriorUpdate(Value):
    """One child's local parent posterior after this frame's update (paper Eqs. 4–5).

    Attributes:
        child: Child node id.
        parents: Candidate parent node ids.
        u: This frame's support u_t per parent (0 where none).
        r: Accumulated support r_t per parent.
        support_frames: Distinct support frames per parent (int32).
        top1: Parent with the largest r_t (empty when none).
        top2: Runner-up.
        margin: r(top1) − r(top2).
        latest_margin: Margin of this frame's u_t.
        stable_parent: The sticky stable parent (empty when none).
        stable: The stability test passed this frame.
        commit_ready: The stable parent is top1 and the posterior is not unresolved.
        switches: top1 switches within the recent window.
        ambiguity: Consecutive unstable updates with a runner-up.
    """

    child: str
    parents: tuple[str, ...]
    u: np.ndarray
    r: np.ndarray
    support_frames: np.ndarray
    top1: str
    top2: str
    margin: float
    latest_margin: float
    stable_parent: str
    stable: bool
    commit_ready: bool
    switches: int
    ambiguity: int


@message(version=1)
@dataclass(frozen=True, eq=False)
class EdgePosteriorSet(Value):
    """The local parent posteriors updated in a frame."""

    frame: int
    stamp_ns: int
    updates: tuple[LocalPosteriorUpdate, ...]


@dataclass(frozen=True, eq=False)
class RemotePosteriorUpdate(Value):
    """The posterior over endpoint pairs of one label-level remote relation (paper § Remote Relations).

    Attributes:
        relation_key: ``src|relation|dst``.
        relation_text: ρ.
        src_ids: Source node of each candidate pair.
        dst_ids: Target node of each candidate pair.
        omega: This frame's support ω_t per pair (0 where none).
        scores: Accumulated support per pair.
        support_frames: Distinct support frames per pair (int32).
        top1: Index of the leading pair (-1 none).
        margin: Its margin over the runner-up.
        stable: Index of the sticky stable pair (-1 none).
        source: Why it was updated: ``observed``, ``backlog`` or ``template``.
    """

    relation_key: str
    relation_text: str
    src_ids: tuple[str, ...]
    dst_ids: tuple[str, ...]
    omega: np.ndarray
    scores: np.ndarray
    support_frames: np.ndarray
    top1: int
    margin: float
    stable: int
    source: str


@message(version=1)
@dataclass(frozen=True, eq=False)
class RemotePosteriorSet(Value):
    """Remote posteriors updated in a frame, and the state of the unresolved backlog.

    Attributes:
        updates: Updated posteriors.
        backlog_size: Unresolved 2D remote evidence entries after this frame.
        backlog_resolved: Relation keys of entries resolved (and injected) this frame.
        backlog_expired: Entries that expired this frame.
    """

    frame: int
    stamp_ns: int
    updates: tuple[RemotePosteriorUpdate, ...]
    backlog_size: int
    backlog_resolved: tuple[str, ...]
    backlog_expired: int


@dataclass(frozen=True, eq=False)
class SnapshotNode(Value):
    """A node of a graph snapshot: geometry in its anchor keyframe, and in the world at snapshot time.

    Attributes:
        node_id: Lineage id.
        label: Dominant label.
        role: O, C or U.
        anchor_kf: Anchor keyframe (-1 while the node has no stable anchor).
        geom_source: Where its geometry comes from.
        centroid_anchor: Centroid in the anchor keyframe's camera frame (NaN without an anchor).
        box_min_anchor: Box minimum in the anchor frame (NaN without an anchor).
        box_max_anchor: Box maximum in the anchor frame.
        centroid_world: Centroid in the world under the poses of the snapshot's frame.
        box_min_world: World box minimum under those poses.
        box_max_world: World box maximum.
        n_obs: Associated observations.
        stable: Geometry promoted to a stable anchor.
        first_frame: Frame of its birth.
        last_frame: Frame it was last observed.
    """

    node_id: str
    label: str
    role: Role
    anchor_kf: int
    geom_source: GeomSource
    centroid_anchor: tuple[float, float, float]
    box_min_anchor: tuple[float, float, float]
    box_max_anchor: tuple[float, float, float]
    centroid_world: tuple[float, float, float]
    box_min_world: tuple[float, float, float]
    box_max_world: tuple[float, float, float]
    n_obs: int
    stable: bool
    first_frame: int
    last_frame: int


@dataclass(frozen=True, eq=False)
class SnapshotEdge(Value):
    """An edge of a graph snapshot (child → parent; controller → target for remote).

    ``collapsed_text`` is, for a C-U edge whose carrier has an object parent, the relation text of the
    U → O relation the chain collapses to at readout (the LLM's unit-object text); empty otherwise.
    """

    edge_id: str
    src: str
    dst: str
    edge_type: EdgeType
    status: EdgeStatus
    retention: EdgeRetention
    support: float
    margin: float
    relation_text: str
    committed_kf: int
    first_frame: int
    last_frame: int
    collapsed_text: str


@message(version=2)
@dataclass(frozen=True, eq=False)
class GraphSnapshot(Value):
    """The whole functional graph, on keyframes and at the end of a run (``final``).

    The internal O-C-U hierarchy is kept; the readout collapses it to O-U for evaluation
    (``fslam.map.readout``).
    """

    frame: int
    stamp_ns: int
    kf_id: int
    final: bool
    nodes: tuple[SnapshotNode, ...]
    edges: tuple[SnapshotEdge, ...]


@dataclass(frozen=True, eq=False)
class SignatureEdge(Value):
    """A functional edge of a keyframe signature, child → parent (indices into the signature's nodes)."""

    child: int
    parent: int
    edge_type: EdgeType


@message(version=1)
@dataclass(frozen=True, eq=False)
class KeyframeSignature(Value):
    """The functional place signature of a keyframe (mapper.md §13.1–13.2), for the loop stage.

    Attributes:
        kf_id: Keyframe.
        node_ids: Nodes visible (matched) in the keyframe's frame.
        labels: Their labels.
        roles: Their roles.
        centroids_world: n×3 float64 world centroids (tracking-time EMA, as the reference).
        edges: Functional edges among them (U→C, C→O, U→O).
        graphlets: G×3 int32 indices into ``node_ids``: each eligible node and its 2 nearest neighbours.
        shapes: G×3 float64 sorted side lengths divided by the perimeter.
    """

    frame: int
    stamp_ns: int
    kf_id: int
    node_ids: tuple[str, ...]
    labels: tuple[str, ...]
    roles: tuple[Role, ...]
    centroids_world: np.ndarray
    edges: tuple[SignatureEdge, ...]
    graphlets: np.ndarray
    shapes: np.ndarray
