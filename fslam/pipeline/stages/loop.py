"""The loop stage: visual and functional-topology loop candidates and their geometric verification.

On every new keyframe it queries the online bag-of-words index (then adds the keyframe) and verifies the
best ``loop.verify_top_k`` visual candidates from the recorded keyframe features (``/track/features``), so
a replay can verify pairs never verified live.

With ``loop.functional.enabled`` it also reads the mapper's keyframe signature (``/map/signature``; a
pipeline without a map stage has none, and the stage then runs on the visual stream alone) and proposes
object-topology (S_G) and functional-topology (S_FT) candidates from the graphlets
(:mod:`fslam.loop.functional`). They add to the visual candidates and never replace them: a pair proposed
by several streams is verified once and carries every stream that proposed it, and every pair goes
through the same verification. The reference's deficit gate and audition utility (mapper.md §13.5,
pipeline.md §3.3) are options, off by default. ``/loop/topology`` logs the scores and graphlet matches
behind every topology candidate.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from fslam.config import check_range, setting
from fslam.loop.functional import FunctionalLoopConfig, TopologyIndex, TopologyQuery, TopologyScore
from fslam.loop.retrieval import BowConfig, BowIndex, RetrievalCandidate
from fslam.loop.verify import PairVerification, VerifyConfig, verify_pair
from fslam.msgs import (
    CandidateStream,
    GraphletMatch,
    KeyframeFeatures,
    KeyframeSignature,
    LoopCandidate,
    LoopCandidates,
    TopologyCandidate,
    TopologyRetrieval,
    TrackingResult,
    Verification,
    VerificationResult,
)
from fslam.pipeline.errors import PipelineError
from fslam.pipeline.stage import Stage, StageContext, StageEnv, StageSpec

__all__ = ["LOOP", "LoopConfig", "LoopStage"]

SIGNATURE_TOPIC = "/map/signature"
_STREAM_ORDER = {s: i for i, s in enumerate(CandidateStream)}
_OT = CandidateStream.OBJECT_TOPOLOGY
_FT = CandidateStream.FUNCTIONAL_TOPOLOGY


@dataclass(frozen=True)
class LoopConfig:
    """Loop candidates and their verification."""

    retrieval: BowConfig = field(default_factory=BowConfig)
    verify: VerifyConfig = field(default_factory=VerifyConfig)
    verify_top_k: int = setting(4, "Visual candidates verified per keyframe (best first).")
    functional: FunctionalLoopConfig = field(default_factory=FunctionalLoopConfig)

    def __post_init__(self) -> None:
        check_range("loop.verify_top_k", self.verify_top_k, lo=0)


def _matches(score: TopologyScore) -> tuple[GraphletMatch, ...]:
    return tuple(
        GraphletMatch(
            m.query_graphlet,
            m.match_graphlet,
            m.query_nodes,
            m.match_nodes,
            m.w,
            m.s_sem,
            m.s_shape,
            m.n_edges,
            m.n_preserved,
            m.psi,
        )
        for m in score.matches
        if m.w > 0.0
    )


class LoopStage(Stage):
    """Retrieval and verification on keyframes."""

    def __init__(self, cfg: LoopConfig, env: StageEnv) -> None:
        self.cfg = cfg
        self.index = BowIndex(cfg.retrieval)
        self.topology = TopologyIndex(cfg.functional)
        self.features: dict[int, KeyframeFeatures] = {}

    def step(self, ctx: StageContext) -> Mapping[str, Any]:
        track: TrackingResult = ctx.inputs["/track/result"]
        if not track.is_keyframe:
            return {}
        feats: KeyframeFeatures | None = ctx.inputs.get("/track/features")
        if feats is None:
            return {}
        if feats.kf_id != track.new_kf_id:
            raise PipelineError(
                f"loop, frame {ctx.frame}: /track/features is keyframe {feats.kf_id}, /track/result says {track.new_kf_id}"
            )
        k = feats.kf_id
        self.features[k] = feats
        found = self.index.query_and_add(k, feats.descriptors)
        cands = [
            LoopCandidate(c.kf_id, CandidateStream.VISUAL, float(c.score), math.nan, math.nan, c.rank)
            for c in found
        ]
        streams: dict[int, set[CandidateStream]] = {}
        for c in found:
            streams.setdefault(c.kf_id, set()).add(CandidateStream.VISUAL)
        checked: dict[int, PairVerification] = {}
        for c in found[: self.cfg.verify_top_k]:
            checked[c.kf_id] = verify_pair(feats, self.features[c.kf_id], self.cfg.verify)
        topology: TopologyRetrieval | None = None
        fcfg = self.cfg.functional
        sig: KeyframeSignature | None = ctx.inputs.get(SIGNATURE_TOPIC)
        audition: dict[int, str] = {}
        if fcfg.enabled and sig is not None:
            if sig.kf_id != k:
                raise PipelineError(
                    f"loop, frame {ctx.frame}: {SIGNATURE_TOPIC} is keyframe {sig.kf_id}, /track/features says {k}"
                )
            topo, skipped = self._topology(k, sig, found, checked)
            supplements: list[int] = []
            for stream, ranked, budget in (
                (_OT, topo.object_topology if topo else (), fcfg.verify_top_k_object_topology),
                (_FT, topo.functional_topology if topo else (), fcfg.verify_top_k_functional_topology),
            ):
                for rank, s in enumerate(ranked):
                    score = s.s_g if stream is _OT else s.s_ft
                    cands.append(LoopCandidate(s.kf_id, stream, score, s.s_g, s.s_ft, rank))
                    streams.setdefault(s.kf_id, set()).add(stream)
                    if rank < budget and s.kf_id not in checked:
                        checked[s.kf_id] = verify_pair(feats, self.features[s.kf_id], self.cfg.verify)
                        supplements.append(s.kf_id)
            if fcfg.audition:
                audition = self._audition(k, supplements, checked, topo)
            topology = self._topology_message(ctx, k, topo, skipped, streams, checked, audition)
        results = []
        for kf_b, v in checked.items():
            accepted, reason, detail = v.accepted, str(v.reason), v.detail
            if kf_b in audition:
                accepted, reason, detail = False, "audition", audition[kf_b]
            results.append(
                Verification(
                    k,
                    kf_b,
                    accepted,
                    v.n_matches,
                    v.n_inliers,
                    float(v.inlier_frac),
                    v.T_a_b,
                    reason,
                    detail,
                    tuple(sorted(streams[kf_b], key=_STREAM_ORDER.__getitem__)),
                    v.information_ab,
                )
            )
        out: dict[str, Any] = {
            "/loop/candidates": LoopCandidates(ctx.frame, ctx.stamp_ns, k, tuple(cands)),
            "/loop/verification": VerificationResult(ctx.frame, ctx.stamp_ns, k, tuple(results)),
        }
        if topology is not None:
            out["/loop/topology"] = topology
        return out

    def _topology(
        self,
        k: int,
        sig: KeyframeSignature,
        found: tuple[RetrievalCandidate, ...],
        checked: Mapping[int, PairVerification],
    ) -> tuple[TopologyQuery | None, str]:
        """Retrieve topology candidates (unless the deficit gate skips it), then index the signature."""
        fcfg = self.cfg.functional
        skipped = ""
        if fcfg.deficit_gate:
            long_range = [
                kf for kf, v in checked.items() if v.accepted and abs(k - kf) >= fcfg.deficit_min_gap_kf
            ]
            if long_range:
                skipped = (
                    f"deficit gate: verified visual loop to keyframe {long_range[0]} "
                    f"({abs(k - long_range[0])} ≥ {fcfg.deficit_min_gap_kf} keyframes away)"
                )
        topo = None
        if not skipped:
            excl = [c.kf_id for c in found] if fcfg.skip_visual else []
            topo = self.topology.query(sig, exclude_kf_ids=excl)
        self.topology.add(sig)
        return topo, skipped

    def _audition(
        self,
        k: int,
        supplements: list[int],
        checked: Mapping[int, PairVerification],
        topo: TopologyQuery | None,
    ) -> dict[int, str]:
        """The reference's audition of the supplement pairs; returns the refused ones with why."""
        fcfg = self.cfg.functional
        if topo is None:
            return {}
        semantic: dict[int, float] = {}
        novelty: dict[int, float] = {}
        for s in topo.object_topology:
            semantic[s.kf_id] = max(semantic.get(s.kf_id, -math.inf), s.s_g)
            novelty[s.kf_id] = max(novelty.get(s.kf_id, 0.0), fcfg.audition_novelty_object_topology)
        for s in topo.functional_topology:
            semantic[s.kf_id] = max(semantic.get(s.kf_id, -math.inf), s.s_ft)
            novelty[s.kf_id] = max(novelty.get(s.kf_id, 0.0), fcfg.audition_novelty_functional_topology)
        utility: dict[int, tuple[float, str]] = {}
        refused: dict[int, str] = {}
        for kf in supplements:
            v = checked[kf]
            if not v.accepted:
                continue
            geom = min(
                1.0, max(0.0, (v.match_frac - fcfg.audition_geometry_offset) / fcfg.audition_geometry_span)
            )
            temporal = min(1.0, max(0.0, abs(k - kf) / fcfg.audition_temporal_span_kf))
            u = (
                fcfg.audition_w_geometry * geom
                + fcfg.audition_w_semantic * semantic[kf]
                + fcfg.audition_w_temporal * temporal
                + fcfg.audition_w_novelty * novelty[kf]
            )
            terms = (
                f"utility {u:.3f} (geometry {geom:.2f}, semantic {semantic[kf]:.3f}, temporal {temporal:.2f}, "
                f"novelty {novelty[kf]:.2f}), match fraction {v.match_frac:.3f}"
            )
            if v.match_frac < fcfg.audition_min_match_frac:
                refused[kf] = f"{terms} < {fcfg.audition_min_match_frac}"
            elif u < fcfg.audition_min_utility:
                refused[kf] = f"{terms}: utility < {fcfg.audition_min_utility}"
            else:
                utility[kf] = (u, terms)
        ranked = sorted(utility, key=lambda kf: (-utility[kf][0], kf))
        for kf in ranked[fcfg.audition_max_per_kf :]:
            refused[kf] = (
                f"{utility[kf][1]}: not among the best {fcfg.audition_max_per_kf} supplement(s) of the keyframe"
            )
        return refused

    def _topology_message(
        self,
        ctx: StageContext,
        k: int,
        topo: TopologyQuery | None,
        skipped: str,
        streams: Mapping[int, set[CandidateStream]],
        checked: Mapping[int, PairVerification],
        audition: Mapping[int, str],
    ) -> TopologyRetrieval:
        if topo is None:
            return TopologyRetrieval(ctx.frame, ctx.stamp_ns, k, 0, len(self.topology) - 1, 0, skipped, ())
        rank_g = {s.kf_id: r for r, s in enumerate(topo.object_topology)}
        rank_ft = {s.kf_id: r for r, s in enumerate(topo.functional_topology)}
        scores = {s.kf_id: s for s in (*topo.functional_topology, *topo.object_topology)}
        order = sorted(scores, key=lambda kf: (-scores[kf].s_ft, -scores[kf].s_g, kf))
        out = []
        for kf in order:
            s = scores[kf]
            v = checked.get(kf)
            outcome = "not_verified" if v is None else ("audition" if kf in audition else str(v.reason))
            topo_streams = tuple(x for x in (_OT, _FT) if x in streams[kf])
            out.append(
                TopologyCandidate(
                    kf,
                    topo_streams,
                    s.s_g,
                    s.s_f,
                    s.s_ft,
                    rank_g.get(kf, -1),
                    rank_ft.get(kf, -1),
                    outcome,
                    _matches(s),
                )
            )
        return TopologyRetrieval(
            ctx.frame,
            ctx.stamp_ns,
            k,
            topo.n_query_graphlets,
            topo.n_keyframes,
            topo.n_scored,
            skipped,
            tuple(out),
        )


def _reads(cfg: LoopConfig) -> tuple[str, ...]:
    """The mapper's signatures are read only by the functional-topology stream."""
    if cfg.functional.enabled:
        return ("/track/result", "/track/features", SIGNATURE_TOPIC)
    return ("/track/result", "/track/features")


LOOP = StageSpec(
    name="loop",
    config_type=LoopConfig,
    outputs={
        "/loop/candidates": LoopCandidates,
        "/loop/verification": VerificationResult,
        "/loop/topology": TopologyRetrieval,
    },
    factory=LoopStage,
    inputs=("/track/result", "/track/features", SIGNATURE_TOPIC),
    reads=_reads,
    doc="Visual (bag of words) and functional-topology (graphlet) loop candidates, geometric verification.",
)
