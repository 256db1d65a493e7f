"""Cassette semantics: keys, occurrences, modes, recorded failures, secrets."""

from __future__ import annotations

import pytest

from fslam.pipeline import Cassette, CassetteMissError, CassetteMode, ExternalCallError, PipelineError
from fslam.pipeline.cassette import canonical_json, request_key


class Live:
    """A counting live backend."""

    def __init__(self) -> None:
        self.calls = 0

    def __call__(self) -> tuple[bytes, str]:
        self.calls += 1
        return f"answer-{self.calls}".encode(), "text/plain"


def test_key_is_canonical_json_of_the_request() -> None:
    """Key order and whitespace do not matter; content does."""
    assert canonical_json({"b": 1, "a": [1, 2]}) == '{"a":[1,2],"b":1}'
    assert request_key("llm", canonical_json({"a": 1, "b": 2})) == request_key(
        "llm", canonical_json({"b": 2, "a": 1})
    )
    assert request_key("llm", "{}") != request_key("tagger", "{}")


def test_record_then_replay_in_recorded_order() -> None:
    """Identical requests replay in the order they were recorded, then miss with the count named."""
    live = Live()
    rec = Cassette(CassetteMode.RECORD)
    r1 = rec.call(stage="s", frame=0, service="llm", request={"p": "x"}, live=live)
    r2 = rec.call(stage="s", frame=1, service="llm", request={"p": "x"}, live=live)
    assert (r1.text(), r2.text()) == ("answer-1", "answer-2")
    entries = rec.take("s")
    assert [e.occurrence for e in entries] == [0, 1]
    rep = Cassette(CassetteMode.REPLAY, entries)
    assert rep.call(stage="s", frame=0, service="llm", request={"p": "x"}, live=None).text() == "answer-1"
    assert rep.call(stage="s", frame=1, service="llm", request={"p": "x"}, live=None).text() == "answer-2"
    with pytest.raises(
        CassetteMissError, match=r"stage 's', frame 2.*holds this request 2 time\(s\) and this is call 3"
    ):
        rep.call(stage="s", frame=2, service="llm", request={"p": "x"}, live=None)


def test_fill_calls_live_only_on_a_miss_and_record_always_calls() -> None:
    """fill serves recorded entries without calling; record ignores them."""
    live = Live()
    seed = Cassette(CassetteMode.RECORD)
    seed.call(stage="s", frame=0, service="llm", request={"p": 1}, live=live)
    entries = seed.take("s")
    fill = Cassette(CassetteMode.FILL, entries)
    fill.call(stage="s", frame=0, service="llm", request={"p": 1}, live=live)
    assert live.calls == 1
    fill.call(stage="s", frame=0, service="llm", request={"p": 2}, live=live)
    assert live.calls == 2
    again = Cassette(CassetteMode.RECORD, entries)
    again.call(stage="s", frame=0, service="llm", request={"p": 1}, live=live)
    assert live.calls == 3


def test_failures_are_recorded_and_replayed() -> None:
    """A live failure is stored with its message and served as the same failure on replay."""

    def broken() -> tuple[bytes, str]:
        raise ExternalCallError("HTTP 500 after 3 attempts")

    rec = Cassette(CassetteMode.RECORD)
    r = rec.call(stage="s", frame=0, service="llm", request={"p": 1}, live=broken)
    assert not r.ok and "HTTP 500" in r.error
    rep = Cassette(CassetteMode.REPLAY, rec.take("s"))
    again = rep.call(stage="s", frame=0, service="llm", request={"p": 1}, live=None)
    assert again.error == r.error


def test_secrets_never_reach_the_entries() -> None:
    """A registered secret is scrubbed from requests, responses and errors."""
    key = "sk-live-0123456789abcdef"
    rec = Cassette(CassetteMode.RECORD, secrets=[key])
    rec.call(
        stage="s",
        frame=0,
        service="llm",
        request={"auth": key},
        live=lambda: (f"echo {key}".encode(), "text/plain"),
    )
    (entry,) = rec.take("s")
    assert key not in entry.request_json and key.encode() not in entry.response
    assert "<redacted>" in entry.request_json


def test_no_backend_and_auto_mode_are_errors() -> None:
    """Recording without a live backend, or an unresolved auto mode, is a clear error."""
    with pytest.raises(PipelineError, match="no live backend"):
        Cassette(CassetteMode.RECORD).call(stage="perceive", frame=3, service="llm", request={}, live=None)
    with pytest.raises(PipelineError, match="auto"):
        Cassette(CassetteMode.AUTO)
