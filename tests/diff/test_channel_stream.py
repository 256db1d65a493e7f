"""The channel diff streams: it equals a whole-list positional comparison and holds O(1) per channel."""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Iterator, Sequence

import numpy as np
import pytest

from fslam.diff import channels
from fslam.log.reader import RawMessage

Print = tuple[int, int, bytes]


class _FakeLog:
    """Just what the channel pairing reads: ``iter_raw`` in (log time, sequence) order."""

    def __init__(self, messages: Sequence[RawMessage]) -> None:
        self.messages = sorted(messages, key=lambda m: (m.log_time, m.sequence, m.topic))

    def iter_raw(self, topics: Iterable[str]) -> Iterator[RawMessage]:
        wanted = set(topics)
        return (m for m in self.messages if m.topic in wanted)


def _reference(a: list[Print], b: list[Print]) -> tuple[int | None, str]:
    """The specification: zip the two whole lists and report the first pair that differs."""
    for x, y in zip(a, b, strict=False):
        if x == y:
            continue
        if x[0] != y[0]:
            return min(x[0], y[0]), f"frame {x[0]} in A vs frame {y[0]} in B"
        return x[0], ("log time" if x[1] != y[1] else "payload")
    if len(a) != len(b):
        longer, n, side = (a, len(a) - len(b), "A") if len(a) > len(b) else (b, len(b) - len(a), "B")
        return longer[min(len(a), len(b))][0], f"{n} more message(s) in {side}"
    return None, ""


def _stream(rng: np.random.Generator, topic: str, n: int) -> list[RawMessage]:
    """One message per frame on most frames, sometimes two at the same stamp."""
    out = []
    for f in range(n):
        if rng.random() < 0.15:
            continue
        for k in range(2 if rng.random() < 0.1 else 1):
            out.append(RawMessage(topic, 1000 * f, f, f"{topic}:{f}:{k}".encode()))
    return out


def _mutate(rng: np.random.Generator, ms: list[RawMessage]) -> list[RawMessage]:
    out = list(ms)
    what = int(rng.integers(6))
    if not out or what == 0:
        return out  # identical
    i = int(rng.integers(len(out)))
    m = out[i]
    if what == 1:
        out[i] = RawMessage(m.topic, m.log_time, m.sequence, m.data + b"!")
    elif what == 2:
        del out[i]
    elif what == 3:
        out = out[:i]  # truncated
    elif what == 4:
        out.insert(i, RawMessage(m.topic, m.log_time, m.sequence, b"extra"))
    else:
        out[i] = RawMessage(m.topic, m.log_time + 1, m.sequence, m.data)
    return out


def _prints(ms: Iterable[RawMessage], topic: str) -> list[Print]:
    return [
        (m.sequence, m.log_time, hashlib.blake2b(m.data, digest_size=16).digest())
        for m in ms
        if m.topic == topic
    ]


@pytest.mark.parametrize("seed", range(40))
def test_streamed_pairing_equals_the_positional_comparison(seed: int) -> None:
    """Random channels with edits, drops, extras, truncations and time shifts: same frame and reason."""
    rng = np.random.default_rng(seed)
    topics = [f"/t{i}" for i in range(4)]
    a_msgs: list[RawMessage] = []
    b_msgs: list[RawMessage] = []
    for t in topics:
        ms = _stream(rng, t, int(rng.integers(1, 60)))
        a_msgs += ms
        b_msgs += _mutate(rng, ms)
    pairs = channels._pair_channels(_FakeLog(a_msgs), _FakeLog(b_msgs), topics, topics)  # type: ignore[arg-type]
    for t in topics:
        pa, pb = _prints(_FakeLog(a_msgs).messages, t), _prints(_FakeLog(b_msgs).messages, t)
        assert pairs[t].result() == _reference(pa, pb), t
        assert pairs[t].count == [len(pa), len(pb)]


def test_pending_messages_stay_bounded_on_long_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    """20,000 frames on which B lacks a channel's second half: never more than 2 messages are held."""
    n = 20_000
    a_msgs = [RawMessage(t, 1000 * f, f, b"x") for f in range(n) for t in ("/a", "/b")]
    b_msgs = [m for m in a_msgs if not (m.topic == "/b" and m.sequence >= n // 2)]
    held = [0]
    feed = channels._Pairing.feed

    def spy(self: channels._Pairing, side: int, p: Print, other: tuple[int, int] | None) -> None:
        feed(self, side, p, other)
        held[0] = max(held[0], len(self.pending))

    monkeypatch.setattr(channels._Pairing, "feed", spy)
    pairs = channels._pair_channels(_FakeLog(a_msgs), _FakeLog(b_msgs), ["/a", "/b"], ["/a", "/b"])  # type: ignore[arg-type]
    assert held[0] <= 2
    assert pairs["/a"].result() == (None, "")
    assert pairs["/b"].result() == (n // 2, f"{n - n // 2} more message(s) in A")
