"""The functional knowledge table: contents the brief asks for, synonyms, atlases."""

from __future__ import annotations

import pytest

from fslam.perceive import (
    KNOWLEDGE,
    SYNONYMS,
    SanitizeConfig,
    atlas,
    atlas_json,
    canonical_label,
    find_object,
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
    for k in KNOWLEDGE.values():  # both endpoints of every edge are objects of the scene
        names = {o.label for o in k.objects}
        assert all(r.source in names and r.target in names for r in k.remote)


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
