"""The node geometry life cycle (paper Eq. 2; mapper.md §6) on hand-built states with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from fslam.map.config import PerRole
from fslam.map.geometry import (
    acceptance_failure,
    commit_keyframe_geometry,
    downsample_local,
    observation_quality,
    reanchor_composite,
)
from fslam.map.nodes import NodeTrack, box_corners, transform
from fslam.map.state import FrameRecords, MapState
from fslam.msgs import GeomSource, NodeEventKind, Role
from tests.map.geometry_helpers import (
    cube,
    events,
    keyframe_input,
    local_geom,
    make_node,
    make_obs,
    make_stable,
    make_state,
    pose,
    pose_update,
    run_keyframe,
    seen_from,
)

K = NodeEventKind
NEVER = PerRole(99, 99, 99)
WORLD_CUBE = cube((0.0, 0.0, 1.0), 0.05)
I4 = np.eye(4)


# ---- helpers ----------------------------------------------------------------------------------------
def test_observation_quality_formula() -> None:
    """0.50·min(1, |P|/128) + 0.35·min(1, q/0.25) + 0.15·[not border]."""
    assert observation_quality(128, 0.25, False) == pytest.approx(1.0)
    assert observation_quality(64, 0.1, True) == pytest.approx(0.25 + 0.14)
    assert observation_quality(1000, 1.0, True) == pytest.approx(0.85)


def test_reanchor_composite_formula() -> None:
    """clamp(q − 0.15·border + 0.10·min(1, view/0.3) + 0.10·min(1, points/200))."""
    g = local_geom(0, WORLD_CUBE, n_points=20, view_score=0.03)
    q = 0.5 * 20 / 128 + 0.35 * 0.03 / 0.25 + 0.15
    assert reanchor_composite(g) == pytest.approx(q + 0.1 * 0.1 + 0.1 * 0.1)
    assert reanchor_composite(local_geom(0, WORLD_CUBE, n_points=500, view_score=1.0)) == 1.0


# ---- §6.1 candidate selection -----------------------------------------------------------------------
def test_candidate_non_border_view_beats_higher_q_border_view() -> None:
    """(not border) is the first key: a non-border view replaces a border one of higher q, not back."""
    st = make_state(min_obs=NEVER)
    n = make_node(st, "O-1")
    r0 = run_keyframe(st, 0, I4, [(n, seen_from(WORLD_CUBE, I4, view_score=0.5, border=True))])
    assert n.candidate is not None and n.candidate.kf_id == 0
    assert [e.reason for e in events(r0, K.CANDIDATE)] == ["first"]
    r1 = run_keyframe(st, 1, I4, [(n, seen_from(WORLD_CUBE, I4, view_score=0.1))])
    assert n.candidate.kf_id == 1 and n.candidate.view_score == pytest.approx(0.1)
    assert len(events(r1, K.CANDIDATE)) == 1
    r2 = run_keyframe(st, 2, I4, [(n, seen_from(WORLD_CUBE, I4, view_score=0.9, border=True))])
    assert n.candidate.kf_id == 1 and not events(r2, K.CANDIDATE)


def test_candidate_q_beats_point_count_and_point_count_breaks_ties() -> None:
    """q before |P|; on equal q the larger |P| wins; an O candidate collects supporting keyframes."""
    st = make_state(min_obs=NEVER)
    n = make_node(st, "O-1")
    run_keyframe(st, 0, I4, [(n, seen_from(WORLD_CUBE, I4, view_score=0.2, n_points=500))])
    run_keyframe(st, 1, I4, [(n, seen_from(WORLD_CUBE, I4, view_score=0.3, n_points=50))])
    assert n.candidate is not None and n.candidate.kf_id == 1
    run_keyframe(st, 2, I4, [(n, seen_from(WORLD_CUBE, I4, view_score=0.3, n_points=40))])
    assert n.candidate.kf_id == 1
    assert n.candidate.support_kfs == [1, 2]  # O: support without accumulation (§6.2 step 6)
    assert n.provisional is None
    run_keyframe(st, 3, I4, [(n, seen_from(WORLD_CUBE, I4, view_score=0.3, n_points=60))])
    assert n.candidate.kf_id == 3 and n.candidate.n_points == 60
    assert n.candidate.support_kfs == [3]


@pytest.mark.parametrize("role", [Role.C, Role.U])
def test_carrier_and_unit_candidates_freeze_once_provisional_support_starts(role: Role) -> None:
    """C/U keep their first keyframe's candidate (reference); without the freeze a better view wins."""
    st = make_state(min_obs=NEVER)
    n = make_node(st, "N-1", role)
    run_keyframe(st, 0, I4, [(n, seen_from(WORLD_CUBE, I4, role=role, view_score=0.1))])
    r1 = run_keyframe(st, 1, I4, [(n, seen_from(WORLD_CUBE, I4, role=role, view_score=0.5))])
    assert n.candidate is not None and n.candidate.kf_id == 0 and n.candidate.view_score == pytest.approx(0.1)
    assert not events(r1, K.CANDIDATE) and len(events(r1, K.PROVISIONAL)) == 1
    assert n.provisional is not None and n.provisional.support_kfs == [0, 1]
    assert n.provisional.view_score == pytest.approx(0.5)  # view score = max

    st = make_state(min_obs=NEVER, freeze_candidate=False)
    n = make_node(st, "N-1", role)
    run_keyframe(st, 0, I4, [(n, seen_from(WORLD_CUBE, I4, role=role, view_score=0.1))])
    r1 = run_keyframe(st, 1, I4, [(n, seen_from(WORLD_CUBE, I4, role=role, view_score=0.5))])
    assert n.candidate is not None and n.candidate.kf_id == 1 and len(events(r1, K.CANDIDATE)) == 1
    assert n.provisional is not None and n.provisional.support_kfs == [1]


def test_object_candidate_keeps_improving() -> None:
    """O never accumulates provisionally, so nothing freezes its candidate."""
    st = make_state(min_obs=NEVER)
    n = make_node(st, "O-1", Role.O)
    run_keyframe(st, 0, I4, [(n, seen_from(WORLD_CUBE, I4, view_score=0.1))])
    run_keyframe(st, 1, I4, [(n, seen_from(WORLD_CUBE, I4, view_score=0.5))])
    assert n.candidate is not None and n.candidate.kf_id == 1 and n.provisional is None


# ---- §6.2 provisional accumulation ------------------------------------------------------------------
def test_provisional_accumulates_in_candidate_frame_under_the_current_poses() -> None:
    """A later keyframe's points enter the candidate frame through the *optimised* candidate pose."""
    st = make_state()
    n = make_node(st, "U-1", Role.U, "knob")
    T0, T1 = pose(), pose((0.05, 0.0, 0.0), yaw_deg=5.0)
    o0 = seen_from(WORLD_CUBE, T0, role=Role.U)
    run_keyframe(st, 0, T0, [(n, o0)])
    T0_opt = pose((0.01, -0.005, 0.002), yaw_deg=1.0) @ T0
    st.poses.apply(pose_update([0], [T0_opt]))
    o1 = seen_from(WORLD_CUBE, T1, role=Role.U)
    rec = run_keyframe(st, 1, T1, [(n, o1)])

    p1 = np.asarray(o1.points_cam, dtype=np.float64)
    expected = np.concatenate(
        [np.asarray(o0.points_cam, dtype=np.float64), transform(np.linalg.inv(T0_opt) @ T1, p1)]
    )
    prov = n.provisional
    assert prov is not None and prov.kf_id == 0 and prov.support_kfs == [0, 1]
    np.testing.assert_allclose(prov.points, expected, atol=1e-12)
    np.testing.assert_allclose(prov.centroid, expected.mean(axis=0), atol=1e-12)
    np.testing.assert_allclose(prov.box_min, expected.min(axis=0), atol=1e-12)
    stale = transform(np.linalg.inv(T0) @ T1, p1)
    assert np.abs(prov.points[len(p1) :] - stale).max() > 5e-3
    assert n.candidate is not None and n.candidate.support_kfs == [0, 1]
    assert [e.kf_id for e in events(rec, K.PROVISIONAL)] == [1]
    assert not n.stable  # U needs 3 observations


def test_provisional_support_refused_when_the_view_disagrees() -> None:
    """A keyframe view 0.5 m away does not join the provisional support."""
    st = make_state()
    n = make_node(st, "U-1", Role.U, "knob")
    run_keyframe(st, 0, I4, [(n, seen_from(WORLD_CUBE, I4, role=Role.U))])
    rec = run_keyframe(st, 1, I4, [(n, seen_from(WORLD_CUBE + np.array([0.5, 0, 0]), I4, role=Role.U))])
    assert n.provisional is not None and n.provisional.support_kfs == [0]
    assert not events(rec, K.PROVISIONAL) and n.reject_counts == {"provisional_center": 1}


# ---- §6.3 promotion ---------------------------------------------------------------------------------
def test_object_promotes_after_two_observations_on_two_keyframes() -> None:
    """O: 2 observations and 2 supporting keyframes; the anchor is the candidate keyframe."""
    st = make_state()
    n = make_node(st, "O-1")
    T1 = pose((0.02, 0.0, 0.0), yaw_deg=3.0)
    r0 = run_keyframe(st, 0, I4, [(n, seen_from(WORLD_CUBE, I4, view_score=0.3))])
    assert not events(r0, K.PROMOTE_REJECT)  # 1 observation: promotion not tried, nothing logged
    r1 = run_keyframe(st, 1, T1, [(n, seen_from(WORLD_CUBE, T1, view_score=0.2))])
    assert n.stable and n.fused and n.anchor is not None and n.anchor.kf_id == 0
    assert n.anchor.support_kfs == [0, 1]
    (ev,) = events(r1, K.PROMOTE)
    assert ev.kf_id == 0 and "source=candidate" in ev.reason
    assert n.geom_source(st.poses, assoc_ready=True) is GeomSource.STABLE_ANCHOR_FUSED


def test_object_with_two_observations_on_one_keyframe_is_refused_for_support() -> None:
    """The keyframe-support minimum is separate from the observation minimum."""
    st = make_state()
    n = make_node(st, "O-1")
    n.obs_count = 1  # seen on an earlier non-keyframe frame
    rec = run_keyframe(st, 0, I4, [(n, seen_from(WORLD_CUBE, I4))])
    (ev,) = events(rec, K.PROMOTE_REJECT)
    assert ev.reason.startswith("support: 1 < 2") and not n.stable


def test_unit_needs_three_observations() -> None:
    """U: no promotion (and no refusal logged) at 2 observations; promoted from provisional at 3."""
    st = make_state()
    n = make_node(st, "U-1", Role.U, "knob")
    for kf in (0, 1):
        rec = run_keyframe(st, kf, I4, [(n, seen_from(WORLD_CUBE, I4, role=Role.U))])
        assert not events(rec, K.PROMOTE) and not events(rec, K.PROMOTE_REJECT)
    assert not n.stable
    rec = run_keyframe(st, 2, I4, [(n, seen_from(WORLD_CUBE, I4, role=Role.U))])
    (ev,) = events(rec, K.PROMOTE)
    assert "source=provisional" in ev.reason
    assert n.stable and n.anchor is not None and n.anchor.kf_id == 0 and n.anchor.support_kfs == [0, 1, 2]


@pytest.mark.parametrize(
    ("shift_box", "shift_centroid", "reason"),
    [(2.0, 0.0, "world_center"), (0.0, 0.5, "world_centroid")],
)
def test_promotion_refused_by_world_geometry(shift_box: float, shift_centroid: float, reason: str) -> None:
    """The anchored geometry must agree with the node's world EMA (box centre, then centroid)."""
    st = make_state()
    n = make_node(st, "U-1", Role.U, "knob")
    for kf in (0, 1):
        run_keyframe(st, kf, I4, [(n, seen_from(WORLD_CUBE, I4, role=Role.U))])
    fin = keyframe_input(st, 2, I4, [(n, seen_from(WORLD_CUBE, I4, role=Role.U))])
    assert n.box_min_world_est is not None and n.box_max_world_est is not None
    assert n.centroid_world_est is not None
    n.box_min_world_est = n.box_min_world_est + np.array([shift_box, 0.0, 0.0])
    n.box_max_world_est = n.box_max_world_est + np.array([shift_box, 0.0, 0.0])
    n.centroid_world_est = n.centroid_world_est + np.array([shift_centroid, 0.0, 0.0])
    rec = FrameRecords()
    commit_keyframe_geometry(st, fin, rec)
    (ev,) = events(rec, K.PROMOTE_REJECT)
    assert ev.reason.startswith(reason) and not n.stable and n.anchor is None


def test_border_rules_for_promotion() -> None:
    """A border-touched source promotes only for a carrier with 3 obs, 1024 points and view 0.12."""
    st = make_state()
    o = make_node(st, "O-1")
    c = make_node(st, "C-1", Role.C, "drawer")
    for kf in (0, 1):
        rec = run_keyframe(
            st,
            kf,
            I4,
            [
                (o, seen_from(WORLD_CUBE, I4, border=True)),
                (c, seen_from(WORLD_CUBE, I4, 1, role=Role.C, border=True, n_points=2000, view_score=0.2)),
            ],
        )
    rejects = {e.node_id: e.reason for e in events(rec, K.PROMOTE_REJECT)}
    assert rejects["O-1"].startswith("border:") and rejects["C-1"].startswith("border_carrier: obs=2")
    rec = run_keyframe(
        st,
        2,
        I4,
        [(c, seen_from(WORLD_CUBE, I4, 1, role=Role.C, border=True, n_points=2000, view_score=0.2))],
    )
    assert [e.node_id for e in events(rec, K.PROMOTE)] == ["C-1"] and not o.stable


# ---- §6.4, §6.5 fusion and its acceptance tests -----------------------------------------------------
REF = local_geom(0, cube((0.0, 0.0, 0.0), 0.1))


@pytest.mark.parametrize(
    ("obs", "role", "expected"),
    [
        (local_geom(0, cube((0.0, 0.0, 0.0), 0.1)), Role.O, ""),
        (local_geom(0, cube((0.0, 0.0, 0.0), 0.1), border=True), Role.O, "border"),
        (local_geom(0, cube((0.0, 0.0, 0.0), 0.1), border=True), Role.C, ""),
        (local_geom(0, cube((0.0, 0.0, 0.0), 0.1), n_points=5), Role.O, "quality"),
        (local_geom(0, cube((0.0, 0.0, 0.0), 0.1), view_score=0.005), Role.O, "quality"),
        # centre 0.3 m away > max(0.05, 1.5 × 0.173)
        (local_geom(0, cube((0.3, 0.0, 0.0), 0.1)), Role.O, "center"),
        # same centre, 5× the size
        (local_geom(0, cube((0.0, 0.0, 0.0), 0.5)), Role.O, "scale"),
        # same box, centroid 0.25 m away > max(0.08, 1.25 × 0.173)
        (local_geom(0, cube((0.0, 0.0, 0.0), 0.1), centroid=(0.25, 0.0, 0.0)), Role.O, "centroid"),
        # a thin slab just outside the box but inside it expanded by 0.35 × 0.1 per axis
        (local_geom(0, np.array([[0.055, -0.05, -0.05], [0.065, 0.05, 0.05]]), n_points=50), Role.O, ""),
        # the same slab beyond the expansion
        (local_geom(0, np.array([[0.09, -0.05, -0.05], [0.10, 0.05, 0.05]]), n_points=50), Role.O, "box"),
    ],
)
def test_acceptance_tests(obs: object, role: Role, expected: str) -> None:
    """Quality, centre/scale, centroid and box overlap-or-near, in that order."""
    why = acceptance_failure(REF, obs, role, make_state().cfg.anchor)
    assert why.split(":", 1)[0] == expected


def test_small_boxes_apart_fail_only_the_box_test() -> None:
    """Two 1 cm boxes 4 cm apart pass centre (floor 5 cm) and centroid (floor 8 cm) but not the box."""
    ref = local_geom(0, cube((0.0, 0.0, 0.0), 0.01))
    obs = local_geom(0, cube((0.04, 0.0, 0.0), 0.01))
    assert acceptance_failure(ref, obs, Role.U, make_state().cfg.anchor).startswith("box:")


def test_fusion_accepts_in_anchor_frame_and_refuses_far_views() -> None:
    """A consistent view is fused in the anchor's frame; one 0.5 m off is refused with the reason."""
    st = make_state(aux_anchors=False)
    n = make_node(st, "O-1")
    T0, T2 = pose(), pose((0.1, 0.0, 0.0), yaw_deg=8.0)
    st.poses.add_keyframe(0, 0, I4, T0)
    o0 = seen_from(WORLD_CUBE, T0)
    make_stable(n, local_geom(0, o0.points_cam, support=[0, 1]))
    o2 = seen_from(WORLD_CUBE, T2)
    rec = run_keyframe(st, 2, T2, [(n, o2)])
    (ev,) = events(rec, K.FUSE)
    assert ev.kf_id == 2
    expected = np.concatenate(
        [np.asarray(o0.points_cam, np.float64), transform(np.linalg.inv(T0) @ T2, o2.points_cam)]
    )
    assert n.anchor is not None and n.anchor.support_kfs == [0, 1, 2]
    np.testing.assert_allclose(n.anchor.points, expected, atol=1e-12)
    rec = run_keyframe(st, 3, I4, [(n, seen_from(WORLD_CUBE + np.array([0.5, 0.0, 0.0]), I4))])
    (ev,) = events(rec, K.FUSE_REJECT)
    assert ev.reason.startswith("center:") and n.anchor.support_kfs == [0, 1, 2]


def test_fused_geometry_is_capped_at_512_points() -> None:
    """Fusion concatenates and decimates to the cap with input points only."""
    st = make_state(aux_anchors=False)
    n = make_node(st, "O-1")
    st.poses.add_keyframe(0, 0, I4, I4)
    base = cube((0.0, 0.0, 1.0), 0.1, 8)
    make_stable(n, local_geom(0, base, support=[0, 1]))
    other = base + 0.007
    run_keyframe(st, 2, I4, [(n, make_obs(0, other))])
    assert n.anchor is not None and len(n.anchor.points) == 512
    pool = np.concatenate([base, np.asarray(other, np.float32).astype(np.float64)])
    d = np.linalg.norm(n.anchor.points[:, None, :] - pool[None, :, :], axis=2).min(axis=1)
    assert d.max() < 1e-12


# ---- §6.6 downsampling ------------------------------------------------------------------------------
def test_downsample_leaves_small_sets_untouched() -> None:
    """At or below the cap nothing is sorted, dropped or averaged."""
    p = cube((0.0, 0.0, 0.0), 0.001, 8)[::-1].copy()  # 512 points within one voxel, reversed
    np.testing.assert_array_equal(downsample_local(p, 512, 0.005), p)


def test_downsample_keeps_the_first_sorted_point_per_voxel_then_linspace() -> None:
    """Sort lexicographically, first point per 5 mm voxel, then evenly spaced indices to the cap."""
    rng = np.random.default_rng(0)
    base = np.stack(np.meshgrid(np.arange(10), np.arange(10), np.arange(6), indexing="ij"), -1).reshape(-1, 3)
    base = base * 0.01  # 600 points on a 1 cm grid: 600 distinct 5 mm voxels
    twins = base + np.array([0.001, 0.0, 0.0])  # the same voxels, later in lexicographic order
    pts = np.concatenate([twins, base])[rng.permutation(1200)]
    out = downsample_local(pts, 512, 0.005)
    sorted_base = base[np.lexsort((base[:, 2], base[:, 1], base[:, 0]))]
    np.testing.assert_allclose(out, sorted_base[np.linspace(0, 599, 512).astype(int)], atol=0)

    # scattered points (no ties in x) against a plain-Python reference of the rule
    scattered = rng.normal(scale=0.03, size=(1500, 3))
    kept: list[tuple[float, float, float]] = []
    voxels: set[tuple[int, int, int]] = set()
    for row in sorted(map(tuple, scattered)):
        key = tuple(int(v) for v in np.round(np.asarray(row) / 0.005))
        if key not in voxels:
            voxels.add(key)
            kept.append(row)
    ref = np.array(kept)
    if len(ref) > 512:
        ref = ref[np.linspace(0, len(ref) - 1, 512).astype(int)]
    np.testing.assert_array_equal(downsample_local(scattered, 512, 0.005), ref)

    few = np.concatenate([twins[:300], base[:300]])[rng.permutation(600)]
    out = downsample_local(few, 512, 0.005)
    b = base[:300]
    np.testing.assert_allclose(out, b[np.lexsort((b[:, 2], b[:, 1], b[:, 0]))], atol=0)


# ---- §6.7 auxiliary anchors and re-anchoring --------------------------------------------------------
def _stable_on_kf0(
    st_kwargs: dict[str, object], n_points: int = 20, view: float = 0.03
) -> tuple[MapState, NodeTrack]:
    """A stable O node anchored on keyframe 0 (identity pose) with a weak primary view."""
    st = make_state(**st_kwargs)
    n = make_node(st, "O-1")
    st.poses.add_keyframe(0, 0, I4, I4)
    make_stable(n, local_geom(0, seen_from(WORLD_CUBE, I4).points_cam, n_points=n_points, view_score=view))
    return st, n


def test_auxiliary_anchor_budget() -> None:
    """First / coverage / budget / beats-worst admissions, minimum quality, trimming by quality."""
    st, n = _stable_on_kf0({"reanchor": False})
    left, centre, right = (
        (40.0, 40.0, 120.0, 120.0),
        (280.0, 200.0, 360.0, 280.0),
        (560.0, 400.0, 620.0, 460.0),
    )

    def view(kf: int, n_points: int, v: float, box: tuple[float, float, float, float]) -> list[str]:
        obs = seen_from(WORLD_CUBE, I4, n_points=n_points, view_score=v, box_xyxy=box)
        return [e.reason.split(":")[0] for e in events(run_keyframe(st, kf, I4, [(n, obs)]), K.AUX_ANCHOR)]

    assert view(1, 32, 0.25, left) == ["first"]  # q = 0.625
    assert view(2, 64, 0.25, centre) == ["coverage"]  # q = 0.75
    assert view(3, 32, 0.25, centre) == ["budget"]  # q = 0.625
    assert view(4, 41, 0.25, left) == []  # q = 0.660, not > 0.625 + 0.05
    assert view(5, 64, 0.25, centre) == ["beats_worst"]  # q = 0.75 > 0.675: the worst (kf 3) goes
    assert [g.kf_id for g in n.aux_anchors] == [2, 5, 1]
    assert view(6, 8, 0.01, right) == []  # q = 0.195 < 0.3
    assert view(7, 32, 0.1, right) == []  # new coverage, but q = 0.415 is trimmed at once
    assert [g.kf_id for g in n.aux_anchors] == [2, 5, 1]
    assert all(len(g.points) for g in n.aux_anchors) and n.aux_anchors[0].coverage_cell == 4


def test_reanchor_needs_the_margin_and_a_non_border_view_and_keeps_world_geometry() -> None:
    """Re-anchor to a clearly better non-border auxiliary view; fused points stay put in the world."""
    poses = [
        pose(),
        pose((0.1, 0.0, 0.0), 10.0),
        pose((0.2, 0.0, 0.0), 20.0),
        pose((0.3, 0.05, 0.0), 30.0, 5.0),
    ]
    views = [(40, 0.05, False), (200, 0.3, True), (200, 0.3, False)]  # composites 0.41, border, 1.0

    def run(reanchor: bool) -> tuple[MapState, NodeTrack, list[FrameRecords]]:
        st, n = _stable_on_kf0({"reanchor": reanchor})
        recs = []
        for kf, (n_pts, v, border) in enumerate(views, start=1):
            obs = seen_from(WORLD_CUBE, poses[kf], n_points=n_pts, view_score=v, border=border)
            recs.append(run_keyframe(st, kf, poses[kf], [(n, obs)]))
        return st, n, recs

    st, n, recs = run(True)
    assert not events(recs[0], K.REANCHOR)  # 0.41 < 0.29 + 0.2
    assert not events(recs[1], K.REANCHOR)  # the better view touches the border
    (ev,) = events(recs[2], K.REANCHOR)
    assert ev.kf_id == 3 and ev.reason.startswith("kf 0 -> 3")
    assert n.anchor is not None and n.anchor.kf_id == 3 and n.last_reanchor_kf == 3
    assert 3 not in [g.kf_id for g in n.aux_anchors]
    twin_st, twin, _ = run(False)
    assert twin.anchor is not None and twin.anchor.kf_id == 0
    np.testing.assert_allclose(
        transform(st.poses.T_world_kf(3), n.anchor.points),
        transform(twin_st.poses.T_world_kf(0), twin.anchor.points),
        atol=1e-9,
    )
    np.testing.assert_allclose(
        transform(st.poses.T_world_kf(3), n.anchor.centroid.reshape(1, 3)),
        transform(twin_st.poses.T_world_kf(0), twin.anchor.centroid.reshape(1, 3)),
        atol=1e-9,
    )


def test_reanchor_cooldown() -> None:
    """No re-anchoring within 5 keyframes of the last one."""
    st = make_state()
    n = make_node(st, "O-1")
    st.poses.add_keyframe(10, 10, I4, I4)
    make_stable(n, local_geom(10, seen_from(WORLD_CUBE, I4).points_cam, n_points=20, view_score=0.03))
    n.anchor.support_kfs = [10, 11]
    n.last_reanchor_kf = 10
    good = {"n_points": 200, "view_score": 0.3}
    rec = run_keyframe(st, 14, I4, [(n, seen_from(WORLD_CUBE, I4, **good))])
    assert not events(rec, K.REANCHOR) and [g.kf_id for g in n.aux_anchors] == [14]
    rec = run_keyframe(st, 15, I4, [(n, seen_from(WORLD_CUBE, I4, **good))])
    (ev,) = events(rec, K.REANCHOR)
    assert n.anchor is not None and n.anchor.kf_id == ev.kf_id == 14 and n.last_reanchor_kf == 15


# ---- the key property -------------------------------------------------------------------------------
@pytest.mark.parametrize("scale", [1.0, 1.1])
def test_pose_update_of_the_anchor_keyframe_moves_the_node_by_exactly_that_correction(scale: float) -> None:
    """World geometry is read through the anchor's current pose: a correction of it moves the node."""
    st = make_state()
    a = make_node(st, "O-1")
    b = make_node(st, "O-2", label="cup")
    T0, T1 = pose((0.0, 0.0, 0.0), 2.0), pose((0.04, 0.0, 0.0), yaw_deg=6.0)
    other = cube((0.3, 0.1, 1.2), 0.08)
    run_keyframe(st, 0, T0, [(a, seen_from(WORLD_CUBE, T0))])
    run_keyframe(st, 1, T1, [(a, seen_from(WORLD_CUBE, T1)), (b, seen_from(other, T1, 1))])
    assert a.stable and a.anchor is not None and a.anchor.kf_id == 0
    T2 = pose((0.08, 0.0, 0.0), yaw_deg=10.0)
    assert events(run_keyframe(st, 2, T2, [(a, seen_from(WORLD_CUBE, T2))]), K.FUSE)
    assert a.anchor.support_kfs == [0, 1, 2]
    make_stable(b, local_geom(1, seen_from(other, T1).points_cam))
    src = GeomSource.STABLE_ANCHOR_FUSED
    # before the update the readout is the observed world geometry (float32 support points)
    world = transform(T0, a.anchor.points)
    assert np.linalg.norm(world[:, None] - WORLD_CUBE[None], axis=2).min(axis=1).max() < 1e-6
    corners_before = transform(T0, box_corners(a.anchor.box_min, a.anchor.box_max))
    box_b_before = b.world_box(st.poses, src)
    centroid_before = a.predict_centroid_world(st.poses, src)

    correction = pose((0.2, -0.1, 0.05), yaw_deg=25.0, roll_deg=-10.0)
    correction[:3, :3] *= scale
    T0_new = correction @ T0
    R = T0_new.copy()
    R[:3, :3] /= scale  # PoseUpdate carries the rotation and the Sim3 scale separately
    assert st.poses.apply(pose_update([0], [R], [scale])) == [0]

    moved = transform(correction, corners_before)
    lo, hi = a.world_box(st.poses, src)
    np.testing.assert_allclose(lo, moved.min(axis=0), atol=1e-9)
    np.testing.assert_allclose(hi, moved.max(axis=0), atol=1e-9)
    np.testing.assert_allclose(
        a.predict_centroid_world(st.poses, src),
        transform(correction, centroid_before.reshape(1, 3))[0],
        atol=1e-9,
    )
    for before, after in zip(box_b_before, b.world_box(st.poses, src), strict=True):
        np.testing.assert_array_equal(before, after)


# ---- the ablation and the world EMA -----------------------------------------------------------------
def test_without_stabilization_nodes_stay_unanchored_and_only_the_world_box_is_updated() -> None:
    """stabilization=False: no candidate, no anchor, no events; the second world-box EMA still runs."""
    st = make_state(stabilization=False)
    n = make_node(st, "O-1")
    for kf in (0, 1, 2):
        fin = keyframe_input(st, kf, I4, [(n, seen_from(WORLD_CUBE + np.array([0.01 * kf, 0, 0]), I4))])
        assert n.box_min_world_est is not None
        before = n.box_min_world_est.copy()
        rec = FrameRecords()
        commit_keyframe_geometry(st, fin, rec)
        fo = fin.observations[0]
        np.testing.assert_allclose(n.box_min_world_est, 0.7 * before + 0.3 * fo.box_min_world, atol=1e-12)
        assert not rec.node_events
    assert n.candidate is None and n.provisional is None and n.anchor is None and not n.stable
    assert n.last_seen_kf == 2
    assert n.geom_source(st.poses, assoc_ready=True) is GeomSource.WORLD_BBOX


def test_keyframe_runs_a_second_world_box_ema_with_stabilization() -> None:
    """The keyframe EMA is on the box only (the centroid EMA is association's, once per frame)."""
    st = make_state()
    n = make_node(st, "O-1")
    run_keyframe(st, 0, I4, [(n, seen_from(WORLD_CUBE, I4))])
    fin = keyframe_input(st, 1, I4, [(n, seen_from(WORLD_CUBE + np.array([0.02, 0, 0]), I4))])
    box, centroid = n.box_max_world_est.copy(), n.centroid_world_est.copy()
    commit_keyframe_geometry(st, fin, FrameRecords())
    np.testing.assert_allclose(n.box_max_world_est, 0.7 * box + 0.3 * fin.observations[0].box_max_world)
    np.testing.assert_array_equal(n.centroid_world_est, centroid)
    assert n.diag_world_est == pytest.approx(float(np.linalg.norm(n.box_max_world_est - n.box_min_world_est)))
