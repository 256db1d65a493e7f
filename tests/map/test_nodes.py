"""A node's label and subtype histograms and the relation-text counts: the argmax and its tie rule."""

from __future__ import annotations

import pytest

from fslam.map.config import MapConfig
from fslam.map.nodes import NodeTrack
from fslam.map.state import MapState
from fslam.msgs import Role


def _node(labels: dict[str, float], subtypes: dict[str, float] | None = None) -> NodeTrack:
    return NodeTrack("U-000001-00", Role.U, "current", 1, dict(labels), subtype_counts=dict(subtypes or {}))


@pytest.mark.parametrize(
    ("counts", "dominance", "want"),
    [
        ({}, 1.5, "current"),  # no history: the current label
        ({"knob": 1.0}, 1.0, "knob"),  # one label, count ≥ dominance × 1
        ({"knob": 1.0}, 1.5, "current"),  # one label below dominance × 1
        ({"knob": 3.0}, 1.5, "knob"),
        ({"knob": 3.0, "handle": 2.0}, 1.5, "knob"),  # 3 ≥ 1.5 × 2
        ({"knob": 2.0, "handle": 3.0}, 1.5, "handle"),  # the larger count wins, in either insertion order
        ({"knob": 2.9, "handle": 2.0}, 1.5, "current"),  # 2.9 < 1.5 × 2: not dominant
        ({"knob": 2.0, "handle": 2.0}, 1.0, "handle"),  # a tie goes to the lexically smaller label
        ({"handle": 2.0, "knob": 2.0}, 1.0, "handle"),
        ({"b": 1.0, "c": 4.0, "a": 4.0}, 1.0, "a"),  # three labels: tie on the top count
        ({"b": 5.0, "c": 4.0, "a": 4.0}, 1.25, "b"),  # 5 ≥ 1.25 × 4
        ({"b": 4.5, "c": 4.0, "a": 1.0}, 1.25, "current"),  # 4.5 < 1.25 × 4
        ({"b": 0.5}, 0.4, "b"),  # the runner-up floor is 1, not the top count
        ({"b": 0.5, "a": 0.25}, 0.4, "b"),  # 0.5 ≥ 0.4 × max(1, 0.25)
    ],
)
def test_dominant_label(counts: dict[str, float], dominance: float, want: str) -> None:
    assert _node(counts).dominant_label(dominance) == want


@pytest.mark.parametrize(
    ("counts", "want"),
    [
        ({}, ""),
        ({"rotary": 0.2}, "rotary"),
        ({"rotary": 0.2, "push": 0.7}, "push"),
        ({"push": 0.7, "rotary": 0.2}, "push"),
        ({"rotary": 0.5, "push": 0.5}, "push"),  # tie: the lexically smaller subtype
        ({"slide": 0.1, "rotary": 0.5, "push": 0.5}, "push"),
        ({"slide": 0.9, "rotary": 0.5, "push": 0.5}, "slide"),
    ],
)
def test_subtype_argmax(counts: dict[str, float], want: str) -> None:
    assert _node({"knob": 1.0}, counts).subtype() == want


def test_relation_text_most_frequent_then_lexical() -> None:
    st = MapState(MapConfig())
    assert st.relation_text("cu", "knob", "drawer") == ""
    st.relation_texts[("cu", "knob", "drawer")] = {"pull to open": 1}
    assert st.relation_text("cu", "knob", "drawer") == "pull to open"
    st.relation_texts[("cu", "knob", "drawer")] = {"pull to open": 2, "push": 3}
    assert st.relation_text("cu", "knob", "drawer") == "push"
    st.relation_texts[("cu", "knob", "drawer")] = {"pull to open": 3, "push": 3, "turn": 1}
    assert st.relation_text("cu", "knob", "drawer") == "pull to open"
    st.relation_texts[("cu", "knob", "drawer")] = {"turn": 3, "push": 3}
    assert st.relation_text("cu", "knob", "drawer") == "push"
