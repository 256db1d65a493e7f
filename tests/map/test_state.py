"""The competition ledger: buffered bumps count exactly like one-by-one counting."""

from __future__ import annotations

import copy
import pickle
import random

from fslam.map.state import PairLedger


def _naive(ops: list[tuple[str, object]]) -> dict[tuple[str, str], int]:
    """One-by-one counting in a plain dict (insertion order = first bump)."""
    out: dict[tuple[str, str], int] = {}
    for kind, arg in ops:
        if kind == "pairs":
            for key in arg:  # type: ignore[attr-defined]
                out[key] = out.get(key, 0) + 1
        else:
            me, others = arg  # type: ignore[misc]
            for x in others:
                if x != me:
                    key = (x, me) if x < me else (me, x)
                    out[key] = out.get(key, 0) + 1
    return out


def _ops(seed: int) -> list[tuple[str, object]]:
    rng = random.Random(seed)
    ids = [f"O-{i:06d}-{j:02d}" for i in range(40) for j in range(2)]
    ops: list[tuple[str, object]] = []
    for _ in range(200):
        if rng.random() < 0.3:
            a, b = sorted(rng.sample(ids, 2))
            ops.append(("pairs", [(a, b)]))
        else:
            me = rng.choice(ids)
            others = sorted(rng.sample(ids, rng.randint(0, 20)) + ([me] if rng.random() < 0.5 else []))
            ops.append(("node", (me, sorted(set(others)))))
    return ops


def _apply(ledger: PairLedger, ops: list[tuple[str, object]]) -> None:
    for kind, arg in ops:
        if kind == "pairs":
            ledger.bump(arg)  # type: ignore[arg-type]
        else:
            ledger.bump_node(*arg)  # type: ignore[misc]


def test_buffered_bumps_count_like_one_by_one() -> None:
    for seed in range(5):
        ops = _ops(seed)
        ledger = PairLedger()
        _apply(ledger, ops)
        want = _naive(ops)
        assert list(ledger.items()) == list(want.items())  # counts and insertion order
        for node in {n for key in want for n in key}:
            assert ledger.keys_of(node) == sorted(k for k in want if node in k)


def test_reads_and_writes_between_bumps_see_every_bump() -> None:
    ledger = PairLedger({("a", "b"): 2})
    ledger.bump_node("b", ["a", "b", "c"])
    assert ("b", "c") in ledger and ledger.get(("a", "b")) == 3
    ledger.bump([("a", "c")])
    assert ledger[("a", "c")] == 1 and len(ledger) == 3
    ledger.bump([("a", "c")])
    ledger[("a", "c")] = ledger.get(("a", "c"), 0) + 10  # read-modify-write, as a merge does
    assert ledger == {("a", "b"): 3, ("b", "c"): 1, ("a", "c"): 12}
    ledger.bump([("x", "y")])
    assert ledger.pop(("x", "y")) == 1 and ledger.keys_of("x") == []
    ledger.bump([("x", "y")])
    assert sorted(ledger) == [("a", "b"), ("a", "c"), ("b", "c"), ("x", "y")]
    ledger.bump([("x", "y")])
    assert dict(ledger)[("x", "y")] == 2


def test_copies_taken_with_pending_bumps_count_them_once() -> None:
    ledger = PairLedger()
    ledger.bump_node("b", ["a", "c"])
    ledger.bump([("a", "b")])
    deep = copy.deepcopy(ledger)
    ledger2 = PairLedger()
    ledger2.bump_node("b", ["a", "c"])
    ledger2.bump([("a", "b")])
    loaded = pickle.loads(pickle.dumps(ledger2))
    want = {("a", "b"): 2, ("b", "c"): 1}
    for x in (ledger, deep, loaded):
        assert x == want and x.keys_of("b") == [("a", "b"), ("b", "c")]
        x.bump([("a", "b")])
        assert x[("a", "b")] == 3
