"""Node Recall@K: the worked example of evaluation.md §6 and the node-level rules of §1."""

from __future__ import annotations

import numpy as np
import pytest

from fslam.eval.nodes import node_categories
from fslam.eval.profiles import HHOFG_SETTINGS, OPENFUNGRAPH_SETTINGS, ProfileSettings
from fslam.eval.protocol import GraphEvaluator, gt_boxes
from fslam.graph.boxes import aabb_arrays, iou_matrix
from tests.eval import worked_example as wx


@pytest.fixture(scope="module")
def evaluator() -> GraphEvaluator:
    """An evaluator with the example's table encoders."""
    return GraphEvaluator(encoders=wx.encoders())


def _counts(result, k):  # type: ignore[no-untyped-def]
    return {c: (r.hits, r.total) for c, r in result.node(k).categories.items()}


def test_worked_example_ious() -> None:
    """The positive IoUs listed in §6 (and the zero ones) come out of the shared IoU routine."""
    gt = wx.ground_truth()
    pred = wx.prediction()
    boxes = gt_boxes(gt.graph, OPENFUNGRAPH_SETTINGS)
    g_min, g_max = aabb_arrays(boxes)
    p_min, p_max = aabb_arrays([n.box for n in pred.nodes])
    iou = iou_matrix(g_min, g_max, p_min, p_max)
    gi = {n.node_id: i for i, n in enumerate(gt.graph.nodes)}
    pi = {n.node_id: i for i, n in enumerate(pred.nodes)}

    def v(g: str, p: str) -> float:
        return float(iou[gi[g], pi[p]])

    assert v("g1", "A") == pytest.approx(0.5 / 0.5775, abs=1e-9)
    assert 0 < v("g1", "D") < 0.01
    assert v("g3", "A") == pytest.approx(5e-4 / 0.5775, rel=1e-6)
    assert v("g3", "D") == pytest.approx(5e-4 / 0.001176, rel=1e-6)
    assert v("g4", "A") == pytest.approx(7.5e-5 / 0.5775, rel=1e-6)
    assert v("g2", "B") == pytest.approx(0.0495 / 0.0765, rel=1e-6)
    assert v("g5", "C") == pytest.approx(1.3e-4 / 2.9e-4, rel=1e-3)
    assert v("g4", "D") == 0.0 and v("g4", "E") == 0.0 and v("g1", "E") == 0.0
    positive = {(g, p) for g in gi for p in pi if v(g, p) > 0}
    assert positive == {
        ("g1", "A"),
        ("g1", "D"),
        ("g3", "A"),
        ("g3", "D"),
        ("g4", "A"),
        ("g2", "B"),
        ("g5", "C"),
    }


def test_worked_example_obb_hull_equals_tight_box() -> None:
    """The example's GT points are box-aligned, so the OFG box (OBB hull) equals the tight box."""
    gt = wx.ground_truth()
    assert gt_boxes(gt.graph, OPENFUNGRAPH_SETTINGS) == gt_boxes(gt.graph, HHOFG_SETTINGS)


def test_worked_example_openfungraph_nodes(evaluator: GraphEvaluator) -> None:
    """OFG K=3: objects 2/2, elements 2/3, overall 4/5; K=10: the cupboard box 'recalls' the knob, 5/5."""
    r = evaluator.evaluate_scene(
        wx.ground_truth(), wx.prediction(), profile="openfungraph", vocabulary=wx.vocabulary()
    )
    assert [n.k for n in r.nodes] == [3, 10]
    assert _counts(r, 3) == {"object": (2, 2), "element": (2, 3), "overall": (4, 5)}
    assert r.node(3).categories["element"].value == pytest.approx(2 / 3)
    assert r.node(3).categories["overall"].value == pytest.approx(0.8)
    assert r.node(3).matches == {"g1": "A", "g2": "B", "g3": "D", "g4": None, "g5": "C"}
    assert _counts(r, 10) == {"object": (2, 2), "element": (3, 3), "overall": (5, 5)}
    assert r.node(10).matches["g4"] == "A"
    assert r.n_pred_candidates == 5
    assert (r.label_encoder, r.relation_encoder, r.profile) == ("table-clip", "table-bert", "openfungraph")


def test_worked_example_hhofg_nodes(evaluator: GraphEvaluator) -> None:
    """HH K=3 with cos(cupboard, knob)=0.78 > 0.75: A is valid for g1 and g4 but goes to one of them: 4/5."""
    r = evaluator.evaluate_scene(
        wx.ground_truth(), wx.prediction(), profile="hhofg", vocabulary=wx.vocabulary()
    )
    assert [n.k for n in r.nodes] == [3]
    counts = _counts(r, 3)
    assert counts["overall"] == (4, 5)
    # Each subset has its own assignment: in the U pass A is free to take g4 (and D takes g3).
    assert counts == {"O": (2, 2), "C": (0, 0), "U": (3, 3), "overall": (4, 5)}
    assert r.node(3).categories["C"].value is None
    m = r.node(3).matches
    assert m["g2"] == "B" and m["g3"] == "D" and m["g5"] == "C"
    assert (m["g1"], m["g4"]) == ("A", None)  # the larger IoU wins the tie in cardinality


def test_hh_without_the_cosine_alternative_misses_the_knob(evaluator: GraphEvaluator) -> None:
    """Switching the cosine alternative off makes A invalid for g4 (knob rank 7 > 3): the U subset is 2/3."""
    from dataclasses import replace

    from fslam.eval.profiles import EvalConfig

    cfg = EvalConfig(hhofg=replace(HHOFG_SETTINGS, cosine_alternative=False))
    ev = GraphEvaluator(cfg, encoders=evaluator.encoders)
    r = ev.evaluate_scene(wx.ground_truth(), wx.prediction(), profile="hhofg", vocabulary=wx.vocabulary())
    assert _counts(r, 3) == {"O": (2, 2), "C": (0, 0), "U": (2, 3), "overall": (4, 5)}


def test_label_list_categories_use_the_fifteen_labels_verbatim() -> None:
    """'remote' and 'foucet / handle' are elements, 'Handle' (case) and 'faucet' are objects."""
    from fslam.graph.boxes import AABB
    from fslam.graph.model import FunctionalGraph, GraphNode, Role

    labels = ["remote", "foucet / handle", "Handle", "faucet", "switch panel / electric outlet", "cabinet"]
    g = FunctionalGraph(
        tuple(GraphNode(f"n{i}", s, Role.O, AABB((0, 0, 0), (1, 1, 1))) for i, s in enumerate(labels))
    )
    cats = node_categories(g, OPENFUNGRAPH_SETTINGS)
    assert cats["element"].tolist() == [True, True, False, False, True, False]
    assert cats["object"].tolist() == [False, False, True, True, False, True]
    assert len(OPENFUNGRAPH_SETTINGS.element_labels) == 15


def test_topology_categories_follow_relations() -> None:
    """HH roles: a U→C, C→O, U→O triple fixes U, C, O; other parents are O, other nodes U."""
    from tests.eval import small_kitchen as sk

    gt = sk.ground_truth()
    cats = node_categories(gt.graph, HHOFG_SETTINGS)
    ids = [n.node_id for n in gt.graph.nodes]
    pick = {c: sorted(i for i, m in zip(ids, cats[c].tolist(), strict=True) if m) for c in ("O", "C", "U")}
    assert pick == {"O": ["cab", "lamp", "tv"], "C": ["drw"], "U": ["hdl", "knb", "rmt", "sw"]}


def test_isolated_prediction_nodes_are_not_candidates(evaluator: GraphEvaluator) -> None:
    """A predicted node in no committed edge never recalls anything (§1.3)."""
    from fslam.graph.model import EdgeStatus, GraphEdge

    pred = wx.prediction()
    # e2 (A, E) becomes tentative: E is then isolated; A stays a candidate through e1.
    edges = list(pred.edges)
    edges[1] = GraphEdge("E", "A", edges[1].edge_type, "press", EdgeStatus.TENTATIVE)
    r = evaluator.evaluate_scene(wx.ground_truth(), pred.with_edges(edges), vocabulary=wx.vocabulary())
    assert r.n_pred_candidates == 4
    assert _counts(r, 3) == {"object": (2, 2), "element": (2, 3), "overall": (4, 5)}


def test_settings_iou_comparison_is_configurable() -> None:
    """With '>=' and threshold 0 every pair passes the geometric gate (documented pitfall)."""
    from dataclasses import replace

    from fslam.eval.nodes import evaluate_nodes
    from fslam.eval.retrieval import Comparison, RetrievalScores

    settings = replace(OPENFUNGRAPH_SETTINGS, iou_comparison=Comparison.GE, node_ks=(1,))
    iou = np.zeros((1, 1))
    labels = RetrievalScores(np.zeros((1, 1), dtype=np.int64), np.ones((1, 1)))
    cats = {"object": np.array([True]), "element": np.array([False]), "overall": np.array([True])}
    out = evaluate_nodes(["g"], ["p"], cats, iou, labels, settings)
    assert out[0].categories["overall"].hits == 1
    out = evaluate_nodes(["g"], ["p"], cats, iou, labels, replace(settings, iou_comparison=Comparison.GT))
    assert out[0].categories["overall"].hits == 0


def test_profile_settings_validate() -> None:
    """Bad K lists and thresholds are config errors naming the key."""
    from fslam.errors import ConfigError

    with pytest.raises(ConfigError, match="node_ks"):
        ProfileSettings(node_ks=())
    with pytest.raises(ConfigError, match="triplet_ks"):
        ProfileSettings(triplet_ks=(5, 5))
    with pytest.raises(ConfigError, match="iou_threshold"):
        ProfileSettings(iou_threshold=-0.1)
