"""Record the reasoning through a Cassette over HTTP, replay it without a server; the key is never recorded."""

from __future__ import annotations

import dataclasses

import pytest

from fslam.external import request_key
from fslam.msgs import CassetteEntry, LlmCallKind, LlmExchange, messages_equal
from fslam.perceive import (
    SCENE_TEMPLATE,
    Fault,
    LlmClient,
    LlmConfig,
    LlmPrompts,
    LlmReasoner,
    ReasoningStep,
    SimulatedLlmServer,
    exchanges_by_kind,
)
from fslam.pipeline import Cassette, CassetteMissError, CassetteMode
from tests.perceive.helpers import (
    BATHROOM,
    KEY,
    KITCHEN,
    KITCHEN_2,
    KITCHEN_3,
    MIXED,
    Sleeps,
    cassette_caller,
    http_config,
)

FRAMES = (MIXED, KITCHEN, KITCHEN_2, KITCHEN_3, BATHROOM, KITCHEN_3, ("kettle", "toilet paper"))


def record_run(
    server: SimulatedLlmServer, monkeypatch: pytest.MonkeyPatch
) -> tuple[list[ReasoningStep], list[CassetteEntry]]:
    """Record the frames through a RECORD cassette, the key coming from the real environment."""
    monkeypatch.setenv("DEEPSEEK_API_KEY", KEY)
    cfg = http_config(server)
    client = LlmClient(cfg, sleep=Sleeps())
    reasoner = LlmReasoner(cfg)
    cassette = Cassette(CassetteMode.RECORD)
    steps, entries = [], []
    for i, tags in enumerate(FRAMES):
        if i == 4:  # one call fails for good, with a server that echoes the Authorization header back
            server.push_faults(*[Fault(status=500, echo_auth=True)] * cfg.max_attempts)
        if i == 1:  # one call needs a retry
            server.push_faults(Fault(status=429, retry_after="1"))
        steps.append(
            reasoner.step(tags, cassette_caller(cassette, client, frame=i), frame=i, stamp_ns=1000 * i)
        )
        entries.extend(cassette.take("perceive"))
    return steps, entries


def replay_run(entries: list[CassetteEntry], prompts: LlmPrompts | None = None) -> list[ReasoningStep]:
    """Replay the frames from the entries with no server and no client."""
    reasoner = LlmReasoner(LlmConfig(timeout_s=5.0), prompts)  # the recording's settings, no endpoint
    cassette = Cassette(CassetteMode.REPLAY, entries)
    return [
        reasoner.step(tags, cassette_caller(cassette, None, frame=i), frame=i, stamp_ns=1000 * i)
        for i, tags in enumerate(FRAMES)
    ]


def all_exchanges(steps: list[ReasoningStep]) -> list[LlmExchange]:
    """Every exchange of a run, in order."""
    return [e for s in steps for e in s.exchanges]


def test_the_api_key_is_used_but_never_recorded(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every HTTP request carried the bearer key; no entry and no exchange contains it."""
    with SimulatedLlmServer() as server:
        steps, entries = record_run(server, monkeypatch)
        received = list(server.requests)
    assert received and all(r.headers.get("authorization") == f"Bearer {KEY}" for r in received)
    failed = [e for e in entries if e.error]
    assert failed and "<redacted>" in failed[0].error  # the echoed header was scrubbed
    for e in entries:
        assert KEY not in e.request_json and KEY.encode() not in e.response and KEY not in e.error
        assert request_key(e.service, e.request_json) == e.key
    exchanges = all_exchanges(steps)
    assert len(exchanges) == len(entries)
    for x, e in zip(exchanges, entries, strict=True):
        for f in dataclasses.fields(x):
            assert KEY not in str(getattr(x, f.name))
        assert (x.cassette_key, x.occurrence, x.request_json) == (e.key, e.occurrence, e.request_json)


def test_replay_reproduces_frame_results_and_exchanges(monkeypatch: pytest.MonkeyPatch) -> None:
    """A REPLAY cassette and no server give identical steps, exchanges included (failures too)."""
    with SimulatedLlmServer() as server:
        recorded, entries = record_run(server, monkeypatch)
    replayed = replay_run(entries)
    assert replayed == recorded  # frame results, scene states, votes, atlases, incremental replies
    a, b = all_exchanges(recorded), all_exchanges(replayed)
    assert len(a) == len(b) and all(messages_equal(x, y) for x, y in zip(a, b, strict=True))
    statuses = [x.status for x in a]
    assert "http_500" in statuses and statuses.count("ok") == len(statuses) - 1
    assert any(x.attempts == 2 for x in a)  # the 429 retry is part of the record
    assert recorded[-1].frame_result.scene_type == "kitchen" and recorded[-1].scene.locked
    counts = exchanges_by_kind(recorded)
    assert counts[LlmCallKind.ATLAS] == 1 and counts[LlmCallKind.SCENE_CLASSIFY] == 3


def test_a_changed_template_changes_the_key(monkeypatch: pytest.MonkeyPatch) -> None:
    """Editing the scene prompt changes its digest and key: the replay misses on the first frame."""
    with SimulatedLlmServer() as server:
        _, entries = record_run(server, monkeypatch)
    edited = dataclasses.replace(SCENE_TEMPLATE, text=SCENE_TEMPLATE.text.replace("Decide", "Determine"))
    assert edited.digest != SCENE_TEMPLATE.digest
    with pytest.raises(CassetteMissError, match=r"stage 'perceive', frame 0: cassette miss for llm key"):
        replay_run(entries, LlmPrompts(scene=edited))


def test_stage_context_route_registers_the_key(monkeypatch: pytest.MonkeyPatch) -> None:
    """context_caller goes through StageContext.call and registers the key with ctx.add_secret."""
    import numpy as np

    from fslam.perceive import context_caller
    from fslam.pipeline import StageContext

    monkeypatch.setenv("DEEPSEEK_API_KEY", KEY)
    cassette = Cassette(CassetteMode.RECORD)
    with SimulatedLlmServer() as server:
        cfg = http_config(server)
        client = LlmClient(cfg, sleep=Sleeps())
        reasoner = LlmReasoner(cfg)
        ctx = StageContext(
            frame=3,
            stamp_ns=3000,
            inputs={},
            feedback={},
            rng=np.random.default_rng(0),
            stage="perceive",
            _cassette=cassette,
        )
        # a tag equal to the key would reach the request: the registered secret scrubs it anyway
        step = reasoner.step(("stove", KEY), context_caller(ctx, client), frame=3, stamp_ns=3000)
    entries = cassette.take("perceive")
    assert len(entries) == len(step.exchanges) == 2
    assert all(KEY not in e.request_json for e in entries) and "<redacted>" in entries[0].request_json
    for x, e in zip(step.exchanges, entries, strict=True):  # exchanges are scrubbed the same way
        assert (x.request_json, x.cassette_key) == (e.request_json, e.key) and KEY not in x.response_text


def test_fill_mode_calls_only_on_a_miss(monkeypatch: pytest.MonkeyPatch) -> None:
    """FILL serves what the log holds and calls the server only for new requests."""
    with SimulatedLlmServer() as server:
        _, entries = record_run(server, monkeypatch)
        before = len(server.requests)
        cfg = http_config(server)
        client = LlmClient(cfg, sleep=Sleeps())
        cassette = Cassette(CassetteMode.FILL, entries)
        reasoner = LlmReasoner(cfg)
        for i, tags in enumerate((*FRAMES[:4], ("kettle", "microwave oven"))):
            reasoner.step(tags, cassette_caller(cassette, client, frame=i), frame=i)
        assert len(server.requests) == before + 1  # only the new incremental request went out
