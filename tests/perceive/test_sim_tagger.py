"""The simulated RAM++-like tagger: drop, synonym and context rates, order, determinism, config errors."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from fslam.errors import ConfigError
from fslam.msgs.base import Role
from fslam.msgs.perceive import Tags
from fslam.perceive.sim_errors import SimPerceptionError
from fslam.perceive.sim_tagger import SYNONYMS, SimTagger, SimTaggerConfig, canonical_tag, label_names
from fslam.sources.synthetic import SyntheticSequence, preset
from fslam.sources.synthetic.scene import Node

LABELS = ("cabinet", "drawer", "handle", "knob", "refrigerator", "sink", "kettle", "lamp", "window", "oven")


def grid_world(
    side_px: int, n: int = 40, shape: tuple[int, int] = (120, 160)
) -> tuple[np.ndarray, list[Node]]:
    """``n`` square nodes of ``side_px`` pixels on a grid, labels cycling through :data:`LABELS`."""
    h, w = shape
    inst = np.zeros(shape, np.int32)
    nodes = []
    per_row = w // (side_px + 1)
    for i in range(n):
        r, c = divmod(i, per_row)
        y, x = r * (side_px + 1), c * (side_px + 1)
        assert y + side_px <= h, "grid does not fit"
        inst[y : y + side_px, x : x + side_px] = i + 1
        nodes.append(Node(i + 1, LABELS[i % len(LABELS)], Role.O, (), (0.0, 0.0, 0.0), (1.0, 1.0, 1.0)))
    return inst, nodes


def binomial_ok(k: int, n: int, p: float, sigmas: float = 4.0) -> bool:
    """``k`` successes in ``n`` trials are within ``sigmas`` standard deviations of ``n·p``."""
    return abs(k - n * p) <= sigmas * math.sqrt(n * p * (1 - p)) + 1


def test_base_drop_rate_matches_the_config() -> None:
    """With the size term off, the fraction of visible nodes not tagged is drop_base (binomial tolerance)."""
    cfg = SimTaggerConfig(drop_base=0.3, drop_scale=0.0, context_prob=0.0)
    tagger = SimTagger(cfg)
    inst, nodes = grid_world(8, n=100)
    dropped = total = 0
    for seed in range(30):
        out = tagger.tag_with_truth(inst, nodes, np.random.default_rng(seed), "kitchen")
        total += len(out.views)
        dropped += sum(v.dropped for v in out.views)
        assert all(v.p_drop == pytest.approx(0.3) for v in out.views)
    assert total == 3000
    assert binomial_ok(dropped, total, 0.3)


def test_small_nodes_are_dropped_more_often_and_match_the_logistic_model() -> None:
    """Tiny nodes are dropped far more than large ones; the outcomes match the modelled probabilities."""
    tagger = SimTagger(SimTaggerConfig(context_prob=0.0))
    rates = {}
    for side in (2, 12):
        inst, nodes = grid_world(side, n=40)
        k = n = 0
        p_sum = var = 0.0
        for seed in range(40):
            out = tagger.tag_with_truth(inst, nodes, np.random.default_rng(seed))
            n += len(out.views)
            k += sum(v.dropped for v in out.views)
            p_sum += sum(v.p_drop for v in out.views)
            var += sum(v.p_drop * (1 - v.p_drop) for v in out.views)
        assert abs(k - p_sum) <= 4 * math.sqrt(var) + 1
        rates[side] = k / n
    assert rates[2] > 0.8 and rates[12] < 0.1


def test_synonym_rate_matches_the_config() -> None:
    """The share of object tags that are synonyms is synonym_prob; synonyms come from the table."""
    tagger = SimTagger(SimTaggerConfig(drop_base=0.0, drop_scale=0.0, synonym_prob=0.4, context_prob=0.0))
    inst, nodes = grid_world(8, n=10)
    n = k = 0
    for seed in range(300):
        out = tagger.tag_with_truth(inst, nodes, np.random.default_rng(seed))
        for tag, src, syn in zip(out.tags, out.sources, out.synonym, strict=True):
            n += 1
            k += syn
            if syn:
                assert tag in SYNONYMS[canonical_tag(src)]
            else:
                assert tag == canonical_tag(src)
    assert n == 3000
    assert binomial_ok(k, n, 0.4)


def test_context_tags_come_from_the_scene_type_at_their_rate() -> None:
    """Each kitchen context tag appears with probability context_prob; other scenes use their own list."""
    cfg = SimTaggerConfig(context_prob=0.3)
    tagger = SimTagger(cfg)
    inst, nodes = grid_world(8, n=4)
    counts = dict.fromkeys(cfg.context_kitchen, 0)
    runs = 400
    for seed in range(runs):
        out = tagger.tag_with_truth(inst, nodes, np.random.default_rng(seed), "kitchen")
        for tag, src in zip(out.tags, out.sources, strict=True):
            if not src:
                counts[tag] += 1
    assert all(binomial_ok(c, runs, 0.3) for c in counts.values())
    out = tagger.tag_with_truth(inst, nodes, np.random.default_rng(0), "bathroom")
    assert {t for t, s in zip(out.tags, out.sources, strict=True) if not s} <= set(cfg.context_bathroom)


def test_tags_are_ordered_scored_and_deterministic() -> None:
    """Tags are unique, sorted by score (ties by text), scored ≥ 0.68; same seed same tags, other seed differs."""
    seq = SyntheticSequence(preset("tiny"))
    f = seq.frame(5)
    tagger = SimTagger()
    a = tagger.tag(f.image.instance, seq.scene.nodes, np.random.default_rng(7), "bathroom")
    b = tagger.tag(f.image.instance, seq.scene.nodes, np.random.default_rng(7), "bathroom")
    assert a == b
    tags, scores = a
    assert len(set(tags)) == len(tags) > 3
    assert all(0.68 <= s <= 1.0 for s in scores)
    assert list(zip(scores, tags, strict=True)) == sorted(
        zip(scores, tags, strict=True), key=lambda x: (-x[0], x[1])
    )
    others = {
        tagger.tag(f.image.instance, seq.scene.nodes, np.random.default_rng(s), "bathroom") for s in range(8)
    }
    assert len(others) > 1
    msg = Tags(frame=5, stamp_ns=f.stamp_ns, tags=tags, scores=scores, tagger=tagger.name)
    visible = {seq.scene.node(int(i)).label for i in np.unique(f.image.instance) if i > 0}
    names = set().union(*(label_names(lab) for lab in visible))
    context = set(tagger.cfg.context_bathroom)
    assert set(msg.tags) <= names | context


def test_bad_inputs_and_config() -> None:
    """Probabilities outside [0, 1] and inverted ranges name the key; a foreign node id names the ids."""
    with pytest.raises(ConfigError, match="drop_base"):
        SimTaggerConfig(drop_base=1.5)
    with pytest.raises(ConfigError, match="synonym_prob"):
        SimTaggerConfig(synonym_prob=-0.1)
    with pytest.raises(ConfigError, match="score_noise_std"):
        SimTaggerConfig(score_noise_std=-1.0)
    with pytest.raises(ConfigError, match="score_max"):
        dataclasses.replace(SimTaggerConfig(), score_min=0.9, score_max=0.8)
    inst, nodes = grid_world(8, n=4)
    with pytest.raises(SimPerceptionError, match=r"ids 0\.\.4, but the scene has 3 nodes"):
        SimTagger().tag(inst, nodes[:2] + nodes[3:], np.random.default_rng(0))
