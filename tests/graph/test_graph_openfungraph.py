"""OpenFunGraph-style JSON export and import."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fslam.graph.boxes import AABB
from fslam.graph.errors import GraphError
from fslam.graph.model import EdgeStatus, EdgeType, FunctionalGraph, GraphEdge, GraphNode, Role
from fslam.graph.openfungraph import (
    from_openfungraph_dict,
    read_openfungraph_json,
    to_openfungraph_dict,
    write_openfungraph_json,
)


def _n(nid: str, label: str, role: Role, x: float = 0.0) -> GraphNode:
    return GraphNode(nid, label, role, AABB((x, 0, 0), (x + 1, 1, 1)), extra={"n_obs": 3})


def graph() -> FunctionalGraph:
    """Every edge shape: O-U, C-U, O-C, remote from an object-list U, remote from an attached part."""
    nodes = (
        _n("O0001", "cabinet", Role.O),
        _n("C0001", "drawer", Role.C, 0.1),
        _n("U0001", "handle", Role.U, 0.2),
        _n("U0002", "knob", Role.U, 0.3),
        _n("O0002", "tv", Role.O, 3.0),
        _n("U0003", "remote", Role.U, 2.0),
        _n("O0003", "lamp", Role.O, 5.0),
    )
    edges = (
        GraphEdge("U0002", "O0001", EdgeType.OU, "turn", support_count=2, evidence_score=0.5, committed_kf=7),
        GraphEdge("U0001", "C0001", EdgeType.CU, "pull"),
        GraphEdge("C0001", "O0001", EdgeType.OC, "open", EdgeStatus.TENTATIVE),
        GraphEdge("U0003", "O0002", EdgeType.REMOTE, "turn on", extra={"llm": "yes"}),
        GraphEdge("U0002", "O0003", EdgeType.REMOTE, "switch on"),
    )
    return FunctionalGraph(nodes, edges, "world", {"scene_id": "k"})


def test_round_trip_is_lossless(tmp_path: Path) -> None:
    """Write then read gives an equal graph: order, types, status, evidence, extras and meta kept."""
    g = graph()
    p = write_openfungraph_json(g, tmp_path / "g.json")
    back = read_openfungraph_json(p)
    assert back == g
    assert back.meta == {"scene_id": "k"}
    assert [e.extra for e in back.edges] == [e.extra for e in g.edges]
    assert back.node("U0001").extra == {"n_obs": 3}


def test_layout_follows_openfungraph_slots() -> None:
    """Parts hold attached units; local edges are [object, part, -1], remote ones [element, -1, target]."""
    doc = to_openfungraph_dict(graph())
    assert [o["node_id"] for o in doc["objects"]] == ["O0001", "C0001", "O0002", "U0003", "O0003"]
    assert [p["node_id"] for p in doc["parts"]] == ["U0001", "U0002"]
    obj = {o["node_id"]: i for i, o in enumerate(doc["objects"])}
    part = {p["node_id"]: i for i, p in enumerate(doc["parts"])}
    assert doc["edges"] == [
        [obj["O0001"], part["U0002"], -1, "turn", 0.5],
        [obj["C0001"], part["U0001"], -1, "pull", 0.0],
        [obj["C0001"], -1, obj["O0001"], "open", 0.0],
        [obj["U0003"], -1, obj["O0002"], "turn on", 0.0],
        [-1, part["U0002"], obj["O0003"], "switch on", 0.0],
    ]
    assert doc["edge_records"][2]["status"] == "tentative"
    json.dumps(doc, allow_nan=False)
    assert len(to_openfungraph_dict(graph(), committed_only=True)["edges"]) == 4


def test_points_are_optional() -> None:
    """include_points writes each node's point set; it reads back."""
    n = GraphNode("O1", "a", Role.O, AABB((0, 0, 0), (1, 1, 1)), np.array([[0.0, 0, 0], [1, 1, 1]]))
    g = FunctionalGraph((n,), ())
    doc = to_openfungraph_dict(g, include_points=True)
    assert doc["objects"][0]["points"] == [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]
    assert np.array_equal(from_openfungraph_dict(doc).nodes[0].points, n.points)
    assert "points" not in to_openfungraph_dict(g)["objects"][0]


def test_plain_openfungraph_document_without_records() -> None:
    """No roles, ids or edge records: objects O, parts U, local edges O-U, others remote, committed."""
    box = {"bbox_min": [0, 0, 0], "bbox_max": [1, 1, 1]}
    doc = {
        "objects": [{"label": "cabinet", **box}, {"label": "remote control", **box}, {"label": "tv", **box}],
        "parts": [{"label": "handle", **box}],
        "edges": [[0, 0, -1, "open", 0.9], [1, -1, 2, "turn on"]],
    }
    g = from_openfungraph_dict(doc)
    assert [n.node_id for n in g.nodes] == ["obj0", "obj1", "obj2", "part0"]
    assert [(e.src, e.dst, e.edge_type, e.status) for e in g.edges] == [
        ("part0", "obj0", EdgeType.OU, EdgeStatus.COMMITTED),
        ("obj1", "obj2", EdgeType.REMOTE, EdgeStatus.COMMITTED),
    ]
    assert g.edges[0].evidence_score == 0.9
    trips = g.triplets()
    assert [(t.element_id, t.object_id) for t in trips] == [("part0", "obj0"), ("obj1", "obj2")]


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda d: d["edges"][0].__setitem__(1, 9), r"edges\[0\]: slot1 \(part list\) = 9 is out of range"),
        (lambda d: d["edges"][0].__setitem__(3, 5), r"edges\[0\]: relation text must be a string"),
        (lambda d: d["objects"][0].pop("bbox_min"), r"objects\[0\] \('O0001'\): missing key 'bbox_min'"),
        (lambda d: d["objects"][0].__setitem__("role", "Z"), r"'role' 'Z' is not one of"),
        (lambda d: d.__setitem__("version", 9), r"'version' 9 is not supported"),
        (lambda d: d["edge_records"][0].__setitem__("src", "X"), r"edge_records\[0\]: src/dst 'X'"),
        (lambda d: d["edges"].__setitem__(0, [-1, -1, 0, "open"]), r"no element"),
    ],
)
def test_bad_documents_name_the_place(mutate, match: str) -> None:  # type: ignore[no-untyped-def]
    """Every malformed field is a GraphError naming the file, the list and the index."""
    doc = to_openfungraph_dict(graph())
    mutate(doc)
    with pytest.raises(GraphError, match=match):
        from_openfungraph_dict(doc, source="pred.json")


def test_unreadable_files(tmp_path: Path) -> None:
    """Missing file and invalid JSON name the file."""
    with pytest.raises(GraphError, match="no such file"):
        read_openfungraph_json(tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{nope")
    with pytest.raises(GraphError, match=r"bad.json: not valid JSON"):
        read_openfungraph_json(bad)
