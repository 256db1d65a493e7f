"""Consolidation: node quality, duplicate merges and their rewiring, the carrier gate, orphan pruning, purges."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from fslam.map import consolidation
from fslam.map.consolidation import (
    consolidate,
    delete_node,
    merge_nodes,
    node_quality,
    pair_geometry,
    prune_orphans,
    purge_labels,
    survivor_order,
)
from fslam.map.nodes import AnchorGeom
from fslam.map.posterior import LocalParentPosterior, RemotePairPosterior
from fslam.map.state import BacklogEntry, FrameRecords, MapState
from fslam.msgs import EdgeEventKind, EdgeStatus, EdgeType, NodeEventKind, Role
from tests.map.remote_helpers import add_node, edge, make_state

RKEY = "light switch|controls|chair"


def _geom(kf_id: int, n_points: int, *, n_local: int = 10, border: bool = False) -> AnchorGeom:
    pts = np.zeros((n_local, 3))
    return AnchorGeom(kf_id, pts, np.zeros(3), np.zeros(3), np.ones(3) * 0.1, 0.2, n_points, border, 0.5)


def _local_posterior(
    child: str, scores: dict[str, float], frames: dict[str, list[int]]
) -> LocalParentPosterior:
    lp = LocalParentPosterior(child)
    lp.core.scores.update(scores)
    lp.core.support_frames.update({k: list(v) for k, v in frames.items()})
    lp.core.rank()
    return lp


# --------------------------------------------------------------------------------------------------
# quality


def test_node_quality_world_box_node() -> None:
    """0.5 box + 0.002·100 candidate points + 0.2·10 + 0.1·3 + 0.4 view + 2·1 + 0.3·1 + 1.5 = 7.2."""
    state = make_state()
    n = add_node(state, "N", Role.O, "chair", frames=range(12), best_view=0.4)
    n.visible_count = 3
    n.candidate = _geom(99, 100, border=True)  # keyframe 99 unknown and border-touched: not a geometry source
    add_node(state, "X", Role.U, "light switch")
    add_node(state, "Y", Role.U, "handle")
    state.edges.upsert_remote(
        edge("X", "N", EdgeType.REMOTE, status=EdgeStatus.COMMITTED, relation="controls")
    )
    state.edges.upsert_local(edge("Y", "N", EdgeType.OU))
    assert node_quality(state, n) == pytest.approx(7.2)


def test_node_quality_stable_fused_node() -> None:
    """3.5 fused + 1 stable + 0.005·1500 (capped) + 0.003·20 fused points + 0.2 + 0.1 (one observation)."""
    state = make_state()
    state.poses.add_keyframe(0, 0, np.eye(4), np.eye(4))
    n = add_node(state, "N", Role.O, "chair", frames=(0,))
    n.stable = n.fused = True
    n.anchor = _geom(0, 2000, n_local=20)
    assert node_quality(state, n) == pytest.approx(3.5 + 1.0 + 7.5 + 0.06 + 0.2 + 0.1)


# --------------------------------------------------------------------------------------------------
# survivor order


def test_survivor_order() -> None:
    """Committed edge, then stable geometry, then a quality gap ≥ 0.5, then observations, then birth."""
    state = make_state()
    a = add_node(state, "A", Role.O, "chair", frames=range(6))
    b = add_node(state, "B", Role.O, "chair", frames=range(10, 13))
    assert survivor_order(state, a, b) == (a, b)  # quality gap 0.9 (more observations)
    add_node(state, "S", Role.U, "light switch")
    state.edges.upsert_remote(
        edge("S", "B", EdgeType.REMOTE, status=EdgeStatus.COMMITTED, relation="controls")
    )
    assert survivor_order(state, a, b) == (b, a)  # B has a committed edge
    state.edges.remote.clear()
    b.stable = True
    assert survivor_order(state, a, b) == (b, a)
    b.stable = False
    c = add_node(state, "C", Role.O, "chair", frames=(20, 21, 22, 23, 24))
    d = add_node(state, "D", Role.O, "chair", frames=(0, 1, 2, 3, 4, 5))
    assert survivor_order(state, c, d) == (d, c)  # gap 0.3 < 0.5: more observations
    e = add_node(state, "E", Role.O, "chair", frames=(2, 3, 4, 5, 6, 7))
    assert survivor_order(state, e, d) == (d, e)  # same counts: the earlier birth
    f = add_node(state, "F", Role.O, "chair", frames=(30, 31, 32), best_view=1.5)
    assert survivor_order(state, d, f) == (f, d)  # quality 2.9 vs 2.3 beats more observations


# --------------------------------------------------------------------------------------------------
# duplicates


def _duplicates(state: MapState, *, shared_frame: bool = False) -> None:
    """A (6 obs) and B (3 obs, later), 0.5 m chairs 5 cm apart (IoU 0.82), with edges on B."""
    add_node(state, "A", Role.O, "chair", half=0.25, frames=(0, 1, 2, 3, 4, 11 if shared_frame else 5))
    add_node(state, "B", Role.O, "chair", centroid=(0.05, 0.0, 0.0), half=0.25, frames=(10, 11, 12))
    add_node(state, "U", Role.U, "handle", frames=(10, 11, 12))
    add_node(state, "S", Role.U, "light switch", frames=(10, 11, 12))
    add_node(state, "Z", Role.O, "chair", centroid=(5.0, 0.0, 0.0), frames=(20,))
    state.edges.upsert_local(edge("U", "B", EdgeType.OU, edge_id="local:U>B"))
    state.edges.upsert_remote(
        edge("S", "B", EdgeType.REMOTE, relation="controls", edge_id="remote:000010:3>1")
    )
    state.local_posteriors["U"] = _local_posterior("U", {"B": 3.0, "A": 1.0}, {"B": [10, 11, 12], "A": [2]})
    post = RemotePairPosterior(RKEY, "controls", "light switch", "chair")
    post.core.scores[("S", "B")] = 5.0
    post.core.support_frames[("S", "B")] = [10, 11]
    post.core.rank()
    post.stable_pair = ("S", "B")
    post.origins[("S", "B")] = "remote:000010:3>1"
    state.remote_posteriors[RKEY] = post
    state.competition[("A", "B")] = 1
    state.competition[("B", "Z")] = 2
    state.backlog[RKEY] = [BacklogEntry(9, RKEY, "controls", "light switch", "chair", "", "B", 0.7)]
    state.recent_obs.append((12, {0: "B", 1: "U"}))


def test_duplicate_node_is_consolidated() -> None:
    """Never co-visible, IoU > 0.25, a competition count: B merges into A and every reference moves."""
    state = make_state()
    _duplicates(state)
    rec = FrameRecords()
    merges = consolidate(state, 12, rec)
    assert merges == [("A", "B", "iou_merge")]
    assert "B" not in state.nodes
    a = state.nodes["A"]
    assert a.obs_count == 9 and list(a.observed_frames) == [0, 1, 2, 3, 4, 5, 10, 11, 12]
    assert (a.first_seen_frame, a.last_seen_frame) == (0, 12)
    assert a.centroid_world_est is not None and np.allclose(a.centroid_world_est, 0.0)  # A's geometry kept

    assert state.edges.local["U"].dst == "A" and state.edges.local["U"].edge_id == "local:U>B"
    (r,) = state.edges.remote.values()
    assert (r.src, r.dst, r.edge_id) == ("S", "A", "remote:000010:3>1")
    lp = state.local_posteriors["U"]
    assert lp.core.scores == {"A": pytest.approx(4.0)}
    assert lp.core.support_frames["A"] == [2, 10, 11, 12]
    post = state.remote_posteriors[RKEY]
    assert post.stable_pair == ("S", "A") and post.core.scores == {("S", "A"): 5.0}
    assert post.origins == {("S", "A"): "remote:000010:3>1"}
    assert state.competition == {("A", "Z"): 2}
    assert state.backlog[RKEY][0].dst_node == "A"
    assert state.recent_obs[-1][1] == {0: "A", 1: "U"}

    (ne,) = rec.node_events
    assert (ne.node_id, ne.kind, ne.other) == ("A", NodeEventKind.MERGE, "B")
    assert ne.reason.startswith("iou_merge")
    assert {(e.edge_id, e.kind, e.dst) for e in rec.edge_events} == {
        ("local:U>B", EdgeEventKind.REPLACE, "A"),
        ("remote:000010:3>1", EdgeEventKind.REPLACE, "A"),
    }


def test_covisible_duplicates_are_kept() -> None:
    """The same pair sharing one observed frame is never merged."""
    state = make_state()
    _duplicates(state, shared_frame=True)
    rec = FrameRecords()
    assert consolidate(state, 12, rec) == []
    assert {"A", "B"} <= set(state.nodes) and not rec.node_events


def test_distance_prune_same_role_only() -> None:
    """Low IoU but centroids closer than the smaller half-diagonal: same-role merge, cross-role kept."""
    state = make_state()
    add_node(state, "A", Role.O, "table", half=(1.0, 0.05, 1.0), frames=(0, 1, 2))
    add_node(state, "B", Role.O, "table", half=(0.05, 1.0, 1.0), frames=(5,))
    state.competition[("A", "B")] = 1
    assert consolidate(state, 5, FrameRecords()) == [("A", "B", "distance_prune")]
    state = make_state()
    add_node(state, "A", Role.O, "table", half=(1.0, 0.05, 1.0), frames=(0, 1, 2))
    add_node(state, "B", Role.C, "table top", half=(0.05, 1.0, 1.0), frames=(5,))
    state.competition[("A", "B")] = 1
    assert consolidate(state, 5, FrameRecords()) == []


def test_consolidation_disabled_and_zero_count() -> None:
    """No ledger count, or the switch off: nothing merges."""
    state = make_state(consolidation={"enabled": False})
    _duplicates(state)
    assert consolidate(state, 12, FrameRecords()) == []
    state = make_state()
    _duplicates(state)
    state.competition[("A", "B")] = 0
    assert consolidate(state, 12, FrameRecords()) == []


@pytest.mark.parametrize("role", [Role.C, Role.O])
def test_carrier_gate_refuses_distant_cc_merge(role: Role) -> None:
    """1 m boxes 0.45 m apart (IoU 0.38): merged as objects, refused as carriers (distance > 0.40 m)."""
    state = make_state()
    add_node(state, "A", role, "drawer", half=0.5, frames=range(6))
    add_node(state, "B", role, "drawer", centroid=(0.45, 0.0, 0.0), half=0.5, frames=(10, 11, 12))
    state.competition[("A", "B")] = 1
    merges = consolidate(state, 12, FrameRecords())
    assert merges == ([] if role is Role.C else [("A", "B", "iou_merge")])


@pytest.mark.parametrize(("evidence", "merged"), [(1.0, False), (0.0, True)])
def test_carrier_gate_loser_tentative_child(evidence: float, merged: bool) -> None:
    """A C-C loser with a tentative child edge that has evidence is not merged."""
    state = make_state()
    add_node(state, "A", Role.C, "drawer", half=0.2, frames=range(6))
    add_node(state, "B", Role.C, "drawer", centroid=(0.02, 0.0, 0.0), half=0.2, frames=(10, 11, 12))
    add_node(state, "K", Role.U, "knob", frames=(11,))
    state.edges.upsert_local(edge("K", "B", EdgeType.CU, evidence=evidence))
    state.competition[("A", "B")] = 1
    assert bool(consolidate(state, 12, FrameRecords())) is merged
    assert ("B" in state.nodes) is not merged


def test_merge_nodes_merges_child_posteriors_and_renames_parents() -> None:
    """The loser's own posterior merges into the survivor's; as a parent it is renamed; no self-parent."""
    state = make_state()
    add_node(state, "C1", Role.C, "door", frames=(0, 1))
    add_node(state, "C2", Role.C, "door", frames=(5,))
    add_node(state, "O1", Role.O, "fridge")
    add_node(state, "O2", Role.O, "cabinet")
    add_node(state, "K", Role.U, "handle")
    state.local_posteriors["C1"] = _local_posterior("C1", {"O1": 2.0}, {"O1": [0, 1]})
    state.local_posteriors["C2"] = _local_posterior(
        "C2", {"O1": 1.0, "O2": 1.5, "C1": 0.2}, {"O1": [5], "O2": [5]}
    )
    state.local_posteriors["K"] = _local_posterior("K", {"C2": 2.0, "C1": 1.0}, {"C2": [5], "C1": [1]})
    state.local_posteriors["K"].stable_parent = "C2"
    rec = FrameRecords()
    merge_nodes(state, "C1", "C2", 6, "test", rec)
    assert "C2" not in state.local_posteriors
    c1 = state.local_posteriors["C1"].core
    assert c1.scores == {"O1": pytest.approx(3.0), "O2": pytest.approx(1.5)}
    assert c1.support_frames["O1"] == [0, 1, 5]
    k = state.local_posteriors["K"]
    assert k.core.scores == {"C1": pytest.approx(3.0)} and k.stable_parent == "C1"
    assert rec.node_events[0].kind is NodeEventKind.MERGE


def test_merge_drops_remote_self_pair_and_keeps_stronger_edge() -> None:
    """A remote pair between survivor and loser vanishes; a clashing local edge keeps the stronger."""
    state = make_state()
    add_node(state, "A", Role.O, "lamp")
    add_node(state, "B", Role.O, "lamp")
    add_node(state, "P", Role.O, "table")
    add_node(state, "Q", Role.O, "desk")
    post = RemotePairPosterior("lamp|controls|lamp", "controls", "lamp", "lamp")
    post.core.scores[("A", "B")] = 3.0
    post.core.rank()
    post.stable_pair = ("A", "B")
    state.remote_posteriors[post.relation_key] = post
    state.edges.upsert_remote(edge("A", "B", EdgeType.REMOTE, relation="controls", edge_id="r"))
    state.edges.upsert_local(edge("A", "P", EdgeType.OC, support=5, edge_id="strong"))
    state.edges.upsert_local(edge("B", "Q", EdgeType.OC, support=1, edge_id="weak"))
    rec = FrameRecords()
    merge_nodes(state, "A", "B", 3, "test", rec)
    assert post.core.scores == {} and post.stable_pair is None
    assert not state.edges.remote
    assert state.edges.local["A"].edge_id == "strong"
    removed = {e.edge_id for e in rec.edge_events if e.kind is EdgeEventKind.REMOVE}
    assert removed == {"r", "weak"}


# --------------------------------------------------------------------------------------------------
# deletion, orphans, purges


def test_delete_node_removes_every_reference() -> None:
    """Edges, posteriors as child and as parent, remote pairs, ledgers, backlog and ring entries go."""
    state = make_state()
    _duplicates(state)
    state.local_posteriors["B"] = _local_posterior("B", {"Z": 1.0}, {"Z": [10]})
    state.frame_matches = {3: "B"}
    state.parent_competition[("B", "Z")] = 1
    rec = FrameRecords()
    delete_node(state, "B", 12, "test_delete", rec)
    assert "B" not in state.nodes
    assert all("B" not in (e.src, e.dst) for e in state.edges.edges())
    assert "B" not in state.local_posteriors
    assert "B" not in state.local_posteriors["U"].core.scores
    post = state.remote_posteriors[RKEY]
    assert post.core.scores == {} and post.stable_pair is None and not post.origins
    assert state.competition == {} and state.parent_competition == {}
    assert state.backlog[RKEY][0].dst_node == ""
    assert state.frame_matches == {} and state.recent_obs[-1][1] == {1: "U"}
    assert [(n.node_id, n.kind, n.reason) for n in rec.node_events] == [
        ("B", NodeEventKind.DELETE, "test_delete")
    ]
    assert {(e.edge_id, e.kind, e.status) for e in rec.edge_events} == {
        ("local:U>B", EdgeEventKind.REMOVE, EdgeStatus.REMOVED),
        ("remote:000010:3>1", EdgeEventKind.REMOVE, EdgeStatus.REMOVED),
    }


def _orphan_state(**orphan: object) -> MapState:
    state = make_state(consolidation=orphan)  # type: ignore[arg-type]
    u = add_node(state, "U", Role.U, "knob", frames=(5, 10))
    u.parent_competition_losses = 2
    u.last_loss_margin = 0.8
    u.last_loss_winner = "W"
    add_node(state, "W", Role.U, "knob", frames=range(12))
    add_node(state, "C", Role.C, "drawer")
    state.edges.upsert_local(edge("U", "C", EdgeType.CU, edge_id="local:U>C"))
    state.recent_obs.append((20, {}))
    return state


def test_orphan_unit_is_pruned() -> None:
    """Two losses, stale for 10 frames, margin 0.8, winner 2.1 better: deleted with its edge."""
    state = _orphan_state()
    rec = FrameRecords()
    assert prune_orphans(state, 20, rec) == ["U"]
    assert "U" not in state.nodes and "U" not in state.edges.local
    assert rec.node_events[0].kind is NodeEventKind.DELETE
    assert rec.node_events[0].reason.startswith("orphan_u_prune")
    assert [e.edge_id for e in rec.edge_events] == ["local:U>C"]


@pytest.mark.parametrize(
    "case", ["remote", "committed", "one_loss", "fresh", "small_margin", "off", "no_winner"]
)
def test_orphan_unit_is_kept(case: str) -> None:
    """Any failed condition keeps the unit."""
    state = _orphan_state(orphan_prune=case != "off")
    u = state.nodes["U"]
    if case == "remote":
        add_node(state, "L", Role.O, "lamp")
        state.edges.upsert_remote(edge("U", "L", EdgeType.REMOTE, relation="controls", support=1))
    elif case == "committed":
        state.edges.upsert_local(edge("U", "C", EdgeType.CU, status=EdgeStatus.COMMITTED))
    elif case == "one_loss":
        u.parent_competition_losses = 1
    elif case == "fresh":
        state.recent_obs.append((15, {}))
    elif case == "small_margin":
        u.last_loss_margin = 0.5
    elif case == "no_winner":
        del state.nodes["W"]
    assert prune_orphans(state, 20, FrameRecords()) == []
    assert "U" in state.nodes


def test_purge_skip_label() -> None:
    """A standard node with a skip label goes with its edges and posterior entries; aggregates stay."""
    state = make_state(skip_labels=("Cabinet",))
    add_node(state, "K", Role.O, "cabinet")
    add_node(state, "KA", Role.O, "cabinet", origin="aggregate")
    add_node(state, "D", Role.C, "drawer")
    add_node(state, "X", Role.O, "table")
    add_node(state, "S", Role.U, "light switch")
    state.edges.upsert_local(edge("D", "K", EdgeType.OC))
    state.local_posteriors["D"] = _local_posterior("D", {"K": 2.0, "X": 1.0}, {"K": [1], "X": [1]})
    key = "light switch|controls|cabinet"
    state.remote_posteriors[key] = RemotePairPosterior(key, "controls", "light switch", "cabinet")
    state.backlog[key] = [BacklogEntry(1, key, "controls", "light switch", "cabinet", "S", "", 0.8)]
    rec = FrameRecords()
    assert purge_labels(state, 3, rec) == ["K"]
    assert "K" not in state.nodes and "KA" in state.nodes
    assert not state.edges.local
    assert state.local_posteriors["D"].core.scores == {"X": 1.0}
    assert key not in state.remote_posteriors and key not in state.backlog
    assert rec.node_events[0].reason == "purge_label cabinet"


def test_cross_role_merge_drops_edges_whose_roles_no_longer_fit() -> None:
    """An O absorbed by a C (the IoU path): its carriers' O-C edges would read C → C and are removed."""
    state = make_state()
    add_node(state, "C1", Role.C, "drawer", frames=(0,))
    add_node(state, "O1", Role.O, "cabinet", frames=(5,))
    add_node(state, "C2", Role.C, "door", frames=(5,))
    add_node(state, "U1", Role.U, "handle", frames=(0,))
    state.edges.upsert_local(edge("C2", "O1", EdgeType.OC, edge_id="oc"))
    state.edges.upsert_local(edge("U1", "C1", EdgeType.CU, edge_id="cu"))
    rec = FrameRecords()
    merge_nodes(state, "C1", "O1", 6, "test", rec)
    assert "C2" not in state.edges.local  # C2 → C1 would be an O-C edge between two carriers
    assert state.edges.local["U1"].dst == "C1"  # untouched edges stay
    assert any(ev.edge_id == "oc" and ev.kind is EdgeEventKind.REMOVE for ev in rec.edge_events)


def _full_scan(state: MapState, frame: int) -> list[tuple[str, str, str]]:
    """Consolidation as its docstring states it, scanning the whole ledger in key order (O and U nodes)."""
    merged: dict[str, str] = {}
    visited: set[tuple[str, str]] = set()
    out = []

    def resolve(n: str) -> str:
        while n in merged:
            n = merged[n]
        return n

    for raw in sorted(state.competition):
        a, b = resolve(raw[0]), resolve(raw[1])
        key = (a, b) if a < b else (b, a)
        if a == b or key in visited or a not in state.nodes or b not in state.nodes:
            continue
        visited.add(key)
        if state.competition.get(key, 0) < 1:
            continue
        na, nb = state.nodes[key[0]], state.nodes[key[1]]
        if set(na.observed_frames) & set(nb.observed_frames):
            continue
        g = pair_geometry(na, nb)
        if g is None:
            continue
        if g.iou > state.cfg.consolidation.iou_merge:
            path = "iou_merge"
        elif na.role is nb.role and g.dist_m < g.half_diag_m:
            path = "distance_prune"
        else:
            continue
        s, lo = survivor_order(state, na, nb)
        merge_nodes(state, s.node_id, lo.node_id, frame, path, FrameRecords())
        merged[lo.node_id] = s.node_id
        out.append((s.node_id, lo.node_id, path))
    return out


@pytest.mark.parametrize("spatial", [True, False])
@pytest.mark.parametrize("seed", range(12))
def test_consolidation_visits_what_a_full_ledger_scan_visits(
    seed: int, spatial: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Random crowded maps (chains of merges, far nodes, nodes without a box or centroid, zero counts): the merges, in
    order, and the final ledger equal those of a plain scan of every ledger pair in key order."""
    rng = np.random.default_rng(seed)
    state = make_state()
    ids = []
    for k in range(70):
        role = Role.O if rng.random() < 0.6 else Role.U
        far = rng.random() < 0.2
        centroid = rng.uniform(-0.4, 0.4, 3) + (np.array([20.0 * (1 + k % 3), 0.0, 0.0]) if far else 0.0)
        frames = (int(rng.integers(0, 8)),) if rng.random() < 0.3 else (100 + k, 200 + k)
        n = add_node(
            state,
            f"N{k:02d}",
            role,
            "chair",
            centroid=centroid,
            half=rng.uniform(0.02, 0.3, 3),
            frames=frames,
        )
        u = rng.random()
        if u < 0.05:
            n.box_min_world_est = n.box_max_world_est = None
        elif u < 0.25:
            n.centroid_world_est = None  # a merge may give it the loser's: its geometry changes
        elif u < 0.6:
            n.centroid_world_est = centroid + rng.uniform(-0.4, 0.4, 3)  # the EMAs drift apart
        ids.append(n.node_id)
    for i in range(len(ids)):
        for j in range(i + 1, len(ids)):
            if rng.random() < 0.5:
                state.competition[(ids[i], ids[j])] = int(rng.integers(0, 4))
    # the pairs come from the spatial search, or from the pre-test of every ledger pair
    monkeypatch.setattr(consolidation, "_SPATIAL_PAIRS_PER_NODE", 0 if spatial else 10**9)
    expected_state = copy.deepcopy(state)
    expected = _full_scan(expected_state, 9)
    got = consolidate(state, 9, FrameRecords())
    assert len(expected) >= 3  # the case exercises chains of merges
    assert got == expected
    assert list(state.competition.items()) == list(expected_state.competition.items())
    assert sorted(state.nodes) == sorted(expected_state.nodes)
