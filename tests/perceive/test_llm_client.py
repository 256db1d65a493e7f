"""The real client against the real simulated server on 127.0.0.1: success, retries, failures, parsing."""

from __future__ import annotations

import email.utils
import json
import math

import pytest

from fslam.errors import ConfigError
from fslam.external import canonical_json, request_key
from fslam.perceive import (
    Fault,
    LlmAuthError,
    LlmCallError,
    LlmClient,
    LlmConfig,
    SimulatedLlmServer,
    atlas_json,
    decode_envelope,
    parse_retry_after,
)
from fslam.pipeline import Cassette, CassetteMode, ExternalCallError
from tests.perceive.helpers import KEY, Sleeps, a_request, http_config


def client_for(server: SimulatedLlmServer, sleeps: Sleeps, **changes: object) -> LlmClient:
    """A client for the server with the test key in its environment."""
    return LlmClient(http_config(server, **changes), sleep=sleeps, environ={"DEEPSEEK_API_KEY": KEY})


def test_success_sends_an_openai_body_with_the_bearer_key(server: SimulatedLlmServer, sleeps: Sleeps) -> None:
    """One POST to <base>/chat/completions with the chat body and the key in the header only."""
    request = a_request("atlas")
    reply = client_for(server, sleeps).complete(request)
    assert reply.parsed == json.loads(json.dumps(atlas_json("kitchen")))
    assert (reply.attempts, reply.finish_reason, sleeps) == (1, "stop", [])
    (got,) = server.requests
    assert got.path == "/chat/completions"
    assert got.headers["authorization"] == f"Bearer {KEY}"
    assert got.body == request["body"]
    assert [m["role"] for m in got.body["messages"]] == ["system", "user"]
    assert (
        got.body["temperature"] == 0.0
        and got.body["max_tokens"] == 1600
        and got.body["model"] == "deepseek-chat"
    )
    assert KEY not in canonical_json(request)


def test_timeout_then_success(server: SimulatedLlmServer, sleeps: Sleeps) -> None:
    """A reply slower than the timeout is retried after a backoff sleep."""
    server.push_faults(Fault(delay_s=0.6))
    client = client_for(server, sleeps, timeout_s=0.15)
    request = a_request("scene")
    reply = client.complete(request)
    assert reply.attempts == 2 and len(server.requests) == 2
    rkey = request_key("llm", canonical_json(request))
    assert sleeps == [client.retry_delay(rkey, 1, None)]
    assert 1.0 <= sleeps[0] <= 1.25


def test_429_honours_retry_after(server: SimulatedLlmServer, sleeps: Sleeps) -> None:
    """HTTP 429 with Retry-After: the client sleeps exactly that long, then succeeds."""
    server.push_faults(Fault(status=429, retry_after="7"))
    reply = client_for(server, sleeps).complete(a_request("scene"))
    assert reply.attempts == 2 and sleeps == [7.0]


def test_retry_after_is_capped_and_parsed_as_date() -> None:
    """Retry-After in seconds or as an HTTP date; garbage is ignored; the cap applies."""
    assert parse_retry_after("3", now=0.0) == 3.0
    date = email.utils.formatdate(1_000_030.0, usegmt=True)
    assert parse_retry_after(date, now=1_000_000.0) == pytest.approx(30.0)
    assert parse_retry_after("soon", now=0.0) is None
    assert parse_retry_after(None, now=0.0) is None
    client = LlmClient(LlmConfig(retry_after_max_s=10.0))
    assert client.retry_delay("k", 1, 500.0) == 10.0


def test_500_is_retried_with_deterministic_exponential_backoff(
    server: SimulatedLlmServer, sleeps: Sleeps
) -> None:
    """Two 500s then success: sleeps grow by backoff_factor, with a jitter fixed by the request hash."""
    server.push_faults(Fault(status=500), Fault(status=502))
    request = a_request("incremental")
    reply = client_for(server, sleeps).complete(request)
    assert reply.attempts == 3
    assert 1.0 <= sleeps[0] <= 1.25 and 1.5 <= sleeps[1] <= 1.875
    again = Sleeps()
    server.push_faults(Fault(status=500), Fault(status=502))
    client_for(server, again).complete(request)
    assert again == sleeps  # same request, same sleeps: no wall-clock randomness
    other = Sleeps()
    server.push_faults(Fault(status=500))
    client_for(server, other).complete(a_request("scene"))
    assert other[0] != sleeps[0]


def test_500_every_time_raises_after_max_attempts(server: SimulatedLlmServer, sleeps: Sleeps) -> None:
    """The last failure is an ExternalCallError naming status, attempts and URL."""
    server.default = Fault(status=503)
    with pytest.raises(ExternalCallError) as info:
        client_for(server, sleeps).complete(a_request("scene"))
    err = info.value
    assert isinstance(err, LlmCallError) and (err.status, err.attempts) == ("http_503", 3)
    assert f"{server.url}/chat/completions" in str(err)
    assert len(server.requests) == 3 and len(sleeps) == 2


@pytest.mark.parametrize("status", [401, 403])
def test_auth_failure_is_not_retried_and_names_endpoint_and_env_var(sleeps: Sleeps, status: int) -> None:
    """401/403: one attempt, no sleep, a message naming the URL and the key variable (not the key)."""
    faults = [Fault(status=403)] if status == 403 else []
    with SimulatedLlmServer(api_key="the-right-key" if status == 401 else None, faults=faults) as server:
        client = LlmClient(
            http_config(server, api_key_env="MY_LLM_KEY"), sleep=sleeps, environ={"MY_LLM_KEY": KEY}
        )
        with pytest.raises(LlmAuthError) as info:
            client.complete(a_request("scene"))
        assert len(server.requests) == 1
        url = server.url
    msg = str(info.value)
    assert f"{url}/chat/completions" in msg and "MY_LLM_KEY" in msg and f"HTTP {status}" in msg
    assert KEY not in msg and sleeps == []


def test_malformed_body_is_retried_then_fails(server: SimulatedLlmServer, sleeps: Sleeps) -> None:
    """A non-JSON body is asked again; one that stays malformed ends in malformed_body."""
    server.push_faults(Fault(body=b"{not json at all"))
    assert client_for(server, sleeps).complete(a_request("atlas")).attempts == 2
    server.default = Fault(body=b"<html>gateway</html>")
    with pytest.raises(LlmCallError) as info:
        client_for(server, sleeps).complete(a_request("atlas"))
    assert (info.value.status, info.value.attempts) == ("malformed_body", 3)


def test_truncated_reply_is_retried_with_a_larger_budget(server: SimulatedLlmServer, sleeps: Sleeps) -> None:
    """finish_reason 'length' → the same request with max_tokens grown by token_growth."""
    server.push_faults(Fault(truncate=True))
    reply = client_for(server, sleeps).complete(a_request("atlas"))
    assert [r.max_tokens for r in server.requests] == [1600, 2400]
    assert reply.max_tokens == 2400 and reply.attempts == 2 and sleeps == []


def test_reply_that_stays_truncated_fails_after_n_attempts(
    server: SimulatedLlmServer, sleeps: Sleeps
) -> None:
    """parse_attempts replies, budgets grown and capped, then an ExternalCallError 'truncated'."""
    server.default = Fault(truncate=True)
    with pytest.raises(LlmCallError) as info:
        client_for(server, sleeps, parse_attempts=4).complete(a_request("atlas"))
    assert (info.value.status, info.value.attempts) == ("truncated", 4)
    assert [r.max_tokens for r in server.requests] == [1600, 2400, 3600, 4096]


def test_simulated_llm_truncates_at_its_budget(server: SimulatedLlmServer, sleeps: Sleeps) -> None:
    """The simulated LLM itself cuts a reply longer than max_tokens; growth reaches a full reply."""
    # the kitchen atlas is about 3.8k characters: cut at 450 and 675 tokens, whole at 1012 (4 chars each)
    cfg = http_config(server, max_tokens=450)
    request = a_request("atlas")
    request["body"]["max_tokens"] = 450
    reply = LlmClient(cfg, sleep=sleeps, environ={"DEEPSEEK_API_KEY": KEY}).complete(request)
    budgets = [r.max_tokens for r in server.requests]
    assert budgets[0] == 450 and len(budgets) == 3 and budgets == sorted(budgets)
    assert reply.parsed["scene_type"] == "kitchen"


@pytest.mark.parametrize("fault", [Fault(fence=True), Fault(prose=True)], ids=["fenced", "prose"])
def test_fenced_or_prose_content_is_parsed(server: SimulatedLlmServer, sleeps: Sleeps, fault: Fault) -> None:
    """Markdown fences are stripped; prose around the object falls back to the outermost braces."""
    server.push_faults(fault)
    reply = client_for(server, sleeps).complete(a_request("scene", tags=("stove", "oven", "kettle")))
    assert reply.attempts == 1 and reply.parsed["scene_type"] == "kitchen"
    assert reply.content.startswith("```json") if fault.fence else reply.content.startswith("Sure!")


def test_404_falls_back_to_v1_and_remembers_it(sleeps: Sleeps) -> None:
    """A server that only serves /v1/chat/completions is found on the second try, then used directly."""
    with SimulatedLlmServer(paths=("/v1/chat/completions",)) as server:
        client = client_for(server, sleeps)
        client.complete(a_request("scene"))
        client.complete(a_request("atlas"))
        assert [r.path for r in server.requests] == [
            "/chat/completions",
            "/v1/chat/completions",
            "/v1/chat/completions",
        ]


def test_404_everywhere_names_both_urls(sleeps: Sleeps) -> None:
    """No chat-completions route at all: http_404 naming both URLs tried."""
    with (
        SimulatedLlmServer(paths=("/other",)) as server,
        pytest.raises(LlmCallError, match="http_404") as info,
    ):
        url = server.url
        client_for(server, sleeps).complete(a_request("scene"))
    assert f"{url}/chat/completions" in str(info.value) and f"{url}/v1/chat/completions" in str(info.value)


def test_connection_refused_is_retried_then_fails(sleeps: Sleeps) -> None:
    """Nothing listening on the loopback port: 'connection' after max_attempts."""
    with SimulatedLlmServer() as gone:
        cfg = http_config(gone, max_attempts=2)
    with pytest.raises(LlmCallError) as info:
        LlmClient(cfg, sleep=sleeps, environ={"DEEPSEEK_API_KEY": KEY}).complete(a_request("scene"))
    assert (info.value.status, info.value.attempts) == ("connection", 2) and len(sleeps) == 1


def test_unconfigured_endpoint_is_a_config_error_naming_the_key() -> None:
    """No base_url: recording fails with a ConfigError naming perceive.llm.base_url, and nothing is recorded."""
    client = LlmClient(LlmConfig(), environ={"DEEPSEEK_API_KEY": KEY})
    with pytest.raises(ConfigError, match=r"perceive\.llm\.base_url"):
        client.complete(a_request("scene"))
    cassette = Cassette(CassetteMode.RECORD)
    with pytest.raises(ConfigError, match=r"perceive\.llm\.base_url"):
        cassette.call(
            stage="perceive",
            frame=0,
            service="llm",
            request=a_request("scene"),
            live=lambda: client.live(a_request("scene")),
        )
    assert cassette.take("perceive") == ()


def test_missing_key_names_the_variable(server: SimulatedLlmServer) -> None:
    """The key variable unset: a ConfigError naming it (unless require_api_key is off)."""
    with pytest.raises(ConfigError, match="DEEPSEEK_API_KEY"):
        LlmClient(http_config(server), environ={}).complete(a_request("scene"))
    reply = LlmClient(http_config(server, require_api_key=False), environ={}).complete(a_request("scene"))
    assert reply.attempts == 1 and "authorization" not in server.requests[-1].headers


def test_envelope_round_trip(server: SimulatedLlmServer, sleeps: Sleeps) -> None:
    """What the cassette stores decodes back to the content and the attempt count."""
    server.push_faults(Fault(status=500))
    data, media_type = client_for(server, sleeps).live(a_request("scene"))
    env = decode_envelope(data)
    assert env["attempts"] == 2 and json.loads(env["content"])["scene_type"] == "kitchen"
    assert media_type.endswith("+json") and KEY.encode() not in data
    assert math.isclose(env["max_tokens"], 320)
