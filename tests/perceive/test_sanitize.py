"""Sanitising rules, one at a time (pipeline.md §2.3, §8)."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import pytest

from fslam.msgs.base import Role
from fslam.perceive import (
    MalformedReplyError,
    ObjectEntry,
    RemoteCandidate,
    SanitizeConfig,
    is_controller,
    normalize_scene,
    parse_reply_json,
    sanitize_atlas,
    sanitize_incremental,
    sanitize_scene,
)

CFG = SanitizeConfig()


def obj(
    name: str, carriers: list[dict[str, Any]] | None = None, direct: list[str] | None = None
) -> dict[str, Any]:
    """An object entry in reply form."""
    return {
        "object": name,
        "roles": ["O"],
        "functional_carriers": carriers or [],
        "direct_interactive_units": [{"unit": u, "ou_relation": "use"} for u in direct or []],
    }


def edge(src: str, dst: str) -> dict[str, str]:
    """A remote candidate in reply form."""
    return {"from_object": src, "to_object": dst, "relation": "operates"}


def incremental(
    raw: dict[str, Any],
    tags: list[str],
    endpoints: tuple[str, ...] = (),
    scene: str = "kitchen",
    cfg: SanitizeConfig = CFG,
):
    """Sanitise an incremental reply."""
    return sanitize_incremental(raw, tags=tags, remote_endpoints=endpoints, scene_type=scene, cfg=cfg)


def test_banned_labels_are_dropped() -> None:
    """Generic, structural (also room-prefixed) and scene-specific labels go, at every level."""
    tags = ["wall", "furniture", "kitchen wall", "countertop", "kettle", "towel"]
    raw = {"objects": [obj(t, direct=["handle", "floor"]) for t in tags]}
    out = incremental(raw, tags)
    assert [o.name for o in out.objects] == ["kettle", "towel"]  # towel is banned only in a bathroom
    assert [u.name for u in out.objects[0].direct_units] == ["handle"]
    assert [o.name for o in incremental(raw, tags, scene="bathroom").objects] == ["countertop", "kettle"]


def test_objects_not_among_the_input_tags_are_dropped() -> None:
    """Only tags from the input; matching is space-insensitive and keeps the tag's spelling."""
    raw = {"objects": [obj("kettle"), obj("toaster"), obj("Cutting Board"), obj("kettle")]}
    out = incremental(raw, ["kettle", "cuttingboard", "jar"])
    assert out.objects == (ObjectEntry("kettle"), ObjectEntry("cuttingboard"))


def test_entries_of_role_u_are_standalone_units() -> None:
    """roles ["U"] (any case, also with "O") and no carriers or units: a standalone unit; otherwise an object."""
    switch = {**obj("light switch"), "roles": ["U"]}
    outlet = {**obj("electric outlet"), "roles": ["O", "u"]}
    remote = {**obj("remote control", direct=["button"]), "roles": ["U"]}  # has a unit: an object
    tags = ["light switch", "electric outlet", "remote control", "kettle"]
    raw = {"objects": [switch, outlet, remote, {**obj("kettle"), "roles": "U"}]}
    out = incremental(raw, tags)
    assert [(o.name, o.role.value) for o in out.objects] == [
        ("light switch", "U"),
        ("electric outlet", "U"),
        ("remote control", "O"),
        ("kettle", "O"),  # roles is not a list
    ]
    assert out.objects[0] == ObjectEntry("light switch", role=Role.U)
    assert out.objects[0].to_json()["roles"] == ["U"]


def test_remote_edge_from_a_non_controller_is_dropped() -> None:
    """The source must look like a switch / panel / outlet / socket / faucet / tap / valve / remote control."""
    tags = ["light switch", "lamp", "sofa", "laptop", "tv", "remote"]
    raw = {
        "remote_relation_candidates": [
            edge("light switch", "lamp"),
            edge("sofa", "lamp"),
            edge("lamp", "light switch"),  # wrong direction: not repaired in incremental replies
            edge("laptop", "tv"),  # "tap" only as part of a word
            edge("remote", "tv"),
            edge("light switch", "light switch"),
        ]
    }
    out = incremental(raw, tags)
    assert [(r.source, r.target) for r in out.remote] == [("light switch", "lamp"), ("remote", "tv")]
    assert (
        is_controller("switch panel", CFG)
        and is_controller("water tap", CFG)
        and not is_controller("laptop", CFG)
    )


def test_remote_edge_to_structure_or_off_whitelist_is_dropped() -> None:
    """Targets must not be structural; one end from the tags, the other from the tags or the whitelist."""
    raw = {
        "remote_relation_candidates": [
            edge("light switch", "ceiling"),
            edge("light switch", "ceiling light"),  # ceiling light: atlas endpoint
            edge("electric outlet", "kettle"),  # outlet: not in tags nor whitelist
            edge("power outlet", "fridge"),  # neither end among the tags
        ]
    }
    out = incremental(raw, ["light switch", "kettle"], endpoints=("ceiling light",))
    assert out.remote == (RemoteCandidate("light switch", "ceiling light", "operates"),)


def test_size_caps() -> None:
    """Objects, carriers, units, direct units and remote pairs are capped."""
    tags = [f"thing{i}" for i in range(20)] + ["light switch"]
    carriers = [
        {"carrier": f"door{i}", "interactive_units": [{"unit": f"h{j}"} for j in range(5)]} for i in range(4)
    ]
    raw = {
        "objects": [obj(t, carriers, direct=[f"b{j}" for j in range(6)]) for t in tags],
        "remote_relation_candidates": [edge("light switch", f"thing{i}") for i in range(20)],
    }
    out = incremental(raw, tags)
    assert len(out.objects) == 12 and len(out.remote) == 8
    assert all(len(o.carriers) == 2 and len(o.direct_units) == 3 for o in out.objects)
    assert all(len(c.units) == 2 for o in out.objects for c in o.carriers)
    small = replace(CFG, max_objects=1, max_remote=0)
    out = incremental(raw, tags, cfg=small)
    assert len(out.objects) == 1 and out.remote == ()


def test_malformed_entries_and_long_texts() -> None:
    """Non-objects, non-strings and over-long labels are skipped; relation texts are cut."""
    raw = {
        "objects": [
            "kettle",
            {"object": 3},
            {"object": "x" * 80},
            {
                "object": "kettle",
                "direct_interactive_units": [{"unit": "handle", "ou_relation": "y" * 500}, 7],
            },
        ],
        "remote_relation_candidates": "none",
    }
    out = incremental(raw, ["kettle", "x" * 80])
    assert [o.name for o in out.objects] == ["kettle"]
    assert len(out.objects[0].direct_units[0].ou_relation) == CFG.max_relation_chars
    assert incremental(["not", "an", "object"], ["kettle"]).objects == ()


def test_atlas_remote_direction_is_repaired() -> None:
    """An atlas edge that points from the target to the controller is swapped (a named option)."""
    raw = {
        "objects": [obj("lamp")],
        "remote_relation_candidates": [edge("lamp", "light switch"), edge("sofa", "lamp")],
    }
    atlas = sanitize_atlas(raw, "livingroom", CFG)
    assert [(r.source, r.target) for r in atlas.remote] == [("light switch", "lamp")]
    atlas = sanitize_atlas(raw, "livingroom", replace(CFG, repair_atlas_remote_direction=False))
    assert atlas.remote == ()


@pytest.mark.parametrize(
    ("value", "expected"),
    [
        ("kitchen", "kitchen"),
        ("Living Room", "livingroom"),
        ("living_room", "livingroom"),
        ("garage", None),
        (3, None),
    ],
)
def test_scene_name_normalisation(value: object, expected: str | None) -> None:
    """Scene names are normalised; anything else is not a scene."""
    assert normalize_scene(value) == expected


def test_invalid_scene_becomes_unknown_with_zero_confidence() -> None:
    """Invalid scene → unknown/0 with a reason; unknown always has confidence 0; confidence is clamped."""
    v = sanitize_scene({"scene_type": "garage", "confidence": 0.95})
    assert (v.scene_type, v.confidence) == ("unknown", 0.0) and "garage" in v.reason
    assert sanitize_scene({"scene_type": "unknown", "confidence": 0.7}).confidence == 0.0
    assert sanitize_scene({"scene_type": "Bath Room", "confidence": 1.7}).confidence == 1.0
    v = sanitize_scene({"scene_type": "kitchen", "confidence": math.nan})
    assert v.confidence == 0.0 and "confidence" in v.reason
    v = sanitize_scene(
        {"scene_type": "kitchen", "confidence": 0.9, "evidence": {"kitchen": ["Stove", 4], "garage": ["x"]}}
    )
    assert dict(v.evidence) == {"kitchen": ("stove",), "bathroom": (), "livingroom": (), "bedroom": ()}
    assert sanitize_scene(["kitchen"]).scene_type == "unknown"


@pytest.mark.parametrize(
    "text",
    [
        '{"a": 1}',
        '```json\n{"a": 1}\n```',
        '```\n{"a": 1}\n```',
        'Here you go: {"a": 1} -- enjoy',
        '```json\n{"a": 1}',  # unterminated fence
    ],
)
def test_reply_parsing(text: str) -> None:
    """Fences are stripped, then the outermost brace span is tried."""
    assert parse_reply_json(text) == {"a": 1}


@pytest.mark.parametrize("text", ["", "no json here", '{"a": [1, 2', "[1, 2]", '```json\n{"a": \n```'])
def test_unparseable_replies(text: str) -> None:
    """No JSON object: MalformedReplyError."""
    with pytest.raises(MalformedReplyError):
        parse_reply_json(text)
