"""The functional knowledge table: contents the brief asks for, synonyms, atlases."""

from __future__ import annotations

import pytest

from fslam.msgs.base import Role
from fslam.perceive import (
    KNOWLEDGE,
    SYNONYMS,
    ObjectEntry,
    ObjectSpec,
    SanitizeConfig,
    UnitSpec,
    atlas,
    atlas_json,
    canonical_label,
    find_object,
    label_role,
    sanitize_atlas,
    synonyms,
)
from fslam.perceive.errors import PerceiveError

# (scene, object, carrier or "", units)
EXPECTED = [
    ("kitchen", "cabinet", "drawer", {"handle", "knob"}),
    ("kitchen", "cabinet", "door", {"handle", "knob"}),
    ("kitchen", "stove", "", {"knob"}),
    ("kitchen", "oven", "", {"knob", "button"}),
    ("kitchen", "microwave", "", {"button"}),
    ("kitchen", "refrigerator", "door", {"handle"}),
    ("kitchen", "sink", "", {"faucet"}),
    ("kitchen", "jar", "", {"lid"}),
    ("kitchen", "kettle", "", {"handle"}),
    ("bathroom", "toilet", "", {"flush button"}),
    ("bathroom", "shower", "", {"faucet", "valve"}),
    ("bathroom", "bathtub", "", {"faucet", "valve"}),
    ("bathroom", "mirror cabinet", "door", {"handle"}),
    ("livingroom", "tv", "", {"button"}),
    ("livingroom", "lamp", "", {"button"}),
    ("bedroom", "wardrobe", "door", {"handle"}),
    ("bedroom", "wardrobe", "drawer", {"handle"}),
    ("bedroom", "nightstand", "drawer", {"handle"}),
]


@pytest.mark.parametrize(("scene", "label", "carrier", "units"), EXPECTED)
def test_operable_objects_with_their_carriers_and_units(
    scene: str, label: str, carrier: str, units: set[str]
) -> None:
    """Every object the brief names is there, with the carrier and units it names."""
    spec = KNOWLEDGE[scene].object(label)
    assert spec is not None
    if carrier:
        c = next(c for c in spec.carriers if c.label == carrier)
        have = {u.label for u in c.units}
        assert all(u.cu_relation and u.ou_relation for u in c.units) and c.oc_relation
    else:
        have = {u.label for u in spec.direct_units}
        assert all(u.ou_relation for u in spec.direct_units)
    assert units <= have


def test_remote_relations() -> None:
    """Light switch → lights, outlet → appliances, remote control → tv, with the relation texts."""
    rel = {(s, r.source, r.target): r.relation for s, k in KNOWLEDGE.items() for r in k.remote}
    assert rel[("kitchen", "light switch", "ceiling light")] == "toggle to turn on or off"
    assert rel[("livingroom", "light switch", "lamp")] == "toggle to turn on or off"
    assert rel[("kitchen", "electric outlet", "kettle")] == "plug in to power"
    assert rel[("livingroom", "remote control", "tv")] == "press to turn on or change channel"
    # the synthetic world's switches control lamps in every room type
    assert all(rel[(s, "light switch", "lamp")] == "toggle to turn on or off" for s in KNOWLEDGE)
    for k in KNOWLEDGE.values():  # both ends of every edge are entries of the scene; sources are units
        names = {o.label for o in k.objects}
        assert all(r.source in names and r.target in names for r in k.remote)
        assert all(k.role(r.source) is Role.U and k.role(r.target) is Role.O for r in k.remote)


def test_controllers_are_standalone_units() -> None:
    """Switches, outlets and remote controls are U entries without carriers or units (OpenFunGraph's roles)."""
    for k in KNOWLEDGE.values():
        for label in ("light switch", "electric outlet"):
            spec = k.object(label)
            assert spec is not None and spec.role is Role.U and not spec.carriers and not spec.direct_units
            assert spec.entry().to_json() == {
                "object": label,
                "roles": ["U"],
                "functional_carriers": [],
                "direct_interactive_units": [],
            }
    remote = KNOWLEDGE["livingroom"].object("remote control")
    assert remote is not None and remote.role is Role.U
    for tag, role in (
        ("remote", Role.U),
        ("wall switch", Role.U),
        ("socket", Role.U),
        ("handle", Role.U),
        ("drawer", Role.C),
        ("cupboard", Role.O),
        ("lamp", Role.O),
    ):
        assert label_role(tag, "kitchen") is role, tag
    assert label_role("zebra") is None
    with pytest.raises(PerceiveError, match="standalone unit"):
        ObjectSpec("remote control", direct_units=(UnitSpec("button", "", "press"),), role=Role.U)
    with pytest.raises(PerceiveError, match="object"):
        ObjectEntry("door", role=Role.C)


def test_synonyms_map_back_to_one_label() -> None:
    """Synonyms are unique and resolve to their canonical label."""
    assert canonical_label("Cupboard") == "cabinet" and canonical_label("television") == "tv"
    assert canonical_label("tap") == "faucet" and canonical_label("fridge") == "refrigerator"
    assert canonical_label("remote") == "remote control" and canonical_label("zebra") == "zebra"
    assert "cupboard" in synonyms("cabinet") and synonyms("zebra") == ()
    every = [s for syns in SYNONYMS.values() for s in syns] + list(SYNONYMS)
    assert len(every) == len(set(every))
    assert find_object("tap") is None and find_object("cupboard", "bedroom") is not None


@pytest.mark.parametrize("scene", list(KNOWLEDGE))
def test_atlas_passes_the_sanitiser_unchanged(scene: str) -> None:
    """The table is clean under the sanitiser's own rules: its atlas survives sanitising as is."""
    assert sanitize_atlas(atlas_json(scene), scene, SanitizeConfig()) == atlas(scene)
    assert atlas_json(scene)["scene_type"] == scene and atlas(scene).objects


def test_unknown_scene_is_an_error() -> None:
    """An atlas of a scene type the table lacks is a clear error."""
    with pytest.raises(PerceiveError, match="garage"):
        atlas_json("garage")
