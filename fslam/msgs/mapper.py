"""Map-stage messages: association decisions, graph updates and graph snapshots."""

from __future__ import annotations

import enum
from dataclasses import dataclass

from fslam.msgs.base import Role, Value, message
from fslam.msgs.perceive import EdgeType

__all__ = [
    "AssociationCandidate",
    "AssociationDecision",
    "AssociationOutcome",
    "AssociationSet",
    "EdgeStatus",
    "EdgeUpdate",
    "GraphOp",
    "GraphSnapshot",
    "GraphUpdate",
    "NodeUpdate",
    "SnapshotEdge",
    "SnapshotNode",
]


class AssociationOutcome(enum.StrEnum):
    """What happened to one observation in association."""

    MATCHED = "matched"
    NEW = "new"
    REJECTED = "rejected"


@dataclass(frozen=True, eq=False)
class AssociationCandidate(Value):
    """One scored (observation, node) pair: S = φ_geo + φ_sem + φ_ctx (paper Eq. 3).

    Attributes:
        node_id: Candidate persistent node.
        score: Total matching score S.
        phi_geo: Geometric term.
        phi_sem: Semantic term.
        phi_ctx: Functional-context term.
        iou_2d: Projection overlap of the node box with the detection box.
        dist_m: 3D centre distance under the latest optimised poses.
        gated: The pair passed the gates.
    """

    node_id: str
    score: float
    phi_geo: float
    phi_sem: float
    phi_ctx: float
    iou_2d: float
    dist_m: float
    gated: bool


@dataclass(frozen=True, eq=False)
class AssociationDecision(Value):
    """The association of one observation, with every candidate it was scored against."""

    det_id: int
    role: Role
    label: str
    outcome: AssociationOutcome
    node_id: str
    score: float
    candidates: tuple[AssociationCandidate, ...]
    reason: str


@message(version=1)
@dataclass(frozen=True, eq=False)
class AssociationSet(Value):
    """All association decisions of a frame."""

    frame: int
    stamp_ns: int
    decisions: tuple[AssociationDecision, ...]


class GraphOp(enum.StrEnum):
    """Kind of change to a node or edge."""

    ADD = "add"
    UPDATE = "update"
    REMOVE = "remove"
    MERGE = "merge"


class EdgeStatus(enum.StrEnum):
    """Life-cycle state of an edge."""

    TENTATIVE = "tentative"
    COMMITTED = "committed"
    REMOVED = "removed"


@dataclass(frozen=True, eq=False)
class NodeUpdate(Value):
    """A change to a persistent node; geometry is in its anchor keyframe's camera frame.

    Attributes:
        node_id: Persistent id (role letter + counter, e.g. ``U0003``).
        op: add / update / remove / merge.
        label: Current label.
        role: O, C or U.
        anchor_kf: Anchor keyframe id (-1 while the node has only candidate geometry).
        centroid_anchor: Centroid in the anchor keyframe frame.
        box_min_anchor: Box minimum in the anchor keyframe frame.
        box_max_anchor: Box maximum in the anchor keyframe frame.
        n_obs: Number of associated observations.
        stable: Geometry promoted to stable.
        merged_into: Target node of a merge (empty otherwise).
    """

    node_id: str
    op: GraphOp
    label: str
    role: Role
    anchor_kf: int
    centroid_anchor: tuple[float, float, float]
    box_min_anchor: tuple[float, float, float]
    box_max_anchor: tuple[float, float, float]
    n_obs: int
    stable: bool
    merged_into: str


@dataclass(frozen=True, eq=False)
class EdgeUpdate(Value):
    """A change to a functional edge (child → parent for local edges, controller → target for remote).

    Attributes:
        src: Child / controller node id.
        dst: Parent / target node id.
        edge_type: O-C, C-U, O-U or remote.
        op: add / update / remove.
        status: tentative / committed / removed.
        support: Accumulated support r_t (paper Eq. 5).
        current: This frame's support u_t (paper Eq. 4).
        margin: Margin of the best parent over the runner-up.
        relation_text: Relation text.
    """

    src: str
    dst: str
    edge_type: EdgeType
    op: GraphOp
    status: EdgeStatus
    support: float
    current: float
    margin: float
    relation_text: str


@message(version=1)
@dataclass(frozen=True, eq=False)
class GraphUpdate(Value):
    """The graph delta of a frame."""

    frame: int
    stamp_ns: int
    kf_id: int
    nodes: tuple[NodeUpdate, ...]
    edges: tuple[EdgeUpdate, ...]


@dataclass(frozen=True, eq=False)
class SnapshotNode(Value):
    """A node of a graph snapshot, with anchor-frame and world geometry."""

    node_id: str
    label: str
    role: Role
    anchor_kf: int
    box_min_anchor: tuple[float, float, float]
    box_max_anchor: tuple[float, float, float]
    box_min_world: tuple[float, float, float]
    box_max_world: tuple[float, float, float]
    n_obs: int
    stable: bool


@dataclass(frozen=True, eq=False)
class SnapshotEdge(Value):
    """An edge of a graph snapshot."""

    src: str
    dst: str
    edge_type: EdgeType
    status: EdgeStatus
    support: float
    relation_text: str


@message(version=1)
@dataclass(frozen=True, eq=False)
class GraphSnapshot(Value):
    """The whole functional graph, written on keyframes and at the end of a run."""

    frame: int
    stamp_ns: int
    kf_id: int
    nodes: tuple[SnapshotNode, ...]
    edges: tuple[SnapshotEdge, ...]
