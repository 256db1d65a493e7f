"""The closed vocabulary of the synthetic world: scene types, labels, relation kinds and texts.

Labels follow the OpenFunGraph / FunGraph3D annotation vocabulary. Interaction-element labels are drawn
from the 15 labels the OpenFunGraph evaluator treats as elements (evaluation reference §1.7), including the
dataset's own spelling ``foucet``, so that the label rule and the O/C/U roles of the ground truth agree.
The one exception is ``lid`` (a unit of a jar), which the label rule counts as an object.
"""

from __future__ import annotations

import enum

from fslam.graph.annotations import ELEMENT_LABELS

__all__ = [
    "INTERACTION_ELEMENT_LABELS",
    "LABELS",
    "RelationKind",
    "SceneType",
    "Text",
    "label_index",
]


class SceneType(enum.StrEnum):
    """The paper's scene types (the scene-classification prompt's answers, less ``unknown``)."""

    KITCHEN = "kitchen"
    BATHROOM = "bathroom"
    LIVINGROOM = "livingroom"
    BEDROOM = "bedroom"


class RelationKind(enum.StrEnum):
    """A local relation (element on its object, possibly through a carrier) or a remote one."""

    LOCAL = "local"
    REMOTE = "remote"


#: The 15 labels the OpenFunGraph node evaluator counts as interactive elements
#: (:data:`fslam.graph.annotations.ELEMENT_LABELS`).
INTERACTION_ELEMENT_LABELS: tuple[str, ...] = ELEMENT_LABELS

#: Every label the generator can emit; the semantic mask stores ``LABELS.index(label) + 1``.
LABELS: tuple[str, ...] = (
    # objects (O)
    "cabinet",
    "countertop",
    "stove",
    "oven",
    "microwave",
    "refrigerator",
    "sink",
    "kettle",
    "jar",
    "lamp",
    "tv",
    "sofa",
    "table",
    "chair",
    "bed",
    "nightstand",
    "wardrobe",
    "toilet",
    "bathtub",
    "radiator",
    "window",
    "shelf",
    "picture",
    "plant",
    "mug",
    "bowl",
    "bottle",
    "book",
    "cutting board",
    "hair dryer",
    "mirror",
    # functional carriers (C)
    "drawer",
    "door",
    # interaction units (U)
    "handle",
    "knob",
    "button",
    "foucet / handle",
    "foucet / knob / handle",
    "lid",
    "light switch",
    "electric outlet",
    "remote",
)


def label_index(label: str) -> int:
    """The semantic-mask value of a label (1-based; 0 is background)."""
    return LABELS.index(label) + 1


class Text:
    """Natural-language relation descriptions, worded like the FunGraph3D relation annotations."""

    PULL_OPEN = "pull to open or close"
    ROTATE_HEAT = "rotate to adjust heat"
    ROTATE_SETTING = "rotate to adjust setting or temperature"
    PRESS_TIMER = "press to set the timer"
    PRESS_HEAT = "press to start heating"
    PRESS_ON_OFF = "press to turn on or off"
    PRESS_FLUSH = "press to flush"
    FAUCET_FLOW = "rotate to control the water flow"
    FAUCET_TEMPERATURE = "rotate to adjust water temperature"
    TWIST_LID = "twist to open or close"
    LIFT_POUR = "lift to pour water"
    ROTATE_TEMPERATURE = "rotate to adjust temperature"
    ROTATE_WINDOW = "rotate to open or close"
    PUSH_DOWN_DOOR = "push down to open the door"
    TOGGLE_LIGHT = "toggle to turn on or off"
    PLUG_POWER = "plug in to power on"
    REMOTE_CONTROL = "control, turn on or turn off"
