"""The simulated LLM server is documented as simulated, binds loopback only, and answers like SimulatedLlm."""

from __future__ import annotations

import json
import urllib.request
from pathlib import Path

import fslam
from fslam.perceive import SimulatedLlm, SimulatedLlmServer, llm_server
from fslam.perceive.prompts import request_body
from tests.perceive.helpers import a_request

DOCS = Path(fslam.__file__).resolve().parent.parent / "docs" / "perceive-llm.md"


def test_it_says_it_is_simulated_not_a_model() -> None:
    """Module, class and docs say plainly that the server is simulated, for tests and offline use."""
    head = (llm_server.__doc__ or "").splitlines()[0]
    assert "simulated LLM server" in head and "test" in head and "not a language model" in head
    assert "not a model" in (SimulatedLlmServer.__doc__ or "").splitlines()[0]
    text = " ".join(DOCS.read_text(encoding="utf-8").split())
    assert "`SimulatedLlmServer` is a **simulated LLM server for tests and offline use, not a model**" in text


def test_it_binds_loopback_and_answers_from_the_knowledge_table() -> None:
    """Its URL is on 127.0.0.1 and its reply is exactly the in-process SimulatedLlm's for the same body."""
    body = request_body(a_request("atlas"))
    with SimulatedLlmServer() as server:
        assert server.url.startswith("http://127.0.0.1:")
        req = urllib.request.Request(
            server.url + "/chat/completions",
            data=json.dumps(body).encode(),
            headers={"Content-Type": "application/json"},
        )
        with urllib.request.urlopen(req, timeout=5) as resp:
            served = json.loads(resp.read())
    direct = SimulatedLlm().complete(body)
    content = served["choices"][0]["message"]["content"]
    assert content == direct["choices"][0]["message"]["content"]
    assert (
        json.loads(content)["scene_type"] == "kitchen" and json.loads(content)["objects"]
    )  # an atlas answer
