"""The final adjustments (mapper.md §12): each flag does exactly its clean-up, and nothing when off."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from fslam.map import final_adjust
from fslam.map.config import CabinetConfig, FinalAdjustConfig, MapConfig
from fslam.map.mapper import commit_keyframe, flush
from fslam.map.posterior import LocalParentPosterior
from fslam.map.readout import snapshot
from fslam.map.state import FrameInput, FrameRecords, MapState
from fslam.msgs import EdgeEventKind, EdgeStatus, EdgeType, NodeEventKind, Role
from tests.map.geometry_helpers import local_geom, make_stable
from tests.map.local_helpers import CAMERA
from tests.map.remote_helpers import add_node, edge

Graph = tuple[frozenset[str], dict[str, tuple[str, EdgeType]]]


def make_state(**final: Any) -> MapState:
    """A state whose ``map.final`` sets the given flags; keyframe 0 at the origin."""
    st = MapState(MapConfig(final=replace(FinalAdjustConfig(), **final)))
    st.poses.add_keyframe(0, 0, np.eye(4), np.eye(4))
    return st


def _support(st: MapState, child: str, parent: str, frames: int = 3) -> None:
    post = st.local_posteriors.setdefault(child, LocalParentPosterior(child))
    for f in range(frames):
        post.core.accumulate(f, {parent: 1.0}, 1.0)


def build(st: MapState) -> MapState:
    """A small kitchen: cups with handles, drawers, a door with handles and a knob, a bottle with caps.

    Every local edge has posterior support for its parent except ``U-h3 → O-plate`` (no posterior) and
    ``U-hB → C-door`` (its posterior supports another parent).
    """
    c = EdgeStatus.COMMITTED
    add_node(st, "O-cup", Role.O, "cup", centroid=(2.0, 0.0, 1.0))
    add_node(st, "O-mug", Role.O, "mug", centroid=(2.5, 0.0, 1.0))
    add_node(st, "O-plate", Role.O, "plate", centroid=(3.0, 0.0, 1.0))
    add_node(st, "O-towel", Role.O, "towel", centroid=(4.0, 0.0, 1.0))
    add_node(st, "O-cab", Role.O, "cabinet", centroid=(0.0, 1.0, 1.0), half=0.5)
    add_node(st, "O-bottle", Role.O, "bottle", centroid=(0.0, 0.0, 1.0))
    add_node(st, "C-door", Role.C, "door", centroid=(1.0, 1.0, 1.0), frames=range(6))
    for i, d in enumerate(("C-d1", "C-d2", "C-d3")):
        add_node(st, d, Role.C, "drawer", centroid=(0.3 * i, 1.0, 1.0), frames=range(3 - i))
    for u, lab, x in (
        ("U-h1", "handle", 2.0),
        ("U-h2", "handle", 2.5),
        ("U-h3", "handle", 3.0),
        ("U-hA", "handle", 1.0),
        ("U-hB", "handle", 1.1),
        ("U-kC", "knob", 1.2),
        ("U-dh2", "handle", 0.3),
    ):
        add_node(st, u, Role.U, lab, centroid=(x, 0.0, 1.1))
    add_node(st, "U-c1", Role.U, "cap", centroid=(0.0, 0.01, 1.0))
    add_node(st, "U-c2", Role.U, "cap", centroid=(0.0, 0.2, 1.0))
    edges = [
        edge("U-h1", "O-cup", EdgeType.OU, support=1),
        edge("U-h2", "O-mug", EdgeType.OU, support=3),
        edge("U-h3", "O-plate", EdgeType.OU, support=1),
        edge("C-d1", "O-cab", EdgeType.OC, status=c, support=4),
        edge("C-d2", "O-cab", EdgeType.OC, support=2),
        edge("C-d3", "O-cab", EdgeType.OC, support=1),
        edge("U-dh2", "C-d2", EdgeType.CU, support=2),
        edge("C-door", "O-cab", EdgeType.OC, status=c, support=5),
        edge("U-hA", "C-door", EdgeType.CU, status=c, support=3),
        edge("U-hB", "C-door", EdgeType.CU, support=1),
        edge("U-kC", "C-door", EdgeType.CU, support=2),
        edge("U-c1", "O-bottle", EdgeType.OU, status=c, support=3),
        edge("U-c2", "O-bottle", EdgeType.OU, support=1),
    ]
    for e in edges:
        st.edges.upsert_local(e)
        if e.src == "U-hB":
            _support(st, e.src, "C-d1")
        elif e.src != "U-h3":
            _support(st, e.src, e.dst)
    return st


def graph(st: MapState) -> Graph:
    """The node ids and each child's (parent, type)."""
    return frozenset(st.nodes), {k: (e.dst, e.edge_type) for k, e in st.edges.local.items()}


def diff(before: Graph, after: Graph) -> tuple[set[str], dict[str, tuple[str, EdgeType] | None]]:
    """Nodes removed, and per child whose edge changed its new (parent, type) (None: removed)."""
    gone = set(before[0] - after[0])
    changed: dict[str, tuple[str, EdgeType] | None] = {}
    for k in sorted(set(before[1]) | set(after[1])):
        if before[1].get(k) != after[1].get(k):
            changed[k] = after[1].get(k)
    return gone, changed


CU, OU, OC = EdgeType.CU, EdgeType.OU, EdgeType.OC

#: flag (and its parameters) → (nodes removed, edges changed).
EXPECTED: dict[str, tuple[dict[str, Any], set[str], dict[str, tuple[str, EdgeType] | None]]] = {
    "drop_labels": ({"dropped_labels": ("Towel", "spoon")}, {"O-towel"}, {}),
    "drop_single_frame_cup_handle": ({}, set(), {"U-h1": None}),
    "merge_drawers": ({}, {"C-d2", "C-d3"}, {"C-d2": None, "C-d3": None, "U-dh2": ("C-d1", CU)}),
    "one_handle_per_carrier": ({}, set(), {"U-hB": None, "U-kC": None}),
    "one_cap_per_bottle": ({}, {"U-c2"}, {"U-c2": None}),
    "drop_unsupported_edges": ({}, set(), {"U-h3": None, "U-hB": None}),
    "one_child_per_label": (
        {},
        {"U-hB", "C-d3", "U-c2"},
        {"U-hB": None, "C-d2": None, "C-d3": None, "U-c2": None},
    ),
    "push_caps": ({}, set(), {}),
    "one_parent_per_child": ({}, set(), {}),
    "display_pointcloud_centroids": ({}, set(), {}),
}


@pytest.mark.parametrize("flag", sorted(EXPECTED))
def test_each_flag_does_exactly_its_thing(flag: str) -> None:
    """With only ``flag`` on, apply removes / merges exactly the expected nodes and edges."""
    params, gone, changed = EXPECTED[flag]
    st = build(make_state(**{flag: True}, **params))
    before = graph(st)
    rec = FrameRecords()
    final_adjust.apply(st, 9, rec)
    assert diff(before, graph(st)) == (gone, changed)
    removed = {e.src for e in rec.edge_events if e.kind is EdgeEventKind.REMOVE}
    assert {k for k, v in changed.items() if v is None} <= removed
    assert all(e.reason.startswith(("final", "node_deleted final", "merge")) for e in rec.edge_events)
    for e in rec.node_events:
        assert e.kind in (NodeEventKind.DELETE, NodeEventKind.MERGE, NodeEventKind.DISPLAY)
        assert e.reason.startswith(f"final {flag}")


def test_merge_drawers_marks_the_survivor() -> None:
    """The drawer with the committed edge survives and gets the temp_merged_drawer origin."""
    st = build(make_state(merge_drawers=True))
    final_adjust.apply(st, 9, FrameRecords())
    assert st.nodes["C-d1"].origin == "temp_merged_drawer"
    assert st.nodes["C-d1"].obs_count == 3 + 2 + 1


def test_nothing_when_off() -> None:
    """Every flag off (the default): no change, no event, no display."""
    st = build(make_state())
    before = graph(st)
    rec = FrameRecords()
    final_adjust.apply(st, 9, rec)
    assert graph(st) == before and not rec.node_events and not rec.edge_events
    assert st.final_display is None
    assert not any(getattr(FinalAdjustConfig(), f) for f in final_adjust._FLAGS)
    assert FinalAdjustConfig().realtime is False


def test_push_caps_changes_only_the_display() -> None:
    """A cap 1 cm from its bottle is shown 5 cm away along the bottle → cap direction; boxes stay."""
    st = build(make_state(push_caps=True))
    T = np.eye(4)
    T[:3, 3] = (1.0, 2.0, 3.0)
    st.poses.add_keyframe(1, 1, np.eye(4), T)
    cap = st.nodes["U-c1"]
    pts = np.array([[-1.0, -1.99, -2.0], [-1.0, -1.99, -2.0]])  # world (0, 0.01, 1) in keyframe 1
    make_stable(cap, local_geom(1, pts))
    rec = FrameRecords()
    final_adjust.apply(st, 9, rec)
    (ev,) = rec.node_events
    assert (ev.node_id, ev.kind, ev.kf_id) == ("U-c1", NodeEventKind.DISPLAY, 1)
    assert "0.010 m from bottle O-bottle" in ev.reason
    plain = snapshot(st, 9, 0, 1, final=True)
    shown = final_adjust.display_snapshot(st, plain)
    a = {n.node_id: n for n in plain.nodes}
    b = {n.node_id: n for n in shown.nodes}
    np.testing.assert_allclose(b["U-c1"].centroid_world, (0.0, 0.05, 1.0), atol=1e-12)
    np.testing.assert_allclose(b["U-c1"].centroid_anchor, (-1.0, -1.95, -2.0), atol=1e-12)
    assert b["U-c1"].box_min_world == a["U-c1"].box_min_world
    assert b["U-c1"].box_min_anchor == a["U-c1"].box_min_anchor
    assert all(b[k] is a[k] for k in a if k != "U-c1")  # the far cap U-c2 and every other node unchanged
    assert shown.edges == plain.edges


def test_display_pointcloud_centroids() -> None:
    """A node whose anchor centroid is not the mean of its points is shown at the mean; others are not."""
    st = build(make_state(display_pointcloud_centroids=True))
    pts = np.array([[0.0, 0.0, 1.0], [0.2, 0.0, 1.0], [0.4, 0.0, 1.0]])
    make_stable(st.nodes["O-cup"], local_geom(0, pts, centroid=(0.1, 0.0, 1.0)))
    make_stable(st.nodes["O-mug"], local_geom(0, pts))  # its centroid is already the mean
    rec = FrameRecords()
    final_adjust.apply(st, 9, rec)
    assert [(e.node_id, e.kind) for e in rec.node_events] == [("O-cup", NodeEventKind.DISPLAY)]
    assert "moved 0.1000 m" in rec.node_events[0].reason
    shown = {n.node_id: n for n in final_adjust.display_snapshot(st, snapshot(st, 9, 0, 0, final=True)).nodes}
    np.testing.assert_allclose(shown["O-cup"].centroid_world, (0.2, 0.0, 1.0))
    np.testing.assert_allclose(shown["O-cup"].centroid_anchor, (0.2, 0.0, 1.0))


def test_drop_unsupported_edges_keeps_cabinet_aggregate_edges() -> None:
    """An edge into a cabinet aggregate has no posterior behind it and is kept."""
    st = make_state(drop_unsupported_edges=True)
    add_node(st, "O-agg-000000-00", Role.O, "cabinet", origin="aggregate")
    add_node(st, "C-x", Role.C, "drawer")
    st.edges.upsert_local(edge("C-x", "O-agg-000000-00", EdgeType.OC, status=EdgeStatus.COMMITTED))
    final_adjust.apply(st, 9, FrameRecords())
    assert "C-x" in st.edges.local


def test_runs_at_flush_and_with_realtime_at_keyframes() -> None:
    """flush always applies the enabled clean-ups; commit_keyframe only with map.final.realtime."""
    fin = FrameInput(5, 5000, 0, 0, np.eye(4), CAMERA, [], (), (), (), {}, False)
    for realtime in (False, True):
        st = build(make_state(drop_labels=True, dropped_labels=("towel",), realtime=realtime))
        commit_keyframe(st, fin, FrameRecords())
        assert ("O-towel" not in st.nodes) is realtime
        flush(st, 9, 0, FrameRecords())
        assert "O-towel" not in st.nodes


def test_merge_drawers_keeps_cabinet_groups_pointing_at_the_survivor() -> None:
    """With cabinet aggregation on, a merged drawer's group membership moves to the survivor."""
    from fslam.map.cabinet import CabinetGroup, CabinetState

    st = build(make_state(merge_drawers=True))
    st.cfg = replace(st.cfg, cabinet=CabinetConfig(enabled=True))
    st.cabinet = CabinetState(
        groups={"O-agg-000000-00": CabinetGroup("O-agg-000000-00", 0, {"C-d2"}, {"C-d2"})}
    )
    final_adjust.apply(st, 9, FrameRecords())
    g = st.cabinet.groups["O-agg-000000-00"]
    assert g.members == {"C-d1"} and g.seeded == {"C-d1"}
