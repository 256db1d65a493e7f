"""The streaming cassette of a replay: entries loaded frame by frame, released when used, misses explained."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from fslam.log import open_log
from fslam.msgs import CassetteEntry
from fslam.pipeline import Cassette, CassetteMissError, CassetteMode, replay
from fslam.pipeline import runner as runner_mod
from fslam.pipeline.cassette import canonical_json, request_key


def _entry(prompt: str, occurrence: int, answer: str) -> CassetteEntry:
    request_json = canonical_json({"p": prompt})
    return CassetteEntry(
        service="llm",
        key=request_key("llm", request_json),
        occurrence=occurrence,
        request_json=request_json,
        response=answer.encode(),
        media_type="text/plain",
        error="",
    )


# What the "log" holds, by frame: prompt "a" at frames 0 and 30, prompt "b" at frame 2.
LOG = {0: [_entry("a", 0, "a0")], 2: [_entry("b", 0, "b0")], 30: [_entry("a", 1, "a1")]}


def _census(key: str) -> dict[int, int]:
    return {e.occurrence: f for f, es in LOG.items() for e in es if e.key == key}


def _ask(c: Cassette, frame: int, prompt: str) -> str:
    return c.call(stage="s", frame=frame, service="llm", request={"p": prompt}, live=None).text()


def test_entries_are_served_in_order_and_released_when_used() -> None:
    c = Cassette(CassetteMode.REPLAY, census=_census)
    c.load(0, LOG[0])
    c.load(2, LOG[2])
    assert c.held() == 2
    assert _ask(c, 0, "a") == "a0"
    assert c.held() == 1
    c.load(30, LOG[30])
    assert _ask(c, 30, "a") == "a1"
    assert _ask(c, 30, "b") == "b0"  # recorded at an earlier frame, still loaded
    assert c.held() == 0


def test_unused_entries_are_forgotten_and_a_miss_says_why() -> None:
    c = Cassette(CassetteMode.REPLAY, census=_census)
    c.load(0, LOG[0])
    c.load(2, LOG[2])
    c.forget_before(3)
    assert c.held() == 0
    with pytest.raises(
        CassetteMissError, match=r"frame 40: .*holds call 1 of this request at frame 0, outside"
    ):
        _ask(c, 40, "a")
    with pytest.raises(CassetteMissError, match=r"frame 41: .*holds call 2 of this request at frame 30"):
        _ask(c, 41, "a")  # the failed call above still counted as call 1; frame 30 was never loaded
    with pytest.raises(CassetteMissError, match=r"holds this request 2 time\(s\) and this is call 3"):
        _ask(c, 42, "a")
    with pytest.raises(CassetteMissError, match=r"stage 's', frame 43: .*the log has no such request"):
        _ask(c, 43, "never")


def test_fill_calls_live_only_where_the_window_has_no_entry() -> None:
    c = Cassette(CassetteMode.FILL, census=_census)
    c.load(0, LOG[0])
    calls: list[str] = []

    def live() -> tuple[bytes, str]:
        calls.append("x")
        return b"live", "text/plain"

    assert c.call(stage="s", frame=0, service="llm", request={"p": "a"}, live=live).text() == "a0"
    assert c.call(stage="s", frame=1, service="llm", request={"p": "b"}, live=live).text() == "live"
    assert calls == ["x"]
    assert [e.response for e in c.take("s")] == [b"a0", b"live"]


def test_a_replay_holds_a_bounded_window_of_entries(
    tmp_path: Path, toy_log: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Replaying the 40-frame toy log from beta (one call a frame) never holds more than the look-ahead."""
    most: list[int] = [0]

    class Watched(Cassette):
        def load(self, frame: int, entries: Any, referents: Any = None, **kw: Any) -> None:
            super().load(frame, entries, referents, **kw)
            most[0] = max(most[0], self.held())

    monkeypatch.setattr(runner_mod, "Cassette", Watched)
    monkeypatch.setattr(runner_mod, "CASSETTE_AHEAD_FRAMES", 3)
    out = tmp_path / "beta.mcap"
    replay(toy_log, out=out, from_stage="beta")
    recorded = open_log(toy_log).read_topic("/beta/cassette")
    assert len(recorded) == 41 and all(len(r.entries) == 1 for r in recorded)  # 40 frames + finish
    assert 1 <= most[0] <= 3 + 1  # the frame being stepped and three ahead
    replayed = open_log(out).read_topic("/beta/cassette")

    def served(recs: list[Any]) -> list[tuple[int, str, int, bytes]]:
        return [(r.frame, e.key, e.occurrence, bytes(e.response)) for r in recs for e in r.entries]

    assert served(replayed) == served(recorded)
