"""Triplet Recall@K: the worked example of evaluation.md §6 and the triplet rules of §2."""

from __future__ import annotations

from dataclasses import replace

import pytest

from fslam.eval.profiles import HHOFG_SETTINGS, EvalConfig
from fslam.eval.protocol import GraphEvaluator
from fslam.graph.model import EdgeType, FunctionalGraph, GraphEdge, GraphNode, Role
from tests.eval import small_kitchen as sk
from tests.eval import worked_example as wx


@pytest.fixture(scope="module")
def evaluator() -> GraphEvaluator:
    """An evaluator with the example's table encoders."""
    return GraphEvaluator(encoders=wx.encoders())


def _t(result, k):  # type: ignore[no-untyped-def]
    t = result.triplet(k)
    return {m: (t.metric(m).hits, t.metric(m).total) for m in ("node_assoc", "edge_pred", "overall")}


def test_worked_example_openfungraph_triplets(evaluator: GraphEvaluator) -> None:
    """OFG K=5: Node Assoc. 2/3, Overall 1/3, Edge Pred. 1/2; K=10: 2/3, 2/3, 2/2."""
    r = evaluator.evaluate_scene(
        wx.ground_truth(), wx.prediction(), profile="openfungraph", vocabulary=wx.vocabulary()
    )
    assert [t.k for t in r.triplets] == [5, 10]
    assert r.n_gt_relations == 3 and r.n_failed_relations == 0
    assert _t(r, 5) == {"node_assoc": (2, 3), "edge_pred": (1, 2), "overall": (1, 3)}
    assert r.triplet(5).node_assoc.value == pytest.approx(2 / 3)
    assert r.triplet(5).overall.value == pytest.approx(1 / 3)
    assert r.triplet(5).edge_pred.value == pytest.approx(0.5)
    assert _t(r, 10) == {"node_assoc": (2, 3), "edge_pred": (2, 2), "overall": (2, 3)}
    assert r.triplet(10).edge_pred.value == 1.0
    m5 = r.triplet(5).matches
    # r1 via e1 (index 0); r2 not associated (A is never an element endpoint);
    # r3 associated via e3, predicate missed.
    assert [(m.element_id, m.object_id, m.associated, m.recalled) for m in m5] == [
        ("g3", "g1", 0, 0),
        ("g4", "g1", None, None),
        ("g5", "g2", 2, None),
    ]
    assert r.triplet(10).matches[2].recalled == 2


def test_worked_example_hhofg_triplets(evaluator: GraphEvaluator) -> None:
    """HH K=5 with cos('switch on', 'turn on') = 0.93 > 0.70: triplets 2/3, predicate accuracy 2/2."""
    r = evaluator.evaluate_scene(
        wx.ground_truth(), wx.prediction(), profile="hhofg", vocabulary=wx.vocabulary()
    )
    assert [t.k for t in r.triplets] == [5]
    assert _t(r, 5) == {"node_assoc": (2, 3), "edge_pred": (2, 2), "overall": (2, 3)}
    assert [(m.associated, m.recalled) for m in r.triplet(5).matches] == [(0, 0), (None, None), (2, 2)]


def test_hh_relation_threshold_comparison_matters_at_equality() -> None:
    """A cosine exactly at the threshold passes with '>=' only (the operator is a config field)."""
    import numpy as np

    from fslam.eval.encoders import EncoderPair, TableEncoder
    from fslam.eval.retrieval import Comparison

    eye = np.eye(8)
    rel = TableEncoder(
        "exact",
        {
            "switch on": eye[0],
            "switch": eye[0],
            "turn on": (eye[0] + eye[1] + eye[2] + eye[3]) / 2,  # cosine exactly 0.5 with 'switch on'
            "control": eye[1],
            "open": eye[4],
            "press": eye[5],
            "turn off": eye[6],
            "plug in": eye[7],
        },
    )
    enc = EncoderPair(wx.encoders().labels, rel)
    for op, expected in ((Comparison.GT, (1, 3)), (Comparison.GE, (2, 3))):
        s = replace(
            HHOFG_SETTINGS,
            triplet_ks=(1,),
            triplet_label_cosine_threshold=-1.0,
            relation_cosine_threshold=0.5,
            cosine_comparison=op,
        )
        r = GraphEvaluator(EvalConfig(hhofg=s), encoders=enc).evaluate_scene(
            wx.ground_truth(), wx.prediction(), profile="hhofg", vocabulary=wx.vocabulary()
        )
        assert (r.triplet(1).overall.hits, r.triplet(1).overall.total) == expected


def test_same_k_for_endpoints_and_predicate(evaluator: GraphEvaluator) -> None:
    """Endpoints use the triplet K: 'handle' is rank 6 for 'cupboard', so with K=5 A can't be g3's element."""
    # A prediction whose only edge uses A as the element of r1 cannot associate r1 at K=5 ...
    pred = wx.prediction()
    nodes = (*pred.nodes, GraphNode("F", "cupboard", Role.O, pred.node("A").box))
    one = FunctionalGraph(nodes, (GraphEdge("A", "F", EdgeType.REMOTE, "open"),), "world")
    r = evaluator.evaluate_scene(wx.ground_truth(), one, vocabulary=wx.vocabulary())
    assert r.triplet(5).matches[0].associated is None
    # ... but at K=10 'handle' (rank 6) is retrieved and the huge A box overlaps g3: associated and recalled.
    assert r.triplet(10).matches[0].recalled == 0


def test_existence_lets_one_edge_serve_several_relations() -> None:
    """OFG: one predicted edge may recall two GT relations with the same endpoints; HH gives it to one."""
    gt = sk.ground_truth(extra_relations=(("knb", "cab", "turn"),))
    pred = sk.perfect_prediction(sk.ground_truth())
    ev = GraphEvaluator(encoders=sk.encoders())
    ofg = ev.evaluate_scene(gt, pred, profile="openfungraph", vocabulary=sk.vocabulary())
    hh = ev.evaluate_scene(gt, pred, profile="hhofg", vocabulary=sk.vocabulary())
    assert _t(ofg, 5) == {"node_assoc": (8, 8), "edge_pred": (8, 8), "overall": (8, 8)}
    assert _t(hh, 5) == {"node_assoc": (7, 8), "edge_pred": (7, 7), "overall": (7, 8)}


def test_hh_chain_completion_adds_virtual_element_object_triplets() -> None:
    """Without the direct hdl→cab edge, HH's chain collapse (hdl→drw→cab) associates the GT relation."""
    gt = sk.ground_truth()
    pred = sk.perfect_prediction(gt)
    pred = pred.with_edges([e for e in pred.edges if (e.src, e.dst) != ("hdl", "cab")])
    trips = pred.triplets(complete_chains=True)
    assert [(t.element_id, t.object_id, t.relation_text, t.virtual) for t in trips if t.virtual] == [
        ("hdl", "cab", "pull", True)
    ]
    ev = GraphEvaluator(encoders=sk.encoders())
    hh = ev.evaluate_scene(gt, pred, profile="hhofg", vocabulary=sk.vocabulary())
    ofg = ev.evaluate_scene(gt, pred, profile="openfungraph", vocabulary=sk.vocabulary())
    assert _t(hh, 5) == {"node_assoc": (7, 7), "edge_pred": (6, 7), "overall": (6, 7)}
    assert _t(ofg, 5) == {"node_assoc": (6, 7), "edge_pred": (6, 6), "overall": (6, 7)}
    cfg = EvalConfig(hhofg=replace(HHOFG_SETTINGS, complete_chains=False))
    off = GraphEvaluator(cfg, encoders=sk.encoders()).evaluate_scene(
        gt, pred, profile="hhofg", vocabulary=sk.vocabulary()
    )
    assert _t(off, 5) == {"node_assoc": (6, 7), "edge_pred": (6, 6), "overall": (6, 7)}


def test_tentative_edges_are_not_evaluated() -> None:
    """Only committed predicted edges count (committed_only); tentative ones are ignored."""
    from fslam.graph.model import EdgeStatus

    gt = sk.ground_truth()
    pred = sk.perfect_prediction(gt)
    edges = [
        replace(e, status=EdgeStatus.TENTATIVE) if e.relation_text == "switch on" else e for e in pred.edges
    ]
    r = GraphEvaluator(encoders=sk.encoders()).evaluate_scene(
        gt, pred.with_edges(edges), vocabulary=sk.vocabulary()
    )
    assert _t(r, 5) == {"node_assoc": (6, 7), "edge_pred": (6, 6), "overall": (6, 7)}
    assert r.n_pred_triplets == 6
