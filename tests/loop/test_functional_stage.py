"""The loop stage with functional-topology candidates on a recorded kitchen run: log, verification, gate."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fslam.diff import diff_logs
from fslam.log import Log, open_log
from fslam.msgs import (
    CandidateStream,
    LoopGateDecision,
    LoopGateSet,
    Verification,
    VerificationResult,
    codec_for,
    schema_version,
)
from fslam.pipeline import find_preset, load_recipe, record, replay
from fslam.pipeline.config import find_recipe

REPO = Path(__file__).resolve().parents[2]
FT, OT, VISUAL = (
    CandidateStream.FUNCTIONAL_TOPOLOGY,
    CandidateStream.OBJECT_TOPOLOGY,
    CandidateStream.VISUAL,
)
KITCHEN = [
    "source.trajectory.num_frames=60",
    "source.render.width=160",
    "source.render.height=120",
]


@pytest.fixture(scope="module")
def kitchen_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """60 frames of the synthetic kitchen at 160×120 (it comes back to its first keyframes), recorded once."""
    out = tmp_path_factory.mktemp("kitchen") / "kitchen.mcap"
    preset = find_preset("synthetic-kitchen")
    assert preset is not None
    record(pipeline_name="functional-slam", source_name="synthetic", recipes=[load_recipe(preset)],
           sets=KITCHEN, out=out)  # fmt: skip
    return out


@pytest.fixture(scope="module")
def functional_log(kitchen_log: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The kitchen replayed with ``replays/functional-loop.toml``."""
    out = tmp_path_factory.mktemp("functional") / "functional.mcap"
    replay(kitchen_log, recipes=[load_recipe(REPO / "replays" / "functional-loop.toml")], out=out)
    return out


def _verifications(log: Log) -> dict[tuple[int, int], Verification]:
    return {(v.kf_query, v.kf_match): v for m in log.read_topic("/loop/verification") for v in m.results}


def test_replay_writes_topology_candidates_with_their_stream(functional_log: Path) -> None:
    """/loop/candidates has FT and OT candidates; /loop/topology has their S_G, S_F, S_FT and matches."""
    log = open_log(functional_log)
    cands = [(m.query_kf, c) for m in log.read_topic("/loop/candidates") for c in m.candidates]
    ft = [(q, c) for q, c in cands if c.stream is FT]
    ot = [(q, c) for q, c in cands if c.stream is OT]
    assert ft and ot and any(c.stream is VISUAL for _, c in cands)
    topo = {m.query_kf: m for m in log.read_topic("/loop/topology")}
    for q, c in ft + ot:
        assert q - c.kf_id >= 10
        (tc,) = [t for t in topo[q].candidates if t.kf_id == c.kf_id]
        assert c.stream in tc.streams
        assert (c.s_g, c.s_ft) == (tc.s_g, tc.s_ft)
        assert c.score == (tc.s_ft if c.stream is FT else tc.s_g)
        assert tc.s_ft == pytest.approx(tc.s_g * (1 + tc.s_f), abs=1e-12)
        assert c.rank == (tc.rank_ft if c.stream is FT else tc.rank_g)
        # S_G is the mean over the compared query graphlets of w(g, h_g); the log keeps the w > 0 ones
        assert sum(m.w for m in tc.matches) / topo[q].n_query_graphlets == pytest.approx(tc.s_g, abs=1e-12)
        for m in tc.matches:
            assert m.w == pytest.approx(m.s_sem * m.s_shape, abs=1e-15) and len(m.match_nodes) == 3
    ver = _verifications(log)
    for q, c in ft:
        if c.rank < 3:  # loop.functional.verify_top_k_functional_topology
            assert FT in ver[(q, c.kf_id)].streams
    for v in ver.values():
        assert list(v.streams) == sorted(set(v.streams), key=list(CandidateStream).index) and v.streams


def test_why_and_view_show_s_f_and_the_graphlet_matches_of_topology_candidates(functional_log: Path) -> None:
    """fslam why's loop history and fslam view's loop panel carry, per topology candidate, S_F and the
    best graphlet match of every query graphlet, as /loop/topology logged them; visual rows have none."""
    from fslam.inspect.why import loop_history
    from fslam.viz.loops import loop_markdown

    log = open_log(functional_log)
    topo = {m.query_kf: m for m in log.read_topic("/loop/topology")}
    q = next(q for q, m in sorted(topo.items()) if any(t.matches for t in m.candidates))
    h = loop_history(log, q)
    assert h.topology is not None and h.topology.n_scored == topo[q].n_scored
    by_kf = {t.kf_id: t for t in topo[q].candidates}
    rows = [c for c in h.candidates if c.stream is not VISUAL]
    assert rows and all(np.isnan(c.s_f) and not c.graphlets for c in h.candidates if c.stream is VISUAL)
    for c in rows:
        t = by_kf[c.kf_id]
        assert c.s_f == t.s_f and len(c.graphlets) == len(t.matches)
        for g, m in zip(c.graphlets, t.matches, strict=True):
            assert (g.query_nodes, g.match_nodes, g.w, g.psi if m.n_edges else 0.0) == (
                tuple(m.query_nodes),
                tuple(m.match_nodes),
                m.w,
                m.psi if m.n_edges else 0.0,
            )
    frame = topo[q].frame
    cands = next(m for m in log.read_topic("/loop/candidates") if m.query_kf == q)
    md = loop_markdown(frame, cands, None, None, topo[q])
    t = next(t for t in topo[q].candidates if t.matches)
    assert f"| {t.s_f:.3f} |" in md and f"### Graphlet matches, kf {t.kf_id}" in md
    assert " ".join(t.matches[0].match_nodes) in md


def test_no_unverified_candidate_becomes_a_factor(functional_log: Path) -> None:
    """Every loop factor of the pose graph and every gate decision has a passing verification."""
    log = open_log(functional_log)
    ver = _verifications(log)
    rejected_ft = [k for k, v in ver.items() if FT in v.streams and not v.accepted]
    assert rejected_ft  # the FT stream did propose pairs that verification refused
    factors = {tuple(p) for u in log.read_topic("/optimize/poses") for p in u.loop_pairs.tolist()}
    assert factors
    for pair in factors:
        assert ver[pair].accepted
    for g in log.read_topic("/optimize/loops"):
        for d in g.decisions:
            v = ver[(d.kf_query, d.kf_match)]
            assert v.accepted and d.streams == v.streams
    assert not factors & set(rejected_ft)
    candidates = {(m.query_kf, c.kf_id) for m in log.read_topic("/loop/candidates") for c in m.candidates}
    assert not factors - set(ver) and set(ver) <= candidates


def test_disabled_is_the_visual_stage_and_the_ablation_recipe_equals_it(
    kitchen_log: Path, tmp_path: Path
) -> None:
    """wo-functional-loop.toml reproduces the recorded (default) loop and optimize channels byte for byte."""
    out = tmp_path / "wo.mcap"
    replay(kitchen_log, recipes=[load_recipe(find_recipe("wo-functional-loop"))], out=out)
    res = diff_logs(open_log(kitchen_log), open_log(out))
    assert res.identical, [(c.topic, c.first_frame, c.reason) for c in res.differing()]
    log = open_log(kitchen_log)
    assert "/loop/topology" not in log.logical_topics()
    assert all(v.streams == (VISUAL,) for v in _verifications(log).values())


def test_deficit_gate_skips_retrieval_after_a_long_range_visual_loop(
    kitchen_log: Path, tmp_path: Path
) -> None:
    """With the reference's deficit gate, retrieval runs exactly when no verified visual loop is ≥ 15 away."""
    out = tmp_path / "deficit.mcap"
    recipe = load_recipe(REPO / "replays" / "functional-loop.toml")
    replay(kitchen_log, recipes=[recipe], sets=["loop.functional.deficit_gate=true"], out=out)
    log = open_log(out)
    ver = _verifications(log)
    visual_budget = {  # the pairs verified for the visual stream (loop.verify_top_k = 4)
        (m.query_kf, c.kf_id) for m in log.read_topic("/loop/candidates") for c in m.candidates
        if c.stream is VISUAL and c.rank < 4
    }  # fmt: skip
    skipped = 0
    for t in log.read_topic("/loop/topology"):
        long_range = any(ver[p].accepted and p[0] - p[1] >= 15 for p in visual_budget if p[0] == t.query_kf)
        assert bool(t.skipped) == long_range, t.query_kf
        if t.skipped:
            skipped += 1
            assert t.candidates == () and "deficit gate" in t.skipped
            assert all(v.streams == (VISUAL,) for (q, _), v in ver.items() if q == t.query_kf)
    assert skipped


def test_audition_keeps_the_best_supplement_per_keyframe(kitchen_log: Path, tmp_path: Path) -> None:
    """With the reference's audition, at most one verified supplement per keyframe stays accepted."""
    out = tmp_path / "audition.mcap"
    recipe = load_recipe(REPO / "replays" / "functional-loop.toml")
    sets = ["loop.functional.audition=true", "loop.verify_top_k=0", "loop.verify.min_inliers=15"]
    replay(kitchen_log, recipes=[recipe], sets=sets, out=out)
    log = open_log(out)
    refused = 0
    for m in log.read_topic("/loop/verification"):
        assert sum(v.accepted for v in m.results) <= 1  # no visual budget: every pair is a supplement
        for v in m.results:
            assert v.streams and set(v.streams) & {OT, FT}
            if v.reason == "audition":
                refused += 1
                assert not v.accepted and "utility" in v.detail
    assert refused
    factors = {tuple(p) for u in log.read_topic("/optimize/poses") for p in u.loop_pairs.tolist()}
    ver = _verifications(log)
    assert all(ver[p].accepted for p in factors)


def test_without_a_map_stage_the_visual_stream_runs_alone(tmp_path: Path) -> None:
    """The slam pipeline has no /map/signature: with the functional stream on, loops are visual only."""
    out = tmp_path / "slam.mcap"
    preset = find_preset("synthetic-tiny")
    assert preset is not None
    record(pipeline_name="slam", source_name="synthetic", recipes=[load_recipe(preset)],
           sets=["loop.functional.enabled=true"], out=out)  # fmt: skip
    log = open_log(out)
    assert "/loop/topology" not in log.logical_topics()
    cands = [c for m in log.read_topic("/loop/candidates") for c in m.candidates]
    assert cands and all(c.stream is VISUAL for c in cands)
    assert all(v.streams == (VISUAL,) for v in _verifications(log).values())


def test_stream_fields_are_appended_and_v1_payloads_decode() -> None:
    """The streams fields follow every v1 field (v2; later versions append after them), so a v1 payload,
    which lacks them, decodes with no streams."""
    assert schema_version(VerificationResult) >= 2 and schema_version(LoopGateSet) >= 2
    for cls in (Verification, LoopGateDecision):
        fields = codec_for(cls).pb_cls.DESCRIPTOR.fields
        i = [f.name for f in fields].index("streams")
        assert fields[i].number == i + 1 and all(f.number > i + 1 for f in fields[i + 1 :])
    v1 = Verification(3, 0, True, 50, 45, 0.9, np.eye(4), "accepted", "45 inliers")  # what a v1 log holds
    data = codec_for(VerificationResult).encode(VerificationResult(7, 70, 3, (v1,)))
    back = codec_for(VerificationResult).decode(data)
    assert back.results[0].streams == () and back.results[0].n_inliers == 45
    v2 = VerificationResult(
        7, 70, 3, (Verification(3, 0, True, 50, 45, 0.9, np.eye(4), "accepted", "", (VISUAL, FT)),)
    )
    assert codec_for(VerificationResult).decode(codec_for(VerificationResult).encode(v2)).results[
        0
    ].streams == (
        VISUAL,
        FT,
    )


def test_loop_recall_counts_what_the_log_holds(functional_log: Path) -> None:
    """fslam.loop.bench.loop_recall: with no overlap needed every pair ≥ the gap is a revisit, with an
    impossible overlap none is; the counts then equal those read directly from the log, and requiring
    more overlap never adds revisit queries."""
    from fslam.loop.bench import loop_recall

    log = open_log(functional_log)
    kfs = sorted(f.kf_id for f in log.read_topic("/track/features"))
    cands = [(m.query_kf, c) for m in log.read_topic("/loop/candidates") for c in m.candidates]
    accepted = [v for m in log.read_topic("/loop/verification") for v in m.results if v.accepted]
    every = loop_recall(str(functional_log), min_overlap=0.0)
    assert every.n_keyframes == len(kfs) and every.n_revisit_queries == sum(1 for k in kfs if k >= 10)
    for s in CandidateStream:
        if s is CandidateStream.FUNCTIONAL:
            continue
        mine = [(q, c) for q, c in cands if c.stream is s]
        assert every.proposed[s.value] == len(mine)
        assert every.proposed_wrong[s.value] == sum(1 for q, c in mine if q - c.kf_id < 10)
        found = {v.kf_query for v in accepted if s in v.streams and v.kf_query - v.kf_match >= 10}
        assert every.found[s.value] == len(found)
    none = loop_recall(str(functional_log), min_overlap=1.01)
    assert none.n_revisit_queries == 0 and not any(none.found.values())
    for s in (VISUAL, OT, FT):
        assert none.verified_wrong[s.value] == sum(1 for v in accepted if s in v.streams)
    some = loop_recall(str(functional_log))
    assert none.n_revisit_queries <= some.n_revisit_queries <= every.n_revisit_queries
    assert some.gate_added[0] + some.gate_added[1] == every.gate_added[0] + every.gate_added[1]
