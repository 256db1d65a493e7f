"""The first divergent decision agrees with an independent scan of the decision channels, carries both
runs' score terms, and the metric deltas are those of fslam eval."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fslam.diff import DecisionKind, diff_metrics, first_divergent_decision
from fslam.eval.log_eval import evaluate_log
from fslam.log import open_log
from fslam.msgs import AssocGate
from tests.diff.conftest import RECIPES

#: Decision channels in the order a frame's decisions are taken, and the kinds each can report.
CHANNEL_KINDS = {
    "association": {DecisionKind.ASSOCIATION, DecisionKind.BIRTH},
    "node_events": {
        DecisionKind.BIRTH,
        DecisionKind.PROMOTION,
        DecisionKind.ANCHOR,
        DecisionKind.MERGE,
        DecisionKind.DELETION,
        DecisionKind.NODE_UPDATE,
    },
    "edge_events": {DecisionKind.EDGE_COMMIT, DecisionKind.REMOTE_COMMIT, DecisionKind.EDGE_UPDATE},
    "verification": {DecisionKind.LOOP_VERIFICATION},
    "gate": {DecisionKind.LOOP_ACCEPTANCE},
}


def _scan(path: Path) -> dict[int, dict[str, Counter[tuple[Any, ...]]]]:
    """Per frame and channel, the multiset of decisions, read with the plain log reader."""
    log = open_log(path)
    out: dict[int, dict[str, Counter[tuple[Any, ...]]]] = {}

    def put(frame: int, channel: str, items: list[tuple[Any, ...]]) -> None:
        out.setdefault(frame, {})[channel] = Counter(items)

    topics = log.logical_topics()
    for s in log.read_topic("/map/association") if "/map/association" in topics else []:
        put(
            s.frame,
            "association",
            [(r.role.value, r.det_id, r.outcome.value, r.node_id, r.stage) for r in s.records],
        )
    for e in log.read_topic("/map/events") if "/map/events" in topics else []:
        put(e.frame, "node_events", [(n.kind.value, n.node_id, n.other, n.kf_id) for n in e.nodes])
        put(
            e.frame,
            "edge_events",
            [
                (
                    x.kind.value,
                    x.src,
                    x.dst,
                    x.edge_type.value,
                    x.status.value,
                    x.relation_text if x.edge_type.value == "remote" else "",
                )
                for x in e.edges
            ],
        )
    for v in log.read_topic("/loop/verification") if "/loop/verification" in topics else []:
        put(v.frame, "verification", [(r.kf_query, r.kf_match, r.accepted) for r in v.results])
    for g in log.read_topic("/optimize/loops") if "/optimize/loops" in topics else []:
        put(g.frame, "gate", [(d.kf_query, d.kf_match, d.added) for d in g.decisions])
    return out


def _first_difference(a: Path, b: Path) -> tuple[int, str, Counter[tuple[Any, ...]]] | None:
    """(frame, channel, symmetric difference) of the earliest frame whose decisions differ."""
    sa, sb = _scan(a), _scan(b)
    for frame in sorted(sa.keys() | sb.keys()):
        for channel in CHANNEL_KINDS:
            x = sa.get(frame, {}).get(channel, Counter())
            y = sb.get(frame, {}).get(channel, Counter())
            if x != y:
                return frame, channel, (x - y) + (y - x)
    return None


def _involved(channel: str, items: Counter[tuple[Any, ...]]) -> set[Any]:
    """The subjects the differing decisions concern."""
    if channel == "association":
        return {(t[0], t[1]) for t in items}
    if channel == "node_events":
        return {t[1] for t in items} | {t[2] for t in items if t[2]}
    if channel == "edge_events":
        return {t[1] for t in items}
    return {(t[0], t[1]) for t in items}


@pytest.mark.parametrize("name", [*RECIPES, "seed1"])
def test_first_divergence_agrees_with_an_independent_scan(
    kitchen: Path, kitchen_seed1: Path, replay_of: Callable[[str], Path], name: str
) -> None:
    """The reported frame is the first frame whose decisions differ, the kind belongs to the first
    channel that differs there, and the subject is among that channel's differing decisions."""
    b = kitchen_seed1 if name == "seed1" else replay_of(name)
    expected = _first_difference(kitchen, b)
    assert expected is not None
    frame, channel, items = expected
    d = first_divergent_decision(open_log(kitchen), open_log(b))
    f = d.first
    assert f is not None
    assert f.frame == frame
    assert f.kind in CHANNEL_KINDS[channel], (f.kind, channel)
    s = f.subject
    subject = {
        "observation": lambda: (s["role"], s["det_id"]),
        "node": lambda: s["node_id"],
        "merge": lambda: s["absorbed"],
        "edge": lambda: s["child"],
        "remote": lambda: s["src"],
        "loop": lambda: (s["kf_query"], s["kf_match"]),
    }[s["type"]]()
    assert subject in _involved(channel, items), (subject, items)
    assert (f.a is None) != (f.b is None) or f.a != f.b
    assert d.frames_decoded >= 1 and d.frames_compared >= d.frames_decoded


def test_identical_runs_have_no_divergent_decision(kitchen: Path, replay_of: Callable[[str], Path]) -> None:
    """An unchanged replay: every decision agrees, and no frame even needs decoding."""
    d = first_divergent_decision(open_log(kitchen), open_log(replay_of("same")))
    assert d.first is None and d.frames_decoded == 0 and d.frames_compared > 0
    assert _first_difference(kitchen, replay_of("same")) is None


def _association_divergence(kitchen: Path, b: Path) -> tuple[int, set[tuple[str, int]]]:
    """(frame, {(role, det)}) of the first frame whose association records differ, by an independent scan."""
    ra = {s.frame: s for s in open_log(kitchen).read_topic("/map/association")}
    rb = {s.frame: s for s in open_log(b).read_topic("/map/association")}

    def records(s: Any) -> dict[tuple[str, int], tuple[str, str, int]]:
        if s is None:
            return {}
        return {(r.role.value, r.det_id): (r.outcome.value, r.node_id, r.stage) for r in s.records}

    for frame in sorted(ra.keys() | rb.keys()):
        x, y = records(ra.get(frame)), records(rb.get(frame))
        keys = {k for k in x.keys() | y.keys() if x.get(k) != y.get(k)}
        if keys:
            return frame, keys
    raise AssertionError("no association differs")


@pytest.mark.parametrize("name", ["paper-exact", "wo-node-stabilization", "wo-temporal-edge-posterior"])
def test_association_divergence_carries_both_candidate_rows(
    kitchen: Path, replay_of: Callable[[str], Path], name: str
) -> None:
    """With only /map/association compared, the first divergence is in the first frame whose records
    differ; its candidate rows hold the AssociationBlock terms of both runs, cell for cell."""
    b = replay_of(name)
    only_association = ("/map/events", "/loop/*", "/optimize/*")
    d = first_divergent_decision(open_log(kitchen), open_log(b), ignore=only_association)
    f = d.first
    assert f is not None and f.kind in {DecisionKind.ASSOCIATION, DecisionKind.BIRTH}
    assert d.topics == ("/map/association",)
    frame, keys = _association_divergence(kitchen, b)
    role, det = f.subject["role"], f.subject["det_id"]
    assert f.frame == frame and (role, det) in keys
    assert f.candidates  # the observation had candidates in at least one run
    for path, side in ((kitchen, "a"), (b, "b")):
        s = next((x for x in open_log(path).read_topic("/map/association") if x.frame == frame), None)
        cells = {}
        for blk in s.blocks if s is not None else ():
            if blk.role.value != role or det not in blk.obs_det_ids.tolist():
                continue
            i = blk.obs_det_ids.tolist().index(det)
            for j, node in enumerate(blk.node_ids):
                cells[(blk.stage, node)] = (blk, i, j)
        got = {(c.stage, c.node_id): getattr(c, side) for c in f.candidates if getattr(c, side) is not None}
        assert got.keys() == cells.keys()
        for key, (blk, i, j) in cells.items():
            t = got[key]
            assert t.gate == AssocGate(int(blk.gate[i, j])).name
            assert t.assigned == (int(blk.assigned[i]) == j)
            for name, arr in (
                ("score", blk.score),
                ("overlap", blk.overlap),
                ("tau_m", blk.tau_m),
                ("label_term", blk.label_term),
            ):
                v = float(arr[i, j])
                assert (math.isnan(v) and math.isnan(getattr(t, name))) or getattr(t, name) == v


def test_later_divergence_is_found_after_identical_frames(
    kitchen: Path, replay_of: Callable[[str], Path]
) -> None:
    """rt-variant changes nothing before its scene lock: the divergence lies after identical frames,
    which are skipped on their bytes."""
    b = replay_of("rt-variant")
    d = first_divergent_decision(open_log(kitchen), open_log(b))
    assert d.first is not None and d.first.frame > 0
    assert d.frames_compared > d.frames_decoded


def test_metric_deltas_are_fslam_eval_numbers(kitchen: Path, kitchen_seed1: Path, toy_log: Path) -> None:
    """ATE RMSE and Recall@K of both runs as fslam eval computes them, delta = b − a; a log without
    tracking or ground truth is skipped with the reason."""
    m = diff_metrics(open_log(kitchen), open_log(kitchen_seed1))
    assert m.available
    ev_a, ev_b = evaluate_log(open_log(kitchen)), evaluate_log(open_log(kitchen_seed1))
    rows = {(r.group, r.profile, r.k, r.category): r for r in m.rows}
    ate = rows[("ate", "", 0, "optimized")]
    assert ate.a == ev_a.ate["optimized"].rmse_m and ate.b == ev_b.ate["optimized"].rmse_m
    assert ate.delta == pytest.approx(ate.b - ate.a)
    res_a = ev_a.graph[0]
    node = rows[("node", res_a.profile, res_a.nodes[0].k, "overall")]
    assert node.a == res_a.nodes[0].categories["overall"].value
    trip = rows[("triplet", res_a.profile, res_a.triplets[0].k, "overall")]
    assert trip.b == ev_b.graph[0].triplets[0].overall.value
    assert all(r.delta is None or np.isclose(r.delta, r.b - r.a) for r in m.rows)  # type: ignore[operator]
    skipped = diff_metrics(open_log(toy_log), open_log(toy_log))
    assert not skipped.available and "/track/result" in skipped.reason
