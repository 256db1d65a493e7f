"""Cabinet aggregation (mapper.md §11): members, seeds, adjacency, aggregates, claims, stale deletion."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np
import pytest

from fslam.map import cabinet
from fslam.map.association import associate
from fslam.map.config import CabinetConfig, MapConfig
from fslam.map.consolidation import merge_nodes
from fslam.map.graph import PersistentEdge
from fslam.map.local_edges import PairEvidence
from fslam.map.mapper import flush
from fslam.map.nodes import FrameObs, NodeTrack
from fslam.map.state import FrameInput, FrameRecords, MapState
from fslam.msgs import (
    EdgeEventKind,
    EdgeRetention,
    EdgeStatus,
    EdgeType,
    NodeEventKind,
    RelationEvidence,
    Role,
)
from tests.map.assoc_helpers import observation
from tests.map.geometry_helpers import local_geom, make_stable
from tests.map.local_helpers import CAMERA, evidence, make_obs

#: The frame's LLM result names a cabinet.
CABINET_RESULT = {"known_tags": ["cabinet", "refrigerator"]}

#: The cabinet detection's pixel box; the fronts below lie inside it unless said otherwise.
CAB_BOX = (100.0, 100.0, 500.0, 400.0)


def make_state(**cabinet_cfg: object) -> MapState:
    """Aggregation on (and the given overrides), keyframe 0 at the origin (world = its camera frame)."""
    cfg = MapConfig(cabinet=replace(CabinetConfig(enabled=True), **cabinet_cfg))
    st = MapState(cfg)
    st.poses.add_keyframe(0, 0, np.eye(4), np.eye(4))
    return st


def plate(lo: Sequence[float], hi: Sequence[float], n: int = 6) -> np.ndarray:
    """n³ grid points filling the box [lo, hi] (a thin box is a plane with a PCA normal)."""
    axes = [np.linspace(a, b, n) for a, b in zip(lo, hi, strict=True)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def front(state: MapState, node_id: str, label: str, lo: Sequence[float], hi: Sequence[float]) -> NodeTrack:
    """A stable carrier whose anchor (keyframe 0) is the box [lo, hi]."""
    node = NodeTrack(node_id=node_id, role=Role.C, label=label, first_seen_frame=0)
    make_stable(node, local_geom(0, plate(lo, hi)))
    state.nodes[node_id] = node
    return node


def seen(det: int, node_id: str, label: str, role: Role, box: tuple[float, float, float, float]) -> FrameObs:
    """A frame observation of ``node_id`` with a pixel box (its 3D geometry is not used here)."""
    o = make_obs(det, label, role, box=box)
    c = np.zeros(3)
    return FrameObs(o, c.reshape(1, 3), c, c, c, 0.0, node_id)


def frame(
    n: int,
    fos: list[FrameObs],
    evid: Sequence[RelationEvidence] = (),
    *,
    keyframe: int = -1,
    result: dict[str, object] | None = None,
) -> FrameInput:
    """Frame ``n`` (a keyframe when ``keyframe`` ≥ 0) with the cabinet result unless ``result`` is given."""
    return FrameInput(
        n,
        n * 1000,
        max(keyframe, 0),
        keyframe,
        np.eye(4),
        CAMERA,
        fos,
        tuple(evid),
        (),
        (),
        CABINET_RESULT if result is None else result,
        False,
    )


def two_drawers(state: MapState) -> list[FrameObs]:
    """Two drawer fronts side by side at depth 2 m (1 cm apart), both inside the cabinet detection."""
    front(state, "C-A", "drawer", (-0.5, 0.0, 2.0), (0.0, 0.2, 2.01))
    front(state, "C-B", "drawer", (0.01, 0.0, 2.0), (0.5, 0.2, 2.01))
    return [
        seen(0, "", "cabinet", Role.O, CAB_BOX),
        seen(1, "C-A", "drawer", Role.C, (110.0, 110.0, 290.0, 200.0)),
        seen(2, "C-B", "drawer", Role.C, (300.0, 110.0, 490.0, 200.0)),
    ]


def kinds(rec: FrameRecords, kind: NodeEventKind) -> list[str]:
    """The node ids of a frame's node events of one kind."""
    return [e.node_id for e in rec.node_events if e.kind is kind]


AGG = "O-agg-000000-00"


# --------------------------------------------------------------------------------------------------
# the aggregate


def test_two_adjacent_drawers_become_one_aggregate_with_two_part_of_edges() -> None:
    """Seeded, adjacent drawers: one group, one stable aggregate (mean centroid, union box), two commits."""
    st = make_state()
    rec = FrameRecords()
    cabinet.commit_keyframe(st, frame(0, two_drawers(st), keyframe=0), rec)
    agg = st.nodes[AGG]
    assert (agg.role, agg.label, agg.origin, agg.stable) == (Role.O, "cabinet", "aggregate", True)
    np.testing.assert_allclose(agg.box_min_world_est, [-0.5, 0.0, 2.0])
    np.testing.assert_allclose(agg.box_max_world_est, [0.5, 0.2, 2.01])
    np.testing.assert_allclose(
        agg.centroid_world_est, [0.0025, 0.1, 2.005]
    )  # mean of (-0.25, ...) and (0.255, ...)
    for m in ("C-A", "C-B"):
        e = st.edges.local[m]
        assert (e.dst, e.edge_type, e.status, e.relation_text) == (
            AGG,
            EdgeType.OC,
            EdgeStatus.COMMITTED,
            "part of",
        )
    assert kinds(rec, NodeEventKind.BIRTH) == [AGG]
    assert sorted(kinds(rec, NodeEventKind.CABINET_JOIN)) == ["C-A", "C-B"]
    assert [e.kind for e in rec.edge_events] == [EdgeEventKind.COMMIT, EdgeEventKind.COMMIT]


def test_part_of_edge_replaces_the_members_other_oc_edge_and_uses_the_llm_text() -> None:
    """The member's O-C edge to a standard cabinet node is replaced; the LLM's O-C text labels the edge."""
    st = make_state()
    fos = two_drawers(st)
    st.nodes["O-K"] = NodeTrack(node_id="O-K", role=Role.O, label="cabinet", first_seen_frame=0)
    old = PersistentEdge(
        "O-C:000000:1>0", "C-A", "O-K", EdgeType.OC, "", EdgeStatus.COMMITTED, EdgeRetention.TTL,
        0, 3, 2.0, 0, 0, "stable_commit", 1.0, 1.0, 3, 0,
    )  # fmt: skip
    st.edges.upsert_local(old)
    st.relation_texts[("O-C", "drawer", "cabinet")] = {"slides out of": 2}
    rec = FrameRecords()
    cabinet.commit_keyframe(st, frame(0, fos, keyframe=0), rec)
    assert st.edges.local["C-A"].dst == AGG
    assert st.edges.local["C-A"].relation_text == "slides out of"
    (rep,) = [e for e in rec.edge_events if e.kind is EdgeEventKind.REPLACE]
    assert rep.src == "C-A" and "replaces O-K" in rep.reason


def test_a_far_drawer_outside_the_cabinet_box_is_not_a_member() -> None:
    """A drawer 0.5 m away and outside the cabinet detection is neither seed nor adjacent."""
    st = make_state()
    fos = two_drawers(st)
    front(st, "C-F", "drawer", (1.0, 0.0, 2.0), (1.5, 0.2, 2.01))
    fos.append(seen(3, "C-F", "drawer", Role.C, (520.0, 110.0, 600.0, 200.0)))
    cabinet.commit_keyframe(st, frame(0, fos, keyframe=0), FrameRecords())
    assert st.cabinet.groups[AGG].members == {"C-A", "C-B"}
    assert "C-F" not in st.edges.local
    assert [n for n in st.nodes if n.startswith("O-agg")] == [AGG]


def test_a_touching_front_with_a_perpendicular_normal_is_not_a_member() -> None:
    """A side panel touching drawer B: the boxes are adjacent, the plane gate (90°) is not."""
    st = make_state()
    fos = two_drawers(st)
    front(st, "C-S", "drawer", (0.51, 0.0, 1.6), (0.515, 0.2, 2.01))
    fos.append(seen(3, "C-S", "drawer", Role.C, (520.0, 110.0, 600.0, 200.0)))  # outside: no seed
    rec = FrameRecords()
    cabinet.commit_keyframe(st, frame(0, fos, keyframe=0), rec)
    assert st.cabinet.groups[AGG].members == {"C-A", "C-B"}
    assert "C-S" not in st.edges.local
    # without the normals (not yet computed) the same panel is a pending pass, so it joins
    st2 = make_state()
    fos2 = two_drawers(st2)
    front(st2, "C-S", "drawer", (0.51, 0.0, 1.6), (0.515, 0.2, 2.01))
    cabinet.update_groups(st2, frame(0, fos2), FrameRecords())
    assert st2.cabinet.groups[AGG].members == {"C-A", "C-B", "C-S"}


def test_adjacency_gates() -> None:
    """Depth overlap and gap, planar overlap and gap, the plane gate; a missing normal passes."""
    cfg = CabinetConfig()
    a = (np.array([-0.5, 0.0, 2.0]), np.array([0.0, 0.2, 2.01]))
    c_a, c_b = np.array([-0.25, 0.1, 2.005]), np.array([0.25, 0.1, 2.005])
    z = np.array([0.0, 0.0, 1.0])
    near = (np.array([0.02, 0.0, 2.0]), np.array([0.5, 0.2, 2.01]))  # x gap 0.02 ≤ 0.025
    assert cabinet.adjacency(cfg, a, near, c_a, c_b)[0]
    assert "normal pending" in cabinet.adjacency(cfg, a, near, c_a, c_b)[1]
    assert cabinet.adjacency(cfg, a, near, c_a, c_b, z, z)[0]
    far = (np.array([0.03, 0.0, 2.0]), np.array([0.5, 0.2, 2.01]))  # x gap 0.03
    assert not cabinet.adjacency(cfg, a, far, c_a, c_b)[0]
    behind = (np.array([0.01, 0.0, 2.05]), np.array([0.5, 0.2, 2.06]))  # depth gap 0.04
    ok, why = cabinet.adjacency(cfg, a, behind, c_a, c_b)
    assert not ok and "depth" in why
    above = (np.array([-0.5, 0.21, 2.0]), np.array([0.0, 0.4, 2.01]))  # stacked: x overlap, y gap 0.01
    assert cabinet.adjacency(cfg, a, above, c_a, c_a + np.array([0.0, 0.2, 0.0]))[0]
    tilted = np.array([np.sin(np.radians(40)), 0.0, np.cos(np.radians(40))])
    ok, why = cabinet.adjacency(cfg, a, near, c_a, c_b, z, tilted)
    assert not ok and "normal angle 40.0°" in why
    ok, why = cabinet.adjacency(cfg, a, near, c_a, c_b + np.array([0.0, 0.0, 0.13]), z, z)
    assert not ok and "plane offset 0.130 m" in why


def test_plane_normal_and_quality() -> None:
    """PCA normal of a plate is its thin axis with quality near 1; a cube has quality near 0."""
    n, q = cabinet.plane_normal(plate((0, 0, 2.0), (0.5, 0.2, 2.01)))
    np.testing.assert_allclose(n, [0.0, 0.0, 1.0], atol=1e-9)
    assert q > 0.99
    _, q_cube = cabinet.plane_normal(plate((0, 0, 0), (1, 1, 1)))
    assert q_cube < 0.15
    assert cabinet.plane_normal(np.zeros((2, 3))) is None


def test_a_door_needs_validated_plane_support_to_be_committed() -> None:
    """A door without a plane normal (world geometry only) is a member but gets no edge."""
    st = make_state()
    fos = two_drawers(st)
    door = NodeTrack(node_id="C-D", role=Role.C, label="door", first_seen_frame=0)
    door.centroid_world_est = np.array([-0.25, 0.35, 2.005])
    door.box_min_world_est, door.box_max_world_est = np.array([-0.5, 0.21, 2.0]), np.array([0.0, 0.5, 2.01])
    door.diag_world_est = 0.5
    st.nodes["C-D"] = door
    fos.append(seen(3, "C-D", "door", Role.C, (110.0, 210.0, 290.0, 390.0)))
    rec = FrameRecords()
    cabinet.commit_keyframe(st, frame(0, fos, keyframe=0), rec)
    assert "C-D" in st.cabinet.groups[AGG].members
    assert "C-D" not in st.edges.local
    assert st.cabinet.groups[AGG].committed == {"C-A", "C-B"}
    # the same door as a stable plate in the drawers' plane is committed
    make_stable(door, local_geom(0, plate((-0.5, 0.21, 2.0), (0.0, 0.5, 2.01))))
    rec = FrameRecords()
    cabinet.commit_keyframe(st, frame(1, fos, keyframe=0), rec)
    assert st.edges.local["C-D"].dst == AGG


# --------------------------------------------------------------------------------------------------
# claims


def test_a_member_with_a_selected_non_cabinet_parent_is_excluded() -> None:
    """A drawer whose selected O-C 2D edge points at a refrigerator is claimed: no member, no edge."""
    st = make_state()
    fos = two_drawers(st)
    fos.append(seen(4, "", "refrigerator", Role.O, (280.0, 100.0, 520.0, 300.0)))
    ev = [evidence(2, 4, EdgeType.OC, selected=True, contain=0.6)]
    cabinet.commit_keyframe(st, frame(0, fos, ev, keyframe=0), FrameRecords())
    assert st.cabinet.groups[AGG].members == {"C-A"}
    assert "C-B" not in st.edges.local
    # a selected edge to the cabinet itself is no claim
    st2 = make_state()
    fos2 = two_drawers(st2)
    cabinet.commit_keyframe(
        st2, frame(0, fos2, [evidence(2, 0, EdgeType.OC, selected=True)], keyframe=0), FrameRecords()
    )
    assert st2.cabinet.groups[AGG].members == {"C-A", "C-B"}


@pytest.mark.parametrize("source", ["graph_edge", "posterior", "owner_label", "strong_oc_signal"])
def test_claim_sources_make_a_member_leave(source: str) -> None:
    """Each claim source of §11 removes a member from its group and its "part of" edge."""
    st = make_state()
    fos = two_drawers(st)
    cabinet.commit_keyframe(st, frame(0, fos, keyframe=0), FrameRecords())
    assert st.edges.local["C-B"].dst == AGG
    st.nodes["O-F"] = NodeTrack(node_id="O-F", role=Role.O, label="refrigerator", first_seen_frame=0)
    evid: list[RelationEvidence] = []
    if source == "graph_edge":
        e = replace(st.edges.local["C-B"], dst="O-F", edge_id="O-C:000001:2>4", status=EdgeStatus.TENTATIVE)
        st.edges.local["C-B"] = e
    elif source == "posterior":
        from fslam.map.posterior import LocalParentPosterior

        post = LocalParentPosterior("C-B")
        for f in (0, 1):
            post.core.accumulate(f, {"O-F": 1.0}, 1.0)
        st.local_posteriors["C-B"] = post
    elif source == "owner_label":
        st.nodes["C-B"].owner_label = "refrigerator"
    else:
        fos.append(seen(4, "O-F", "refrigerator", Role.O, (280.0, 100.0, 520.0, 300.0)))
        evid = [evidence(2, 4, EdgeType.OC, contain=0.7)]
    rec = FrameRecords()
    cabinet.update_groups(st, frame(1, fos, evid), rec)
    (leave,) = [e for e in rec.node_events if e.kind is NodeEventKind.CABINET_LEAVE]
    assert leave.node_id == "C-B" and leave.other == AGG and source in leave.reason
    assert st.cabinet.groups[AGG].members == {"C-A"}
    if source != "graph_edge":
        assert "C-B" not in st.edges.local
        assert [e.kind for e in rec.edge_events] == [EdgeEventKind.REMOVE]


def test_claim_conflict_arbitration() -> None:
    """A member keeps its aggregate against cabinets and weak candidates; strong current evidence wins."""
    st = make_state()
    cabinet.commit_keyframe(st, frame(0, two_drawers(st), keyframe=0), FrameRecords())
    st.nodes["O-K"] = NodeTrack(node_id="O-K", role=Role.O, label="cupboard", first_seen_frame=0)
    st.nodes["O-F"] = NodeTrack(node_id="O-F", role=Role.O, label="refrigerator", first_seen_frame=0)
    st.last_frame = 5
    weak = PairEvidence("O-F", EdgeType.OC, 5, 2, 4, contain=0.3)
    strong = PairEvidence("O-F", EdgeType.OC, 5, 2, 4, contain=0.3, selected=True)
    old = PairEvidence("O-F", EdgeType.OC, 4, 2, 4, selected=True)
    assert "is a cabinet" in cabinet.claim_conflict(st, "C-B", "O-K", strong)
    assert "no strong current evidence" in cabinet.claim_conflict(st, "C-B", "O-F", weak)
    assert "no strong current evidence" in cabinet.claim_conflict(st, "C-B", "O-F", old)
    assert cabinet.claim_conflict(st, "C-B", "O-F", strong) == ""
    assert cabinet.claim_conflict(st, "C-B", AGG, None) == ""
    off = MapState(MapConfig())
    off.edges, off.nodes = st.edges, st.nodes
    assert cabinet.claim_conflict(off, "C-B", "O-K", None) == ""


# --------------------------------------------------------------------------------------------------
# life cycle


def test_stale_aggregate_is_deleted() -> None:
    """When its members are gone, the aggregate and its edges go at the next keyframe."""
    st = make_state()
    fos = two_drawers(st)
    cabinet.commit_keyframe(st, frame(0, fos, keyframe=0), FrameRecords())
    for m in ("C-A", "C-B"):
        st.nodes[m].owner_label = "oven"  # a claim on both
    rec = FrameRecords()
    cabinet.commit_keyframe(st, frame(1, fos, keyframe=0), rec)
    assert AGG not in st.nodes
    (d,) = [e for e in rec.node_events if e.kind is NodeEventKind.DELETE]
    assert d.node_id == AGG and "cabinet_stale" in d.reason
    assert "C-A" not in st.edges.local and "C-B" not in st.edges.local
    assert AGG not in st.cabinet.groups


def test_unseeded_components_form_no_group_and_no_trigger_does_nothing() -> None:
    """Adjacent drawers outside every cabinet box form no group; a frame without a cabinet tag is skipped."""
    st = make_state()
    fos = [fo for fo in two_drawers(st) if fo.node_id]
    cabinet.commit_keyframe(st, frame(0, fos, keyframe=0), FrameRecords())
    assert st.cabinet.groups == {}
    st2 = make_state()
    fos2 = two_drawers(st2)
    rec = FrameRecords()
    cabinet.update_groups(
        st2, frame(0, fos2, result={"known_tags": ["oven"], "present": [{"object": "oven"}]}), rec
    )
    assert st2.cabinet is None and not rec.node_events
    present = {"present": [{"object": "Cabinet"}]}
    assert cabinet.triggered(CabinetConfig(), present)


def test_groups_merge_when_their_members_become_adjacent() -> None:
    """Two groups seeded apart merge into the older one once their fronts touch; the younger aggregate goes."""
    st = make_state()
    front(st, "C-A", "drawer", (-0.5, 0.0, 2.0), (0.0, 0.2, 2.01))
    far = front(st, "C-B", "drawer", (0.3, 0.0, 2.0), (0.8, 0.2, 2.01))
    a = seen(1, "C-A", "drawer", Role.C, (110.0, 110.0, 290.0, 200.0))
    b = seen(2, "C-B", "drawer", Role.C, (300.0, 110.0, 490.0, 200.0))
    cab = seen(0, "", "cabinet", Role.O, CAB_BOX)
    cabinet.commit_keyframe(st, frame(0, [cab, a], keyframe=0), FrameRecords())
    cabinet.commit_keyframe(st, frame(1, [cab, b], keyframe=0), FrameRecords())
    assert sorted(st.cabinet.groups) == [AGG, "O-agg-000001-00"]
    assert st.edges.local["C-B"].dst == "O-agg-000001-00"
    make_stable(far, local_geom(0, plate((0.01, 0.0, 2.0), (0.5, 0.2, 2.01))))
    rec = FrameRecords()
    cabinet.commit_keyframe(st, frame(2, [cab, a, b], keyframe=0), rec)
    (m,) = [e for e in rec.node_events if e.kind is NodeEventKind.CABINET_MERGE]
    assert (m.node_id, m.other) == (AGG, "O-agg-000001-00")
    assert "O-agg-000001-00" not in st.nodes and sorted(st.cabinet.groups) == [AGG]
    assert st.edges.local["C-B"].dst == AGG


def test_follow_merges_and_flush() -> None:
    """A merged member is replaced by its survivor; flush keeps the aggregate and refreshes it."""
    st = make_state()
    fos = two_drawers(st)
    cabinet.commit_keyframe(st, frame(0, fos, keyframe=0), FrameRecords())
    rec = FrameRecords()
    front(st, "C-Z", "drawer", (0.01, 0.0, 2.0), (0.5, 0.2, 2.01))
    merge_nodes(st, "C-Z", "C-B", 1, "test", rec)
    cabinet.follow_merges(st, rec)
    g = st.cabinet.groups[AGG]
    assert g.members == {"C-A", "C-Z"} and "C-Z" in g.seeded and "C-Z" in g.committed
    rec = FrameRecords()
    flush(st, 2, 0, rec)
    assert AGG in st.nodes
    assert [e.kind for e in rec.node_events if e.node_id == AGG] == []  # geometry unchanged


def test_association_never_matches_an_aggregate() -> None:
    """A cabinet observation where an aggregate sits is born as a new node, not matched to it."""
    st = make_state()
    cabinet.commit_keyframe(st, frame(0, two_drawers(st), keyframe=0), FrameRecords())
    fo = observation(0, Role.O, "cabinet", (0.0, 0.1, 2.005), (1.0, 0.2, 0.01))
    rec = FrameRecords()
    associate(st, FrameInput(1, 1000, 0, -1, np.eye(4), CAMERA, [fo], (), (), (), {}, False), rec)
    (r,) = rec.assoc_records
    assert r.outcome.value == "new" and r.node_id != AGG
    assert st.nodes[AGG].obs_count == 0


def test_off_by_default() -> None:
    """With map.cabinet off nothing runs and no state is made."""
    st = MapState(MapConfig())
    st.poses.add_keyframe(0, 0, np.eye(4), np.eye(4))
    fos = two_drawers(st)
    rec = FrameRecords()
    cabinet.update_groups(st, frame(0, fos), rec)
    cabinet.commit_keyframe(st, frame(0, fos, keyframe=0), rec)
    assert st.cabinet is None and not rec.node_events and not rec.edge_events
    assert CabinetConfig().enabled is False
