"""Remote relations: the support ω, the pair posterior over frames, commits, backlog, tentative edges, templates."""

from __future__ import annotations

from dataclasses import replace

import pytest

from fslam.map.config import RemoteConfig
from fslam.map.remote import (
    commit_remote_edges,
    distance_prior,
    endpoint_maturity,
    relation_key,
    remote_support,
    tentative_distance_score,
)
from fslam.map.state import FrameRecords, MapState
from fslam.msgs import EdgeEventKind, EdgeStatus, EdgeType, Role
from tests.map.remote_helpers import (
    add_node,
    edge,
    frame_input,
    frame_obs,
    make_state,
    observe,
    remote_ev,
    run_remote_frame,
)

KEY = relation_key("light switch", "controls", "ceiling light")


def _commit(state: MapState, kf_id: int, frame: int) -> FrameRecords:
    rec = FrameRecords()
    commit_remote_edges(state, kf_id, frame, rec)
    return rec


def _switch_frame(state: MapState, frame: int, light: str, *, s_to: float = 0.8, new_kf_id: int = -1):
    """A frame observing the switch (det 0) and ``light`` (det 1) 0.75 m apart, with their candidate."""
    obs = [
        frame_obs(0, "light switch", Role.U, "S", (0.0, 0.0, 0.0)),
        frame_obs(1, "ceiling light", Role.O, light, (0.0, 0.75, 0.0), score=s_to),
    ]
    ev = remote_ev(0, 1, "light switch", "ceiling light", s_to=s_to)
    return frame_input(frame, obs, [ev], new_kf_id=new_kf_id)


# --------------------------------------------------------------------------------------------------
# ω and D_ρ


def test_remote_support_known_value() -> None:
    """ω = 1 + min(0.9, 0.6) + 0.35 + 0.35·(1.0 + 0.3)/2 + 0.45·D(0.75 m, controls) with D = 1."""
    cfg = RemoteConfig()
    w = remote_support(
        cfg, relation="controls", s_src=0.9, s_dst=0.6, covisible=True, m_src=1.0, m_dst=0.3, dist_m=0.75
    )
    assert w == pytest.approx(1.0 + 0.6 + 0.35 + 0.35 * 0.65 + 0.45 * 1.0)


@pytest.mark.parametrize(
    ("weight", "term"),
    [
        ("w_det", 1.0),
        ("w_conf", 0.6),
        ("w_cov", 1.0),
        ("w_mat", 0.65),
        ("w_dist", 1.0 - abs(0.5 - 0.75) / 0.85),
    ],
)
def test_each_lambda_term(weight: str, term: float) -> None:
    """Zeroing one λ removes exactly its term (λ × the term's value) from ω."""
    kw = {
        "relation": "controls",
        "s_src": 0.9,
        "s_dst": 0.6,
        "covisible": True,
        "m_src": 1.0,
        "m_dst": 0.3,
        "dist_m": 0.5,
    }
    cfg = RemoteConfig()
    full = remote_support(cfg, **kw)  # type: ignore[arg-type]
    without = remote_support(replace(cfg, **{weight: 0.0}), **kw)  # type: ignore[arg-type]
    assert full - without == pytest.approx(getattr(cfg, weight) * term)


def test_covisibility_term_off() -> None:
    """I_t = 0 removes λ_cov."""
    cfg = RemoteConfig()
    kw = {"relation": "x", "s_src": 0.5, "s_dst": 0.5, "m_src": 0.0, "m_dst": 0.0, "dist_m": None}
    on = remote_support(cfg, covisible=True, **kw)  # type: ignore[arg-type]
    off = remote_support(cfg, covisible=False, **kw)  # type: ignore[arg-type]
    assert on - off == pytest.approx(0.35)
    assert off == pytest.approx(1.0 + 0.5)


@pytest.mark.parametrize(
    ("relation", "d", "expected"),
    [
        ("mounted on", 0.09, 1.0 - 0.09 / 0.45),
        ("Attached_To", 0.2, 1.0 - 0.2 / 0.45),
        ("mounted to", 1.0, 0.0),
        ("controls", 0.75, 1.0),
        ("switches", 0.325, 0.5),
        ("provides power", 1.6, 0.0),
        ("provide power", 2.0, 0.0),
        ("control", 1.0, 1.0 - 0.25 / 0.85),
        ("press to turn on", 0.75, 0.5),
        ("press to turn on", 3.0, 0.0),
        ("controls", None, 0.0),
        ("mounted on", float("nan"), 0.0),
    ],
)
def test_distance_prior_branches(relation: str, d: float | None, expected: float) -> None:
    """Contact relations decay over 0.45 m, control ones peak at 0.75 m, others decay over 1.5 m."""
    assert distance_prior(RemoteConfig(), relation, d) == pytest.approx(expected)


def test_observed_omega_uses_observation_centroids_and_max_per_pair() -> None:
    """d comes from this frame's observation centroids (not the node EMAs); a pair keeps its best ω."""
    state = make_state()
    add_node(state, "S", Role.U, "light switch", centroid=(5.0, 0.0, 0.0))
    add_node(state, "L", Role.O, "ceiling light", centroid=(5.0, 9.0, 0.0))
    fin = _switch_frame(state, 0, "L")
    weak = remote_ev(0, 1, "light switch", "ceiling light", s_from=0.4, s_to=0.4)
    fin.remote = (weak, *fin.remote)
    rec = run_remote_frame(state, fin)
    post = state.remote_posteriors[KEY]
    # both nodes have world-box geometry: maturity 0.30 each; d = 0.75 m → D = 1
    expected = 1.0 + 0.8 + 0.35 + 0.35 * 0.30 + 0.45 * 1.0
    assert post.core.scores[("S", "L")] == pytest.approx(expected)
    assert post.origins[("S", "L")] == "remote:000000:0>1"
    (upd,) = [u for u in rec.remote_updates if u.source == "observed"]
    assert upd.relation_key == KEY
    assert upd.src_ids == ("S",) and upd.dst_ids == ("L",)
    assert upd.omega[0] == pytest.approx(expected)
    assert upd.top1 == 0 and upd.stable == -1


def test_candidate_needs_two_distinct_nodes_and_unblocked_labels() -> None:
    """Both detections on one node, or a skip label, give no ω."""
    state = make_state(skip_labels=("ceiling light",))
    add_node(state, "S", Role.U, "light switch")
    add_node(state, "L", Role.O, "ceiling light")
    run_remote_frame(state, _switch_frame(state, 0, "L"))
    assert KEY not in state.remote_posteriors
    state = make_state()
    add_node(state, "S", Role.U, "light switch")
    rec = run_remote_frame(state, _switch_frame(state, 0, "S"))
    assert not any(u.source == "observed" for u in rec.remote_updates)


# --------------------------------------------------------------------------------------------------
# confirmation over frames, competition, commit


def test_switch_light_confirmed_over_frames_and_committed_at_next_keyframe() -> None:
    """One frame of evidence is not enough; stable after two, committed at the keyframe that follows."""
    state = make_state()
    add_node(state, "S", Role.U, "light switch", frames=(0,))
    add_node(state, "L", Role.O, "ceiling light", centroid=(0.0, 0.75, 0.0), frames=(0,))
    run_remote_frame(state, _switch_frame(state, 0, "L", new_kf_id=0))
    assert state.remote_posteriors[KEY].stable_pair is None
    rec = _commit(state, 0, 0)
    assert not state.edges.remote and not rec.edge_events

    for n in ("S", "L"):
        observe(state, n, 1)
    run_remote_frame(state, _switch_frame(state, 1, "L"))
    assert state.remote_posteriors[KEY].stable_pair == ("S", "L")
    assert not any(e.status is EdgeStatus.COMMITTED for e in state.edges.remote.values())

    run_remote_frame(state, frame_input(2, new_kf_id=1))
    rec = _commit(state, 1, 2)
    (e,) = state.edges.remote.values()
    assert (e.src, e.dst, e.status, e.committed_kf) == ("S", "L", EdgeStatus.COMMITTED, 1)
    assert e.edge_type is EdgeType.REMOTE and e.relation_text == "controls"
    assert e.edge_id == "remote:000000:0>1"
    assert e.support_count == 2
    (ev,) = rec.edge_events
    assert ev.kind is EdgeEventKind.COMMIT and ev.reason == "remote_stable_commit"

    rec = _commit(state, 2, 3)
    assert rec.edge_events == []  # a refresh of a committed edge is no new event
    assert state.edges.remote[next(iter(state.edges.remote))].status is EdgeStatus.COMMITTED


def test_single_frame_never_commits() -> None:
    """Evidence in one frame only stays uncommitted over any number of keyframes."""
    state = make_state()
    add_node(state, "S", Role.U, "light switch")
    add_node(state, "L", Role.O, "ceiling light")
    run_remote_frame(state, _switch_frame(state, 0, "L", new_kf_id=0))
    for kf in range(4):
        run_remote_frame(state, frame_input(kf + 1, new_kf_id=kf + 1))
        _commit(state, kf + 1, kf + 1)
    assert not any(e.status is EdgeStatus.COMMITTED for e in state.edges.remote.values())


def test_two_lights_more_support_wins() -> None:
    """Three frames on light A beat one stronger frame on light B: only S→A is committed."""
    state = make_state()
    add_node(state, "S", Role.U, "light switch")
    add_node(state, "A", Role.O, "ceiling light")
    add_node(state, "B", Role.O, "ceiling light")
    for f in range(3):
        run_remote_frame(state, _switch_frame(state, f, "A", s_to=0.5))
    run_remote_frame(state, _switch_frame(state, 3, "B", s_to=1.0))
    post = state.remote_posteriors[KEY]
    w_a = 1.0 + 0.5 + 0.35 + 0.35 * 0.3 + 0.45
    w_b = 1.0 + 0.9 + 0.35 + 0.35 * 0.3 + 0.45
    assert post.core.scores[("S", "A")] == pytest.approx(3 * w_a)
    assert post.core.scores[("S", "B")] == pytest.approx(w_b)
    assert post.core.top1 == ("S", "A") and post.stable_pair == ("S", "A")
    _commit(state, 0, 3)
    assert [(e.src, e.dst) for e in state.edges.remote.values() if e.status is EdgeStatus.COMMITTED] == [
        ("S", "A")
    ]


def test_two_lights_margin_rule() -> None:
    """Both lights supported every frame, A by 0.3 more: no stable pair until the margin reaches 0.8."""
    state = make_state()
    add_node(state, "S", Role.U, "light switch")
    add_node(state, "A", Role.O, "ceiling light")
    add_node(state, "B", Role.O, "ceiling light")

    def both(frame: int):
        obs = [
            frame_obs(0, "light switch", Role.U, "S", (0.0, 0.0, 0.0)),
            frame_obs(1, "ceiling light", Role.O, "A", (0.0, 0.75, 0.0)),
            frame_obs(2, "ceiling light", Role.O, "B", (0.0, -0.75, 0.0)),
        ]
        evs = [
            remote_ev(0, 1, "light switch", "ceiling light", s_to=0.8),
            remote_ev(0, 2, "light switch", "ceiling light", s_to=0.5),
        ]
        return frame_input(frame, obs, evs)

    post = None
    for f, margin in ((0, 0.3), (1, 0.6)):
        run_remote_frame(state, both(f))
        post = state.remote_posteriors[KEY]
        assert post.core.margin == pytest.approx(margin)
        assert post.stable_pair is None
    _commit(state, 0, 1)
    assert all(e.status is not EdgeStatus.COMMITTED for e in state.edges.remote.values())
    run_remote_frame(state, both(2))
    assert post is not None and post.core.margin == pytest.approx(0.9)
    assert post.stable_pair == ("S", "A")
    _commit(state, 1, 2)
    assert [(e.src, e.dst) for e in state.edges.remote.values() if e.status is EdgeStatus.COMMITTED] == [
        ("S", "A")
    ]


# --------------------------------------------------------------------------------------------------
# tentative edges


def _mature_pair(state: MapState, *lights: str, dist: float = 1.0) -> None:
    add_node(state, "S", Role.U, "light switch", frames=range(9))
    for i, name in enumerate(lights):
        add_node(state, name, Role.O, "ceiling light", centroid=(0.0, dist, 0.1 * i), frames=range(9))


def test_endpoint_maturity_and_distance_score() -> None:
    """Maturity = 0.55·min(1, obs/6) + 0.35·min(1, span/8) + 0.2·[committed]; the distance score's branches."""
    state = make_state()
    n = add_node(state, "S", Role.U, "light switch", frames=(0, 2, 4))
    assert endpoint_maturity(state, n) == pytest.approx(0.55 * 0.5 + 0.35 * 0.5)
    add_node(state, "L", Role.O, "lamp")
    state.edges.upsert_remote(
        edge("S", "L", EdgeType.REMOTE, status=EdgeStatus.COMMITTED, relation="controls")
    )
    assert endpoint_maturity(state, n) == pytest.approx(0.55 * 0.5 + 0.35 * 0.5 + 0.2)
    cfg = RemoteConfig()
    assert tentative_distance_score(cfg, 0.0) == 0.5
    assert tentative_distance_score(cfg, 0.01) == 0.4
    assert tentative_distance_score(cfg, 1.5) == pytest.approx(0.75)
    assert tentative_distance_score(cfg, 4.5) == pytest.approx(0.25)
    assert tentative_distance_score(cfg, 6.5) == 0.0
    assert tentative_distance_score(cfg, None) == 0.0


def test_tentative_edge_written_for_mature_covisible_pair() -> None:
    """Support 1 with a large margin, mature endpoints seen together: a tentative TTL edge."""
    state = make_state()
    _mature_pair(state, "L")
    rec = run_remote_frame(state, _switch_frame(state, 8, "L"))
    (e,) = state.edges.remote.values()
    assert (e.src, e.dst, e.status) == ("S", "L", EdgeStatus.TENTATIVE)
    assert e.last_update_source == "remote_tentative" and e.edge_id == "remote:000008:0>1"
    assert [ev.kind for ev in rec.edge_events] == [EdgeEventKind.TENTATIVE]


@pytest.mark.parametrize("case", ["far", "immature", "option_off"])
def test_tentative_gates(case: str) -> None:
    """Each §9.3 gate alone blocks the tentative edge (the posterior is updated all the same)."""
    state = make_state(remote={"tentative": case != "option_off"})
    if case == "far":
        _mature_pair(state, "L", dist=7.0)
    elif case == "immature":
        add_node(state, "S", Role.U, "light switch", frames=(8,))
        add_node(state, "L", Role.O, "ceiling light", frames=(8,))
    else:
        _mature_pair(state, "L")
    run_remote_frame(state, _switch_frame(state, 8, "L"))
    assert KEY in state.remote_posteriors
    assert not state.edges.remote


def test_tentative_needs_recent_covisibility() -> None:
    """Without new evidence the top-1 pair is rewritten only while a shared frame is in the last 6."""
    state = make_state()
    _mature_pair(state, "L")
    run_remote_frame(state, _switch_frame(state, 8, "L"))
    assert len(state.edges.remote) == 1
    state.edges.remote.clear()
    run_remote_frame(state, frame_input(13))
    (e,) = state.edges.remote.values()
    assert (e.first_seen_frame, e.last_seen_frame) == (8, 13)
    state.edges.remote.clear()
    run_remote_frame(state, frame_input(14))
    assert not state.edges.remote


def test_tentative_replacement_and_committed_never_overwritten() -> None:
    """Another pair replaces the relation's tentative edge only with more support; commits stay."""
    state = make_state()
    _mature_pair(state, "A", "B")
    run_remote_frame(state, _switch_frame(state, 8, "A"))
    assert [(e.src, e.dst) for e in state.edges.remote.values()] == [("S", "A")]
    for f in (9, 10):
        observe(state, "S", f)
        observe(state, "B", f)
    rec = run_remote_frame(state, _switch_frame(state, 9, "B"))
    assert rec.edge_events == []  # a tie, margin 0: the tentative gate fails and S→A stays
    assert [(e.src, e.dst) for e in state.edges.remote.values()] == [("S", "A")]
    rec = run_remote_frame(state, _switch_frame(state, 10, "B"))
    assert [(e.src, e.dst) for e in state.edges.remote.values()] == [("S", "B")]
    kinds = {(ev.dst, ev.kind) for ev in rec.edge_events}
    assert kinds == {("A", EdgeEventKind.REMOVE), ("B", EdgeEventKind.REPLACE)}

    _commit(state, 0, 10)
    (committed,) = state.edges.remote.values()
    assert committed.status is EdgeStatus.COMMITTED
    observe(state, "S", 11)
    observe(state, "B", 11)
    rec = run_remote_frame(state, _switch_frame(state, 11, "B"))
    assert state.edges.remote[committed.remote_key()].status is EdgeStatus.COMMITTED
    assert not rec.edge_events


def test_tentative_edge_of_another_pair_kept_without_enough_lead() -> None:
    """A new top-1 with the same support and a margin below the edge's + 0.15 does not replace it."""
    state = make_state()
    _mature_pair(state, "A", "B")
    run_remote_frame(state, _switch_frame(state, 8, "A", s_to=0.4))
    (a_edge,) = state.edges.remote.values()
    observe(state, "S", 9)
    observe(state, "B", 9)
    rec = run_remote_frame(state, _switch_frame(state, 9, "B", s_to=1.0))
    post = state.remote_posteriors[KEY]
    assert post.core.top1 == ("S", "B") and post.core.margin == pytest.approx(0.5)
    assert list(state.edges.remote.values()) == [a_edge]
    assert rec.edge_events == []


# --------------------------------------------------------------------------------------------------
# backlog


def _switch_only(frame: int, *, s: float = 0.8):
    """A frame where the light's detection was dropped by the lift: det 1 has no observation."""
    obs = [frame_obs(0, "light switch", Role.U, "S", (0.0, 0.0, 0.0))]
    return frame_input(frame, obs, [remote_ev(0, 1, "light switch", "ceiling light", s_from=0.9, s_to=s)])


def test_backlog_resolved_once_a_unique_node_exists() -> None:
    """Evidence with an unmatched endpoint waits, then is injected at its original frame."""
    state = make_state()
    add_node(state, "S", Role.U, "light switch", frames=(5,))
    rec = run_remote_frame(state, _switch_only(5))
    (entry,) = state.backlog[KEY]
    assert (entry.frame, entry.src_node, entry.dst_node) == (5, "S", "")
    assert rec.backlog_resolved == [] and KEY not in state.remote_posteriors

    add_node(state, "L", Role.O, "ceiling light", frames=(6,))  # obs 1: not yet a candidate
    rec = run_remote_frame(state, frame_input(6))
    assert len(state.backlog[KEY]) == 1 and rec.backlog_resolved == []

    observe(state, "L", 7)
    rec = run_remote_frame(state, frame_input(7))
    assert rec.backlog_resolved == [KEY]
    assert KEY not in state.backlog
    post = state.remote_posteriors[KEY]
    assert post.core.scores[("S", "L")] == pytest.approx(0.8)
    assert post.core.support_frames[("S", "L")] == [5]
    assert post.origins[("S", "L")] == "remote:000005:0>1"
    (upd,) = rec.remote_updates
    assert upd.source == "backlog" and upd.omega[0] == pytest.approx(0.8)


def test_backlog_injection_floor_and_ambiguity() -> None:
    """A weak confidence injects 0.5; two candidate lights keep the entry unresolved."""
    state = make_state()
    add_node(state, "S", Role.U, "light switch", frames=(5,))
    add_node(state, "L1", Role.O, "ceiling light", frames=(1, 2))
    add_node(state, "L2", Role.O, "ceiling light", frames=(3, 4))
    rec = run_remote_frame(state, _switch_only(5, s=0.2))
    assert rec.backlog_resolved == [] and len(state.backlog[KEY]) == 1
    del state.nodes["L2"]
    rec = run_remote_frame(state, frame_input(6))
    assert rec.backlog_resolved == [KEY]
    assert state.remote_posteriors[KEY].core.scores[("S", "L1")] == pytest.approx(0.5)


def test_backlog_expires_after_ttl() -> None:
    """An ambiguous entry is kept for 200 frames and expires on the 201st."""
    state = make_state()
    add_node(state, "S", Role.U, "light switch", frames=(5,))
    add_node(state, "L1", Role.O, "ceiling light", frames=(1, 2))
    add_node(state, "L2", Role.O, "ceiling light", frames=(3, 4))
    run_remote_frame(state, _switch_only(5))
    rec = run_remote_frame(state, frame_input(205))
    assert rec.backlog_expired == 0 and len(state.backlog[KEY]) == 1
    rec = run_remote_frame(state, frame_input(206))
    assert rec.backlog_expired == 1 and not state.backlog
    assert KEY not in state.remote_posteriors


def test_backlog_bounds() -> None:
    """At most ``backlog_per_key`` per key; over the total, the oldest of the largest bucket goes."""
    state = make_state(remote={"backlog_per_key": 3, "backlog_total": 4})
    for f in range(5):
        run_remote_frame(state, frame_input(f, [], [remote_ev(0, 1, "light switch", "ceiling light")]))
    assert [e.frame for e in state.backlog[KEY]] == [2, 3, 4]
    fan = relation_key("light switch", "controls", "fan")
    for f in (5, 6):
        run_remote_frame(state, frame_input(f, [], [remote_ev(0, 1, "light switch", "fan")]))
    assert [e.frame for e in state.backlog[KEY]] == [3, 4]
    assert [e.frame for e in state.backlog[fan]] == [5, 6]


# --------------------------------------------------------------------------------------------------
# templates


def _template_result() -> dict[str, object]:
    return {
        "remote_relation_candidates": [
            {"from_object": "light switch", "to_object": "ceiling light", "relation": "controls"}
        ]
    }


def _template_state(dist: float, **remote: object) -> MapState:
    state = make_state(remote=remote)
    add_node(state, "S", Role.U, "light switch", frames=range(9), best_view=0.5)
    add_node(state, "L", Role.O, "ceiling light", centroid=(0.0, dist, 0.0), frames=range(9), best_view=0.5)
    return state


def test_template_writes_tentative_edge_above_write_score() -> None:
    """Spatial score 0.55·1 + 0.2·0.9 + 0.15·1 + 0.1·0.5 = 0.93 ≥ 0.55: a tentative atlas edge."""
    state = _template_state(1.0)
    rec = run_remote_frame(state, frame_input(8, frame_result=_template_result()))
    (e,) = state.edges.remote.values()
    assert (e.src, e.dst, e.status) == ("S", "L", EdgeStatus.TENTATIVE)
    assert e.last_update_source == "remote_atlas_spatial" and e.support_count == 1
    assert e.evidence_score == pytest.approx(0.93)
    post = state.remote_posteriors[KEY]
    assert post.core.scores[("S", "L")] == pytest.approx(0.25 * 0.93)
    assert post.core.support(("S", "L")) == 0
    (upd,) = rec.remote_updates
    assert upd.source == "template"
    run_remote_frame(state, frame_input(9, frame_result=_template_result()))
    assert state.templates["light switch->ceiling light:controls"].support == 2
    assert next(iter(state.edges.remote.values())).support_count == 2
    assert post.core.scores[("S", "L")] == pytest.approx(0.25 * 0.93)  # a bounded prior, not a sum


def test_template_below_write_score_is_only_a_prior() -> None:
    """3.5 m against a [0, 2] m prior: D = 0.25, score 0.5175 ∈ [0.35, 0.55): no edge, a weak prior."""
    state = _template_state(3.5)
    rec = run_remote_frame(state, frame_input(8, frame_result=_template_result()))
    assert not state.edges.remote
    assert state.remote_posteriors[KEY].core.scores[("S", "L")] == pytest.approx(0.25 * 0.5175)
    assert [u.source for u in rec.remote_updates] == ["template"]


def test_template_alone_never_commits_and_option_off() -> None:
    """Template priors over many keyframes never make a stable pair; tentative off writes no edge."""
    state = _template_state(1.0, tentative=False)
    for f in range(8, 14):
        run_remote_frame(state, frame_input(f, frame_result=_template_result()))
        _commit(state, f, f)
    assert state.remote_posteriors[KEY].stable_pair is None
    assert not state.edges.remote
    state = _template_state(1.0, templates=False)
    run_remote_frame(state, frame_input(8, frame_result=_template_result()))
    assert not state.templates and not state.edges.remote


def test_template_atlas_sources_substring_match_and_capacity() -> None:
    """Atlas remote relations count; 'light' matches 'ceiling light'; the least recently seen is evicted."""
    state = _template_state(1.0, template_capacity=1)
    fr = {
        "scene_atlas": {
            "remote_relations": [
                {"from_object": "Light_Switch", "to_object": "light", "relation": "controls"}
            ]
        }
    }
    run_remote_frame(state, frame_input(8, frame_result=fr))
    assert list(state.templates) == ["light switch->light:controls"]
    assert [(e.src, e.dst) for e in state.edges.remote.values()] == [("S", "L")]
    run_remote_frame(state, frame_input(9, frame_result=_template_result()))
    assert list(state.templates) == ["light switch->ceiling light:controls"]
