"""GT perturbation study: nested, seeded perturbations whose recall falls with the level."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from fslam.bench.evaluate import _evaluator
from fslam.bench.perturb import (
    UNRELATED_LABELS,
    PerturbConfig,
    PerturbKind,
    oracle_graph,
    perturb_graph,
    perturbation_study,
    synonym_for,
)
from fslam.eval.graph_bench import kitchen_scene
from fslam.eval.log_eval import log_ground_truth_graph
from fslam.graph.annotations import GroundTruthScene
from fslam.graph.boxes import aabb_arrays, iou_matrix
from fslam.log import open_log
from fslam.perceive.knowledge import canonical_label
from fslam.pipeline import find_preset, load_recipe, record

LEVELS = (0.0, 0.1, 0.25, 0.5, 1.0)


@pytest.fixture(scope="module")
def tiny_gt(tmp_path_factory: pytest.TempPathFactory) -> GroundTruthScene:
    """The ground truth of a synthetic-tiny recording (26 nodes, 11 relations)."""
    out = tmp_path_factory.mktemp("tiny") / "tiny.mcap"
    preset = find_preset("synthetic-tiny")
    assert preset is not None
    record(pipeline_name="functional-slam", source_name="synthetic", recipes=[load_recipe(preset)], out=out)
    gt = log_ground_truth_graph(open_log(out))
    assert gt is not None
    return gt


def _values(results: tuple) -> dict[tuple[str, ...], float]:  # type: ignore[type-arg]
    out = {}
    for s in results:
        for n in s.nodes:
            for c, r in n.categories.items():
                if r.value is not None:
                    out[(s.profile, "node", str(n.k), c)] = r.value
        for t in s.triplets:
            for m in ("node_assoc", "edge_pred", "overall"):
                if t.metric(m).value is not None:
                    out[(s.profile, "triplet", str(t.k), m)] = t.metric(m).value
    return out


@pytest.mark.parametrize("scene", ["tiny", "kitchen"])
def test_recall_is_monotone_and_perfect_at_level_zero(scene: str, tiny_gt: GroundTruthScene) -> None:
    """For every kind and profile, recall is 100 % at level 0 and never rises with the level."""
    gt = tiny_gt if scene == "tiny" else kitchen_scene(0)[0]
    study = perturbation_study(gt, PerturbConfig(levels=LEVELS), evaluator=_evaluator())
    assert {r.kind for r in study} == set(PerturbKind)
    for kind in PerturbKind:
        rows = [r for r in study if r.kind is kind]
        assert [r.level for r in rows] == list(LEVELS)
        series = [_values(r.results) for r in rows]
        assert series[0], kind
        assert all(v == 1.0 for v in series[0].values()), (kind, series[0])
        for key in series[0]:
            if key[3] == "edge_pred":  # a conditional ratio: need not fall
                continue
            xs = [s[key] for s in series if key in s]
            assert all(b <= a + 1e-12 for a, b in itertools.pairwise(xs)), (kind, key, xs)
        # every kind does something by level 1 (reassign_edges leaves nodes alone, by design)
        last = series[-1]
        assert (
            min(
                last.get((p, "triplet", k, "overall"), 0.0)
                for p, k in (("openfungraph", "5"), ("hhofg", "5"))
            )
            < 1.0
        )


def test_oracle_attaches_isolated_nodes(tiny_gt: GroundTruthScene) -> None:
    """Nodes without relations get an empty self-loop; without it the oracle cannot reach 100 %."""
    with_loops = oracle_graph(tiny_gt)
    without = oracle_graph(tiny_gt, attach_isolated=False)
    isolated = (
        {n.node_id for n in tiny_gt.graph.nodes}
        - {e.src for e in tiny_gt.graph.edges}
        - {e.dst for e in tiny_gt.graph.edges}
    )
    assert isolated
    loops = [e for e in with_loops.edges if e.src == e.dst]
    assert {e.src for e in loops} == isolated and all(e.relation_text == "" for e in loops)
    ev = _evaluator()
    full = ev.evaluate_scene(tiny_gt, with_loops)
    bare = ev.evaluate_scene(tiny_gt, without)
    assert full.node(3).categories["overall"].value == 1.0
    assert bare.node(3).categories["overall"].value == pytest.approx(
        1 - len(isolated) / len(tiny_gt.graph.nodes)
    )
    assert full.triplet(5).overall.value == bare.triplet(5).overall.value == 1.0


@pytest.mark.parametrize(
    "kind", [PerturbKind.MOVE, PerturbKind.RELABEL_SYNONYM, PerturbKind.RELABEL_UNRELATED]
)
def test_levels_are_nested_and_seeded(kind: PerturbKind) -> None:
    """A higher level perturbs a superset of nodes, each the same way; the seed picks another subset."""
    gt = kitchen_scene(0)[0]
    base = oracle_graph(gt)
    cfg = PerturbConfig()

    def changed(level: float, c: PerturbConfig = cfg) -> dict[str, tuple]:  # type: ignore[type-arg]
        g, _n, k = perturb_graph(base, kind, level, c)
        out = {
            n.node_id: (n.label, n.box)
            for n in g.nodes
            if (n.label, n.box) != (base.node(n.node_id).label, base.node(n.node_id).box)
        }
        assert len(out) == k
        return out

    a, b = changed(0.25), changed(0.5)
    assert a and set(a) < set(b)
    assert all(b[i] == a[i] for i in a)
    assert changed(0.25) == a
    assert set(changed(0.25, PerturbConfig(seed=1))) != set(a)
    assert changed(0.0) == {}


def test_each_kind_does_what_it_says() -> None:
    """Moves clear every GT box, relabels use synonyms / unrelated words, drops and reassignments count."""
    gt = kitchen_scene(0)[0]
    base = oracle_graph(gt)
    boxes = aabb_arrays([n.box for n in base.nodes])
    moved, _n, k = perturb_graph(base, PerturbKind.MOVE, 0.5)
    assert k == round(0.5 * len(base.nodes))
    for n in moved.nodes:
        if n.box != base.node(n.node_id).box:
            lo, hi = aabb_arrays([n.box])
            assert not np.any(iou_matrix(lo, hi, *boxes) > 0)
    syn, _n, _k = perturb_graph(base, PerturbKind.RELABEL_SYNONYM, 1.0)
    for n in syn.nodes:
        old = base.node(n.node_id).label
        if n.label != old:
            parts = {canonical_label(p.strip()) for p in old.split("/")}
            assert canonical_label(n.label) in parts, (old, n.label)
    unrel, _n, _k = perturb_graph(base, PerturbKind.RELABEL_UNRELATED, 1.0)
    assert all(n.label in UNRELATED_LABELS for n in unrel.nodes)
    dropped, n_all, k = perturb_graph(base, PerturbKind.DROP, 0.25)
    assert len(dropped.nodes) == n_all - k and k == round(0.25 * n_all)
    assert all(e.src in dropped and e.dst in dropped for e in dropped.edges)
    re, n_edges, k = perturb_graph(base, PerturbKind.REASSIGN_EDGES, 1.0)
    real = [e for e in base.edges if e.src != e.dst]
    assert n_edges == k == len(real)
    new = [e for e in re.edges if e.src != e.dst]
    assert all(a.src == b.src and a.dst != b.dst for a, b in zip(real, new, strict=True))
    assert all(re.node(b.dst).role is base.node(a.dst).role for a, b in zip(real, new, strict=True))


def test_synonym_for_composite_labels() -> None:
    """A composite GT label is relabelled through one of its parts; a label without synonyms gets None."""
    rng = np.random.default_rng(0)
    s = synonym_for("foucet / handle", rng)
    assert s is not None and canonical_label(s) in {"faucet", "handle"}
    assert synonym_for("countertop", rng) is None


def test_config_validation() -> None:
    """Levels must be increasing fractions; unknown keys are named."""
    from fslam.bench.suites import BenchError

    with pytest.raises(BenchError, match="increasing"):
        PerturbConfig(levels=(0.5, 0.1))
    with pytest.raises(BenchError, match="fractions"):
        PerturbConfig(levels=(0.0, 50.0))
    with pytest.raises(BenchError, match="nope"):
        PerturbConfig.from_dict({"nope": 1})
    assert PerturbConfig.from_dict(PerturbConfig().to_dict()) == PerturbConfig()


def test_study_json_round_trip(tmp_path: Path, tiny_gt: GroundTruthScene) -> None:
    """Study results serialise (what the harness caches)."""
    study = perturbation_study(
        tiny_gt, PerturbConfig(levels=(0.0, 0.5), kinds=(PerturbKind.DROP,)), evaluator=_evaluator()
    )
    assert [r.n_perturbed for r in study] == [0, round(0.5 * len(tiny_gt.graph.nodes))]
    for r in study:
        for s in r.results:
            assert s.label_encoder and s.to_json()
