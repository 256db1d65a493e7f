"""The external-call interface (fslam.external) shared by the algorithm packages and the runner's cassette."""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from typing import Any

import pytest

import fslam.external as ext
from fslam.errors import FslamError
from fslam.external import CallServer, CassetteResponse, ExternalCallError, LiveCall
from fslam.perceive import LlmAuthError, LlmCallError, PerceiveError, context_caller, parse_call_error
from fslam.pipeline import Cassette, CassetteMode, PipelineError, StageContext
from fslam.pipeline import cassette as pipeline_cassette
from fslam.pipeline import errors as pipeline_errors
from tests.perceive.helpers import cassette_ctx


def test_the_runner_re_exports_the_same_objects() -> None:
    """fslam.pipeline serves the interface's own classes and functions, not copies."""
    for name in ("CassetteResponse", "canonical_json", "request_key", "REDACTED"):
        assert getattr(pipeline_cassette, name) is getattr(ext, name), name
    assert pipeline_errors.ExternalCallError is ExternalCallError
    assert issubclass(ExternalCallError, FslamError) and not issubclass(ExternalCallError, PipelineError)


def test_stage_context_is_a_call_server() -> None:
    """StageContext has CallServer's methods with the same parameters (what the perceive code relies on)."""
    for name in ("call", "add_secret"):
        proto = inspect.signature(getattr(CallServer, name))
        impl = inspect.signature(getattr(StageContext, name))
        assert list(impl.parameters) == list(proto.parameters), name


class FakeServer:
    """A CallServer that is not the runner's: records calls, answers from a table or live."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, dict[str, Any]]] = []
        self.secrets: list[str] = []

    def call(self, service: str, request: Mapping[str, Any], live: LiveCall | None) -> CassetteResponse:
        self.calls.append((service, dict(request)))
        assert live is not None
        data, media = live()
        return CassetteResponse(data, media)

    def add_secret(self, value: str) -> None:
        self.secrets.append(value)


def test_context_caller_works_over_any_call_server() -> None:
    """The LLM route needs only the protocol: service 'llm', the request as given, the key registered."""

    class Client:
        def secret(self) -> str:
            return "sk-abc"

        def live(self, request: Mapping[str, Any]) -> tuple[bytes, str]:
            return b'{"ok": true}', "application/json"

    server = FakeServer()
    caller = context_caller(server, Client())  # type: ignore[arg-type]
    out = caller(None, {"prompt": "p"})  # type: ignore[arg-type]
    assert server.calls == [("llm", {"prompt": "p"})]
    assert server.secrets == ["sk-abc"] and caller.secrets == ("sk-abc",)
    assert (out.ok, out.text()) == (True, '{"ok": true}')


def test_a_failed_llm_call_is_recorded_and_replayed() -> None:
    """LlmCallError stays an ExternalCallError: the cassette records it and a replay yields the same failure."""

    def fail() -> tuple[bytes, str]:
        raise LlmCallError("http_503", 3, "service unavailable")

    rec = Cassette(CassetteMode.RECORD)
    got = cassette_ctx(rec, 4).call("llm", {"q": 1}, fail)
    assert not got.ok and parse_call_error(got.error) == ("http_503", 3)
    entries = rec.take("perceive")
    replayed = cassette_ctx(Cassette(CassetteMode.REPLAY, entries), 4).call("llm", {"q": 1}, None)
    assert replayed == got
    assert issubclass(LlmAuthError, ExternalCallError)


def test_a_perceive_error_is_not_recorded() -> None:
    """A PerceiveError (a bug or bad input, not a failed call) propagates instead of being stored."""

    def broken() -> tuple[bytes, str]:
        raise PerceiveError("bad input")

    rec = Cassette(CassetteMode.RECORD)
    with pytest.raises(PerceiveError, match="bad input"):
        cassette_ctx(rec).call("llm", {"q": 2}, broken)
    assert rec.take("perceive") == ()
