"""Node association (paper Eq. 3 and supplementary; mapper.md §5): every term and gate on hand-built cases."""

from __future__ import annotations

import copy
import hashlib
import os
import subprocess
import sys

import numpy as np
import pytest

from fslam.map.association import (
    adaptive_tau,
    associate,
    invalidate_geometry,
    label_alias_similarity,
    label_soft_score,
    subtype_term,
)
from fslam.map.config import AssocConfig, AssocMode, MapConfig, PerRole
from fslam.map.nodes import box_corners, transform
from fslam.map.observe import birth, update_track
from fslam.map.state import FrameRecords, MapState
from fslam.msgs import AssocGate, AssociationOutcome, NodeEventKind, PoseUpdate, Role
from tests.map.assoc_helpers import (
    CAMERA,
    anchor_geom,
    block,
    box_points,
    cell,
    frame_input,
    new_state,
    observation,
    pose,
    project_box,
    record,
    run,
    set_parent,
    world_node,
)

FRAME = 100  # nodes built by ``world_node`` were last seen long before: no recent-box prior


def _node_box(
    centre: tuple[float, float, float], size: float | tuple[float, float, float]
) -> tuple[float, ...]:
    """The projected box of a world box seen from the origin (its 8 corners, as association projects them)."""
    s = np.broadcast_to(np.asarray(size, dtype=np.float64), (3,))
    c = np.asarray(centre, dtype=np.float64)
    return project_box(box_corners(c - s / 2, c + s / 2))


# ---- O: projection overlap --------------------------------------------------------------------------------
def test_overlap_is_the_iou_with_the_known_projection() -> None:
    """A 0.2 m cube 2 m ahead projects to ±500·0.1/1.9 px; a 10 px shift gives IoU (w − 10)/(w + 10)."""
    T = pose((0.3, 0.0, 0.0))
    st = new_state()
    world_node(st, "O-n", Role.O, "mug", (0.3, 0.0, 2.0), 0.2)
    h = 500.0 * 0.1 / 1.9
    w = 2 * h
    box = (320.0 - h + 10.0, 240.0 - h, 320.0 + h + 10.0, 240.0 + h)
    fo = observation(0, Role.O, "mug", (0.3, 0.0, 2.0), 0.2, T_true=T, box=box)
    b = block(run(st, FRAME, [fo], T), Role.O)
    assert cell(b, 0, "O-n", "overlap") == pytest.approx((w - 10.0) / (w + 10.0), abs=1e-5)


def test_border_observation_overlap_is_the_share_of_its_own_box() -> None:
    """A border-touching observation uses max(IoU, intersection / its own area)."""
    h = 500.0 * 0.1 / 1.9
    box = (0.0, 240.0 - h, 300.0, 240.0 + h)
    inter = 300.0 - (320.0 - h)
    iou = inter / (300.0 + 2 * h - inter)
    for border, expected in ((False, iou), (True, inter / 300.0)):
        st = new_state(hard_label_gate=False)
        world_node(st, "O-n", Role.O, "mug", (0.0, 0.0, 2.0), 0.2)
        fo = observation(0, Role.O, "mug", (0.0, 0.0, 2.0), 0.2, box=box, border=border)
        b = block(run(st, FRAME, [fo]), Role.O)
        assert cell(b, 0, "O-n", "overlap") == pytest.approx(expected, abs=1e-5)


# ---- D and τ -----------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("role", "size", "tau"),
    [
        (Role.O, 0.05, 0.15),  # 1.2·diag = 0.104 → τ_min(O)
        (Role.O, 0.5, 1.2 * 0.5 * 3**0.5),
        (Role.O, 1.0, 1.2),  # 2.08 → τ_max(O)
        (Role.C, 0.02, 0.08),
        (Role.C, 0.5, 0.6),
        (Role.U, 0.01, 0.04),
        (Role.U, 0.1, 1.2 * 0.1 * 3**0.5),
        (Role.U, 0.5, 0.35),
    ],
)
def test_distance_term_uses_the_role_clamped_tau(role: Role, size: float, tau: float) -> None:
    """τ = clamp(1.2·diag, τ_min(role), τ_max(role)) and D = 1 − d/τ at d = τ/2."""
    st = new_state()
    world_node(st, "n", role, "thing", (0.0, 0.0, 2.0), size)
    d = tau / 2
    fo = observation(0, role, "thing", (d, 0.0, 2.0), size, box=_node_box((0.0, 0.0, 2.0), size))
    b = block(run(st, FRAME, [fo]), role)
    assert cell(b, 0, "n", "tau_m") == pytest.approx(tau, rel=1e-5)
    assert cell(b, 0, "n", "dist_m") == pytest.approx(d, rel=1e-5)
    assert cell(b, 0, "n", "dist_term") == pytest.approx(0.5, abs=1e-5)


def test_tau_without_a_diagonal_is_the_role_maximum() -> None:
    """A node without a positive box diagonal gets τ_max of its role."""
    cfg = AssocConfig()
    assert [adaptive_tau(r, 0.0, cfg) for r in (Role.O, Role.C, Role.U)] == [1.2, 0.6, 0.35]


# ---- L -----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("obs_label", "labels", "track_label", "expected"),
    [
        ("handle", {"handle": 6.0, "knob": 1.0}, "handle", 1.0),  # the dominant label
        ("knob", {"handle": 6.0, "knob": 1.0}, "knob", 0.85),  # the node's (stale) current label
        ("knob", {"handle": 6.0, "knob": 1.0}, "handle", 0.7),  # in the history
        ("button", {"handle": 6.0, "knob": 1.0}, "handle", 0.1),  # never seen
        ("knob", {"handle": 2.0, "knob": 1.0}, "handle", 0.7),  # 2 < 3·1: no dominance, label stays
    ],
)
def test_label_term_tiers(
    obs_label: str, labels: dict[str, float], track_label: str, expected: float
) -> None:
    """L is 1.0 / 0.85 / 0.7 / 0.1 (the label gate is bypassed by a full overlap)."""
    st = new_state()
    t = world_node(st, "U-n", Role.U, "handle", (0.0, 0.0, 1.0), 0.05, labels=labels, track_label=track_label)
    assert label_soft_score(t, obs_label, st.cfg.assoc) == expected
    fo = observation(0, Role.U, obs_label, (0.0, 0.0, 1.0), 0.05)
    b = block(run(st, FRAME, [fo]), Role.U)
    assert cell(b, 0, "U-n", "label_term") == pytest.approx(expected)


# ---- T -----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("obs_sub", "conf", "node_sub", "expected"),
    [
        ("handle@drawer", 1.0, {"handle@drawer": 2.0}, 1.0),
        ("handle@door", 1.0, {"handle@drawer": 2.0, "handle@door": 0.85}, 0.0),
        ("", 0.0, {"handle@drawer": 2.0}, 0.5),
        ("handle@drawer", 0.0, {"handle@drawer": 2.0}, 0.5),
        ("handle@drawer", 1.0, {}, 0.5),
    ],
)
def test_subtype_term(obs_sub: str, conf: float, node_sub: dict[str, float], expected: float) -> None:
    """T = 1 equal, 0 conflicting, 0.5 when either side has no reliable subtype."""
    st = new_state()
    world_node(st, "U-n", Role.U, "handle", (0.0, 0.0, 1.0), 0.05, subtypes=node_sub)
    fo = observation(0, Role.U, "handle", (0.0, 0.0, 1.0), 0.05, subtype=obs_sub, subtype_conf=conf)
    b = block(run(st, FRAME, [fo]), Role.U)
    assert cell(b, 0, "U-n", "subtype_term") == expected
    assert subtype_term(obs_sub, conf, "handle@drawer" if node_sub else "", 1.0, st.cfg.assoc) == expected


# ---- C_par and the parent hard conflict ---------------------------------------------------------------------
DRAWER, DRAWER_SIZE = (0.0, 0.0, 1.5), (0.4, 0.15, 0.02)
HANDLE, HANDLE_SIZE = (0.0, 0.0, 1.48), (0.1, 0.02, 0.02)


def _handle_with_parent(**cfg: object) -> MapState:
    st = new_state(**cfg)
    world_node(st, "C-d", Role.C, "drawer", DRAWER, DRAWER_SIZE)
    world_node(st, "U-h", Role.U, "handle", HANDLE, HANDLE_SIZE)
    return st


def _parent_frame(parent_centre: tuple[float, float, float], parent_label: str = "drawer") -> list:
    return [
        observation(0, Role.C, parent_label, parent_centre, DRAWER_SIZE),
        observation(1, Role.U, "handle", HANDLE, HANDLE_SIZE, strong=(0,), allowed=("drawer", "door")),
    ]


def test_parent_term_against_a_known_historical_parent() -> None:
    """C_par = 0.8·G^p + 0.15·[role] + 0.05·[label]: 1.0 at the parent, 0.95 for another label."""
    st = _handle_with_parent()
    set_parent(st, "U-h", "C-d")
    b = block(run(st, FRAME, _parent_frame(DRAWER)), Role.U)
    assert cell(b, 1, "U-h", "parent_term") == pytest.approx(1.0, abs=1e-6)
    st = _handle_with_parent()
    set_parent(st, "U-h", "C-d")
    b = block(run(st, FRAME, _parent_frame(DRAWER, "door")), Role.U)
    assert cell(b, 1, "U-h", "parent_term") == pytest.approx(0.95, abs=1e-6)


def test_parent_term_is_zero_without_a_historical_parent_or_current_parents() -> None:
    """No historical parent, or no current parent observation: C_par = 0 and no conflict."""
    st = _handle_with_parent()
    b = block(run(st, FRAME, _parent_frame(DRAWER)), Role.U)
    assert cell(b, 1, "U-h", "parent_term") == 0.0
    st = _handle_with_parent()
    set_parent(st, "U-h", "C-d")
    fo = observation(1, Role.U, "handle", HANDLE, HANDLE_SIZE, allowed=("drawer",))
    b = block(run(st, FRAME, [fo]), Role.U)
    assert cell(b, 1, "U-h", "parent_term") == 0.0 and cell(b, 1, "U-h", "gate") == AssocGate.PASSED


def test_parent_far_from_the_historical_parent_is_a_hard_conflict() -> None:
    """A stable historical parent nowhere near the current parent: C_par = 0.2 < 0.30 rejects the pair."""
    st = _handle_with_parent()
    set_parent(st, "U-h", "C-d")
    rec = run(st, FRAME, _parent_frame((1.0, 0.0, 1.5)))
    b = block(rec, Role.U)
    assert cell(b, 1, "U-h", "parent_term") == pytest.approx(0.2, abs=1e-6)
    assert cell(b, 1, "U-h", "gate") == AssocGate.PARENT_CONFLICT
    assert record(rec, 1).outcome is AssociationOutcome.NEW and record(rec, 1).reason == "parent_conflict"
    # the safeguard off: the same pair matches
    st = _handle_with_parent(parent_conflict=False)
    set_parent(st, "U-h", "C-d")
    assert record(run(st, FRAME, _parent_frame((1.0, 0.0, 1.5))), 1).node_id == "U-h"
    # a top-1 parent with a single support frame does not flag the conflict
    st = _handle_with_parent()
    set_parent(st, "U-h", "C-d", stable=False, support=1)
    assert record(run(st, FRAME, _parent_frame((1.0, 0.0, 1.5))), 1).node_id == "U-h"


# ---- P -----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kw", "parent_label", "parent_role", "seen_drawer", "expected"),
    [
        ({"allowed": ("door",)}, "drawer", Role.C, False, 1.0),  # disallowed parent
        ({"allowed": ("drawer",)}, "drawer", Role.C, False, 0.0),
        ({"allowed": ("cabinet",), "preferred": ("drawer",)}, "drawer", Role.C, False, 0.6),  # 1 − 0.4
        (
            {
                "allowed": ("drawer", "cabinet"),
                "preferred": ("drawer",),
                "fallback": ("cabinet",),
                "owner_mode": "prefer_carrier",
            },
            "cabinet",
            Role.O,
            True,
            0.6,
        ),  # fallback parent while a preferred carrier has been seen
        (
            {
                "allowed": ("drawer", "cabinet"),
                "preferred": ("drawer",),
                "fallback": ("cabinet",),
                "owner_mode": "prefer_carrier",
            },
            "cabinet",
            Role.O,
            False,
            0.0,
        ),
    ],
)
def test_parent_penalty(
    kw: dict[str, object], parent_label: str, parent_role: Role, seen_drawer: bool, expected: float
) -> None:
    """P: 1 for a disallowed historical parent, −0.4 preferred, +0.6 fallback under prefer_carrier."""
    st = new_state()
    world_node(st, "P-p", parent_role, parent_label, (0.0, 0.0, 3.0), 0.5)
    if seen_drawer:
        world_node(st, "C-other", Role.C, "drawer", (2.0, 0.0, 3.0), 0.3)
    world_node(st, "U-h", Role.U, "handle", HANDLE, HANDLE_SIZE)
    set_parent(st, "U-h", "P-p")
    fo = observation(1, Role.U, "handle", HANDLE, HANDLE_SIZE, **kw)  # type: ignore[arg-type]
    b = block(run(st, FRAME, [fo]), Role.U)
    assert cell(b, 1, "U-h", "penalty") == pytest.approx(expected)
    terms = ("overlap", "dist_term", "label_term", "subtype_term", "parent_term", "penalty")
    o, d, lab, t, c, p = (cell(b, 1, "U-h", k) for k in terms)
    s = 0.45 * o + 0.15 * d + 0.30 * lab + 0.10 * t + 0.10 * c - 0.05 * p
    assert cell(b, 1, "U-h", "score") == pytest.approx(s, abs=1e-5)


# ---- the label gate and the distance gate -------------------------------------------------------------------
def test_label_gate_rejects_unless_the_overlap_bypasses_it() -> None:
    """Alias similarity < 0.8 rejects; an overlap ≥ 0.8 or an alias label passes; the option turns it off."""
    half = (DRAWER[0] + 0.2, DRAWER[1], DRAWER[2])  # half a drawer to the side: IoU 1/3
    cases = [
        ("shelf", half, {}, AssocGate.LABEL),
        ("shelf", DRAWER, {}, AssocGate.PASSED),  # full overlap bypasses the gate
        ("cabinet drawer", half, {}, AssocGate.PASSED),  # same alias group (0.9)
        ("shelf", half, {"hard_label_gate": False}, AssocGate.PASSED),
    ]
    for label, centre, cfg, gate in cases:
        st = new_state(**cfg)
        world_node(st, "C-d", Role.C, "drawer", DRAWER, DRAWER_SIZE)
        b = block(run(st, FRAME, [observation(0, Role.C, label, centre, DRAWER_SIZE)]), Role.C)
        assert cell(b, 0, "C-d", "gate") == gate, label
    assert label_alias_similarity("tap", "faucet", AssocConfig()) == 0.9
    assert label_alias_similarity("tap", "knob", AssocConfig()) == 0.0


def test_distance_gate_rejects_an_overlapping_pair_beyond_tau() -> None:
    """Same box in the image but 0.3 m deeper than a node with τ = 0.208 m: DISTANCE, then a birth."""
    st = new_state()
    world_node(st, "O-n", Role.O, "mug", (0.0, 0.0, 2.0), 0.1)
    rec = run(st, FRAME, [observation(0, Role.O, "mug", (0.0, 0.0, 2.3), 0.1)])
    b = block(rec, Role.O)
    assert cell(b, 0, "O-n", "overlap") > 0.5
    assert cell(b, 0, "O-n", "gate") == AssocGate.DISTANCE
    assert np.isnan(cell(b, 0, "O-n", "score"))
    r = record(rec, 0)
    assert r.outcome is AssociationOutcome.NEW and r.reason == "distance"


# ---- continuity rescue --------------------------------------------------------------------------------------
def test_continuity_rescue_takes_the_recent_box_overlap() -> None:
    """O = 0 against the projection but the recent-box prior overlaps: O := the recent overlap."""
    for continuity in (True, False):
        st = new_state(continuity=continuity)
        fo = observation(0, Role.U, "knob", (0.0, 0.0, 1.0), 0.02)
        t = world_node(st, "U-k", Role.U, "knob", (0.03, 0.0, 1.0), 0.02, last_seen=FRAME - 1)
        t.last_box, t.last_T_world_cam, t.last_camera = fo.obs.box_xyxy, np.eye(4), CAMERA  # type: ignore[attr-defined]
        t.last_depth = 1.0
        rec = run(st, FRAME, [fo])
        b = block(rec, Role.U)
        if continuity:
            assert cell(b, 0, "U-k", "overlap") == pytest.approx(1.0, abs=1e-5)
            assert record(rec, 0).node_id == "U-k"
        else:
            assert cell(b, 0, "U-k", "gate") == AssocGate.OVERLAP
            assert record(rec, 0).outcome is AssociationOutcome.NEW


# ---- stage 2 -----------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("obs_count", "dx", "stage2", "expected"),
    [
        (1, 0.022, True, "matched"),
        (5, 0.022, True, AssocGate.NOT_CANDIDATE),  # not newborn-like
        (1, 0.030, True, AssocGate.DISTANCE),  # beyond τ_b
        (1, 0.022, False, None),  # the option off
    ],
)
def test_stage2_matches_a_newborn_within_tau_b(
    obs_count: int, dx: float, stage2: bool, expected: str | AssocGate | None
) -> None:
    """No overlap, so stage 1 fails; stage 2 matches a newborn at d ≤ τ_b = min(0.6·τ, 0.10)."""
    st = new_state(stage2=stage2)
    world_node(st, "U-n", Role.U, "knob", (0.0, 0.0, 1.0), 0.02, obs_count=obs_count)
    rec = run(st, FRAME, [observation(0, Role.U, "knob", (dx, 0.0, 1.0), 0.02)])
    assert cell(block(rec, Role.U, 1), 0, "U-n", "gate") == AssocGate.OVERLAP
    r = record(rec, 0)
    if expected is None:
        assert r.outcome is AssociationOutcome.NEW and not [b for b in rec.assoc_blocks if b.stage == 2]
        return
    b2 = block(rec, Role.U, 2)
    if expected == "matched":
        tau_b = 0.6 * 1.2 * 0.02 * 3**0.5
        assert cell(b2, 0, "U-n", "tau_m") == pytest.approx(tau_b, rel=1e-5)
        s2 = 0.45 * (1 - dx / tau_b) + 0.40 * 1.0 + 0.10 * 0.5
        assert r.node_id == "U-n" and r.stage == 2 and r.reason == "stage2"
        assert r.score == pytest.approx(s2, abs=1e-6)
    else:
        assert cell(b2, 0, "U-n", "gate") == expected
        assert r.outcome is AssociationOutcome.NEW


# ---- Hungarian ---------------------------------------------------------------------------------------------
def test_hungarian_prefers_the_global_optimum_over_the_greedy_choice() -> None:
    """A→N1 is the best single pair, but A→N2 + B→N1 has the larger sum; the assignment takes it."""
    st = new_state()
    world_node(st, "O-n1", Role.O, "faucet", (-0.03, 0.0, 1.0), 0.1, labels={"faucet": 5.0, "tap": 2.0})
    world_node(st, "O-n2", Role.O, "faucet", (0.03, 0.0, 1.0), 0.1)
    a = observation(0, Role.O, "faucet", (-0.01, 0.0, 1.0), 0.1)
    b = observation(1, Role.O, "tap", (0.0, 0.0, 1.0), 0.1)
    rec = run(st, FRAME, [a, b])
    blk = block(rec, Role.O)
    s = {(i, n): cell(blk, i, n, "score") for i in (0, 1) for n in ("O-n1", "O-n2")}
    assert max(s, key=s.__getitem__) == (0, "O-n1")  # a greedy assignment would start here
    assert s[0, "O-n2"] + s[1, "O-n1"] > s[0, "O-n1"] + s[1, "O-n2"]
    assert record(rec, 0).node_id == "O-n2" and record(rec, 1).node_id == "O-n1"
    assert list(blk.assigned) == [1, 0]


# ---- two identical handles on neighbouring doors ------------------------------------------------------------
D1, D2, DOOR = (-0.16, 0.0, 1.5), (0.16, 0.0, 1.5), (0.3, 0.6, 0.02)
H1, H2, BAR = (-0.03, 0.0, 1.48), (0.03, 0.0, 1.48), (0.04, 0.15, 0.02)


def _doors(T_true: np.ndarray, T_est: np.ndarray, dets: tuple[int, ...] = (0, 1, 2, 3)) -> list:
    kw = {"allowed": ("door",), "subtype": "handle@door", "subtype_conf": 1.0}
    spec = {
        0: (Role.C, "door", D1, DOOR, {}),
        1: (Role.C, "door", D2, DOOR, {}),
        2: (Role.U, "handle", H1, BAR, {"strong": (0,), **kw}),
        3: (Role.U, "handle", H2, BAR, {"strong": (1,), **kw}),
    }
    return [observation(d, *spec[d][:4], T_true=T_true, T_est=T_est, **spec[d][4]) for d in dets]  # type: ignore[arg-type]


def _double_doors(**cfg: object) -> tuple[MapState, list[dict[int, str]]]:
    st = new_state(**cfg)
    seen = []
    for k in range(5):
        T = pose((0.01 * k, 0.0, 0.0))
        rec = run(st, k, _doors(T, T), T)
        seen.append({r.det_id: r.node_id for r in rec.assoc_records})
        if k == 0:  # the posteriors of the local-edge stage, stable after the first frames
            set_parent(st, "U-000000-02", "C-000000-00")
            set_parent(st, "U-000000-03", "C-000000-01")
    # only the left door and its handle, with a pose error that puts the handle nearer the right one
    T, T_est = pose((0.05, 0.0, 0.0)), pose((0.05 + 0.031, 0.0, 0.0))
    rec = run(st, 5, _doors(T, T_est, (0, 2)), T_est)
    seen.append({r.det_id: r.node_id for r in rec.assoc_records})
    return st, seen


def test_identical_handles_on_neighbouring_doors_stay_two_nodes() -> None:
    """Two same-label, same-subtype handles 6 cm apart keep their identities for six frames."""
    st, seen = _double_doors()
    assert sorted(n for n in st.nodes if n.startswith("U")) == ["U-000000-02", "U-000000-03"]
    for frame in seen[:5]:
        assert frame[2] == "U-000000-02" and frame[3] == "U-000000-03"
    # geometry alone now prefers the right handle; the parent context keeps the left one
    assert seen[5][2] == "U-000000-02"
    _, control = _double_doors(w_parent=0.0, parent_conflict=False)
    assert control[5][2] == "U-000000-03"


# ---- births, determinism, the index ---------------------------------------------------------------------------
def test_births_get_lineage_ids_and_count_their_observation_once() -> None:
    """An unmatched detection 3 of frame 7 becomes U-000007-03 with {label: 1} and one observation."""
    st = new_state()
    rec = run(st, 7, [observation(3, Role.U, "knob", (0.0, 0.0, 1.0), 0.02)])
    t = st.nodes["U-000007-03"]
    assert t.label_counts == {"knob": 1.0} and t.obs_count == 1 and t.first_seen_frame == 7
    r = record(rec, 3)
    assert r.outcome is AssociationOutcome.NEW and r.node_id == "U-000007-03" and r.stage == 0
    assert r.reason == "no_candidate"
    (ev,) = rec.node_events
    assert ev.kind is NodeEventKind.BIRTH and ev.node_id == "U-000007-03" and ev.det_id == 3
    assert st.frame_matches == {3: "U-000007-03"}


def _random_run(seed: int, frames: int = 6) -> tuple[MapState, list[FrameRecords]]:
    rng = np.random.default_rng(seed)
    st = new_state()
    items = [
        (Role(r), lab, rng.uniform([-1, -0.5, 1.5], [1, 0.5, 3.0]))
        for r, lab in [
            ("O", "table"),
            ("C", "drawer"),
            ("C", "drawer"),
            ("U", "handle"),
            ("U", "handle"),
            ("U", "knob"),
        ]
        * 3
    ]
    out = []
    for k in range(frames):
        T = pose((0.02 * k, 0.0, 0.0), yaw_deg=2.0 * k)
        fos = []
        for d, (role, lab, c) in enumerate(items):
            if rng.random() < 0.8:
                size = {Role.O: 0.6, Role.C: 0.3, Role.U: 0.06}[role]
                fos.append(observation(d, role, lab, c + rng.normal(0, 0.005, 3), size, T_true=T))
        out.append(run(st, k, fos, T))
        if k == 1:
            for n in sorted(st.nodes):
                if n.startswith("U"):
                    set_parent(st, n, sorted(x for x in st.nodes if x.startswith("C"))[0])
    return st, out


def _same_records(a: FrameRecords, b: FrameRecords) -> None:
    assert len(a.assoc_blocks) == len(b.assoc_blocks)
    for x, y in zip(a.assoc_blocks, b.assoc_blocks, strict=True):
        assert (x.role, x.stage, x.node_ids) == (y.role, y.stage, y.node_ids)
        for f in ("obs_det_ids", "gate", "assigned"):
            assert np.array_equal(getattr(x, f), getattr(y, f))
        for f in ("overlap", "dist_m", "tau_m", "dist_term", "label_term", "subtype_term", "parent_term"):
            assert np.array_equal(getattr(x, f), getattr(y, f), equal_nan=True), f
        for f in ("penalty", "adjust", "score"):
            assert np.array_equal(getattr(x, f), getattr(y, f), equal_nan=True), f
        assert x.overlap.dtype == np.float32 and x.gate.dtype == np.int8
    assert [repr(r) for r in a.assoc_records] == [repr(r) for r in b.assoc_records]
    assert [repr(e) for e in a.node_events] == [repr(e) for e in b.node_events]


def test_the_same_input_gives_identical_blocks() -> None:
    """Two runs of the same frames give byte-identical matrices, records and events."""
    (s1, r1), (s2, r2) = _random_run(3), _random_run(3)
    for a, b in zip(r1, r2, strict=True):
        _same_records(a, b)
    assert s1.competition == s2.competition and sorted(s1.nodes) == sorted(s2.nodes)


def test_the_incremental_index_decides_as_a_fresh_one() -> None:
    """A frame associated with the carried-over geometry index equals the same frame from scratch."""
    st, _ = _random_run(5, frames=4)
    fresh = copy.deepcopy(st)
    fresh.assoc_index = None
    T = pose((0.1, 0.0, 0.0), yaw_deg=8.0)
    fos = [observation(d, Role.U, "handle", (0.05 * d - 0.3, 0.0, 2.0), 0.06, T_true=T) for d in range(8)]
    recs = []
    for s in (st, fresh):
        rec = FrameRecords()
        associate(s, frame_input(9, copy.deepcopy(fos), T), rec)
        recs.append(rec)
    _same_records(*recs)


def _digest(seed: int) -> str:
    """A hash of every block, record and the ledger of a random run."""
    h = hashlib.sha256()
    st, recs = _random_run(seed)
    for rec in recs:
        for b in rec.assoc_blocks:
            h.update(repr((b.role, b.stage, b.node_ids)).encode())
            for f in (
                "obs_det_ids",
                "overlap",
                "dist_m",
                "tau_m",
                "score",
                "gate",
                "assigned",
                "parent_term",
            ):
                h.update(np.ascontiguousarray(getattr(b, f)).tobytes())
        h.update(repr(rec.assoc_records).encode())
    h.update(repr(list(st.competition.items())).encode())
    return h.hexdigest()


def test_decisions_do_not_depend_on_the_string_hash_seed() -> None:
    """The same run in processes with different PYTHONHASHSEED gives the same bytes (no set order leaks)."""
    code = "from tests.map.test_association import _digest; print(_digest(7))"
    out = []
    for seed in ("1", "2"):
        env = {**os.environ, "PYTHONHASHSEED": seed}
        res = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
        )
        out.append(res.stdout.strip())
    assert out[0] == out[1] == _digest(7)


@pytest.mark.parametrize("how", ["invalidate", "merge"])
def test_geometry_changed_elsewhere_is_picked_up(how: str) -> None:
    """A node re-anchored while unobserved is read out anew: on request, or when a merge is detected."""
    st = new_state()
    t = world_node(st, "O-n", Role.O, "mug", (2.0, 0.0, 2.0), 0.2)  # outside the view
    world_node(st, "O-x", Role.O, "mug", (-2.0, 0.0, 2.0), 0.2)
    run(st, FRAME, [observation(0, Role.O, "cup", (-0.5, 0.0, 2.0), 0.2)])
    t.anchor, t.stable = anchor_geom(st, 0, (0.0, 0.0, 2.0), 0.2), True  # now straight ahead
    if how == "invalidate":
        invalidate_geometry(st, ["O-n"])
    else:  # what a merge does: the loser goes, its counts join the survivor
        t.obs_count += st.nodes.pop("O-x").obs_count
    rec = run(st, FRAME + 1, [observation(0, Role.O, "mug", (0.0, 0.0, 2.0), 0.2)])
    assert record(rec, 0).node_id == "O-n"


def test_projectability_and_overlap_match_a_brute_force_readout() -> None:
    """The frustum cull and the corner shortcut agree with projecting every predicted point of every node."""
    rng = np.random.default_rng(11)
    # a τ_max that reaches every node keeps every projectable node in the block
    far = PerRole(100.0, 100.0, 100.0)
    st = new_state(hard_label_gate=False, require_overlap=False, continuity=False, stage2=False, tau_max=far)
    for kf in range(1, 6):
        st.poses.add_keyframe(kf, kf, np.eye(4), pose(rng.uniform(-1, 1, 3), yaw_deg=rng.uniform(-90, 90)))
    # a Sim3 correction of keyframe 2 (keyframes 3-5 are their own references and keep their poses)
    T2 = pose((0.2, 0.1, 0.0), yaw_deg=20.0)[None]
    st.poses.apply(
        PoseUpdate(
            3, 3000, 3, (2,), T2, np.array([1.1]), 0, np.zeros((0, 2), np.int64), np.zeros(0), 0, 0.0, 0.0
        )
    )
    for k in range(120):
        c = rng.uniform([-4, -2, -4], [4, 2, 6])
        size = rng.uniform(0.02, 1.5)
        t = world_node(st, f"U-{k:03d}", Role.U, "knob", c, size)
        if k % 2:
            g = anchor_geom(st, int(rng.integers(0, 6)), c, size)
            if k % 4 == 1:  # some support points outside the box: no corner shortcut
                g.points = np.concatenate([g.points, g.points[:1] + 0.3])
            t.anchor, t.stable = g, True
    T = pose((0.1, 0.0, 0.0), yaw_deg=15.0)
    T_cw = np.linalg.inv(T)
    expected = {}
    for nid in sorted(st.nodes):
        t = st.nodes[nid]
        src = t.geom_source(st.poses, assoc_ready=True)
        p = transform(T_cw, t.predict_points_world(st.poses, src))
        p = p[p[:, 2] > 1e-6]
        if not len(p):
            continue
        x0, y0, x1, y1 = project_box(p)
        if x1 - x0 > 1e-6 and y1 - y0 > 1e-6:
            expected[nid] = (x1 - x0) * (y1 - y0) / (639.0 * 479.0)  # IoU with the whole image
    whole = (0.0, 0.0, 639.0, 479.0)
    fo = observation(0, Role.U, "knob", (0.0, 0.0, 2.0), 0.05, T_true=T, box=whole)
    b = block(run(st, FRAME, [fo], T), Role.U)
    got = {n: cell(b, 0, n, "overlap") for n in b.node_ids if cell(b, 0, n, "gate") != AssocGate.NO_BOX}
    assert len(expected) > 10 and len(expected) < len(st.nodes)
    assert sorted(got) == sorted(expected)
    for n, v in expected.items():
        assert got[n] == pytest.approx(v, rel=1e-4, abs=1e-6)


# ---- openfungraph mode -------------------------------------------------------------------------------------
def test_openfungraph_mode_merges_by_world_overlap_and_ignores_projection() -> None:
    """World-box overlap and label similarity decide, even for a node behind the current camera."""
    behind = (0.0, 0.0, -2.0)
    T_true = pose((0.0, 0.0, 0.0), yaw_deg=180.0)  # the observation is seen looking down -z
    # (functional mode without its distance-only stage 2, which would also take a node that does not project)
    for mode, matched in ((AssocMode.OPENFUNGRAPH, True), (AssocMode.FUNCTIONAL, False)):
        st = new_state(mode=mode, stage2=False)
        world_node(st, "O-n", Role.O, "mug", behind, 0.2)
        fo = observation(0, Role.O, "mug", (0.02, 0.0, -2.0), 0.2, T_true=T_true)
        rec = run(st, FRAME, [fo], np.eye(4))  # under this pose the node is behind the camera
        assert (record(rec, 0).node_id == "O-n") is matched, mode
    st = new_state(mode=AssocMode.OPENFUNGRAPH)
    world_node(st, "O-n", Role.O, "mug", behind, 0.2)
    fos = [
        observation(0, Role.O, "mug", (0.05, 0.0, -2.0), 0.2, T_true=T_true),  # overlap 0.75
        observation(1, Role.O, "mug", (0.01, 0.0, -2.0), 0.2, T_true=T_true),  # overlap 0.95: wins
        observation(2, Role.O, "bowl", (0.0, 0.0, -2.0), 0.2, T_true=T_true),  # label similarity 0
        observation(3, Role.O, "mug", (0.17, 0.0, -2.0), 0.2, T_true=T_true),  # overlap 0.15 < 0.25
    ]
    rec = run(st, FRAME, fos, np.eye(4))
    b = block(rec, Role.O)
    assert cell(b, 1, "O-n", "overlap") == pytest.approx(0.95, abs=1e-6)
    assert [record(rec, d).node_id == "O-n" for d in range(4)] == [False, True, False, False]
    assert cell(b, 0, "O-n", "gate") == AssocGate.LOST
    assert cell(b, 2, "O-n", "gate") == AssocGate.LABEL and cell(b, 3, "O-n", "gate") == AssocGate.OVERLAP
    assert np.isnan(cell(b, 1, "O-n", "tau_m")) and np.isnan(cell(b, 1, "O-n", "parent_term"))


# ---- post-hoc adjustments ------------------------------------------------------------------------------------
def test_carrier_rerank_penalises_the_less_confident_candidate() -> None:
    """Against a fused stable carrier, a 2-observation world-box carrier pays 0.12·(1.0 − 0.40)."""
    for on in (True, False):
        st = new_state(carrier_rerank=on)
        s = world_node(st, "C-s", Role.C, "drawer", DRAWER, DRAWER_SIZE)
        s.anchor, s.stable, s.fused = anchor_geom(st, 0, DRAWER, DRAWER_SIZE), True, True
        world_node(st, "C-w", Role.C, "drawer", (0.02, 0.0, 1.5), DRAWER_SIZE, obs_count=2)
        b = block(run(st, FRAME, [observation(0, Role.C, "drawer", DRAWER, DRAWER_SIZE)]), Role.C)
        assert cell(b, 0, "C-s", "adjust") == 0.0
        assert cell(b, 0, "C-w", "adjust") == pytest.approx(-0.12 * 0.6 if on else 0.0, abs=1e-6)


def test_multi_anchor_assist_rewards_a_good_auxiliary_anchor() -> None:
    """A stable node with a border primary anchor gains 0.04 × the auxiliary support."""
    st = new_state()
    t = world_node(st, "O-n", Role.O, "mug", (0.0, 0.0, 2.0), 0.2)
    t.anchor, t.stable = anchor_geom(st, 0, (0.0, 0.0, 2.0), 0.2), True
    t.anchor.border = True
    aux = anchor_geom(st, 0, (0.0, 0.0, 2.0), 0.2)
    aux.quality, aux.n_points, aux.view_score = 0.8, 400, 0.3
    t.aux_anchors = [aux]
    b = block(run(st, FRAME, [observation(0, Role.O, "mug", (0.0, 0.0, 2.0), 0.2)]), Role.O)
    assert cell(b, 0, "O-n", "adjust") == pytest.approx(0.04 * (0.55 * 0.8 + 0.25 + 0.20), abs=1e-6)


# ---- the competition ledger -----------------------------------------------------------------------------------
def test_every_projectable_candidate_enters_the_competition_ledger() -> None:
    """The final node of an observation competes with each other projectable same-role node."""
    st = new_state()
    world_node(st, "O-a", Role.O, "mug", (0.0, 0.0, 2.0), 0.2)
    world_node(st, "O-b", Role.O, "mug", (1.0, 0.0, 2.0), 0.2)  # projectable, fails the overlap
    world_node(st, "O-c", Role.O, "mug", (0.0, 0.0, -2.0), 0.2)  # behind the camera
    world_node(st, "U-x", Role.U, "knob", (0.0, 0.0, 2.0), 0.2)  # another role
    run(st, FRAME, [observation(0, Role.O, "mug", (0.0, 0.0, 2.0), 0.2)])
    assert st.competition == {("O-a", "O-b"): 1}


# ---- observe ---------------------------------------------------------------------------------------------
def test_update_track_emas_counts_labels_and_recent_box_inputs() -> None:
    """World EMAs with α = 0.3, one label count per observation, dominance 3×, the recent-box inputs."""
    st = MapState(MapConfig())
    T = pose((0.5, 0.0, 0.0))
    fos = [
        observation(
            1, Role.U, "knob", (0.0, 0.0, 1.0), 0.02, T_true=T, subtype="knob@panel", subtype_conf=0.85
        ),
        observation(2, Role.U, "dial", (0.1, 0.0, 1.0), 0.02, T_true=T, view_score=0.5),
    ]
    fin = frame_input(4, fos, T)
    t = birth(st, fos[0], fin)
    update_track(st, t, fos[0], fin)
    assert t.label_counts == {"knob": 1.0} and np.allclose(t.centroid_world_est, fos[0].centroid_world)
    fin2 = frame_input(5, fos, T)
    update_track(st, t, fos[1], fin2)
    assert np.allclose(t.centroid_world_est, 0.7 * fos[0].centroid_world + 0.3 * fos[1].centroid_world)
    assert np.allclose(t.box_max_world_est, 0.7 * fos[0].box_max_world + 0.3 * fos[1].box_max_world)
    assert t.diag_world_est == pytest.approx(float(np.linalg.norm(t.box_max_world_est - t.box_min_world_est)))
    assert t.obs_count == 2 and list(t.observed_frames) == [4, 5] and t.last_seen_frame == 5
    assert t.label_counts == {"knob": 1.0, "dial": 1.0} and t.label == "knob"  # no label is dominant
    assert t.subtype_counts == {"knob@panel": 0.85}
    assert t.best_view_score == 0.5 and t.best_view_frame == 5
    assert t.last_box == fos[1].obs.box_xyxy and t.last_camera is CAMERA  # type: ignore[attr-defined]
    assert np.array_equal(t.last_T_world_cam, T) and t.last_depth == pytest.approx(1.0)
    for f in (6, 7):
        update_track(st, t, fos[1], frame_input(f, fos, T))
    assert t.label == "dial"  # 3 ≥ 3 × 1


def test_box_points_helper_fills_the_box() -> None:
    """The builder's grid spans the requested box (a guard on the fixtures above)."""
    p = box_points((1.0, 2.0, 3.0), (0.2, 0.4, 0.6))
    assert np.allclose(p.min(axis=0), [0.9, 1.8, 2.7]) and np.allclose(p.max(axis=0), [1.1, 2.2, 3.3])


def test_the_tree_prefilter_of_the_reach_test_keeps_exactly_the_dense_answer() -> None:
    from types import SimpleNamespace

    from fslam.map.association import _TREE_MIN, _dist, _FrameGeom, _within

    rng = np.random.default_rng(7)
    n, reach = 3 * _TREE_MIN, 0.8
    cen = rng.uniform(-4.0, 4.0, size=(30, 3))
    wc = rng.uniform(-10.0, 10.0, size=(n, 3))
    # rows on the sphere of radius ``reach`` around an observation, just inside and just outside it
    direction = rng.normal(size=(60, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    ring = cen[rng.integers(0, len(cen), size=60)]
    wc[:60] = ring + direction * reach
    wc[60:120] = ring + direction * np.nextafter(reach, 0.0)
    wc[120:180] = ring + direction * np.nextafter(reach, 2.0)
    wc[180:190] = np.nan  # rows without a centroid are not live
    live = ~np.isnan(wc[:, 0])
    fr = _FrameGeom.__new__(_FrameGeom)
    fr.wc, fr.live, fr.idx, fr._tree = wc, live, SimpleNamespace(cap=n), None
    slots = np.flatnonzero(live)[::-1].copy()  # any order, as the visible rows of a role
    assert slots.size >= _TREE_MIN  # the tree path
    want = (_dist(cen, wc[slots]) <= reach).any(axis=0)
    got = _within(fr, cen, slots, reach)
    assert got.dtype == bool and np.array_equal(got, want)
    assert 0 < int(want.sum()) < slots.size
    # the dense path on a small subset gives the same
    few = slots[:100]
    assert np.array_equal(_within(fr, cen, few, reach), want[:100])


@pytest.mark.parametrize("n", [5, 64, 65, 500])
def test_camera_from_geometry_is_the_per_row_product(n: int) -> None:
    from types import SimpleNamespace

    from fslam.map.association import _FrameGeom

    rng = np.random.default_rng(n)
    T_wk = {}
    for k in range(12):
        T = np.eye(4)
        T[:3, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        T[:3, 3] = rng.normal(size=3)
        T_wk[k] = T
    T_cw = np.linalg.inv(T_wk[3])
    kf = rng.integers(-1, 12, size=2 * n)  # -1: world-frame geometry
    fr = _FrameGeom.__new__(_FrameGeom)
    fr.idx, fr.T_wk, fr.T_cw = SimpleNamespace(kf=kf), T_wk, T_cw
    slots = rng.permutation(2 * n)[:n]
    R, t = fr._cam_from_geom(slots)
    for row, s in enumerate(slots.tolist()):
        k = int(kf[s])
        want = T_cw if k < 0 else T_cw @ T_wk[k]
        assert np.array_equal(R[row], want[:3, :3]) and np.array_equal(t[row], want[:3, 3])
