"""``fslam why``: node and loop histories on a hand-built run with a known history, cross-checked on a
recorded synthetic run against an independent read of the log, and the CLI's human, JSON and error output.

The hand-built run (frames 0–6 and the end-of-run frame 7):

* frame 0 (keyframe 0): detection 0 'mug' → birth of O-000000-00;
* frame 1: detections 0 and 1 'mug'; O-000000-00 takes detection 0, detection 1 loses it and is born
  as O-000001-01;
* frame 2 (keyframe 1): O-000001-01 takes detection 0, O-000000-00 is gated by distance; detection 1
  'handle' is born as U-000002-01, whose posterior holds both O nodes; O-000000-00 is promoted;
  a tentative U-000002-01 → O-000001-01 edge;
* frame 3: the edge is committed (stable_commit); detection 2 'cup' is born as O-000003-00; a remote
  posterior pairs U-000002-01 with O-000001-01;
* frame 4 (keyframe 2): O-000000-00 absorbs O-000001-01 (merge);
* frame 5: O-000003-00 absorbs O-000000-00 (so O-000001-01 went O-000000-00 → O-000003-00);
* frame 6 (keyframe 3): U-000006-00 born and deleted; loop query of keyframe 3 with visual and
  functional-topology candidates, one verified and added, and the pose update it produced;
* frame 7: the final snapshot, which also holds O-000005-07, a node known only from the snapshot.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from fslam import msgs
from fslam.inspect import InspectError, NodeFate, PairResult, loop_history, node_history
from fslam.log import Log, open_log
from fslam.msgs import (
    AssocGate,
    AssociationOutcome,
    CandidateStream,
    EdgeEventKind,
    EdgeRetention,
    EdgeStatus,
    EdgeType,
    GeomSource,
    NodeEventKind,
    Role,
)
from fslam.pipeline import find_preset, load_recipe, record
from tests.conftest import CliResult
from tests.log.helpers import write_log

NAN = math.nan
STAMP = 1_000_000


def _stamp(frame: int) -> int:
    return 1_000 + frame * STAMP


# -- builders -----------------------------------------------------------------------------------------
def _block(
    role: Role,
    stage: int,
    dets: list[int],
    nodes: list[str],
    gate: list[list[AssocGate]],
    score: list[list[float]],
    assigned: list[int],
    dist_m: list[list[float]] | None = None,
) -> msgs.AssociationBlock:
    """A block whose terms are distinct functions of the score (NaN where the score is NaN)."""
    n, m = len(dets), len(nodes)
    s = np.array(score, np.float32).reshape(n, m)
    valid = np.isfinite(s)

    def term(f: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
        return np.where(valid, f(s), np.float32(np.nan)).astype(np.float32)

    d = np.array(dist_m, np.float32).reshape(n, m) if dist_m is not None else term(lambda x: x * 0.1)
    return msgs.AssociationBlock(
        role=role,
        stage=stage,
        obs_det_ids=np.array(dets, np.int32),
        node_ids=tuple(nodes),
        overlap=np.where(valid, s * 0.5, np.float32(0)).astype(np.float32),
        dist_m=d,
        tau_m=np.full((n, m), 0.3, np.float32),
        dist_term=term(lambda x: x * 0.7),
        label_term=term(lambda x: np.ones_like(x)),
        subtype_term=term(lambda x: np.full_like(x, 0.5)),
        parent_term=term(lambda x: x * 0.2),
        penalty=term(lambda x: np.zeros_like(x)),
        adjust=term(lambda x: np.full_like(x, -0.01)),
        score=s,
        gate=np.array([[int(g) for g in row] for row in gate], np.int8).reshape(n, m),
        assigned=np.array(assigned, np.int32),
    )


def _rec(det: int, label: str, outcome: AssociationOutcome, node: str, stage: int, score: float, reason: str):
    return msgs.AssociationRecord(det, Role.O, label, outcome, node, stage, score, "", NAN, reason)


def _obs(det: int, label: str, role: Role, box: tuple[float, float, float, float], score: float):
    return msgs.NodeObservation(
        det_id=det,
        label=label,
        raw_label=label.upper(),
        role=role,
        score=score,
        box_xyxy=box,
        touches_border=False,
        mask_area_px=120 + det,
        n_points_valid=50,
        n_points=40 + det,
        points_cam=np.zeros((2, 3), np.float32),
        centroid_cam=(0.1 * det, 0.2, 1.5),
        box_min_cam=(0.0, 0.0, 1.4),
        box_max_cam=(0.2, 0.4, 1.6),
        mean_confidence=0.9,
        view_score=0.05 + det / 100,
        iqr_filtered=False,
        dbscan_applied=False,
        allowed_parents=("mug",) if role is Role.U else (),
        preferred_parents=(),
        fallback_parents=(),
        preferred_parent_role="",
        is_direct_unit=False,
        owner_mode="",
        local_parent_dets=(),
        strong_parent_dets=(),
        subtype="",
        subtype_conf=0.0,
        owner_label="",
    )


def _obs_set(frame: int, kf: int, obs: list[msgs.NodeObservation]) -> msgs.ObservationSet:
    cam = msgs.CameraIntrinsics(160, 120, 100.0, 100.0, 80.0, 60.0)
    return msgs.ObservationSet(frame, _stamp(frame), kf, True, cam, tuple(obs), (), (), (), ())


def _ne(node: str, kind: NodeEventKind, reason: str, *, det: int = -1, kf: int = -1, other: str = ""):
    role = Role(node[0])
    return msgs.NodeEvent(node, kind, reason, det, kf, other, "handle" if role is Role.U else "mug", role)


def _ee(
    edge: str, kind: EdgeEventKind, status: EdgeStatus, reason: str, support: float, dst: str = "O-000001-01"
):
    return msgs.EdgeEvent(
        edge,
        "U-000002-01",
        dst,
        EdgeType.OU,
        kind,
        status,
        EdgeRetention.TTL,
        reason,
        support,
        support / 2,
        "grab",
    )


def _events(frame: int, kf: int, nodes: list[msgs.NodeEvent], edges: list[msgs.EdgeEvent] = ()):
    return msgs.MapEvents(frame, _stamp(frame), kf, tuple(nodes), tuple(edges))


def _post(frame: int, u: list[float], r: list[float], n: list[int], **kw: Any) -> msgs.EdgePosteriorSet:
    base = dict(
        child="U-000002-01",
        parents=("O-000001-01", "O-000000-00"),
        u=np.array(u),
        r=np.array(r),
        support_frames=np.array(n, np.int32),
        top1="O-000001-01",
        top2="O-000000-00",
        margin=r[0] - r[1],
        latest_margin=u[0] - u[1],
        stable_parent="",
        stable=False,
        commit_ready=False,
        switches=0,
        ambiguity=1,
    )
    base.update(kw)
    return msgs.EdgePosteriorSet(frame, _stamp(frame), (msgs.LocalPosteriorUpdate(**base),))


def _snode(node: str, label: str, first: int, last: int, *, stable: bool = False) -> msgs.SnapshotNode:
    v = (0.5, 0.5, 0.5)
    return msgs.SnapshotNode(
        node,
        label,
        Role(node[0]),
        1 if stable else -1,
        GeomSource.STABLE_ANCHOR if stable else GeomSource.WORLD_BBOX,
        v,
        v,
        v,
        (1.0, 2.0, 3.0),
        (0.9, 1.9, 2.9),
        (1.1, 2.1, 3.1),
        3,
        stable,
        first,
        last,
    )


def _sedge(edge: str, dst: str) -> msgs.SnapshotEdge:
    return msgs.SnapshotEdge(
        edge,
        "U-000002-01",
        dst,
        EdgeType.OU,
        EdgeStatus.COMMITTED,
        EdgeRetention.TTL,
        4.0,
        2.0,
        "grab",
        1,
        2,
        6,
        "",
    )


def _track(frame: int, kf: int, new_kf: int, x: float) -> msgs.TrackingResult:
    T = np.eye(4)
    T[0, 3] = x
    return msgs.TrackingResult(
        frame, _stamp(frame), kf, new_kf, new_kf >= 0, np.eye(4), T, msgs.TrackStatus.OK, 10, 10, 1.0, -1, ""
    )


def _cands(frame: int, kf: int, cands: list[msgs.LoopCandidate]) -> msgs.LoopCandidates:
    return msgs.LoopCandidates(frame, _stamp(frame), kf, tuple(cands))


def _ver(q: int, m: int, accepted: bool, n: int, inl: int, reason: str) -> msgs.Verification:
    return msgs.Verification(
        q, m, accepted, n, inl, inl / n if n else 0.0, np.eye(4), reason, f"{inl} of {n}"
    )


E = "O-U:000002:1>0"

ASSOC = {
    0: msgs.AssociationSet(
        0,
        _stamp(0),
        (_block(Role.O, 1, [0], [], [[]], [[]], [-1]),),
        (_rec(0, "mug", AssociationOutcome.NEW, "O-000000-00", 0, NAN, "no_candidate"),),
    ),
    1: msgs.AssociationSet(
        1,
        _stamp(1),
        (
            _block(
                Role.O,
                1,
                [0, 1],
                ["O-000000-00"],
                [[AssocGate.PASSED], [AssocGate.LOST]],
                [[0.8], [0.6]],
                [0, -1],
            ),
        ),
        (
            _rec(0, "mug", AssociationOutcome.MATCHED, "O-000000-00", 1, 0.8, "stage1"),
            _rec(1, "mug", AssociationOutcome.NEW, "O-000001-01", 0, NAN, "lost"),
        ),
    ),
    2: msgs.AssociationSet(
        2,
        _stamp(2),
        (
            _block(
                Role.O,
                1,
                [0],
                ["O-000000-00", "O-000001-01"],
                [[AssocGate.DISTANCE, AssocGate.PASSED]],
                [[NAN, 0.9]],
                [1],
                dist_m=[[0.5, 0.09]],
            ),
        ),
        (_rec(0, "mug", AssociationOutcome.MATCHED, "O-000001-01", 1, 0.9, "stage1"),),
    ),
}

OBS = {
    0: _obs_set(0, 0, [_obs(0, "mug", Role.O, (10.0, 20.0, 50.0, 60.0), 0.91)]),
    1: _obs_set(
        1, 0, [_obs(0, "mug", Role.O, (11, 20, 50, 61), 0.9), _obs(1, "mug", Role.O, (90, 20, 130, 60), 0.8)]
    ),
    2: _obs_set(
        2,
        1,
        [_obs(0, "mug", Role.O, (90, 21, 130, 60), 0.85), _obs(1, "handle", Role.U, (95, 30, 100, 40), 0.7)],
    ),
}

EVENTS = {
    0: _events(
        0,
        0,
        [
            _ne("O-000000-00", NodeEventKind.BIRTH, "unmatched: no_candidate", det=0),
            _ne("O-000000-00", NodeEventKind.CANDIDATE, "first", det=0, kf=0),
        ],
    ),
    1: _events(1, 0, [_ne("O-000001-01", NodeEventKind.BIRTH, "unmatched: lost", det=1)]),
    2: _events(
        2,
        1,
        [
            _ne("U-000002-01", NodeEventKind.BIRTH, "unmatched: no_candidate", det=1),
            _ne("O-000000-00", NodeEventKind.PROMOTE, "promoted quality=0.9", det=0, kf=1),
        ],
        [_ee(E, EdgeEventKind.TENTATIVE, EdgeStatus.TENTATIVE, "tentative_posterior", 0.9)],
    ),
    3: _events(
        3,
        1,
        [_ne("O-000003-00", NodeEventKind.BIRTH, "unmatched: no_candidate", det=2)],
        [
            _ee(E, EdgeEventKind.TENTATIVE, EdgeStatus.TENTATIVE, "tentative_posterior", 1.8),
            _ee(E, EdgeEventKind.COMMIT, EdgeStatus.COMMITTED, "stable_commit", 1.8),
        ],
    ),
    4: _events(
        4,
        2,
        [_ne("O-000000-00", NodeEventKind.MERGE, "iou_merge iou=0.4", other="O-000001-01")],
        [_ee(E, EdgeEventKind.REPLACE, EdgeStatus.COMMITTED, "merge rewire", 1.8, dst="O-000000-00")],
    ),
    5: _events(5, 2, [_ne("O-000003-00", NodeEventKind.MERGE, "distance_prune d=0.01", other="O-000000-00")]),
    6: _events(
        6,
        3,
        [
            _ne("U-000006-00", NodeEventKind.BIRTH, "unmatched: no_candidate", det=0),
            _ne("U-000006-00", NodeEventKind.DELETE, "orphan_u_prune losses=2"),
        ],
    ),
}

POSTERIORS = {
    2: _post(2, [0.9, 0.2], [0.9, 0.2], [1, 1]),
    3: _post(3, [0.9, 0.0], [1.8, 0.2], [2, 1], stable_parent="O-000001-01", stable=True, commit_ready=True),
}

REMOTE = msgs.RemotePosteriorSet(
    3,
    _stamp(3),
    (
        msgs.RemotePosteriorUpdate(
            "handle|opens|mug",
            "opens",
            ("U-000002-01", "U-000002-01"),
            ("O-000001-01", "O-000000-00"),
            np.array([1.5, 0.0]),
            np.array([1.5, 0.4]),
            np.array([1, 1], np.int32),
            0,
            1.1,
            -1,
            "observed",
        ),
    ),
    0,
    (),
    0,
)

SNAPSHOTS = {  # on the keyframes: frame → (keyframe, nodes)
    0: (0, (_snode("O-000000-00", "mug", 0, 0),)),
    2: (
        1,
        (
            _snode("O-000000-00", "mug", 0, 1, stable=True),
            _snode("O-000001-01", "mug", 1, 2),
            _snode("U-000002-01", "handle", 2, 2),
        ),
    ),
    4: (
        2,
        (
            _snode("O-000000-00", "mug", 0, 2, stable=True),
            _snode("O-000003-00", "cup", 3, 3),
            _snode("U-000002-01", "handle", 2, 3),
        ),
    ),
    6: (3, (_snode("O-000003-00", "cup", 3, 5, stable=True), _snode("U-000002-01", "handle", 2, 3))),
}
FINAL = msgs.GraphSnapshot(
    7,
    _stamp(6),
    3,
    True,
    (
        _snode("O-000003-00", "cup", 3, 5, stable=True),
        _snode("O-000005-07", "plate", 5, 5),
        _snode("U-000002-01", "handle", 2, 3),
    ),
    (_sedge(E, "O-000003-00"),),
)

LOOP_3 = _cands(
    6,
    3,
    [
        msgs.LoopCandidate(1, CandidateStream.VISUAL, 0.4, NAN, NAN, 1),
        msgs.LoopCandidate(0, CandidateStream.VISUAL, 0.7, NAN, NAN, 0),
        msgs.LoopCandidate(0, CandidateStream.FUNCTIONAL_TOPOLOGY, 0.9, 0.8, 0.9, 0),
    ],
)
VERIFY_3 = msgs.VerificationResult(
    6, _stamp(6), 3, (_ver(3, 0, True, 50, 40, "accepted"), _ver(3, 1, False, 8, 0, "too_few_matches"))
)
GATE_3 = msgs.LoopGateSet(6, _stamp(6), (msgs.LoopGateDecision(3, 0, True, "added", 0.02, 0.01, 3.5),))
T_OPT = np.stack([np.eye(4)] * 4)
T_OPT[:, 0, 3] = [0.0, 1.0, 2.0, 3.0 - 0.1]  # keyframe 3 (tracked at x = 3) moves 0.1 m
POSES = msgs.PoseUpdate(
    6,
    _stamp(6),
    7,
    (0, 1, 2, 3),
    T_OPT,
    np.ones(4),
    1,
    np.array([[3, 0]], np.int64),
    np.array([0.9]),
    4,
    2.0,
    0.5,
)


def _items() -> list[tuple[str, Any]]:
    kf_of = {0: (0, 0), 1: (0, -1), 2: (1, 1), 3: (1, -1), 4: (2, 2), 5: (2, -1), 6: (3, 3)}
    out: list[tuple[str, Any]] = []
    for f in range(7):
        kf, new = kf_of[f]
        out.append(("/track/result", _track(f, kf, new, float(max(new, kf)))))
        if f in OBS:
            out.append(("/lift/observations", OBS[f]))
        if f in ASSOC:
            out.append(("/map/association", ASSOC[f]))
        out.append(("/map/events", EVENTS[f]))
        if f in POSTERIORS:
            out.append(("/map/edge_posterior", POSTERIORS[f]))
        if f == 3:
            out.append(("/map/remote_posterior", REMOTE))
        if new >= 0:
            snap_kf, nodes = SNAPSHOTS[f]
            out.append(("/map/graph", msgs.GraphSnapshot(f, _stamp(f), snap_kf, False, nodes, ())))
            first = [msgs.LoopCandidate(0, CandidateStream.VISUAL, 0.5, NAN, NAN, 0)] if new == 1 else []
            out.append(("/loop/candidates", LOOP_3 if new == 3 else _cands(f, new, first)))
        if f == 6:
            out += [("/loop/verification", VERIFY_3), ("/optimize/loops", GATE_3), ("/optimize/poses", POSES)]
    out.append(("/map/graph", FINAL))
    return out


@pytest.fixture(scope="module")
def hand_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The hand-built run of the module docstring."""
    return write_log(tmp_path_factory.mktemp("why") / "hand.mcap", _items())


def _same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


# -- node histories on the hand-built run -------------------------------------------------------------
def test_birth_associations_merges_of_the_first_node(hand_log: Path) -> None:
    """O-000000-00: its birth observation, one won, one gated row with its terms, a promotion, the merge
    it survived and the merge that absorbed it."""
    h = node_history(open_log(hand_log), "O-000000-00")
    assert h.role is Role.O and h.birth is not None
    assert (h.birth.frame, h.birth.kf_id, h.birth.det_id, h.birth.reason) == (
        0,
        0,
        0,
        "unmatched: no_candidate",
    )
    o = h.birth.observation
    assert o is not None and (o.label, o.raw_label, o.box_xyxy, o.score, o.n_points) == (
        "mug",
        "MUG",
        (10.0, 20.0, 50.0, 60.0),
        0.91,
        40,
    )
    assert h.birth.candidates == ()  # the frame-0 block has no columns
    assert [(a.frame, a.det_id, a.result, a.pair.gate) for a in h.associations] == [
        (1, 0, PairResult.WON, AssocGate.PASSED),
        (1, 1, PairResult.LOST, AssocGate.LOST),
        (2, 0, PairResult.GATED, AssocGate.DISTANCE),
    ]
    won, lost, gated = h.associations
    b1 = ASSOC[1].blocks[0]
    for i, row in ((0, won), (1, lost)):
        for term in ("overlap", "dist_m", "tau_m", "dist_term", "label_term", "subtype_term", "parent_term",
                     "penalty", "adjust", "score"):  # fmt: skip
            assert _same(getattr(row.pair, term), float(getattr(b1, term)[i, 0])), term
    assert (won.winner, won.final_node, won.outcome, won.reason) == (
        "O-000000-00",
        "O-000000-00",
        "matched",
        "stage1",
    )
    assert (lost.winner, lost.final_node, lost.outcome, lost.reason) == ("", "O-000001-01", "new", "lost")
    assert math.isnan(gated.pair.score) and gated.pair.dist_m == pytest.approx(0.5)
    assert gated.winner == "O-000001-01" and gated.winner_score == pytest.approx(0.9)
    assert [c.node_id for c in gated.competitors] == ["O-000001-01"]
    assert h.counts() == {"won": 1, "lost": 1, "gated": 1}
    assert [e.kind for e in h.events] == [
        NodeEventKind.BIRTH,
        NodeEventKind.CANDIDATE,
        NodeEventKind.PROMOTE,
        NodeEventKind.MERGE,
    ]
    assert h.events[2].frame == 2 and h.events[2].kf_id == 1
    assert [(m.frame, m.survivor, m.absorbed) for m in h.merges] == [(4, "O-000000-00", "O-000001-01")]
    assert h.fate is NodeFate.MERGED and h.merged_into is not None
    assert (h.merged_into.frame, h.merged_into.survivor) == (5, "O-000003-00")
    assert h.merge_chain == ("O-000003-00",)
    assert [(q.frame, q.u, q.r, q.top1) for q in h.posterior_as_parent] == [
        (2, 0.2, 0.2, "O-000001-01"),
        (3, 0.0, 0.2, "O-000001-01"),
    ]
    assert [(r.frame, r.side, r.partner, r.top1) for r in h.remote] == [(3, "dst", "U-000002-01", False)]
    assert (
        h.state is not None and h.state.frame == 4 and not h.state.final
    )  # the last snapshot before its merge


def test_a_loser_is_born_from_the_row_it_lost_and_followed_through_two_merges(hand_log: Path) -> None:
    """O-000001-01 was born from the observation O-000000-00 took; it went O-000000-00 → O-000003-00."""
    h = node_history(open_log(hand_log), "O-000001-01")
    assert h.birth is not None and (h.birth.frame, h.birth.det_id, h.birth.reason) == (
        1,
        1,
        "unmatched: lost",
    )
    assert [(p.node_id, p.gate) for p in h.birth.candidates] == [("O-000000-00", AssocGate.LOST)]
    assert [(a.frame, a.result) for a in h.associations] == [(2, PairResult.WON)]
    assert [c.node_id for c in h.associations[0].competitors] == []  # the other cell was gated
    assert h.fate is NodeFate.MERGED and h.merged_into is not None
    assert (h.merged_into.frame, h.merged_into.survivor, h.merged_into.reason) == (
        4,
        "O-000000-00",
        "iou_merge iou=0.4",
    )
    assert h.merge_chain == ("O-000000-00", "O-000003-00")
    (edge,) = h.edges
    assert edge.edge_id == E and edge.commit_frame == 3 and edge.commit_reason == "stable_commit"
    assert edge.dst == "O-000000-00" and edge.last_kind is EdgeEventKind.REPLACE  # rewired by the merge
    assert edge.final_status == "committed"


def test_edges_posterior_and_remote_of_the_unit(hand_log: Path) -> None:
    """U-000002-01: its posterior over time, the edge events with the commit reason, its remote pairs."""
    h = node_history(open_log(hand_log), "U-000002-01")
    assert h.fate is NodeFate.ALIVE and h.final_frame == 7
    assert [
        (p.frame, p.parents, p.u, p.r, p.support_frames, p.stable, p.commit_ready) for p in h.posterior
    ] == [
        (2, ("O-000001-01", "O-000000-00"), (0.9, 0.2), (0.9, 0.2), (1, 1), False, False),
        (3, ("O-000001-01", "O-000000-00"), (0.9, 0.0), (1.8, 0.2), (2, 1), True, True),
    ]
    assert h.posterior[1].stable_parent == "O-000001-01"
    assert [(e.frame, e.kind, e.reason) for e in h.edge_events] == [
        (2, EdgeEventKind.TENTATIVE, "tentative_posterior"),
        (3, EdgeEventKind.TENTATIVE, "tentative_posterior"),
        (3, EdgeEventKind.COMMIT, "stable_commit"),
        (4, EdgeEventKind.REPLACE, "merge rewire"),
    ]
    (edge,) = h.edges
    assert (edge.first_frame, edge.last_frame, edge.n_events, edge.commit_frame) == (2, 4, 4, 3)
    assert [(r.relation_key, r.side, r.partner, r.omega, r.score, r.top1) for r in h.remote] == [
        ("handle|opens|mug", "src", "O-000001-01", 1.5, 1.5, True),
        ("handle|opens|mug", "src", "O-000000-00", 0.0, 0.4, False),
    ]
    assert h.state is not None and h.state.final and [e.dst for e in h.state.edges] == ["O-000003-00"]


def test_deleted_snapshot_only_and_unknown_nodes(hand_log: Path) -> None:
    """A deleted node, an id only the final snapshot knows, and an unknown id with close matches."""
    log = open_log(hand_log)
    d = node_history(log, "U-000006-00")
    assert d.fate is NodeFate.DELETED and d.deleted is not None
    assert (d.deleted.frame, d.deleted.reason) == (6, "orphan_u_prune losses=2")
    s = node_history(log, "O-000005-07")
    assert s.birth is None and s.events == () and s.fate is NodeFate.ALIVE
    assert s.state is not None and (s.state.label, s.state.frame, s.role) == ("plate", 7, Role.O)
    with pytest.raises(InspectError) as exc:
        node_history(log, "O-000000-0")
    assert "'O-000000-0'" in str(exc.value) and str(hand_log) in str(exc.value)
    assert "close matches: O-000000-00" in str(exc.value)


def test_to_dict_is_strict_json(hand_log: Path) -> None:
    """NaN terms become null, gates their names, enums their values; json.dumps(allow_nan=False) works."""
    d = json.loads(json.dumps(node_history(open_log(hand_log), "O-000000-00").to_dict(), allow_nan=False))
    assert d["kind"] == "node" and d["fate"] == "merged" and d["merge_chain"] == ["O-000003-00"]
    gated = d["associations"][2]
    assert (
        gated["result"] == "gated" and gated["pair"]["gate"] == "DISTANCE" and gated["pair"]["score"] is None
    )
    assert d["association_counts"] == {"won": 1, "lost": 1, "gated": 1}
    assert d["birth"]["observation"]["box_xyxy"] == [10.0, 20.0, 50.0, 60.0]


# -- loop histories on the hand-built run -------------------------------------------------------------
def test_loop_candidates_verification_gate_and_pose_update(hand_log: Path) -> None:
    """Keyframe 3: candidates by stream and rank, each with its verification and gate, and the update."""
    h = loop_history(open_log(hand_log), 3)
    assert h.frame == 6 and h.streams() == {"visual": 2, "functional_topology": 1}
    assert [(c.stream, c.rank, c.kf_id, c.score) for c in h.candidates] == [
        (CandidateStream.VISUAL, 0, 0, 0.7),
        (CandidateStream.VISUAL, 1, 1, 0.4),
        (CandidateStream.FUNCTIONAL_TOPOLOGY, 0, 0, 0.9),
    ]
    ft = h.candidates[2]
    assert (ft.s_g, ft.s_ft) == (0.8, 0.9)
    v0, v1 = h.candidates[0].verification, h.candidates[1].verification
    assert v0 is not None and (v0.accepted, v0.n_matches, v0.n_inliers, v0.reason) == (
        True,
        50,
        40,
        "accepted",
    )
    assert v1 is not None and (v1.accepted, v1.reason) == (False, "too_few_matches")
    g = h.candidates[0].gate
    assert g is not None and (g.added, g.reason, g.path_m) == (True, "added", 3.5)
    assert h.candidates[1].gate is None
    p = h.pose_update
    assert p is not None and (p.frame, p.apply_at_frame, p.n_loop_factors, p.iterations) == (6, 7, 1, 4)
    assert [(f.kf_query, f.kf_match, f.weight, f.final_weight) for f in p.factors] == [(3, 0, 0.9, 0.9)]
    assert p.kf_shift_m == pytest.approx(0.1) and p.kf_shift_rad == pytest.approx(0.0, abs=1e-9)


def test_pose_correction_of_a_keyframe_left_out_of_a_changed_keyframes_update() -> None:
    """A v2 update holds only the keyframes that changed: a query keyframe it leaves out kept the pose of the
    earlier update that holds it, so its shift is exactly 0 (and NaN only when no update holds it)."""
    from fslam.inspect.why import GateRow, _pose_correction

    T_first = np.stack([np.eye(4)] * 2)
    T_first[:, 0, 3] = [0.0, 1.0]
    first = msgs.PoseUpdate(
        2, _stamp(2), 3, (0, 1), T_first, np.ones(2), 0, np.zeros((0, 2), np.int64), np.zeros(0), 1, 0.0, 0.0
    )
    T_loop = np.eye(4)[None].copy()
    T_loop[0, 0, 3] = 0.05  # only keyframe 0 moves; keyframe 1 is left out, unchanged
    loop = msgs.PoseUpdate(
        6,
        _stamp(6),
        7,
        (0,),
        T_loop,
        np.ones(1),
        1,
        np.array([[1, 0]], np.int64),
        np.array([1.0]),
        3,
        1.0,
        0.1,
    )
    added = [GateRow(6, 1, 0, True, "added", 0.0, 0.0, 1.0)]

    class NoTrack:
        def has(self, topic: str) -> bool:
            return False

    p1 = _pose_correction(NoTrack(), 1, added, [first, loop])  # type: ignore[arg-type]
    assert p1 is not None and (p1.kf_shift_m, p1.kf_shift_rad) == (0.0, 0.0)
    p0 = _pose_correction(NoTrack(), 0, added, [first, loop])  # type: ignore[arg-type]
    assert p0 is not None and p0.kf_shift_m == pytest.approx(0.05)
    p5 = _pose_correction(NoTrack(), 5, added, [first, loop])  # type: ignore[arg-type]
    assert p5 is not None and math.isnan(p5.kf_shift_m)


def test_loop_without_candidates_as_candidate_and_unknown(hand_log: Path) -> None:
    """Keyframe 0 had no candidates but was one of keyframes 1 and 3; keyframe 9 was never a query."""
    log = open_log(hand_log)
    h = loop_history(log, 0)
    assert h.candidates == () and h.pose_update is None
    assert [(a.query_kf, a.stream, a.accepted, a.added) for a in h.as_candidate] == [
        (1, CandidateStream.VISUAL, None, None),
        (3, CandidateStream.VISUAL, True, True),
        (3, CandidateStream.FUNCTIONAL_TOPOLOGY, True, True),
    ]
    with pytest.raises(InspectError, match="keyframe 9 was never a loop query"):
        loop_history(log, 9)


def test_missing_channels_are_errors(tmp_path: Path) -> None:
    """A log without mapper or loop channels names what it lacks."""
    p = write_log(tmp_path / "bare.mcap", [("/track/result", _track(0, 0, 0, 0.0))])
    with pytest.raises(InspectError, match="no mapper channels"):
        node_history(open_log(p), "O-000000-00")
    with pytest.raises(InspectError, match="no /loop/candidates channel"):
        loop_history(open_log(p), 0)


# -- the CLI ------------------------------------------------------------------------------------------
def test_cli_human_and_json(hand_log: Path, cli: Callable[..., CliResult]) -> None:
    """The human output names the fate, the gate and the commit reason; --json parses to the history."""
    r = cli("why", hand_log, "node", "O-000001-01")
    assert r.exit_code == 0, r.stderr
    assert "merged into O-000000-00 at frame 4" in r.stdout and "O-000003-00" in r.stdout
    assert "stable_commit" in r.stdout and "unmatched: lost" in r.stdout
    assert "…" not in r.stdout  # wide tables are never squashed into ellipses
    r = cli("why", hand_log, "node", "O-000000-00")
    gated_cell = re.compile(r"│ gated +│ DISTANCE")  # the result and gate cells of a listed gated row
    assert "gated rows, grouped by stage and gate" in r.stdout and not gated_cell.search(r.stdout)
    r = cli("why", hand_log, "node", "O-000000-00", "--all")
    assert "gated rows, grouped" not in r.stdout and gated_cell.search(r.stdout)
    r = cli("why", hand_log, "node", "O-000000-00", "--json")
    assert r.exit_code == 0
    d = json.loads(r.stdout)
    assert d == json.loads(json.dumps(node_history(open_log(hand_log), "O-000000-00").to_dict()))
    assert [a["pair"]["gate"] for a in d["associations"]] == ["PASSED", "LOST", "DISTANCE"]
    r = cli("why", hand_log, "loop", "3")
    assert r.exit_code == 0 and "functional_topology" in r.stdout and "too_few_matches" in r.stdout
    assert "moved 0.1000 m" in r.stdout
    d = json.loads(cli("why", hand_log, "loop", "3", "--json").stdout)
    assert d["kind"] == "loop" and d["candidates"][0]["gate"]["added"] is True
    assert d["candidates"][2]["s_g"] == 0.8 and d["pose_update"]["factors"][0]["kf_match"] == 0


def test_cli_errors(hand_log: Path, cli: Callable[..., CliResult]) -> None:
    """Unknown ids exit 1 with one line naming the id; a non-integer keyframe is a usage error (2)."""
    r = cli("why", hand_log, "node", "U-999999-99")
    assert r.exit_code == 1 and "U-999999-99" in r.stderr and r.stdout == ""
    assert len(r.stderr.strip().splitlines()) == 1
    r = cli("why", hand_log, "loop", "9")
    assert r.exit_code == 1 and "keyframe 9" in r.stderr
    assert cli("why", hand_log, "loop", "kf3").exit_code == 2
    assert cli("why", hand_log, "edge", "3").exit_code == 2
    assert cli("why", hand_log.with_name("missing.mcap"), "node", "O-000000-00").exit_code == 1


# -- a recorded run, against an independent read --------------------------------------------------------
@pytest.fixture(scope="module")
def tiny_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """synthetic-tiny (24 frames) with the ground-truth backbone: births, merges, a closed loop."""
    preset = find_preset("synthetic-tiny")
    assert preset is not None
    out = tmp_path_factory.mktemp("why-tiny") / "tiny.mcap"
    record(
        pipeline_name="functional-slam",
        source_name="synthetic",
        recipes=[load_recipe(preset)],
        sets=['track.backbone="ground_truth"'],
        out=out,
    )
    return out


def _decoded(path: Path, topic: str, cls: type) -> list[Any]:
    """Every message of a topic, read with the mcap library and decoded with the message codec."""
    codec = msgs.codec_for(cls)
    with open(path, "rb") as f:
        return [codec.decode(m.data) for _, _, m in make_reader(f).iter_messages(topics=[topic])]


def test_recorded_node_histories_match_the_log(tiny_log: Path) -> None:
    """For every node: the birth is its birth event's frame and observation; every association cell it
    holds is reported with the log's numbers; every merge names its survivor."""
    events = _decoded(tiny_log, "/map/events", msgs.MapEvents)
    assoc = _decoded(tiny_log, "/map/association", msgs.AssociationSet)
    obs = {o.frame: o for o in _decoded(tiny_log, "/lift/observations", msgs.ObservationSet)}
    births = {
        n.node_id: (e.frame, n.det_id) for e in events for n in e.nodes if n.kind is NodeEventKind.BIRTH
    }
    merges = {n.other: (e.frame, n.node_id) for e in events for n in e.nodes if n.kind is NodeEventKind.MERGE}
    assert len(births) >= 10 and merges, "the tiny run should birth and merge nodes"
    log = open_log(tiny_log)
    for node_id, (frame, det) in sorted(births.items()):
        h = node_history(log, node_id)
        assert h.birth is not None and (h.birth.frame, h.birth.det_id) == (frame, det)
        o = next(x for x in obs[frame].observations if x.det_id == det)
        assert h.birth.observation is not None
        assert (h.birth.observation.box_xyxy, h.birth.observation.score) == (tuple(o.box_xyxy), o.score)
        expected = []
        for a in assoc:
            for b in a.blocks:
                if node_id not in b.node_ids:
                    continue
                j = b.node_ids.index(node_id)
                for i, d in enumerate(b.obs_det_ids.tolist()):
                    expected.append((a.frame, b.stage, d, int(b.gate[i, j]), b.score[i, j], b.overlap[i, j],
                                     b.dist_term[i, j], b.parent_term[i, j], int(b.assigned[i]) == j))  # fmt: skip
        got = [(r.frame, r.stage, r.det_id, int(r.pair.gate), r.pair.score, r.pair.overlap, r.pair.dist_term,
                r.pair.parent_term, r.result is PairResult.WON) for r in h.associations]  # fmt: skip
        assert len(got) == len(expected), node_id
        for g, x in zip(got, expected, strict=True):
            assert g[:4] == x[:4] and g[-1] == x[-1], node_id
            assert all(_same(float(u), float(v)) for u, v in zip(g[4:-1], x[4:-1], strict=True)), (
                node_id,
                g,
                x,
            )
        if node_id in merges:
            assert h.fate is NodeFate.MERGED and h.merged_into is not None
            assert (h.merged_into.frame, h.merged_into.survivor) == merges[node_id]
        absorbed = [
            n.other for e in events for n in e.nodes if n.kind is NodeEventKind.MERGE and n.node_id == node_id
        ]
        assert [m.absorbed for m in h.merges] == absorbed


def test_recorded_loop_histories_match_the_log(tiny_log: Path) -> None:
    """For every query keyframe: the candidates and verifications are those of the log."""
    cands = _decoded(tiny_log, "/loop/candidates", msgs.LoopCandidates)
    verifs = {v.query_kf: v for v in _decoded(tiny_log, "/loop/verification", msgs.VerificationResult)}
    gates = [d for g in _decoded(tiny_log, "/optimize/loops", msgs.LoopGateSet) for d in g.decisions]
    assert any(c.candidates for c in cands) and any(d.added for d in gates), (
        "the tiny run should close its loop"
    )
    log = open_log(tiny_log)
    for c in cands:
        h = loop_history(log, c.query_kf)
        assert h.frame == c.frame
        got = sorted((x.kf_id, x.stream.value, x.score, x.rank) for x in h.candidates)
        assert got == sorted((x.kf_id, x.stream.value, x.score, x.rank) for x in c.candidates)
        results = {r.kf_match: r for r in verifs[c.query_kf].results}
        for x in h.candidates:
            r = results.get(x.kf_id)
            if r is None:
                assert x.verification is None
            else:
                assert x.verification is not None
                assert (x.verification.accepted, x.verification.n_inliers, x.verification.reason) == (
                    r.accepted,
                    r.n_inliers,
                    r.reason,
                )
        added = [d for d in gates if d.kf_query == c.query_kf and d.added]
        assert (h.pose_update is not None) == bool(added)


def test_reads_no_bulk_lane_channel(tiny_log: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Only small-lane channels and /lift/observations are requested: no image, mask or pointmap chunk
    is ever decompressed (chunks never mix lanes and only chunks of requested channels are read)."""
    requested: set[str] = set()
    original = Log.iter_raw

    def spy(self: Log, topics: Any = None, **kwargs: Any) -> Any:
        assert topics is not None, "a read of every channel"
        requested.update(topics)
        return original(self, topics, **kwargs)

    monkeypatch.setattr(Log, "iter_raw", spy)
    log = open_log(tiny_log)
    births = [
        n.node_id for e in log.read_topic("/map/events") for n in e.nodes if n.kind is NodeEventKind.BIRTH
    ]
    last_query = log.read_topic("/loop/candidates")[-1].query_kf
    requested.clear()
    node_history(log, births[0])
    loop_history(log, last_query)
    lanes = {c.topic: c.metadata.get("fslam.lane") for c in log.channels()}
    assert requested and {lanes[t] for t in requested} <= {"small", "mid"}
    assert {t for t in requested if lanes[t] == "mid"} == {"/lift/observations"}


def _keys(v: Any) -> set[str]:
    if isinstance(v, dict):
        return set(v) | {k for x in v.values() for k in _keys(x)}
    if isinstance(v, list):
        return {k for x in v for k in _keys(x)}
    return set()


def test_json_keys_are_documented(hand_log: Path) -> None:
    """Every key the --json documents carry is named in docs/inspect.md."""
    doc = (Path(__file__).resolve().parents[2] / "docs" / "inspect.md").read_text()
    log = open_log(hand_log)
    keys = set()
    for node in ("O-000000-00", "O-000001-01", "U-000002-01", "U-000006-00"):
        keys |= _keys(node_history(log, node).to_dict())
    for kf in (0, 3):
        keys |= _keys(loop_history(log, kf).to_dict())
    missing = sorted(k for k in keys if f"`{k}`" not in doc)
    assert not missing, f"undocumented JSON keys: {missing}"
