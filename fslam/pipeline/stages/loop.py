"""The loop stage: visual place retrieval over keyframes and geometric verification of candidates.

On every new keyframe it queries the online bag-of-words index (then adds the keyframe), writes the
candidates to ``/loop/candidates`` and verifies the best ones from the recorded keyframe features
(``/track/features``), so a replay can verify pairs never verified live. The functional-topology
candidate streams of the paper join this stage when the mapper lands.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from fslam.config import check_range, setting
from fslam.loop.retrieval import BowConfig, BowIndex
from fslam.loop.verify import VerifyConfig, verify_pair
from fslam.msgs import (
    CandidateStream,
    KeyframeFeatures,
    LoopCandidate,
    LoopCandidates,
    TrackingResult,
    Verification,
    VerificationResult,
)
from fslam.pipeline.errors import PipelineError
from fslam.pipeline.stage import StageContext, StageEnv, StageSpec

__all__ = ["LOOP", "LoopConfig", "LoopStage"]


@dataclass(frozen=True)
class LoopConfig:
    """Loop candidates and their verification."""

    retrieval: BowConfig = field(default_factory=BowConfig)
    verify: VerifyConfig = field(default_factory=VerifyConfig)
    verify_top_k: int = setting(4, "Visual candidates verified per keyframe (best first).")

    def __post_init__(self) -> None:
        check_range("loop.verify_top_k", self.verify_top_k, lo=0)


class LoopStage:
    """Retrieval and verification on keyframes."""

    def __init__(self, cfg: LoopConfig, env: StageEnv) -> None:
        self.cfg = cfg
        self.index = BowIndex(cfg.retrieval)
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
        cands = tuple(
            LoopCandidate(c.kf_id, CandidateStream.VISUAL, float(c.score), math.nan, math.nan, c.rank)
            for c in found
        )
        results = []
        for c in found[: self.cfg.verify_top_k]:
            v = verify_pair(feats, self.features[c.kf_id], self.cfg.verify)
            results.append(
                Verification(
                    k,
                    c.kf_id,
                    v.accepted,
                    v.n_matches,
                    v.n_inliers,
                    float(v.inlier_frac),
                    v.T_a_b,
                    str(v.reason),
                    v.detail,
                )
            )
        return {
            "/loop/candidates": LoopCandidates(ctx.frame, ctx.stamp_ns, k, cands),
            "/loop/verification": VerificationResult(ctx.frame, ctx.stamp_ns, k, tuple(results)),
        }


LOOP = StageSpec(
    name="loop",
    config_type=LoopConfig,
    outputs={"/loop/candidates": LoopCandidates, "/loop/verification": VerificationResult},
    factory=LoopStage,
    inputs=("/track/result", "/track/features"),
    doc="Visual retrieval (online bag of words) and geometric verification of keyframe pairs.",
)
