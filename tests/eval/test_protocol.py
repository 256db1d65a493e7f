"""The evaluator end to end: perfect predictions, single perturbations, alignment, aggregation, results."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from fslam.config import apply_set
from fslam.errors import ConfigError
from fslam.eval.errors import EvalError
from fslam.eval.profiles import EvalConfig, Profile
from fslam.eval.protocol import GraphEvaluator, aggregate
from fslam.eval.results import NodeRecall, Recall, SceneResult, TripletRecall
from fslam.graph.boxes import AABB
from fslam.graph.model import FunctionalGraph, GraphEdge
from tests.eval import small_kitchen as sk
from tests.eval import worked_example as wx

PROFILES = ("openfungraph", "hhofg")


@pytest.fixture(scope="module")
def evaluator() -> GraphEvaluator:
    """An evaluator with one-hot encoders."""
    return GraphEvaluator(encoders=sk.encoders())


def flat(r: SceneResult) -> dict[tuple[str, int, str], tuple[int, int]]:
    """Every number of a result as (hits, total)."""
    out = {}
    for n in r.nodes:
        for c, rec in n.categories.items():
            out[("node", n.k, c)] = (rec.hits, rec.total)
    for t in r.triplets:
        for m in ("node_assoc", "edge_pred", "overall"):
            rec = t.metric(m)
            out[("triplet", t.k, m)] = (rec.hits, rec.total)
    return out


def run(
    ev: GraphEvaluator, pred: FunctionalGraph, profile: str
) -> dict[tuple[str, int, str], tuple[int, int]]:
    """Flat numbers of a prediction of the small kitchen."""
    return flat(ev.evaluate_scene(sk.ground_truth(), pred, profile=profile, vocabulary=sk.vocabulary()))


@pytest.mark.parametrize("profile", PROFILES)
def test_ground_truth_as_its_own_prediction_is_perfect(evaluator: GraphEvaluator, profile: str) -> None:
    """Every recall is 100 % (and every undefined one is undefined because its category is empty)."""
    gt = sk.ground_truth()
    r = evaluator.evaluate_scene(gt, sk.perfect_prediction(gt), profile=profile, vocabulary=sk.vocabulary())
    values = [rec.value for n in r.nodes for rec in n.categories.values()]
    values += [t.metric(m).value for t in r.triplets for m in ("node_assoc", "edge_pred", "overall")]
    assert values and all(v == 1.0 for v in values)
    assert all(m.recalled is not None for t in r.triplets for m in t.matches)
    assert r.n_gt_nodes == 8 and r.n_gt_relations == 7


def _diff(base: dict, other: dict) -> dict:  # type: ignore[type-arg]
    assert base.keys() == other.keys()
    return {k: other[k] for k in base if other[k] != base[k]}


def _node_change(profile: str, category_ofg: str, category_hh: str) -> dict:  # type: ignore[type-arg]
    if profile == "openfungraph":
        return {
            ("node", 3, category_ofg): (3, 4),
            ("node", 3, "overall"): (7, 8),
            ("node", 10, category_ofg): (3, 4),
            ("node", 10, "overall"): (7, 8),
        }
    return {("node", 3, category_hh): (3, 4), ("node", 3, "overall"): (7, 8)}


def _triplet_change(profile: str, assoc: int, edge: tuple[int, int], overall: int) -> dict:  # type: ignore[type-arg]
    ks = (5, 10) if profile == "openfungraph" else (5,)
    out = {}
    for k in ks:
        if assoc != 7:
            out[("triplet", k, "node_assoc")] = (assoc, 7)
        if edge != (7, 7):
            out[("triplet", k, "edge_pred")] = edge
        if overall != 7:
            out[("triplet", k, "overall")] = (overall, 7)
    return out


def _perfect() -> FunctionalGraph:
    return sk.perfect_prediction(sk.ground_truth())


@pytest.mark.parametrize("profile", PROFILES)
def test_dropping_a_node_costs_that_node_and_its_relations(evaluator: GraphEvaluator, profile: str) -> None:
    """Drop the knob (and its only edge): elements / U lose one node, triplets lose one relation."""
    pred = _perfect()
    pred = FunctionalGraph(
        tuple(n for n in pred.nodes if n.node_id != "knb"),
        tuple(e for e in pred.edges if e.src != "knb"),
        "world",
    )
    diff = _diff(run(evaluator, _perfect(), profile), run(evaluator, pred, profile))
    assert diff == {**_node_change(profile, "element", "U"), **_triplet_change(profile, 6, (6, 6), 6)}


@pytest.mark.parametrize("profile", PROFILES)
def test_moving_a_node_costs_that_node_and_its_relations(evaluator: GraphEvaluator, profile: str) -> None:
    """Move the knob 10 m away: the same metrics drop as when it is missing."""
    pred = _perfect()
    nodes = [
        replace(
            n, box=AABB(tuple(np.add(n.box.min_xyz, (10, 0, 0))), tuple(np.add(n.box.max_xyz, (10, 0, 0))))
        )
        if n.node_id == "knb"
        else n
        for n in pred.nodes
    ]
    diff = _diff(run(evaluator, _perfect(), profile), run(evaluator, pred.with_nodes(nodes), profile))
    assert diff == {**_node_change(profile, "element", "U"), **_triplet_change(profile, 6, (6, 6), 6)}


@pytest.mark.parametrize("profile", PROFILES)
def test_relabelling_a_node_costs_that_node_and_its_relations(
    evaluator: GraphEvaluator, profile: str
) -> None:
    """Relabel the drawer: objects (OFG) / C (HH) lose one node, and both relations that use the drawer."""
    pred = _perfect()
    nodes = [replace(n, label=sk.WRONG_LABEL) if n.node_id == "drw" else n for n in pred.nodes]
    diff = _diff(run(evaluator, _perfect(), profile), run(evaluator, pred.with_nodes(nodes), profile))
    if profile == "openfungraph":
        nodes_change = {
            ("node", 3, "object"): (3, 4),
            ("node", 3, "overall"): (7, 8),
            ("node", 10, "object"): (3, 4),
            ("node", 10, "overall"): (7, 8),
        }
    else:
        nodes_change = {("node", 3, "C"): (0, 1), ("node", 3, "overall"): (7, 8)}
    assert diff == {**nodes_change, **_triplet_change(profile, 5, (5, 5), 5)}


@pytest.mark.parametrize("profile", PROFILES)
def test_dropping_an_edge_costs_only_its_relation(evaluator: GraphEvaluator, profile: str) -> None:
    """Drop handle→drawer: both nodes stay candidates through other edges; one relation is lost."""
    pred = _perfect()
    pred = pred.with_edges([e for e in pred.edges if (e.src, e.dst) != ("hdl", "drw")])
    diff = _diff(run(evaluator, _perfect(), profile), run(evaluator, pred, profile))
    assert diff == _triplet_change(profile, 6, (6, 6), 6)


@pytest.mark.parametrize("profile", PROFILES)
def test_moving_an_edge_costs_only_its_relation(evaluator: GraphEvaluator, profile: str) -> None:
    """Re-target knob→cabinet to knob→tv: the relation is lost; no node changes."""
    pred = _perfect()
    edges = [replace(e, dst="tv") if (e.src, e.dst) == ("knb", "cab") else e for e in pred.edges]
    diff = _diff(run(evaluator, _perfect(), profile), run(evaluator, pred.with_edges(edges), profile))
    assert diff == _triplet_change(profile, 6, (6, 6), 6)


@pytest.mark.parametrize("profile", PROFILES)
def test_relabelling_an_edge_costs_only_its_predicate(evaluator: GraphEvaluator, profile: str) -> None:
    """A wrong relation text keeps Node Assoc. and lowers Overall and Edge Pred. by one relation."""
    pred = _perfect()
    edges = [
        replace(e, relation_text=sk.WRONG_TEXT) if e.relation_text == "switch on" else e for e in pred.edges
    ]
    diff = _diff(run(evaluator, _perfect(), profile), run(evaluator, pred.with_edges(edges), profile))
    assert diff == _triplet_change(profile, 7, (6, 7), 6)


@pytest.mark.parametrize("profile", PROFILES)
def test_dropping_a_parallel_edge_differs_by_matching(evaluator: GraphEvaluator, profile: str) -> None:
    """Drop remote→tv 'turn off' ('turn on' stays): OFG still associates it; HH cannot reuse the edge."""
    pred = _perfect()
    pred = pred.with_edges([e for e in pred.edges if e.relation_text != "turn off"])
    diff = _diff(run(evaluator, _perfect(), profile), run(evaluator, pred, profile))
    if profile == "openfungraph":
        assert diff == _triplet_change(profile, 7, (6, 7), 6)
    else:
        assert diff == _triplet_change(profile, 6, (6, 6), 6)


def test_alignment_brings_a_slam_frame_prediction_into_the_gt_frame(evaluator: GraphEvaluator) -> None:
    """A prediction in a rotated, scaled, shifted frame is 100 % only with the inverse Sim(3) applied."""
    gt = sk.ground_truth()
    c, s = 0.0, 1.0  # 90° about z keeps axis-aligned boxes exact
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    T_slam_gt = np.eye(4)
    T_slam_gt[:3, :3] = R
    T_slam_gt[:3, 3] = [2.0, -1.0, 0.5]
    scale = 0.5
    pred = sk.perfect_prediction(gt).transformed(T_slam_gt, scale, "slam")
    T_gt_slam = np.eye(4)
    T_gt_slam[:3, :3] = R.T
    T_gt_slam[:3, 3] = -(R.T @ T_slam_gt[:3, 3]) / scale
    raw = evaluator.evaluate_scene(gt, pred, vocabulary=sk.vocabulary())
    aligned = evaluator.evaluate_scene(
        gt, pred, vocabulary=sk.vocabulary(), T_gt_pred=T_gt_slam, scale=1 / scale
    )
    assert raw.node(3).categories["overall"].hits < 8
    assert aligned.node(3).categories["overall"].hits == 8
    assert aligned.triplet(5).overall.hits == 7
    assert aligned.pred_frame == "world" and aligned.alignment is not None
    assert aligned.alignment[1] == pytest.approx(2.0)
    with pytest.raises(EvalError, match="T_gt_pred"):
        evaluator.evaluate_scene(gt, pred, vocabulary=sk.vocabulary(), T_gt_pred=np.ones((4, 4)))


def _scene(scene: str, hits: int, total: int) -> SceneResult:
    rec = Recall(hits, total)
    return SceneResult(
        scene_id=scene,
        sequence_id="",
        profile="hhofg",
        label_encoder="e",
        relation_encoder="e",
        nodes=(NodeRecall(3, {"overall": rec}),),
        triplets=(TripletRecall(5, rec, Recall(hits, hits, True), rec),),
        n_gt_nodes=total,
        n_gt_relations=total,
        n_failed_relations=0,
        n_pred_nodes=0,
        n_pred_candidates=0,
        n_pred_triplets=0,
    )


def test_aggregation_micro_and_macro_as_in_the_example() -> None:
    """§6: scenes at 4/5 and 1/10 give micro 5/15 = 33.3 % and macro 45 %."""
    agg = aggregate([_scene("a", 4, 5), _scene("b", 1, 10)])
    assert agg.micro_nodes[0].categories["overall"].value == pytest.approx(5 / 15)
    assert agg.macro_nodes[0].values["overall"] == pytest.approx(0.45)
    assert agg.micro_triplets[0].overall.value == pytest.approx(5 / 15)
    assert agg.primary_aggregation == "micro"
    json.dumps(agg.to_dict(), allow_nan=False)
    other = replace(_scene("c", 1, 1), label_encoder="other")
    with pytest.raises(EvalError, match="scene 'c'"):
        aggregate([_scene("a", 4, 5), other])
    with pytest.raises(EvalError, match="no scene results"):
        aggregate([])


def test_results_are_json_and_round_trip(evaluator: GraphEvaluator) -> None:
    """A scene result serialises to JSON (no NaN) and reads back equal; it names profile and encoders."""
    ev = GraphEvaluator(encoders=wx.encoders())
    for profile in PROFILES:
        r = ev.evaluate_scene(wx.ground_truth(), wx.prediction(), profile=profile, vocabulary=wx.vocabulary())
        doc = json.loads(r.to_json())
        assert doc["profile"] == profile and doc["label_encoder"] == "table-clip"
        assert doc["relation_encoder"] == "table-bert"
        assert SceneResult.from_dict(doc) == r
    results = ev.evaluate_scene_profiles(wx.ground_truth(), wx.prediction(), vocabulary=wx.vocabulary())
    assert [r.profile for r in results] == ["openfungraph", "hhofg"]
    assert ev.aggregate([results[0]]).primary_aggregation == "per_scene"


def test_config_overrides_switch_profile_settings() -> None:
    """Profile settings are config fields: --set style overrides reach them; unknown keys fail."""
    cfg = apply_set(
        EvalConfig(), ["hhofg.node_ks=[3, 10]", "openfungraph.iou_comparison='>='", "profiles=['hhofg']"]
    )
    assert cfg.hhofg.node_ks == (3, 10)
    assert cfg.openfungraph.iou_comparison.value == ">="
    assert cfg.profiles == (Profile.HHOFG,)
    with pytest.raises(ConfigError, match="node_kz"):
        apply_set(EvalConfig(), ["hhofg.node_kz=[3]"])
    ev = GraphEvaluator(cfg, encoders=wx.encoders())
    r = ev.evaluate_scene(wx.ground_truth(), wx.prediction(), profile="hhofg", vocabulary=wx.vocabulary())
    assert [n.k for n in r.nodes] == [3, 10]


def test_default_vocabulary_is_the_ground_truth_strings(evaluator: GraphEvaluator) -> None:
    """Without a vocabulary the GT labels / relation texts are used (documented deviation from OFG)."""
    gt = sk.ground_truth()
    enc = sk.encoders()
    r = GraphEvaluator(encoders=enc).evaluate_scene(gt, sk.perfect_prediction(gt))
    assert r.node(10).categories["overall"].hits == 8


def test_edges_with_missing_endpoints_cannot_enter_a_prediction() -> None:
    """A predicted edge naming an absent node is rejected when the graph is built (the error names it)."""
    from fslam.graph.errors import GraphError
    from fslam.graph.model import EdgeType

    with pytest.raises(GraphError, match="node 'ghost'"):
        FunctionalGraph(wx.prediction().nodes, (GraphEdge("ghost", "A", EdgeType.REMOTE, "open"),))
