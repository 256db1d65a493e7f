"""The functional scene graph: O / C / U nodes with boxes, functional edges, and evaluation queries.

Edge direction (the convention of :class:`fslam.msgs.mapper.EdgeUpdate`): ``src`` is the **child /
controller** (the element side), ``dst`` the **parent / target** (the object side). So an O-C edge points
from the carrier to its object, C-U from the unit to its carrier, O-U from the unit to its object, and a
remote edge from the controlling element (a remote, a switch) to the target it acts on. This is also the
direction of a ground-truth relation (``first_node_annot_id`` → ``second_node_annot_id``) and of an
evaluation triplet (element → object). The reference mapper stores local edges parent → child
(mapper.md §8.1); the conversion from its records reverses them.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from fslam.graph.boxes import AABB, check_transform, transform_points
from fslam.graph.errors import GraphError
from fslam.msgs import EdgeStatus, EdgeType, Role

__all__ = [
    "LOCAL_EDGE_ROLES",
    "EdgeStatus",
    "EdgeType",
    "FunctionalGraph",
    "GraphEdge",
    "GraphNode",
    "Role",
    "Triplet",
]


#: Required (src role, dst role) of each local edge type; remote edges connect any roles.
LOCAL_EDGE_ROLES: dict[EdgeType, tuple[Role, Role]] = {
    EdgeType.OC: (Role.C, Role.O),
    EdgeType.CU: (Role.U, Role.C),
    EdgeType.OU: (Role.U, Role.O),
}


def _enum(cls: type[enum.Enum], value: object, what: str) -> Any:
    try:
        return cls(value)
    except ValueError:
        options = [m.value for m in cls]  # type: ignore[attr-defined]
        raise GraphError(f"{what}: {value!r} is not one of {options}") from None


def _points(value: object, node_id: str) -> np.ndarray | None:
    if value is None:
        return None
    pts = np.array(value, dtype=np.float64)
    if pts.size == 0:
        pts = pts.reshape(0, 3)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise GraphError(f"node '{node_id}': points must be an N×3 array, got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise GraphError(f"node '{node_id}': points must be finite")
    pts.setflags(write=False)
    return pts


@dataclass(frozen=True)
class GraphNode:
    """A node of the functional graph.

    Attributes:
        node_id: Unique id (``O0001``-style for mapper nodes, the ``annot_id`` for ground truth).
        label: Text label (compared verbatim by the evaluator).
        role: O, C or U.
        box: Axis-aligned box in metres, in the graph's frame.
        points: Optional N×3 point set in the same frame (read-only; ground truth boxes are fitted to it).
            Not part of equality.
        extra: Optional JSON-safe extra fields (carried through export / import). Not part of equality.
    """

    node_id: str
    label: str
    role: Role
    box: AABB
    points: np.ndarray | None = field(default=None, compare=False, repr=False)
    extra: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.node_id, str) or not self.node_id:
            raise GraphError(f"node id must be a non-empty string, got {self.node_id!r}")
        if not isinstance(self.label, str):
            raise GraphError(f"node '{self.node_id}': label must be a string, got {self.label!r}")
        if not isinstance(self.box, AABB):
            raise GraphError(f"node '{self.node_id}': box must be an AABB, got {type(self.box).__name__}")
        object.__setattr__(self, "role", _enum(Role, self.role, f"node '{self.node_id}' role"))
        object.__setattr__(self, "points", _points(self.points, self.node_id))
        object.__setattr__(self, "extra", dict(self.extra))


@dataclass(frozen=True)
class GraphEdge:
    """A functional edge, child / controller → parent / target (see the module docstring).

    Attributes:
        src: Child / controller node id (the element side of the triplet).
        dst: Parent / target node id (the object side).
        edge_type: O-C, C-U, O-U or remote.
        relation_text: Relation / predicate text (e.g. "open", "turn on").
        status: committed or tentative; only committed edges are evaluated by default.
        support_count: Number of supporting observations.
        evidence_score: Accumulated evidence / confidence (exported as the OpenFunGraph confidence slot).
        committed_kf: Keyframe at which the edge was committed (-1 while tentative or unknown).
        extra: Optional JSON-safe extra fields. Not part of equality.
    """

    src: str
    dst: str
    edge_type: EdgeType
    relation_text: str
    status: EdgeStatus = EdgeStatus.COMMITTED
    support_count: int = 0
    evidence_score: float = 0.0
    committed_kf: int = -1
    extra: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        what = f"edge {self.src!r} -> {self.dst!r}"
        if not isinstance(self.src, str) or not isinstance(self.dst, str):
            raise GraphError(f"{what}: node ids must be strings")
        if not isinstance(self.relation_text, str):
            raise GraphError(f"{what}: relation_text must be a string, got {self.relation_text!r}")
        object.__setattr__(self, "edge_type", _enum(EdgeType, self.edge_type, f"{what} edge_type"))
        object.__setattr__(self, "status", _enum(EdgeStatus, self.status, f"{what} status"))
        if not math.isfinite(float(self.evidence_score)):
            raise GraphError(f"{what}: evidence_score must be finite, got {self.evidence_score!r}")
        object.__setattr__(self, "support_count", int(self.support_count))
        object.__setattr__(self, "evidence_score", float(self.evidence_score))
        object.__setattr__(self, "committed_kf", int(self.committed_kf))
        object.__setattr__(self, "extra", dict(self.extra))

    @property
    def committed(self) -> bool:
        """True when the edge is committed."""
        return self.status is EdgeStatus.COMMITTED


@dataclass(frozen=True)
class Triplet:
    """An evaluation triplet: element → object with a relation text.

    Attributes:
        element_id: Element / child / controller node id.
        object_id: Object / parent / target node id.
        relation_text: Relation text.
        edge_type: Type of the edge it comes from.
        virtual: True for an element → object triplet added by collapsing a U → C → O chain.
    """

    element_id: str
    object_id: str
    relation_text: str
    edge_type: EdgeType
    virtual: bool = False


@dataclass(frozen=True)
class FunctionalGraph:
    """Nodes and functional edges in one frame.

    Construction validates: unique node ids, every box in ``frame``, edge endpoints present, and the roles
    of local edges (O-C: C → O, C-U: U → C, O-U: U → O). Duplicate edges are allowed (ground truth may
    list a relation twice, and each counts).

    Attributes:
        nodes: Nodes, in a stable order (used for tie-breaking and export order).
        edges: Edges, in a stable order.
        frame: Name of the frame all boxes and points are expressed in.
        meta: Optional JSON-safe metadata (scene id, source). Not part of equality.
    """

    nodes: tuple[GraphNode, ...] = ()
    edges: tuple[GraphEdge, ...] = ()
    frame: str = "world"
    meta: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)
    _index: dict[str, int] = field(default_factory=dict, init=False, compare=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "nodes", tuple(self.nodes))
        object.__setattr__(self, "edges", tuple(self.edges))
        object.__setattr__(self, "meta", dict(self.meta))
        index: dict[str, int] = {}
        for i, node in enumerate(self.nodes):
            if not isinstance(node, GraphNode):
                raise GraphError(f"graph node {i}: expected a GraphNode, got {type(node).__name__}")
            if node.node_id in index:
                raise GraphError(f"duplicate node id '{node.node_id}'")
            if node.box.frame != self.frame:
                raise GraphError(
                    f"node '{node.node_id}': box is in frame '{node.box.frame}', graph is in '{self.frame}'"
                )
            index[node.node_id] = i
        for edge in self.edges:
            if not isinstance(edge, GraphEdge):
                raise GraphError(f"graph edge: expected a GraphEdge, got {type(edge).__name__}")
            for end in (edge.src, edge.dst):
                if end not in index:
                    raise GraphError(
                        f"edge {edge.src!r} -> {edge.dst!r} ({edge.edge_type.value}, "
                        f"{edge.relation_text!r}): node '{end}' is not in the graph"
                    )
            roles = LOCAL_EDGE_ROLES.get(edge.edge_type)
            if roles is not None:
                got = (self.nodes[index[edge.src]].role, self.nodes[index[edge.dst]].role)
                if got != roles:
                    raise GraphError(
                        f"edge {edge.src!r} -> {edge.dst!r}: a {edge.edge_type.value} edge needs roles "
                        f"{roles[0].value} -> {roles[1].value}, got {got[0].value} -> {got[1].value}"
                    )
        object.__setattr__(self, "_index", index)

    # -- lookup ---------------------------------------------------------------------------------------

    def __contains__(self, node_id: object) -> bool:
        return node_id in self._index

    def node(self, node_id: str) -> GraphNode:
        """The node with this id (GraphError if absent)."""
        try:
            return self.nodes[self._index[node_id]]
        except KeyError:
            raise GraphError(f"node '{node_id}' is not in the graph") from None

    def node_index(self, node_id: str) -> int:
        """Position of a node in :attr:`nodes`."""
        try:
            return self._index[node_id]
        except KeyError:
            raise GraphError(f"node '{node_id}' is not in the graph") from None

    # -- queries --------------------------------------------------------------------------------------

    def committed_edges(self) -> tuple[GraphEdge, ...]:
        """Edges whose status is committed."""
        return tuple(e for e in self.edges if e.committed)

    def select_edges(self, *, committed_only: bool = True) -> tuple[GraphEdge, ...]:
        """Committed edges, or all edges."""
        return self.committed_edges() if committed_only else self.edges

    def incident_node_ids(self, *, committed_only: bool = True) -> tuple[str, ...]:
        """Ids of nodes incident to at least one (committed) edge, in node order (the evaluation pool)."""
        used: set[str] = set()
        for e in self.select_edges(committed_only=committed_only):
            used.add(e.src)
            used.add(e.dst)
        return tuple(n.node_id for n in self.nodes if n.node_id in used)

    def chains_uco(self, *, committed_only: bool = True) -> tuple[tuple[str, str, str], ...]:
        """(U, C, O) chains: a C-U edge U → C whose carrier C has an O-C edge C → O (mapper.md §8.3)."""
        edges = self.select_edges(committed_only=committed_only)
        parents_of_c: dict[str, list[str]] = {}
        for e in edges:
            if e.edge_type is EdgeType.OC:
                parents_of_c.setdefault(e.src, []).append(e.dst)
        out: list[tuple[str, str, str]] = []
        seen: set[tuple[str, str, str]] = set()
        for e in edges:
            if e.edge_type is EdgeType.CU:
                for o in parents_of_c.get(e.dst, []):
                    chain = (e.src, e.dst, o)
                    if chain not in seen:
                        seen.add(chain)
                        out.append(chain)
        return tuple(out)

    def triplets(self, *, committed_only: bool = True, complete_chains: bool = False) -> tuple[Triplet, ...]:
        """Element → object triplets, one per (committed) edge, in edge order.

        Args:
            committed_only: Drop tentative edges (HH drops "pending" edges; evaluation.md §2.7).
            complete_chains: Also add a virtual U → O triplet for every U → C → O chain whose U has no
                direct edge to that O yet; its relation text is that of the C-U edge (the evaluation-only
                chain collapse of evaluation.md §2.7, without the scene atlas).
        """
        edges = self.select_edges(committed_only=committed_only)
        out = [Triplet(e.src, e.dst, e.relation_text, e.edge_type) for e in edges]
        if complete_chains:
            direct = {(t.element_id, t.object_id) for t in out}
            cu_text: dict[tuple[str, str], str] = {}
            for e in edges:
                if e.edge_type is EdgeType.CU:
                    cu_text.setdefault((e.src, e.dst), e.relation_text)
            for u, c, o in self.chains_uco(committed_only=committed_only):
                if (u, o) in direct:
                    continue
                direct.add((u, o))
                out.append(Triplet(u, o, cu_text[(u, c)], EdgeType.OU, virtual=True))
        return tuple(out)

    # -- transforms -----------------------------------------------------------------------------------

    def transformed(self, T: np.ndarray, scale: float = 1.0, frame: str | None = None) -> FunctionalGraph:
        """The graph with every box and point set mapped by ``x' = scale * T[:3,:3] x + T[:3,3]``.

        Boxes are re-boxed axis-aligned from their 8 mapped corners (HH ``_transform_bounds``), so a rotation
        grows them; points are mapped exactly. Pass a Sim(3) from trajectory alignment as ``T = [R | t]``
        and ``scale = s`` (or ``T = [sR | t]``, ``scale = 1``).

        Args:
            T: 4×4 matrix (last row ``0 0 0 1``).
            scale: Positive scale applied to the linear part.
            frame: Name of the target frame (default: keep the current name).
        """
        M = check_transform(T, scale, "graph transform")
        new_frame = self.frame if frame is None else frame
        nodes = []
        for n in self.nodes:
            pts = None if n.points is None else transform_points(n.points, M, scale)
            nodes.append(replace(n, box=n.box.transformed(M, scale, new_frame), points=pts))
        return FunctionalGraph(tuple(nodes), self.edges, new_frame, self.meta)

    def collapse_ocu(self) -> FunctionalGraph:
        """The O-U readout of the internal O-C-U hierarchy (paper supplementary § Functional Graph
        Representation): every C-U edge ``U → C`` whose carrier has an O-C edge ``C → O`` becomes the
        element-object relation ``U → O``; O-C, O-U and remote edges stay.

        The new edge takes the C-U edge's ``extra["collapsed_text"]`` (the unit-object relation text of
        the LLM structure) when present, else the C-U text; it is committed only when both links are, and
        its evidence is the weaker link's. A unit that already has a direct edge to that object keeps only
        the direct one. A C-U edge whose carrier has no object parent stays as it is.
        """
        oc: dict[str, GraphEdge] = {}
        for e in self.edges:
            if e.edge_type is EdgeType.OC and e.src not in oc:
                oc[e.src] = e
        direct = {(e.src, e.dst) for e in self.edges if e.edge_type is EdgeType.OU}
        out: list[GraphEdge] = []
        seen: set[tuple[str, str]] = set()
        for e in self.edges:
            if e.edge_type is not EdgeType.CU or e.dst not in oc:
                out.append(e)
                continue
            up = oc[e.dst]
            key = (e.src, up.dst)
            if key in direct or key in seen:
                continue
            seen.add(key)
            both = e.committed and up.committed
            out.append(
                GraphEdge(
                    e.src,
                    up.dst,
                    EdgeType.OU,
                    str(e.extra.get("collapsed_text") or e.relation_text),
                    status=EdgeStatus.COMMITTED if both else EdgeStatus.TENTATIVE,
                    support_count=min(e.support_count, up.support_count),
                    evidence_score=min(e.evidence_score, up.evidence_score),
                    committed_kf=max(e.committed_kf, up.committed_kf) if both else -1,
                    extra={"collapsed_from": e.dst},
                )
            )
        return self.with_edges(out)

    def with_nodes(self, nodes: Iterable[GraphNode]) -> FunctionalGraph:
        """The same edges over other nodes (validated again)."""
        return FunctionalGraph(tuple(nodes), self.edges, self.frame, self.meta)

    def with_edges(self, edges: Iterable[GraphEdge]) -> FunctionalGraph:
        """The same nodes with other edges (validated again)."""
        return FunctionalGraph(self.nodes, tuple(edges), self.frame, self.meta)
