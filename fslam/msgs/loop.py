"""Loop-stage messages: loop candidates and their geometric verification."""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from fslam.msgs.base import Value, message

__all__ = ["CandidateStream", "LoopCandidate", "LoopCandidates", "Verification", "VerificationResult"]


class CandidateStream(enum.StrEnum):
    """Which retrieval stream proposed a loop candidate."""

    VISUAL = "visual"
    FUNCTIONAL = "functional"
    OBJECT_TOPOLOGY = "object_topology"
    FUNCTIONAL_TOPOLOGY = "functional_topology"


@dataclass(frozen=True, eq=False)
class LoopCandidate(Value):
    """One candidate keyframe for the query keyframe.

    Attributes:
        kf_id: Candidate keyframe.
        stream: Proposing stream.
        score: The stream's score (visual TF-IDF score, S_G or S_FT).
        s_g: Object-level topological similarity S_G (paper Eq. 7), NaN when not computed.
        s_ft: Functional-topological score S_FT (paper Eq. 8), NaN when not computed.
        rank: Rank within its stream (0 = best).
    """

    kf_id: int
    stream: CandidateStream
    score: float
    s_g: float
    s_ft: float
    rank: int


@message(version=1)
@dataclass(frozen=True, eq=False)
class LoopCandidates(Value):
    """Loop candidates proposed for a query keyframe."""

    frame: int
    stamp_ns: int
    query_kf: int
    candidates: tuple[LoopCandidate, ...]


@dataclass(frozen=True, eq=False)
class Verification(Value):
    """Geometric verification of one keyframe pair.

    Attributes:
        kf_query: Query keyframe.
        kf_match: Candidate keyframe.
        accepted: The pair became a loop constraint.
        n_matches: Descriptor matches.
        n_inliers: Geometric inliers.
        inlier_frac: n_inliers / n_matches.
        T_query_match: 4×4 float64 pose of the candidate keyframe in the query's camera frame.
        reason: ``accepted`` or the first failed test.
        detail: The numbers behind the decision.
    """

    kf_query: int
    kf_match: int
    accepted: bool
    n_matches: int
    n_inliers: int
    inlier_frac: float
    T_query_match: np.ndarray
    reason: str
    detail: str


@message(version=1)
@dataclass(frozen=True, eq=False)
class VerificationResult(Value):
    """Verification outcomes for the candidates of a query keyframe."""

    frame: int
    stamp_ns: int
    query_kf: int
    results: tuple[Verification, ...]
