"""Local relations: the support u_t, the posterior r_t, tentative, low-shot and committed edges."""

from __future__ import annotations

import pytest

from fslam.map.config import EvidenceMode
from fslam.map.local_edges import update_local_posteriors
from fslam.map.state import FrameRecords
from fslam.msgs import EdgeEventKind, EdgeRetention, EdgeStatus, EdgeType, Role
from tests.map.local_helpers import (
    Scene,
    evidence,
    frame_input,
    frame_obs,
    make_obs,
    make_state,
    r_of,
    u_of,
    update_for,
)


def _handle_between_two_drawers(**local: object) -> Scene:
    s = Scene(make_state(**local))
    s.node("U1", Role.U, "handle", allowed=("drawer",))
    s.node("C1", Role.C, "drawer")
    s.node("C2", Role.C, "drawer")
    return s


def test_u_is_the_max_eta_over_observations_of_a_node_pair() -> None:
    """Two observations of one handle node: u_t is the larger η; invalid evidence is ignored."""
    state = make_state()
    s = Scene(state)
    s.node("U1", Role.U, "handle")
    s.node("C1", Role.C, "drawer")
    s.node("C2", Role.C, "drawer")
    s.node("O1", Role.O, "table")
    kw = {"allowed": ("drawer",)}
    fos = [
        frame_obs(make_obs(0, "handle", Role.U, **kw), "U1"),
        frame_obs(make_obs(5, "handle", Role.U, **kw), "U1"),
        frame_obs(make_obs(1, "drawer", Role.C), "C1"),
        frame_obs(make_obs(2, "drawer", Role.C), "C2"),
        frame_obs(make_obs(3, "drawer", Role.C), ""),  # unmatched
        frame_obs(make_obs(7, "table", Role.O), "O1"),
    ]
    evid = [
        evidence(5, 1, EdgeType.CU, eta=0.7),
        evidence(0, 1, EdgeType.CU, eta=0.3),
        evidence(0, 2, EdgeType.CU, eta=0.4),
        evidence(0, 3, EdgeType.CU, eta=0.9),  # parent not matched to a node
        evidence(0, 5, EdgeType.CU, eta=0.9),  # both endpoints are U1
        evidence(0, 1, EdgeType.OC, eta=0.95),  # wrong type for a U child
        evidence(0, 7, EdgeType.OU, eta=0.99),  # table is not an allowed parent label
        evidence(0, 2, EdgeType.CU, eta=0.8, gate=0),  # δ = 0
    ]
    rec = FrameRecords()
    update_local_posteriors(state, frame_input(0, fos, evid), rec)
    upd = update_for(rec, "U1")
    assert upd.parents == ("C1", "C2")
    assert u_of(upd, "C1") == pytest.approx(0.7)
    assert u_of(upd, "C2") == pytest.approx(0.4)
    assert r_of(upd, "C1") == pytest.approx(0.7)
    assert upd.top1 == "C1" and upd.latest_margin == pytest.approx(0.3)


@pytest.mark.parametrize(
    ("decay", "expected"),
    [(1.0, [0.5, 0.8, 1.0, 1.0]), (0.95, [0.5, 0.775, 0.93625, 0.8894375])],
)
def test_r_is_the_sum_of_u_or_its_decayed_sum(decay: float, expected: list[float]) -> None:
    """r_t = Σ u_s with decay 1; Σ 0.95^(t−s) u_s with 0.95, decaying in a frame without evidence too."""
    s = _handle_between_two_drawers(decay=decay)
    got = []
    for f, eta in enumerate([0.5, 0.3, 0.2, None]):
        rec = s.step(f, {("U1", "C1"): eta} if eta is not None else {})
        got.append(r_of(update_for(rec, "U1"), "C1"))
    assert got == pytest.approx(expected)


def test_ambiguous_handle_commits_to_the_right_parent_at_the_next_keyframe() -> None:
    """Frame 0 prefers the wrong drawer; five clear frames make the right one commit at the next keyframe."""
    s = _handle_between_two_drawers()
    rec0 = s.step(0, {("U1", "C1"): 0.45, ("U1", "C2"): 0.5}, keyframe=True)
    assert update_for(rec0, "U1").top1 == "C2"
    assert s.edge_of("U1") is None
    for f in range(1, 5):
        s.step(f, {("U1", "C1"): 0.9, ("U1", "C2"): 0.1})
        assert s.edge_of("U1") is None or s.edge_of("U1").status is EdgeStatus.TENTATIVE
    s.step(5, {("U1", "C1"): 0.9, ("U1", "C2"): 0.1}, keyframe=True)
    e = s.edge_of("U1")
    assert (e.dst, e.status, e.committed_kf, e.last_update_source) == (
        "C1",
        EdgeStatus.COMMITTED,
        1,
        "stable_commit",
    )
    assert [ev.dst for ev in s.events(EdgeEventKind.COMMIT)] == ["C1"]
    assert s.state.competition[("C1", "C2")] == 6


def test_no_commit_while_the_last_three_frame_indices_lack_evidence() -> None:
    """A frame without evidence (the handle is seen) keeps commits off until 3 consecutive frames again."""
    s = _handle_between_two_drawers()
    for f in range(4):
        s.step(f, {("U1", "C1"): 0.9})
    rec4 = s.step(4, {}, keyframe=True)
    upd = update_for(rec4, "U1")
    assert u_of(upd, "C1") == 0.0 and not upd.stable and not upd.commit_ready
    s.step(5, {("U1", "C1"): 0.9})
    s.step(6, {("U1", "C1"): 0.9}, keyframe=True)
    assert s.edge_of("U1").status is EdgeStatus.TENTATIVE
    s.step(7, {("U1", "C1"): 0.9}, keyframe=True)
    assert s.edge_of("U1").status is EdgeStatus.COMMITTED
    assert s.edge_of("U1").committed_kf == 2


def test_latest_margin_rule_blocks_a_commit_in_an_ambiguous_frame() -> None:
    """A large r_t margin is not enough when this frame's margin is below stable_margin / 3."""
    s = _handle_between_two_drawers()
    for f in range(3):
        s.step(f, {("U1", "C1"): 0.9})
    rec = s.step(3, {("U1", "C1"): 0.6, ("U1", "C2"): 0.4}, keyframe=True)
    upd = update_for(rec, "U1")
    assert upd.margin > 1.5 and upd.latest_margin == pytest.approx(0.2)
    assert upd.stable_parent == "C1" and not upd.stable and not upd.commit_ready
    assert s.edge_of("U1").status is EdgeStatus.TENTATIVE
    s.step(4, {("U1", "C1"): 0.9, ("U1", "C2"): 0.1}, keyframe=True)
    assert (s.edge_of("U1").dst, s.edge_of("U1").status) == ("C1", EdgeStatus.COMMITTED)


@pytest.mark.parametrize(("max_switches", "stable_frame"), [(1, 6), (0, 7)])
def test_switch_rules_delay_a_new_best_parent(max_switches: int, stable_frame: int) -> None:
    """A new top-1 needs the same best in the last 3 updates and at most max_switches in the last 4."""
    s = _handle_between_two_drawers(max_switches=max_switches)
    for f in range(3):
        s.step(f, {("U1", "C1"): 0.5})
    assert s.state.local_posteriors["U1"].stable_parent == "C1"
    f = 3
    while True:
        rec = s.step(f, {("U1", "C2"): 1.0})
        upd = update_for(rec, "U1")
        if f < stable_frame:
            assert upd.stable_parent == "C1" and not upd.stable, f  # sticky until C2 is stable
            if f == 5:
                assert upd.top1 == "C2" and upd.margin == pytest.approx(1.5)
        else:
            assert upd.stable_parent == "C2" and upd.stable
            break
        f += 1


def test_second_stable_parent_replaces_the_committed_edge_and_the_replacement_is_logged() -> None:
    """The stable parent is sticky; once another parent is stable, the child's single edge moves to it."""
    s = _handle_between_two_drawers()
    for f in range(5):
        s.step(f, {("U1", "C1"): 0.9}, keyframe=f == 4)
    assert (s.edge_of("U1").dst, s.edge_of("U1").status) == ("C1", EdgeStatus.COMMITTED)
    for f in range(5, 11):
        s.step(f, {("U1", "C2"): 1.0}, keyframe=f == 10)
    post = s.state.local_posteriors["U1"]
    assert post.core.top1 == "C2" and post.stable_parent == "C1"
    assert s.edge_of("U1").dst == "C1"
    assert any(e.dst == "C2" for e in s.events(EdgeEventKind.BLOCKED))  # tentative C2 lost to the commit
    s.step(11, {("U1", "C2"): 1.0}, keyframe=True)
    e = s.edge_of("U1")
    assert (e.dst, e.status, e.committed_kf) == ("C2", EdgeStatus.COMMITTED, 2)
    assert [x for x in s.state.edges.local.values() if x.src == "U1"] == [e]
    (rep,) = s.events(EdgeEventKind.REPLACE)
    assert rep.dst == "C2" and "stable_commit" in rep.reason and "replaces C1" in rep.reason


def test_tentative_edge_from_two_support_frames_expires_after_the_ttl() -> None:
    """Two support frames write a TTL edge stamped with the last evidence frame; it expires 8 frames later."""
    s = _handle_between_two_drawers()
    s.step(0, {("U1", "C1"): 0.6})
    assert s.edge_of("U1") is None
    s.step(1, {("U1", "C1"): 0.6})
    e = s.edge_of("U1")
    assert (e.dst, e.status, e.retention, e.last_seen_frame) == (
        "C1",
        EdgeStatus.TENTATIVE,
        EdgeRetention.TTL,
        1,
    )
    assert e.edge_id == "C-U:000001:0>1"
    for f in range(2, 10):
        s.step(f, {})
    assert s.edge_of("U1") is not None and s.edge_of("U1").last_seen_frame == 1
    rec = s.step(10, {})
    assert s.edge_of("U1") is None
    (exp,) = [x for x in rec.edge_events if x.kind is EdgeEventKind.EXPIRE]
    assert (exp.src, exp.dst, exp.status) == ("U1", "C1", EdgeStatus.REMOVED)


def test_lowshot_edge_from_one_strong_frame_is_kept_until_contradicted() -> None:
    """One selected frame writes an until_contradicted edge; the TTL never prunes it; a better parent does."""
    s = _handle_between_two_drawers()
    strong = {"eta": 0.8, "selected": True, "pass_thr": True, "contain": 0.95, "assign": 1.0}
    s.step(0, {("U1", "C1"): strong})
    e = s.edge_of("U1")
    assert (e.dst, e.status, e.retention, e.last_update_source) == (
        "C1",
        EdgeStatus.TENTATIVE,
        EdgeRetention.UNTIL_CONTRADICTED,
        "lowshot",
    )
    for f in range(1, 21):
        s.step(f, {}, seen=None if f % 2 else ["C1", "C2"])
    assert s.edge_of("U1").dst == "C1"
    assert not s.events(EdgeEventKind.EXPIRE)
    s.step(21, {("U1", "C2"): 0.9})
    assert s.edge_of("U1").dst == "C1"
    s.step(22, {("U1", "C2"): 0.9})
    e = s.edge_of("U1")
    assert (e.dst, e.retention) == ("C2", EdgeRetention.TTL)
    (rep,) = s.events(EdgeEventKind.REPLACE)
    assert "replaces C1" in rep.reason


def test_lowshot_needs_a_strong_status() -> None:
    """A single weak frame writes no low-shot edge."""
    s = _handle_between_two_drawers()
    s.step(0, {("U1", "C1"): {"eta": 0.8, "contain": 0.3}})
    assert s.edge_of("U1") is None


@pytest.mark.parametrize(
    ("carrier", "owner_modes", "parents"),
    [
        ({"eta": 0.8, "selected": True, "pass_thr": True, "assign": 1.0}, True, ("C1",)),
        ({"eta": 0.3}, True, ("O1",)),
        ({"eta": 0.8, "selected": True, "pass_thr": True, "assign": 1.0}, False, ("C1", "O1")),
    ],
)
def test_prefer_carrier_drops_the_fallback_object_when_a_viable_carrier_exists(
    carrier: dict[str, object], owner_modes: bool, parents: tuple[str, ...]
) -> None:
    """A viable carrier removes the fallback object from the posterior; a weak one leaves it the pool."""
    s = Scene(make_state(owner_modes=owner_modes))
    s.node(
        "U1",
        Role.U,
        "handle",
        allowed=("drawer", "dresser"),
        preferred=("drawer",),
        fallback=("dresser",),
        owner_mode="prefer_carrier",
    )
    s.node("C1", Role.C, "drawer")
    s.node("O1", Role.O, "dresser")
    s.step(0, {("U1", "O1"): 0.7}, seen=["U1", "O1"])
    post = s.state.local_posteriors["U1"]
    assert post.core.scores == pytest.approx({"O1": 0.7})
    assert post.fallback == ({"O1"} if owner_modes else set())
    rec = s.step(1, {("U1", "C1"): carrier, ("U1", "O1"): 0.7})
    upd = update_for(rec, "U1")
    assert upd.parents == parents
    assert tuple(sorted(post.core.scores)) == parents
    if parents == ("C1",):
        assert u_of(upd, "O1") == 0.0 and "O1" not in post.core.support_frames


def test_reference_evidence_score_and_owner_penalty() -> None:
    """u = 2·selected + mask + 0.5·contain + 0.2 + 0.5·G^p; −0.75 against another stable owner."""
    s = Scene(make_state(evidence=EvidenceMode.REFERENCE))
    s.node("U1", Role.U, "handle")
    s.node("C1", Role.C, "drawer", box=(50.0, 50.0, 200.0, 200.0))
    s.node("C2", Role.C, "drawer", box=(300.0, 300.0, 320.0, 320.0))
    good = {"selected": True, "mask": 0.8, "contain": 1.0, "pass_thr": True, "assign": 1.0}
    weak = {"contain": 0.2}
    for f in range(4):
        rec = s.step(f, {("U1", "C1"): good, ("U1", "C2"): weak})
        upd = update_for(rec, "U1")
        assert u_of(upd, "C1") == pytest.approx(2.0 + 0.8 + 0.5 + 0.2 + 0.5)
        # G^p of C2: no 2D overlap (0), the child centroid inside its world box (1)
        assert u_of(upd, "C2") == pytest.approx(0.0 if f == 3 else 0.1 + 0.2 + 0.25)
    assert s.state.local_posteriors["U1"].stable_parent == "C1"


def test_ablation_commits_the_best_single_frame_relation_and_flips() -> None:
    """w/o temporal edge posterior: each frame's best relation is committed at once, replacing the last."""
    s = _handle_between_two_drawers(temporal_posterior=False)
    rec = s.step(0, {("U1", "C1"): 0.6, ("U1", "C2"): 0.4})
    e = s.edge_of("U1")
    assert (e.dst, e.status, e.last_update_source) == ("C1", EdgeStatus.COMMITTED, "single_frame_commit")
    assert not s.state.local_posteriors and not rec.local_updates
    s.step(1, {("U1", "C1"): 0.3, ("U1", "C2"): 0.7})
    assert (s.edge_of("U1").dst, s.edge_of("U1").status) == ("C2", EdgeStatus.COMMITTED)
    assert len(s.state.edges.local) == 1
    (rep,) = s.events(EdgeEventKind.REPLACE)
    assert rep.dst == "C2" and "replaces C1" in rep.reason
    s.step(2, {})
    assert s.edge_of("U1").dst == "C2"
    assert not s.events(EdgeEventKind.TENTATIVE)


@pytest.mark.parametrize(("safeguards", "parent"), [(True, "C1"), (False, "O1")])
def test_recent_carrier_keeps_an_object_from_taking_the_unit(safeguards: bool, parent: str) -> None:
    """With owner modes and ownership arbitration, later O-U evidence does not replace a recent C-U edge."""
    s = Scene(make_state(owner_modes=safeguards, ownership_arbitration=safeguards))
    s.node("U1", Role.U, "handle")
    s.node("C1", Role.C, "drawer")
    s.node("O1", Role.O, "dresser")
    for f in range(2):
        s.step(f, {("U1", "C1"): 0.9})
    assert s.edge_of("U1").dst == "C1"
    for f in range(2, 5):
        s.step(f, {("U1", "O1"): 0.95}, seen=["U1", "O1"])
    e = s.edge_of("U1")
    assert (e.dst, e.edge_type) == (parent, EdgeType.CU if safeguards else EdgeType.OU)


def test_lowshot_leaves_a_committed_edge_of_the_same_parent_alone() -> None:
    """Once committed, later strong single frames do not turn the edge into an until_contradicted one."""
    s = _handle_between_two_drawers()
    for f in range(3):
        s.step(f, {("U1", "C1"): 0.9}, keyframe=f == 2)
    assert s.edge_of("U1").status is EdgeStatus.COMMITTED
    for f in range(3, 13):
        s.step(f, {}, seen=["C1", "C2"])
    n = len(s.events())
    s.step(13, {("U1", "C1"): {"eta": 0.9, "selected": True, "pass_thr": True, "assign": 1.0}})
    e = s.edge_of("U1")
    assert (e.status, e.retention) == (EdgeStatus.COMMITTED, EdgeRetention.TTL)
    assert e.last_update_source != "lowshot"
    assert len(s.events()) == n
