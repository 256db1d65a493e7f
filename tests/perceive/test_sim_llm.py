"""The simulated LLM answers from the prompt text alone, deterministically."""

from __future__ import annotations

import json

import pytest

from fslam.errors import ConfigError
from fslam.perceive import LlmConfig, LlmReasoner, SimLlmConfig, SimulatedLlm, atlas_json, classify_tags
from fslam.perceive.sim_llm import unit_placements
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


# -- hierarchy errors -------------------------------------------------------------------------------

SCENES = ("kitchen", "bathroom", "livingroom", "bedroom")


def answer_of(llm: SimulatedLlm, body: dict) -> dict:
    """The parsed content of a reply of a given simulated LLM."""
    return json.loads(llm.complete(body)["choices"][0]["message"]["content"])


def error_bodies() -> list[dict]:
    """Atlas requests of every scene and a few incremental requests (the replies that hold units)."""
    bodies = [REASONER.atlas_request(s)["body"] for s in SCENES]
    bodies.append(REASONER.incremental_request(("cupboard", "kettle", "microwave"), (), "kitchen")["body"])
    bodies.append(
        REASONER.incremental_request(("tv", "remote", "lamp", "sideboard"), (), "livingroom")["body"]
    )
    return bodies


def test_hierarchy_error_rate_zero_is_the_error_free_answer() -> None:
    """Rate 0 (the default) gives byte-identical replies, whatever the seed."""
    for body in error_bodies():
        plain = SimulatedLlm().complete(body)
        for seed in (0, 1, 99):
            assert SimulatedLlm(cfg=SimLlmConfig(hierarchy_error_rate=0.0, seed=seed)).complete(body) == plain


def test_hierarchy_errors_move_about_the_rate_of_unit_placements() -> None:
    """Rate 0.3: about 30 % of the unit placements change (binomial), every unit is still listed."""
    moved = total = 0
    for seed in range(12):
        llm = SimulatedLlm(cfg=SimLlmConfig(hierarchy_error_rate=0.3, seed=seed))
        for body in error_bodies():
            ref = unit_placements(answer_of(SimulatedLlm(), body)["objects"])
            got = unit_placements(answer_of(llm, body)["objects"])
            assert sorted(u for *_, u in got) == sorted(u for *_, u in ref)  # units move, none is lost
            assert len(set(got)) == len(got)  # no slot lists a unit twice
            total += len(ref)
            moved += len(set(ref) - set(got))
    assert total > 800
    assert abs(moved / total - 0.3) <= 4 * (0.3 * 0.7 / total) ** 0.5, (moved, total)


def test_hierarchy_errors_are_deterministic_per_seed() -> None:
    """The same seed gives the same reply; another seed gives another one."""
    body = REASONER.atlas_request("kitchen")["body"]
    a = SimulatedLlm(cfg=SimLlmConfig(hierarchy_error_rate=0.3, seed=4)).complete(body)
    b = SimulatedLlm(cfg=SimLlmConfig(hierarchy_error_rate=0.3, seed=4)).complete(body)
    c = SimulatedLlm(cfg=SimLlmConfig(hierarchy_error_rate=0.3, seed=5)).complete(body)
    assert a == b and a != c


def test_a_moved_unit_sits_under_another_object_or_carrier_of_the_reply() -> None:
    """Every changed placement names an object (and carrier) of the same reply, never its own slot."""
    body = REASONER.atlas_request("kitchen")["body"]
    objects = answer_of(SimulatedLlm(cfg=SimLlmConfig(hierarchy_error_rate=0.5, seed=2)), body)["objects"]
    slots = {(o["object"], "") for o in objects if o["roles"] == ["O"]} | {
        (o["object"], c["carrier"]) for o in objects for c in o["functional_carriers"]
    }
    ref = set(unit_placements(answer_of(SimulatedLlm(), body)["objects"]))
    new = [p for p in unit_placements(objects) if p not in ref]
    assert new and all((obj, car) in slots for obj, car, _ in new)
    # a standalone unit (switch, outlet) that moved is a unit of some object now, not an entry
    for _, _, unit in new:
        if unit in ("light switch", "electric outlet"):
            assert all(o["object"] != unit for o in objects)


def test_hierarchy_error_config_is_checked() -> None:
    """The rate is a probability; the model suffix tells error settings apart."""
    with pytest.raises(ConfigError, match="hierarchy_error_rate"):
        SimLlmConfig(hierarchy_error_rate=1.5)
    assert SimLlmConfig().model_suffix() == ""
    assert SimLlmConfig(hierarchy_error_rate=0.3, seed=7).model_suffix() == "+hier0.3-seed7"
