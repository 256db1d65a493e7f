"""The functional graph model: validation, queries, chain collapse and transforms."""

from __future__ import annotations

import numpy as np
import pytest

from fslam.graph.boxes import AABB
from fslam.graph.errors import GraphError
from fslam.graph.model import EdgeStatus, EdgeType, FunctionalGraph, GraphEdge, GraphNode, Role


def _node(nid: str, role: Role, lo=(0.0, 0.0, 0.0), hi=(1.0, 1.0, 1.0), label: str = "x") -> GraphNode:  # type: ignore[no-untyped-def]
    return GraphNode(nid, label, role, AABB(lo, hi))


def kitchen() -> FunctionalGraph:
    """cabinet O0001 with a drawer C0001 and its handle U0001; a knob U0002 on the cabinet; a remote U0003."""
    nodes = (
        _node("O0001", Role.O, label="cabinet"),
        _node("C0001", Role.C, label="drawer"),
        _node("U0001", Role.U, label="handle"),
        _node("U0002", Role.U, label="knob"),
        _node("O0002", Role.O, (3, 0, 1), (4, 0.1, 1.6), label="tv"),
        _node("U0003", Role.U, label="remote"),
        _node("U0004", Role.U, label="button"),
    )
    edges = (
        GraphEdge("C0001", "O0001", EdgeType.OC, "open", support_count=4, evidence_score=0.9, committed_kf=3),
        GraphEdge("U0001", "C0001", EdgeType.CU, "pull"),
        GraphEdge("U0002", "O0001", EdgeType.OU, "turn", EdgeStatus.TENTATIVE),
        GraphEdge("U0003", "O0002", EdgeType.REMOTE, "turn on"),
    )
    return FunctionalGraph(nodes, edges, "world", {"scene_id": "k"})


def test_roles_and_types_accept_plain_strings() -> None:
    """Enums are str enums; plain values are coerced, bad ones name the node."""
    n = GraphNode("U1", "knob", "U", AABB((0, 0, 0), (1, 1, 1)))  # type: ignore[arg-type]
    assert n.role is Role.U and n.role == "U"
    assert [r.value for r in Role] == ["O", "C", "U"]
    with pytest.raises(GraphError, match=r"node 'X'.*'Q'"):
        GraphNode("X", "a", "Q", AABB((0, 0, 0), (1, 1, 1)))  # type: ignore[arg-type]
    e = GraphEdge("a", "b", "O-U", "open", "tentative")  # type: ignore[arg-type]
    assert e.edge_type is EdgeType.OU and e.status is EdgeStatus.TENTATIVE and not e.committed


def test_validation_names_the_culprit() -> None:
    """Duplicate ids, dangling edges, wrong roles, foreign frames: GraphErrors naming the node / edge."""
    a, b = _node("A", Role.O), _node("B", Role.U)
    with pytest.raises(GraphError, match="duplicate node id 'A'"):
        FunctionalGraph((a, a))
    with pytest.raises(GraphError, match="node 'Z' is not in the graph"):
        FunctionalGraph((a, b), (GraphEdge("Z", "A", EdgeType.OU, "open"),))
    with pytest.raises(GraphError, match="O-C edge needs roles C -> O, got U -> O"):
        FunctionalGraph((a, b), (GraphEdge("B", "A", EdgeType.OC, "open"),))
    with pytest.raises(GraphError, match="frame 'slam'"):
        FunctionalGraph((GraphNode("A", "x", Role.O, AABB((0, 0, 0), (1, 1, 1), "slam")),), (), "world")
    with pytest.raises(GraphError, match="below min"):
        AABB((1, 0, 0), (0, 1, 1))
    with pytest.raises(GraphError, match="points must be an N×3"):
        GraphNode("P", "x", Role.O, AABB((0, 0, 0), (1, 1, 1)), np.zeros((4, 2)))


def test_queries() -> None:
    """Committed edges, incident nodes (the evaluation pool), chains and triplets."""
    g = kitchen()
    assert [e.relation_text for e in g.committed_edges()] == ["open", "pull", "turn on"]
    assert g.incident_node_ids() == ("O0001", "C0001", "U0001", "O0002", "U0003")
    assert "U0002" in g.incident_node_ids(committed_only=False)
    assert "U0004" not in g.incident_node_ids(committed_only=False)
    assert g.chains_uco() == (("U0001", "C0001", "O0001"),)
    trips = g.triplets()
    assert [(t.element_id, t.object_id, t.relation_text) for t in trips] == [
        ("C0001", "O0001", "open"),
        ("U0001", "C0001", "pull"),
        ("U0003", "O0002", "turn on"),
    ]
    full = g.triplets(complete_chains=True)
    assert full[-1].virtual and (full[-1].element_id, full[-1].object_id, full[-1].relation_text) == (
        "U0001",
        "O0001",
        "pull",
    )
    assert full[-1].edge_type is EdgeType.OU
    # A direct U -> O edge suppresses the virtual one.
    g2 = g.with_edges((*g.edges, GraphEdge("U0001", "O0001", EdgeType.OU, "open")))
    assert not any(t.virtual for t in g2.triplets(complete_chains=True))
    assert g.node("U0003").label == "remote" and g.node_index("O0002") == 4
    with pytest.raises(GraphError, match="node 'nope'"):
        g.node("nope")


def test_transform_reboxes_corners_and_maps_points() -> None:
    """A 45° rotation grows a box to the AABB of its rotated corners; points map exactly; scale applies."""
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 1.0]])
    n = GraphNode("A", "x", Role.O, AABB((0, 0, 0), (1, 1, 1)), pts)
    g = FunctionalGraph((n,), (), "world")
    c = np.cos(np.pi / 4)
    T = np.eye(4)
    T[:3, :3] = [[c, -c, 0], [c, c, 0], [0, 0, 1]]
    T[:3, 3] = [1.0, 2.0, 3.0]
    out = g.transformed(T, 2.0, "gt")
    assert out.frame == "gt" and out.nodes[0].box.frame == "gt"
    box = out.nodes[0].box
    assert np.allclose(box.min_xyz, [1 - 2 * c, 2.0, 3.0])
    assert np.allclose(box.max_xyz, [1 + 2 * c, 2 + 4 * c, 5.0])
    assert np.allclose(out.nodes[0].points, 2.0 * pts @ T[:3, :3].T + T[:3, 3])
    with pytest.raises(GraphError, match="last row"):
        g.transformed(np.ones((4, 4)))
    with pytest.raises(GraphError, match="scale"):
        g.transformed(np.eye(4), 0.0)


def test_nodes_are_immutable_values() -> None:
    """Frozen records; points are read-only; equality ignores points and extras."""
    n = GraphNode("A", "x", Role.O, AABB((0, 0, 0), (1, 1, 1)), np.zeros((2, 3)), {"k": 1})
    with pytest.raises(AttributeError):
        n.label = "y"  # type: ignore[misc]
    assert n.points is not None and not n.points.flags.writeable
    assert n == GraphNode("A", "x", Role.O, AABB((0, 0, 0), (1, 1, 1)))
    assert kitchen() == kitchen()
