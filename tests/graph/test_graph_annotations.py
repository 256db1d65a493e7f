"""Ground truth from OpenFunGraph combined annotation / relation files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fslam.graph.annotations import (
    Dataset,
    EmptyIndices,
    build_ground_truth,
    dataset_paths,
    load_ground_truth,
    read_annotation_records,
    read_relation_records,
    scene_ids,
    topology_roles,
)
from fslam.graph.errors import GraphError
from fslam.graph.model import EdgeType, Role
from fslam.graph.ply import write_ply_xyz

CLOUD = np.array(
    [
        [0, 0, 0],
        [1, 0.5, 1],
        [0.4, -0.05, 0.7],
        [0.6, 0, 0.75],
        [0.2, 0, 0.3],
        [0.3, 0.1, 0.4],
        [5, 5, 5],
        [6, 6, 6],
    ],
    dtype=np.float64,
)


def write_dataset(root: Path) -> tuple[Path, Path]:
    """Two scenes mixed in one annotation file and one relation file, as the released datasets are."""
    ann = [
        {"scene_id": "0kitchen", "annot_id": "a1", "label": "cabinet", "indices": [0, 1], "verified": True},
        {"scene_id": "0kitchen", "annot_id": "a2", "label": "drawer", "indices": [2, 3, 4]},
        {"scene_id": "0kitchen", "annot_id": "a3", "label": "handle / foucet", "indices": [2, 3]},
        {"scene_id": "0kitchen", "annot_id": "a4", "label": "tv", "indices": [6, 7]},
        {"scene_id": 469011, "annot_id": 7, "label": "knob", "indices": [4, 5]},
    ]
    rel = [
        {
            "scene_id": "0kitchen",
            "first_node_annot_id": "a3",
            "second_node_annot_id": "a2",
            "description": "pull",
        },
        {
            "scene_id": "0kitchen",
            "first_node_annot_id": "a2",
            "second_node_annot_id": "a1",
            "description": "open",
        },
        {
            "scene_id": "0kitchen",
            "first_node_annot_id": "a3",
            "second_node_annot_id": "a1",
            "description": "open",
        },
        {
            "scene_id": "0kitchen",
            "first_node_annot_id": "a9",
            "second_node_annot_id": "a1",
            "description": "open",
        },
        {
            "scene_id": "469011",
            "first_node_annot_id": "7",
            "second_node_annot_id": "7",
            "description": "turn",
            "relation_id": 3,
        },
    ]
    a, r = root / "FunGraph3D.annotations.json", root / "FunGraph3D.relations.json"
    a.write_text(json.dumps(ann))
    r.write_text(json.dumps(rel))
    return a, r


def test_read_and_build_a_scene(tmp_path: Path) -> None:
    """Records filter by scene; boxes are tight; roles come from topology; failed relations are kept aside."""
    a, r = write_dataset(tmp_path)
    anns, rels = read_annotation_records(a), read_relation_records(r)
    assert scene_ids(anns) == ("0kitchen", "469011")
    assert anns[0].extra == {"verified": True} and anns[4].annot_id == "7"
    gt = build_ground_truth("0kitchen", anns, rels, CLOUD)
    g = gt.graph
    assert [n.node_id for n in g.nodes] == ["a1", "a2", "a3", "a4"]
    assert g.node("a1").box.min_xyz == (0, 0, 0) and g.node("a1").box.max_xyz == (1, 0.5, 1)
    assert g.node("a3").points is not None and g.node("a3").points.shape == (2, 3)
    assert {n.node_id: n.role for n in g.nodes} == {"a1": Role.O, "a2": Role.C, "a3": Role.U, "a4": Role.U}
    assert [(e.src, e.dst, e.edge_type, e.relation_text) for e in g.edges] == [
        ("a3", "a2", EdgeType.CU, "pull"),
        ("a2", "a1", EdgeType.OC, "open"),
        ("a3", "a1", EdgeType.OU, "open"),
    ]
    assert [f.first_node_annot_id for f in gt.failed_relations] == ["a9"]
    assert gt.scene_id == "0kitchen" and g.frame == "scan"


def test_integer_ids_and_self_relations(tmp_path: Path) -> None:
    """Integer scene / annotation ids become strings; relation ids are kept; a self relation is remote."""
    a, r = write_dataset(tmp_path)
    gt = build_ground_truth("469011", read_annotation_records(a), read_relation_records(r), CLOUD)
    e = gt.graph.edges[0]
    assert (e.src, e.dst, e.edge_type, e.extra) == ("7", "7", EdgeType.REMOTE, {"relation_id": "3"})


def test_load_with_ply_and_transform(tmp_path: Path) -> None:
    """The SceneFun3D path: the scan is read from PLY and moved by a 4×4 .npy transform first."""
    a, r = write_dataset(tmp_path)
    ply = write_ply_xyz(tmp_path / "scan.ply", CLOUD)
    T = np.eye(4)
    T[:3, 3] = [10, 0, 0]
    np.save(tmp_path / "T.npy", T)
    gt = load_ground_truth(a, r, "0kitchen", ply, T_frame_scan=tmp_path / "T.npy", frame="arkit")
    assert gt.graph.frame == "arkit"
    assert gt.graph.node("a1").box.min_xyz == pytest.approx((10, 0, 0))
    assert "FunGraph3D.annotations.json" in gt.source


def test_bad_records_name_the_annotation(tmp_path: Path) -> None:
    """Out-of-range indices, duplicate ids, missing keys, empty indices and unknown scenes are errors."""
    a, r = write_dataset(tmp_path)
    anns, rels = read_annotation_records(a), read_relation_records(r)
    with pytest.raises(GraphError, match=r"annot_id 'a4'.*index 6 outside the scene cloud of 6 points"):
        build_ground_truth("0kitchen", anns, rels, CLOUD[:6])
    with pytest.raises(GraphError, match="no annotation record has scene_id 'nope'"):
        build_ground_truth("nope", anns, rels, CLOUD)
    with pytest.raises(GraphError, match="annot_id 'a1' twice"):
        build_ground_truth("0kitchen", (*anns, anns[0]), rels, CLOUD)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([{"scene_id": "s", "annot_id": "x", "label": "a"}]))
    with pytest.raises(GraphError, match=r"bad.json: record 0: missing key 'indices'"):
        read_annotation_records(bad)
    bad.write_text(json.dumps({"not": "a list"}))
    with pytest.raises(GraphError, match="expected a JSON list"):
        read_relation_records(bad)


def test_empty_indices_policy(tmp_path: Path) -> None:
    """A record without points is an error by default; with SKIP it is dropped and its relations fail."""
    a, r = write_dataset(tmp_path)
    anns, rels = list(read_annotation_records(a)), read_relation_records(r)
    anns[1] = anns[1].__class__("0kitchen", "a2", "drawer", np.zeros(0, dtype=np.int64))
    with pytest.raises(GraphError, match=r"'a2'.*no point indices"):
        build_ground_truth("0kitchen", anns, rels, CLOUD)
    gt = build_ground_truth("0kitchen", anns, rels, CLOUD, empty_indices=EmptyIndices.SKIP)
    assert gt.skipped_annotations == ("a2",)
    assert len(gt.failed_relations) == 3 and len(gt.graph.edges) == 1


def test_topology_roles_rule() -> None:
    """Triples fix U / C / O; other parents are O, everything else (isolated nodes too) U."""
    roles = topology_roles(
        ["u", "c", "o", "sw", "lamp", "lone"], [("u", "c"), ("c", "o"), ("u", "o"), ("sw", "lamp")]
    )
    assert roles == {"u": Role.U, "c": Role.C, "o": Role.O, "sw": Role.U, "lamp": Role.O, "lone": Role.U}
    # Without the legacy direct edge there is no triple: the carrier is a parent, hence O.
    assert topology_roles(["u", "c", "o"], [("u", "c"), ("c", "o")])["c"] is Role.O


def test_dataset_paths_accept_card_spellings(tmp_path: Path) -> None:
    """FunGraph.relations.json and all_labels_clip.embedding.npy are used when the code's names are absent."""
    (tmp_path / "FunGraph.relations.json").write_text("[]")
    (tmp_path / "all_labels_clip.embedding.npy").write_bytes(b"")
    p = dataset_paths(tmp_path, Dataset.FUNGRAPH3D)
    assert p.relations.name == "FunGraph.relations.json"
    assert p.label_embeddings.name == "all_labels_clip.embedding.npy"
    assert p.annotations.name == "FunGraph3D.annotations.json"
    s = dataset_paths(tmp_path, Dataset.SCENEFUN3D)
    assert s.relations.name == "SceneFun3D.relations.json"
