"""A functional knowledge table: per scene type, the operable objects with their carriers and units.

Labels and relation texts follow the OpenFunGraph / FunGraph3D vocabulary (objects O, functional carriers
C such as drawers and doors, interaction units U such as handles, knobs and buttons; remote relations
from a controller to its target). Light switches, electric outlets and remote controls are interaction
units, as OpenFunGraph's evaluator counts them (evaluation reference §1.7) and as the synthetic ground
truth has them; they have no local parent, so the table lists them as *standalone units* (an entry of
role U without carriers or units) whose only relations are remote. The table is plain data: the
simulated LLM answers from it, the simulated perception draws its label noise from :data:`SYNONYMS`, and
:func:`atlas_json` gives the atlas a well-behaved LLM would return for a scene.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from fslam.msgs.base import Role
from fslam.perceive.errors import PerceiveError
from fslam.perceive.labels import normalize_label
from fslam.perceive.schema import (
    Atlas,
    CarrierEntry,
    DirectUnitEntry,
    ObjectEntry,
    RemoteCandidate,
    UnitEntry,
)

__all__ = [
    "KNOWLEDGE",
    "SYNONYMS",
    "CarrierSpec",
    "ObjectSpec",
    "RemoteSpec",
    "SceneKnowledge",
    "UnitSpec",
    "atlas",
    "atlas_json",
    "canonical_label",
    "find_object",
    "label_role",
    "synonyms",
]


@dataclass(frozen=True)
class UnitSpec:
    """An interaction unit: label, carrier-unit relation text (empty for a direct unit), object-unit text."""

    label: str
    cu_relation: str
    ou_relation: str


@dataclass(frozen=True)
class CarrierSpec:
    """A functional carrier with its object-carrier relation text and its units."""

    label: str
    oc_relation: str
    units: tuple[UnitSpec, ...]


@dataclass(frozen=True)
class ObjectSpec:
    """An operable object with its carriers and direct units, or a standalone unit.

    Attributes:
        label: Canonical label.
        carriers: Functional carriers.
        direct_units: Units directly on the object.
        role: ``O`` for an object; ``U`` for a standalone unit (light switch, electric outlet, remote
            control): an interaction element without carriers or units whose relations are remote.
    """

    label: str
    carriers: tuple[CarrierSpec, ...] = ()
    direct_units: tuple[UnitSpec, ...] = ()
    role: Role = Role.O

    def __post_init__(self) -> None:
        if self.role is Role.C or (self.role is Role.U and (self.carriers or self.direct_units)):
            raise PerceiveError(
                f"knowledge table: {self.label!r} must be an object (O) or a standalone unit (U) "
                "without carriers or units"
            )

    def entry(self, name: str | None = None) -> ObjectEntry:
        """The object as a schema entry (optionally under another name, e.g. the tag that named it)."""
        if self.role is Role.U:
            return ObjectEntry(name=name or self.label, role=Role.U)
        return ObjectEntry(
            name=name or self.label,
            carriers=tuple(
                CarrierEntry(
                    c.label,
                    c.oc_relation,
                    tuple(UnitEntry(u.label, u.cu_relation, u.ou_relation) for u in c.units),
                )
                for c in self.carriers
            ),
            direct_units=tuple(DirectUnitEntry(u.label, u.ou_relation) for u in self.direct_units),
        )


@dataclass(frozen=True)
class RemoteSpec:
    """A remote relation: ``source`` (controller) operates ``target``."""

    source: str
    target: str
    relation: str


@dataclass(frozen=True)
class SceneKnowledge:
    """What one scene type holds.

    Attributes:
        scene_type: kitchen, bathroom, livingroom or bedroom.
        objects: Operable objects and standalone units (remote controllers: role U, no carriers).
        remote: Remote relations between those objects.
        cues: Tags that point to this scene type, with a weight (for the simulated classifier).
    """

    scene_type: str
    objects: tuple[ObjectSpec, ...]
    remote: tuple[RemoteSpec, ...]
    cues: tuple[tuple[str, float], ...]

    def object(self, label: str) -> ObjectSpec | None:
        """The object spec of a canonical label, if the scene has it."""
        return next((o for o in self.objects if o.label == label), None)

    def role(self, label: str) -> Role | None:
        """The role of a canonical label in this scene: its lowest role (U < C < O), None if absent."""
        found: set[Role] = set()
        for o in self.objects:
            if o.label == label:
                found.add(o.role)
            for c in o.carriers:
                if c.label == label:
                    found.add(Role.C)
                if any(u.label == label for u in c.units):
                    found.add(Role.U)
            if any(u.label == label for u in o.direct_units):
                found.add(Role.U)
        return next((r for r in (Role.U, Role.C, Role.O) if r in found), None)


# Relation texts, worded like the FunGraph3D annotations.
_PULL = "pull to open or close"
_TOGGLE = "toggle to turn on or off"
_PLUG = "plug in to power"
_PRESS_ON = "press to turn on or off"
_FLOW = "rotate to control the water flow"
_TEMP_WATER = "rotate to adjust water temperature"


def _u(label: str, cu: str, ou: str) -> UnitSpec:
    return UnitSpec(label, cu, ou)


def _d(label: str, ou: str) -> UnitSpec:
    return UnitSpec(label, "", ou)


def _storage(
    owner: str, *, doors: bool = True, drawers: bool = True, knobs: bool = True
) -> tuple[CarrierSpec, ...]:
    out = []
    if drawers:
        units = [_u("handle", _PULL, f"pull to open the {owner} drawer")]
        if knobs:
            units.append(_u("knob", _PULL, f"pull to open the {owner} drawer"))
        out.append(CarrierSpec("drawer", f"slides out of the {owner} for storage", tuple(units)))
    if doors:
        units = [_u("handle", _PULL, f"pull to open the {owner} door")]
        if knobs:
            units.append(_u("knob", _PULL, f"pull to open the {owner} door"))
        out.append(CarrierSpec("door", f"swings open to reach the inside of the {owner}", tuple(units)))
    return tuple(out)


_CABINET = ObjectSpec("cabinet", _storage("cabinet"))
_LIGHT_SWITCH = ObjectSpec("light switch", role=Role.U)
_CEILING_LIGHT = ObjectSpec("ceiling light")
_OUTLET = ObjectSpec("electric outlet", role=Role.U)
_SINK = ObjectSpec("sink", direct_units=(_d("faucet", _FLOW),))
_TV = ObjectSpec("tv", direct_units=(_d("button", _PRESS_ON),))
_REMOTE = ObjectSpec("remote control", role=Role.U)
_LAMP = ObjectSpec("lamp", direct_units=(_d("button", _PRESS_ON),))
_RADIATOR = ObjectSpec("radiator", direct_units=(_d("knob", "rotate to adjust temperature"),))
_WINDOW = ObjectSpec("window", direct_units=(_d("handle", "rotate to open or close"),))

_KITCHEN = SceneKnowledge(
    "kitchen",
    objects=(
        _CABINET,
        ObjectSpec("stove", direct_units=(_d("knob", "rotate to adjust heat"),)),
        ObjectSpec(
            "oven",
            (
                CarrierSpec(
                    "door",
                    "opens to load the oven",
                    (_u("handle", "pull down to open the door", "pull down to open the oven"),),
                ),
            ),
            (_d("knob", "rotate to adjust setting or temperature"), _d("button", "press to set the timer")),
        ),
        ObjectSpec(
            "microwave",
            (
                CarrierSpec(
                    "door",
                    "opens to load the microwave",
                    (_u("handle", _PULL, "pull to open the microwave"),),
                ),
            ),
            (_d("button", "press to start heating"), _d("knob", "rotate to set the timer")),
        ),
        ObjectSpec(
            "refrigerator",
            (
                CarrierSpec(
                    "door",
                    "closes the cooling compartment",
                    (_u("handle", _PULL, "pull to open the refrigerator"),),
                ),
            ),
        ),
        ObjectSpec(
            "dishwasher",
            (
                CarrierSpec(
                    "door",
                    "folds down to load the dishes",
                    (_u("handle", _PULL, "pull to open the dishwasher"),),
                ),
            ),
            (_d("button", "press to start washing"),),
        ),
        _SINK,
        ObjectSpec("kettle", direct_units=(_d("handle", "lift to pour water"), _d("button", _PRESS_ON))),
        ObjectSpec("jar", direct_units=(_d("lid", "twist to open or close"),)),
        _LIGHT_SWITCH,
        _CEILING_LIGHT,
        _LAMP,
        _OUTLET,
    ),
    remote=(
        RemoteSpec("light switch", "ceiling light", _TOGGLE),
        RemoteSpec("light switch", "lamp", _TOGGLE),
        RemoteSpec("electric outlet", "kettle", _PLUG),
        RemoteSpec("electric outlet", "microwave", _PLUG),
    ),
    cues=(
        ("kitchen", 1.0),
        ("stove", 1.0),
        ("oven", 1.0),
        ("microwave", 1.0),
        ("refrigerator", 1.0),
        ("dishwasher", 1.0),
        ("kettle", 1.0),
        ("cutting board", 0.8),
        ("countertop", 0.6),
        ("pan", 0.6),
        ("pot", 0.6),
        ("dish", 0.5),
        ("jar", 0.5),
        ("sink", 0.4),
        ("mug", 0.3),
        ("bowl", 0.3),
    ),
)

_BATHROOM = SceneKnowledge(
    "bathroom",
    objects=(
        ObjectSpec("toilet", direct_units=(_d("flush button", "press to flush"),)),
        _SINK,
        ObjectSpec("shower", direct_units=(_d("faucet", _FLOW), _d("valve", _TEMP_WATER))),
        ObjectSpec("bathtub", direct_units=(_d("faucet", _FLOW), _d("valve", _TEMP_WATER))),
        ObjectSpec("mirror cabinet", _storage("mirror cabinet", drawers=False, knobs=False)),
        ObjectSpec("cabinet", _storage("cabinet", knobs=False)),
        ObjectSpec("hair dryer", direct_units=(_d("button", _PRESS_ON),)),
        _LIGHT_SWITCH,
        _CEILING_LIGHT,
        _LAMP,
        _OUTLET,
    ),
    remote=(
        RemoteSpec("light switch", "ceiling light", _TOGGLE),
        RemoteSpec("light switch", "lamp", _TOGGLE),
        RemoteSpec("electric outlet", "hair dryer", _PLUG),
    ),
    cues=(
        ("bathroom", 1.0),
        ("toilet", 1.0),
        ("bathtub", 1.0),
        ("shower", 1.0),
        ("flush button", 0.8),
        ("mirror cabinet", 0.8),
        ("towel", 0.8),
        ("bath mat", 0.8),
        ("toothbrush", 0.8),
        ("hair dryer", 0.6),
        ("mirror", 0.4),
        ("sink", 0.4),
    ),
)

_LIVINGROOM = SceneKnowledge(
    "livingroom",
    objects=(
        _TV,
        _REMOTE,
        _LAMP,
        ObjectSpec("cabinet", _storage("cabinet")),
        _RADIATOR,
        _WINDOW,
        _LIGHT_SWITCH,
        _CEILING_LIGHT,
        _OUTLET,
    ),
    remote=(
        RemoteSpec("remote control", "tv", "press to turn on or change channel"),
        RemoteSpec("light switch", "ceiling light", _TOGGLE),
        RemoteSpec("light switch", "lamp", _TOGGLE),
        RemoteSpec("electric outlet", "tv", _PLUG),
        RemoteSpec("electric outlet", "lamp", _PLUG),
    ),
    cues=(
        ("living room", 1.0),
        ("sofa", 1.0),
        ("coffee table", 1.0),
        ("armchair", 0.8),
        ("fireplace", 0.8),
        ("tv", 0.6),
        ("remote control", 0.6),
        ("bookshelf", 0.5),
        ("cushion", 0.5),
        ("rug", 0.3),
        ("lamp", 0.3),
    ),
)

_BEDROOM = SceneKnowledge(
    "bedroom",
    objects=(
        ObjectSpec("wardrobe", _storage("wardrobe")),
        ObjectSpec("nightstand", _storage("nightstand", doors=False)),
        ObjectSpec("dresser", _storage("dresser", doors=False)),
        _LAMP,
        _TV,
        _REMOTE,
        _WINDOW,
        _RADIATOR,
        _LIGHT_SWITCH,
        _CEILING_LIGHT,
        _OUTLET,
    ),
    remote=(
        RemoteSpec("light switch", "ceiling light", _TOGGLE),
        RemoteSpec("light switch", "lamp", _TOGGLE),
        RemoteSpec("remote control", "tv", "press to turn on or change channel"),
        RemoteSpec("electric outlet", "lamp", _PLUG),
    ),
    cues=(
        ("bedroom", 1.0),
        ("bed", 1.0),
        ("nightstand", 1.0),
        ("pillow", 0.8),
        ("duvet", 0.8),
        ("wardrobe", 0.8),
        ("blanket", 0.6),
        ("dresser", 0.6),
        ("lamp", 0.3),
    ),
)

#: The knowledge table by scene type.
KNOWLEDGE: Mapping[str, SceneKnowledge] = MappingProxyType(
    {k.scene_type: k for k in (_KITCHEN, _BATHROOM, _LIVINGROOM, _BEDROOM)}
)

#: Synonyms per canonical label (what a tagger or detector may say instead); no synonym is shared.
SYNONYMS: Mapping[str, tuple[str, ...]] = MappingProxyType(
    {
        "cabinet": ("cupboard", "cupboards", "cabinets", "cabinetry", "sideboard", "kitchen cabinet"),
        "drawer": ("drawers",),
        "door": ("doors", "cabinet door"),
        "handle": ("handles", "door handle", "drawer handle", "pull handle"),
        "knob": ("knobs", "dial", "control knob"),
        "button": ("buttons", "push button", "button panel", "control panel"),
        "stove": ("cooktop", "hob", "stovetop", "gas stove", "range"),
        "oven": ("electric oven", "wall oven"),
        "microwave": ("microwave oven",),
        "refrigerator": ("fridge", "freezer", "refrigerator freezer"),
        "dishwasher": ("dish washer",),
        "sink": ("washbasin", "wash basin", "basin", "sinks"),
        "faucet": ("tap", "foucet", "water tap", "mixer tap", "faucet handle"),
        "kettle": ("electric kettle", "tea kettle"),
        "jar": ("jars", "glass jar", "storage jar"),
        "lid": ("cap", "cover", "jar lid"),
        "light switch": ("switch", "wall switch", "switch panel", "light switches"),
        "ceiling light": ("ceiling lamp", "light fixture", "overhead light", "chandelier"),
        "electric outlet": (
            "outlet",
            "socket",
            "power outlet",
            "wall socket",
            "electrical outlet",
            "power socket",
        ),
        "toilet": ("toilet bowl", "lavatory", "wc"),
        "flush button": ("flush", "flush lever", "flush plate"),
        "shower": ("shower head", "showerhead"),
        "bathtub": ("bath tub", "tub", "bath"),
        "valve": ("shower valve", "mixing valve"),
        "mirror cabinet": ("medicine cabinet", "mirrored cabinet"),
        "hair dryer": ("hairdryer", "blow dryer"),
        "tv": ("television", "tv screen", "smart tv", "flat screen tv"),
        "remote control": ("remote", "tv remote"),
        "lamp": ("floor lamp", "table lamp", "bedside lamp", "desk lamp"),
        "radiator": ("heater",),
        "window": ("windows",),
        "wardrobe": ("closet", "armoire"),
        "nightstand": ("bedside table", "night stand", "bedside cabinet"),
        "dresser": ("chest of drawers",),
        "sofa": ("couch", "settee"),
        "coffee table": ("tea table",),
        "living room": ("livingroom", "lounge"),
    }
)

_CANONICAL: dict[str, str] = {}
for _label, _syns in SYNONYMS.items():
    for _s in (_label, *_syns):
        if _CANONICAL.setdefault(_s, _label) != _label:
            raise PerceiveError(f"knowledge table: synonym {_s!r} is listed for two labels")


def synonyms(label: str) -> tuple[str, ...]:
    """The synonyms of a canonical label (empty if it has none)."""
    return SYNONYMS.get(label, ())


def canonical_label(tag: str) -> str:
    """The canonical label of a tag (itself, normalised, when the table does not know it)."""
    t = normalize_label(tag)
    return _CANONICAL.get(t, t)


def find_object(tag: str, scene_type: str = "unknown") -> ObjectSpec | None:
    """The object (or standalone-unit) spec a tag names, looked up in ``scene_type`` first, then everywhere."""
    label = canonical_label(tag)
    order = [scene_type] if scene_type in KNOWLEDGE else []
    order += [s for s in KNOWLEDGE if s not in order]
    for s in order:
        spec = KNOWLEDGE[s].object(label)
        if spec is not None:
            return spec
    return None


def label_role(tag: str, scene_type: str = "unknown") -> Role | None:
    """The role the table gives a tag's canonical label, in ``scene_type`` first, then in any scene."""
    label = canonical_label(tag)
    order = [scene_type] if scene_type in KNOWLEDGE else []
    order += [s for s in KNOWLEDGE if s not in order]
    for s in order:
        role = KNOWLEDGE[s].role(label)
        if role is not None:
            return role
    return None


def atlas(scene_type: str) -> Atlas:
    """The atlas of a scene type, built from the table."""
    try:
        k = KNOWLEDGE[scene_type]
    except KeyError:
        raise PerceiveError(
            f"knowledge table has no scene type {scene_type!r}; known: {list(KNOWLEDGE)}"
        ) from None
    return Atlas(
        scene_type,
        tuple(o.entry() for o in k.objects),
        tuple(RemoteCandidate(r.source, r.target, r.relation) for r in k.remote),
    )


def atlas_json(scene_type: str) -> dict[str, Any]:
    """The atlas of a scene type in the atlas prompt's JSON schema."""
    return atlas(scene_type).to_json()
