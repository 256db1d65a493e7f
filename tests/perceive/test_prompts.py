"""Prompts: input blocks, digests, requests without secrets, order-independent keys."""

from __future__ import annotations

from dataclasses import replace

import pytest

from fslam.external import canonical_json, request_key
from fslam.msgs import LlmCallKind
from fslam.perceive import (
    ATLAS_TEMPLATE,
    INCREMENTAL_TEMPLATE,
    SCENE_TEMPLATE,
    LlmConfig,
    LlmReasoner,
    PerceiveError,
    parse_input_block,
)


def test_input_block_round_trip() -> None:
    """The incremental prompt carries task, scene, sorted tags and the whitelist in its input block."""
    req = LlmReasoner(LlmConfig()).incremental_request(("kettle", "cupboard"), ("lamp",), "kitchen")
    prompt = req["body"]["messages"][1]["content"]
    assert parse_input_block(prompt) == {
        "TASK": "incremental",
        "SCENE": "kitchen",
        "TAGS": "cupboard, kettle",
        "REMOTE_ENDPOINTS": "lamp",
    }
    assert "at most 12" in prompt and "$" not in prompt
    with pytest.raises(PerceiveError, match="INPUT"):
        parse_input_block("no block")


def test_digests_follow_template_text() -> None:
    """A wording change changes the digest; re-wrapping whitespace does not; the three differ."""
    assert len({SCENE_TEMPLATE.digest, ATLAS_TEMPLATE.digest, INCREMENTAL_TEMPLATE.digest}) == 3
    assert (
        replace(SCENE_TEMPLATE, text=SCENE_TEMPLATE.text.replace(" ", "  ")).digest == SCENE_TEMPLATE.digest
    )
    assert replace(SCENE_TEMPLATE, text=SCENE_TEMPLATE.text + "x").digest != SCENE_TEMPLATE.digest


def test_request_identity_and_key() -> None:
    """The request names kind, template and digest; tag order does not change the key; the tags do."""
    r = LlmReasoner(LlmConfig())
    a, b = r.scene_request(("stove", "oven")), r.scene_request(("oven", "stove", "stove"))
    assert a["prompt"] == {
        "kind": "scene_classify",
        "template": SCENE_TEMPLATE.name,
        "digest": SCENE_TEMPLATE.digest,
    }
    assert request_key("llm", canonical_json(a)) == request_key("llm", canonical_json(b))
    assert request_key("llm", canonical_json(a)) != request_key(
        "llm", canonical_json(r.scene_request(("oven",)))
    )
    assert a["body"]["max_tokens"] == 320 and r.atlas_request("kitchen")["body"]["max_tokens"] == 1600
    assert "Authorization" not in canonical_json(a) and "api_key" not in canonical_json(a)
    json_mode = LlmReasoner(LlmConfig(json_mode=True)).atlas_request("kitchen")
    assert json_mode["body"]["response_format"] == {"type": "json_object"}


def test_missing_placeholder_is_named() -> None:
    """Rendering without a placeholder value names it."""
    with pytest.raises(PerceiveError, match=r"\$scene"):
        ATLAS_TEMPLATE.render(input_block="x")
    assert SCENE_TEMPLATE.kind is LlmCallKind.SCENE_CLASSIFY
