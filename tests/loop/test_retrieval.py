"""Online bag-of-words retrieval: vocabulary training, TF-IDF scoring, exclusions, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from fslam.loop import BowConfig, BowIndex, LoopError, train_vocabulary
from fslam.loop.retrieval import train_vocabulary_steps


def _noisy(desc: np.ndarray, rng: np.random.Generator, flip: float) -> np.ndarray:
    return desc ^ np.packbits(rng.random((len(desc), 256)) < flip, axis=1)


def _universe(seed: int = 123) -> np.ndarray:
    """World appearances clustered like ORB descriptors: 100 families of 60 related patterns."""
    rng = np.random.default_rng(seed)
    families = rng.integers(0, 256, (100, 32), dtype=np.uint8)
    return np.concatenate([_noisy(np.repeat(f[None], 60, axis=0), rng, 0.12) for f in families])


_UNIVERSE = _universe()


def _places(n_places: int, n_desc: int, seed: int) -> list[np.ndarray]:
    """Places as sets of world 'appearances' (prototype descriptors), each observed with bit noise."""
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(_UNIVERSE))
    return [_noisy(_UNIVERSE[order[i * n_desc : (i + 1) * n_desc]], rng, 0.02) for i in range(n_places)]


def _revisit(desc: np.ndarray, seed: int, flip: float = 0.02, replace: float = 0.3) -> np.ndarray:
    """The same place seen again: new bit noise on every descriptor, a share replaced by others."""
    rng = np.random.default_rng(seed)
    out = _noisy(desc, rng, flip)
    new = rng.random(len(desc)) < replace
    out[new] = _noisy(_UNIVERSE[rng.integers(0, len(_UNIVERSE), int(new.sum()))], rng, 0.02)
    return out


def test_k_majority_recovers_cluster_centres() -> None:
    """Two noisy clusters of descriptors give their exact bitwise-majority centres as the two words."""
    rng = np.random.default_rng(0)
    base = rng.integers(0, 256, (2, 32), dtype=np.uint8)
    members = [b ^ np.packbits(rng.random((60, 256)) < 0.08, axis=1) for b in base]
    centers, valid = train_vocabulary(
        np.concatenate(members), branching=2, depth=1, iterations=10, rng=np.random.default_rng(1)
    )
    assert valid[0].all()
    found = {bytes(c) for c in centers[0]}
    assert found == {bytes(b) for b in base}


def test_revisited_place_is_the_top_candidate() -> None:
    """After 30 distinct places, a noisy revisit of place 4 retrieves keyframe 4 first, by a margin."""
    places = _places(30, 400, seed=2)
    index = BowIndex(BowConfig(temporal_gap=5))
    for k, desc in enumerate(places):
        assert index.query_and_add(k, desc) == () or all(
            c.kf_id < k - 5 for c in index.query(desc, query_kf_id=k)
        )
    cands = index.query(_revisit(places[4], seed=3), query_kf_id=30)
    assert cands[0].kf_id == 4 and cands[0].rank == 0
    assert cands[0].score > 2.0 * (cands[1].score if len(cands) > 1 else 0.0)
    assert all(0.0 < c.score <= 1.0 for c in cands)
    assert [c.score for c in cands] == sorted((c.score for c in cands), reverse=True)
    assert index.n_trainings >= 1  # trained from 8 keyframes on (growth: the retraining tests below)


def test_query_excludes_itself_neighbours_and_weak_scores() -> None:
    """The query keyframe, its temporal neighbours and candidates under min_score are never returned."""
    places = _places(24, 300, seed=4)
    for k in (9, 11, 12):
        places[k] = _revisit(places[10], seed=k)
    index = BowIndex(BowConfig(temporal_gap=3, min_score=0.0, top_k=50))
    for k, desc in enumerate(places):
        index.add(k, desc)
    ids = [c.kf_id for c in index.query(places[10], query_kf_id=10)]
    assert 10 not in ids and not any(abs(i - 10) <= 3 for i in ids)
    ids = [c.kf_id for c in index.query(places[10], query_kf_id=10, temporal_gap=0, exclude_kf_ids=[11])]
    assert 10 not in ids and 11 not in ids and ids[:2] in ([9, 12], [12, 9])
    strict = BowIndex(BowConfig(temporal_gap=3, min_score=0.5))
    for k, desc in enumerate(places):
        strict.add(k, desc)
    assert strict.query(_places(1, 300, seed=99)[0], query_kf_id=100) == ()
    assert strict.score(places[5], places[5]) == pytest.approx(1.0)


def test_retrieval_is_deterministic() -> None:
    """Two indexes fed the same keyframes return identical candidates and scores."""
    places = _places(20, 300, seed=5)
    runs = []
    for _ in range(2):
        index = BowIndex()
        out = []
        for k, desc in enumerate(places):
            out.append(index.query_and_add(k, desc))
        out.append(index.query(_revisit(places[2], seed=6), query_kf_id=40))
        runs.append([[(c.kf_id, c.score, c.rank) for c in q] for q in out])
    assert runs[0] == runs[1]


def test_before_training_and_bad_input() -> None:
    """Queries before the vocabulary exists return nothing; bad descriptors and duplicates raise LoopError."""
    index = BowIndex(BowConfig(train_after_keyframes=4))
    index.add(0, _places(1, 50, seed=7)[0])
    assert index.vocabulary is None and index.query(_places(1, 50, seed=7)[0]) == ()
    with pytest.raises(LoopError, match="keyframe 0 added twice"):
        index.add(0, _places(1, 50, seed=8)[0])
    with pytest.raises(LoopError, match="keyframe 3 descriptors must be N×32 uint8"):
        index.add(3, np.zeros((10, 32), dtype=np.float32))
    assert index.reloc_candidates(np.zeros((0, 32), dtype=np.uint8), 3) == []


def test_stepped_training_gives_the_same_tree_in_bounded_units() -> None:
    """train_vocabulary_steps returns train_vocabulary's tree in many units, each bounded by a chunk of
    2,048 descriptors (8 bit-sum passes each in a majority vote) or one seeding pass over the node."""
    desc = np.concatenate(_places(12, 400, seed=11))  # 4,800 descriptors: several assignment chunks
    kw = {"branching": 6, "depth": 3, "iterations": 5, "min_node_size": 10}
    once = train_vocabulary(desc, rng=np.random.default_rng(3), **kw)
    steps = train_vocabulary_steps(desc, rng=np.random.default_rng(3), **kw)
    costs = []
    while True:
        try:
            costs.append(next(steps))
        except StopIteration as done:
            stepped = done.value
            break
    assert len(costs) > 100 and max(costs) <= max(2048 * 8, len(desc))
    for a, b in zip(once[0] + once[1], stepped[0] + stepped[1], strict=True):
        np.testing.assert_array_equal(a, b)


def test_retraining_is_spread_over_keyframes_while_the_old_vocabulary_answers() -> None:
    """A training runs over several adds; until it ends the previous vocabulary (none, for the first)
    answers queries, and the tree it puts in use is the one a blocking training on the same keyframes
    builds."""
    places = _places(60, 150, seed=12)
    blocking = BowIndex(BowConfig(retrain_budget_per_keyframe=0))
    for k in range(8):
        blocking.add(k, places[k])
    first = blocking.vocabulary  # trained at once on keyframes 0..7
    assert first is not None
    spread = BowIndex(BowConfig(retrain_budget_per_keyframe=200_000))
    k, pending = 0, 0
    while spread.n_trainings == 0:
        assert k < len(places), "the first training never ended"
        spread.add(k, places[k])
        if spread.training_pending:
            pending += 1
            assert spread.vocabulary is None and spread.query(places[k]) == ()
        k += 1
    assert pending >= 2
    vocab = spread.vocabulary
    assert vocab is not None
    for a, b in zip(first.centers + first.valid, vocab.centers + vocab.valid, strict=True):
        np.testing.assert_array_equal(a, b)
    while not spread.training_pending:  # the next retraining starts (at 16 keyframes)
        spread.add(k, places[k])
        k += 1
    spread.add(k, places[k])
    assert spread.training_pending and spread.vocabulary is vocab
    assert spread.query(places[3], query_kf_id=k + 1)[0].kf_id == 3


def test_spread_retraining_is_deterministic_and_budget_zero_trains_at_once() -> None:
    """Same keyframes, same budget → same candidates; with budget 0 every training ends where it starts."""
    places = _places(40, 150, seed=13)
    runs = []
    for _ in range(2):
        index = BowIndex(BowConfig(retrain_budget_per_keyframe=150_000))
        runs.append([[(c.kf_id, c.score) for c in index.query_and_add(k, d)] for k, d in enumerate(places)])
    assert runs[0] == runs[1]
    blocking = BowIndex(BowConfig(retrain_budget_per_keyframe=0))
    for k, desc in enumerate(places):
        blocking.add(k, desc)
        assert not blocking.training_pending
    assert blocking.n_trainings == 3  # at 8, 16 and 32 keyframes
