"""The simulated LLM answers from the prompt text alone, deterministically."""

from __future__ import annotations

import json

import pytest

from fslam.perceive import LlmConfig, LlmReasoner, SimulatedLlm, atlas_json, classify_tags
from tests.perceive.helpers import BATHROOM, KITCHEN, MIXED

REASONER = LlmReasoner(LlmConfig())


def content(body: dict) -> dict:
    """The parsed assistant content of a simulated reply."""
    reply = SimulatedLlm().complete(body)
    assert reply["choices"][0]["finish_reason"] == "stop"
    return json.loads(reply["choices"][0]["message"]["content"])


@pytest.mark.parametrize(
    ("tags", "scene", "lo", "hi"),
    [
        (("stove", "oven", "kettle"), "kitchen", 0.95, 1.0),
        (("fridge", "stove"), "kitchen", 0.8, 0.8),
        (BATHROOM, "bathroom", 0.95, 1.0),
        (("sofa", "television", "remote"), "livingroom", 0.8, 0.9),
        (("bed", "pillow", "bedside table"), "bedroom", 0.9, 1.0),
        (MIXED, "unknown", 0.0, 0.0),
        (("wall", "floor", "person"), "unknown", 0.0, 0.0),
        (("lamp",), "unknown", 0.0, 0.0),
    ],
)
def test_scene_classification_model(tags: tuple[str, ...], scene: str, lo: float, hi: float) -> None:
    """Cue counting: strong agreeing cues → confident; mixed or weak cues → unknown with 0."""
    got, conf, evidence = classify_tags(tags)
    assert got == scene and lo <= conf <= hi
    if scene != "unknown":
        assert evidence[scene]


def test_scene_answer_comes_from_the_prompt() -> None:
    """The scene prompt's TAGS line is all the simulated LLM reads."""
    got = content(REASONER.scene_request(KITCHEN)["body"])
    assert got["scene_type"] == "kitchen" and set(got["evidence"]["kitchen"]) == {"stove", "oven", "kettle"}


def test_atlas_answer_is_the_table() -> None:
    """The atlas answer is the knowledge table's atlas for the prompt's scene."""
    assert content(REASONER.atlas_request("bathroom")["body"]) == json.loads(
        json.dumps(atlas_json("bathroom"))
    )


def test_incremental_answer_uses_the_tags_and_the_whitelist() -> None:
    """Objects are named by the input tags (synonyms resolved); remote edges need a tag and a listed end."""
    body = REASONER.incremental_request(
        ("cupboard", "kettle", "light switch", "toilet", "zebra"), ("ceiling light",), "kitchen"
    )
    got = content(body["body"])
    names = [o["object"] for o in got["objects"]]
    assert names == ["cupboard", "kettle", "light switch"]  # toilet: not in a kitchen; zebra: unknown
    assert [c["carrier"] for c in got["objects"][0]["functional_carriers"]] == ["drawer", "door"]
    assert [(e["from_object"], e["to_object"]) for e in got["remote_relation_candidates"]] == [
        ("light switch", "ceiling light")
    ]


def test_deterministic_and_budget_aware() -> None:
    """Same body, same reply; a budget too small for the reply truncates it with finish_reason length."""
    body = REASONER.atlas_request("kitchen")["body"]
    assert SimulatedLlm().complete(body) == SimulatedLlm().complete(body)
    small = {**body, "max_tokens": 50}
    reply = SimulatedLlm().complete(small)
    assert reply["choices"][0]["finish_reason"] == "length"
    assert len(reply["choices"][0]["message"]["content"]) == 200


def test_a_prompt_without_input_block_gets_prose() -> None:
    """No input block: the simulated LLM answers with prose, as a confused LLM would."""
    reply = SimulatedLlm().complete({"messages": [{"role": "user", "content": "hello"}]})
    assert "{" not in reply["choices"][0]["message"]["content"]
