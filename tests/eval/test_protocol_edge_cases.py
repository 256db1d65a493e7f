"""Edge cases: zero-volume boxes, relations with a missing endpoint, empty predictions, no elements."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fslam.eval.protocol import GraphEvaluator
from fslam.graph.annotations import AnnotationRecord, RelationRecord, build_ground_truth
from fslam.graph.boxes import AABB
from fslam.graph.model import EdgeType, FunctionalGraph, GraphEdge, GraphNode, Role
from tests.eval import small_kitchen as sk
from tests.eval import worked_example as wx

PROFILES = ("openfungraph", "hhofg")


@pytest.fixture(scope="module")
def evaluator() -> GraphEvaluator:
    """An evaluator with the example's table encoders."""
    return GraphEvaluator(encoders=wx.encoders())


@pytest.mark.parametrize("profile", PROFILES)
def test_zero_volume_gt_box_is_never_recalled(evaluator: GraphEvaluator, profile: str) -> None:
    """A flat or single-point GT node has a zero-volume box: IoU 0 with anything, never a hit, no NaN."""
    cloud = np.array(
        [[0.5, 0.5, 0.5]] * 3  # g_point: one point three times
        + [[0, 0, 0.2], [1, 0, 0.2], [0, 1, 0.2], [1, 1, 0.2]]  # g_flat: a square in z = 0.2
        + [list(p) for p in wx.box_points((0.0, 0.0, 0.0), (1.0, 0.5, 1.0))]
    )
    records = [
        AnnotationRecord("s", "g_point", "knob", np.arange(0, 3)),
        AnnotationRecord("s", "g_flat", "handle", np.arange(3, 7)),
        AnnotationRecord("s", "g1", "cabinet", np.arange(7, 16)),
    ]
    rels = [RelationRecord("s", "g_point", "g1", "open"), RelationRecord("s", "g_flat", "g1", "open")]
    gt = build_ground_truth("s", records, rels, cloud, frame="world")
    # The cupboard box contains both degenerate boxes; a zero-volume prediction sits on the cabinet.
    pred = FunctionalGraph(
        (
            GraphNode("A", "cupboard", Role.O, AABB((-0.05, -0.05, 0.0), (1.0, 0.5, 1.0))),
            GraphNode("Z", "door handle", Role.U, AABB((0.5, 0.25, 0.5), (0.5, 0.25, 0.5))),
        ),
        (GraphEdge("Z", "A", EdgeType.OU, "open"),),
        "world",
    )
    r = evaluator.evaluate_scene(gt, pred, profile=profile, vocabulary=wx.vocabulary())
    k = r.nodes[-1].k
    assert r.node(k).matches["g_point"] is None and r.node(k).matches["g_flat"] is None
    assert r.node(k).matches["g1"] == "A"
    assert r.triplets[-1].node_assoc.hits == 0
    json.dumps(r.to_dict(), allow_nan=False)


@pytest.mark.parametrize("profile", PROFILES)
def test_relations_with_a_missing_endpoint_are_excluded(evaluator: GraphEvaluator, profile: str) -> None:
    """A GT relation naming an absent annot_id counts in n_failed_relations, not in any denominator."""
    cloud, records = wx.scene_cloud()
    rels = [
        *wx.gt_relations(),
        RelationRecord("toyroom", "g9", "g1", "open"),
        RelationRecord("toyroom", "g3", "gX", "open"),
    ]
    gt = build_ground_truth("toyroom", records, rels, cloud, frame="world")
    assert len(gt.failed_relations) == 2
    r = evaluator.evaluate_scene(gt, wx.prediction(), profile=profile, vocabulary=wx.vocabulary())
    assert r.n_failed_relations == 2 and r.n_gt_relations == 3
    assert r.triplet(5).node_assoc.total == 3 and r.triplet(5).overall.total == 3


def test_empty_prediction(evaluator: GraphEvaluator) -> None:
    """No predicted nodes: every recall is 0 over the GT counts; Edge Pred. is undefined (OFG) / 0 (HH)."""
    gt = wx.ground_truth()
    for profile in PROFILES:
        r = evaluator.evaluate_scene(gt, FunctionalGraph(), profile=profile, vocabulary=wx.vocabulary())
        assert r.n_pred_candidates == 0 and r.n_pred_triplets == 0
        for n in r.nodes:
            assert all(rec.hits == 0 for rec in n.categories.values())
            assert n.categories["overall"].value == 0.0
        for t in r.triplets:
            assert t.node_assoc.value == 0.0 and t.overall.value == 0.0
            assert t.edge_pred.value == (None if profile == "openfungraph" else 0.0)
        json.dumps(r.to_dict(), allow_nan=False)


def test_nodes_without_edges_are_an_empty_prediction(evaluator: GraphEvaluator) -> None:
    """A prediction with nodes but no committed edges has no candidates at all."""
    pred = wx.prediction().with_edges(())
    r = evaluator.evaluate_scene(wx.ground_truth(), pred, vocabulary=wx.vocabulary())
    assert r.n_pred_nodes == 5 and r.n_pred_candidates == 0
    assert r.node(3).categories["overall"].hits == 0


def test_scene_without_interaction_elements(evaluator: GraphEvaluator) -> None:
    """OFG element recall is undefined (None, JSON null) without GT elements; overall is defined."""
    cloud = np.vstack([wx.box_points((0, 0, 0), (1.0, 0.5, 1.0)), wx.box_points((3, 0, 1), (4.0, 0.1, 1.6))])
    records = [
        AnnotationRecord("s", "g1", "cabinet", np.arange(9)),
        AnnotationRecord("s", "g2", "tv", np.arange(9, 18)),
    ]
    gt = build_ground_truth("s", records, [RelationRecord("s", "g2", "g1", "open")], cloud, frame="world")
    pred = FunctionalGraph(
        (
            GraphNode("A", "cupboard", Role.O, AABB((-0.05, -0.05, 0.0), (1.0, 0.5, 1.0))),
            GraphNode("B", "television", Role.O, AABB((3.1, 0.0, 1.05), (4.1, 0.12, 1.6))),
        ),
        (GraphEdge("B", "A", EdgeType.REMOTE, "open"),),
        "world",
    )
    r = evaluator.evaluate_scene(gt, pred, vocabulary=wx.vocabulary())
    assert r.node(3).categories["element"].total == 0
    assert r.node(3).categories["element"].value is None
    assert r.node(3).categories["object"].value == 1.0 and r.node(3).categories["overall"].value == 1.0
    assert json.loads(r.to_json())["nodes"][0]["categories"]["element"]["recall"] is None
    assert r.triplet(5).overall.value == 1.0


def test_scene_without_relations(evaluator: GraphEvaluator) -> None:
    """No GT relation: triplet recalls are undefined; HH topology makes every GT node a U."""
    cloud = wx.box_points((0, 0, 0), (1.0, 0.5, 1.0))
    gt = build_ground_truth(
        "s", [AnnotationRecord("s", "g1", "cabinet", np.arange(9))], [], cloud, frame="world"
    )
    for profile in PROFILES:
        r = evaluator.evaluate_scene(gt, wx.prediction(), profile=profile, vocabulary=wx.vocabulary())
        t = r.triplets[0]
        assert (t.node_assoc.total, t.node_assoc.value, t.overall.value) == (0, None, None)
    r = evaluator.evaluate_scene(gt, wx.prediction(), profile="hhofg", vocabulary=wx.vocabulary())
    assert r.node(3).categories["U"].total == 1 and r.node(3).categories["O"].total == 0


def test_empty_predicted_label_and_relation_never_hit() -> None:
    """An empty predicted label or relation text is a miss, even with a permissive cosine threshold."""
    from dataclasses import replace

    from fslam.eval.profiles import HHOFG_SETTINGS, EvalConfig

    gt = sk.ground_truth()
    pred = sk.perfect_prediction(gt)
    nodes = [replace(n, label="") if n.node_id == "knb" else n for n in pred.nodes]
    edges = [replace(e, relation_text="") if e.relation_text == "switch on" else e for e in pred.edges]
    enc = sk.encoders()
    table = dict(enc.labels._table)
    table[""] = np.ones(len(next(iter(table.values()))))
    from fslam.eval.encoders import EncoderPair, TableEncoder

    rel_table = dict(enc.relations._table)
    rel_table[""] = np.ones(len(next(iter(rel_table.values()))))
    enc = EncoderPair(TableEncoder("l", table), TableEncoder("r", rel_table))
    cfg = EvalConfig(
        hhofg=replace(
            HHOFG_SETTINGS,
            node_cosine_threshold=-1.0,
            triplet_label_cosine_threshold=-1.0,
            relation_cosine_threshold=-1.0,
        )
    )
    r = GraphEvaluator(cfg, encoders=enc).evaluate_scene(
        gt, pred.with_nodes(nodes).with_edges(edges), profile="hhofg", vocabulary=sk.vocabulary()
    )
    assert r.node(3).matches["knb"] is None
    missed = [m for m in r.triplet(5).matches if m.recalled is None]
    assert {(m.element_id, m.object_id) for m in missed} == {("knb", "cab"), ("sw", "lamp")}
