"""Loop-stage messages: loop candidates, the functional-topology scores behind them, their verification."""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from fslam.msgs.base import Value, message

__all__ = [
    "CandidateStream",
    "GraphletMatch",
    "LoopCandidate",
    "LoopCandidates",
    "TopologyCandidate",
    "TopologyRetrieval",
    "Verification",
    "VerificationResult",
]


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
        accepted: The pair passed verification (and, when ``loop.functional.audition`` is on, the audition);
            the optimize stage gates it before it becomes a loop factor.
        n_matches: Descriptor matches.
        n_inliers: Geometric inliers.
        inlier_frac: n_inliers / n_matches.
        T_query_match: 4×4 float64 pose of the candidate keyframe in the query's camera frame.
        reason: ``accepted``, the first failed test, or ``audition``.
        detail: The numbers behind the decision.
        streams: Every stream that proposed the pair, in :class:`CandidateStream` order (v2; empty in v1
            logs, whose only stream was ``visual``).
        information: 6×6 float64 information matrix of ``T_query_match`` from the inlier geometry of
            the fit (v3), tangent order [rotation rad, translation m], right perturbation
            ``T_query_match · Exp(ε)``; ``None`` when there was no fit and in older logs (the optimiser
            then uses its configured loop sigmas).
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
    streams: tuple[CandidateStream, ...] = ()
    information: np.ndarray | None = None


@message(version=3)
@dataclass(frozen=True, eq=False)
class VerificationResult(Value):
    """Verification outcomes for the candidates of a query keyframe (v2: ``Verification.streams``;
    v3: ``Verification.information``)."""

    frame: int
    stamp_ns: int
    query_kf: int
    results: tuple[Verification, ...]


@dataclass(frozen=True, eq=False)
class GraphletMatch(Value):
    """The best match ``h_g`` of one query graphlet ``g`` in a candidate keyframe (paper Eq. 14).

    Attributes:
        query_graphlet: Index of ``g`` in the query's ``/map/signature`` graphlets.
        match_graphlet: Index of ``h_g`` in the candidate's signature graphlets.
        query_nodes: The three node ids of ``g`` (signature order).
        match_nodes: The node of ``h_g`` corresponding to each query node (the best correspondence σ).
        w: w(g, h_g) = S_sem · S_shape.
        s_sem: S_sem(g, h_g): compatible nodes under σ / 3.
        s_shape: S_shape(g, h_g) = 1 / (1 + ‖η(g) − η(h_g)‖₁).
        n_edges: Functional edges of the query keyframe inside ``g`` (|E_g|).
        n_preserved: Of those, edges whose mapped endpoints, type and direction are an edge of ``h_g``.
        psi: ψ(g, h_g) = n_preserved / n_edges (NaN when ``g`` has no functional edge).
    """

    query_graphlet: int
    match_graphlet: int
    query_nodes: tuple[str, ...]
    match_nodes: tuple[str, ...]
    w: float
    s_sem: float
    s_shape: float
    n_edges: int
    n_preserved: int
    psi: float


@dataclass(frozen=True, eq=False)
class TopologyCandidate(Value):
    """A keyframe proposed by the object-topology and/or the functional-topology stream.

    Attributes:
        kf_id: Candidate keyframe.
        streams: The topology streams that proposed it (``object_topology``, ``functional_topology``).
        s_g: S_G (paper Eq. 7 / supplementary Eq. 15).
        s_f: S_F, the w-weighted functional-relation preservation rate (supplementary Eq. 17).
        s_ft: S_FT = S_G (1 + S_F) (paper Eq. 8).
        rank_g: Rank in the object-topology stream (0 = best; -1 when not in it).
        rank_ft: Rank in the functional-topology stream (-1 when not in it).
        verification: ``accepted``, the verification's reject reason, ``audition``, or ``not_verified``
            (outside the stream's ``loop.functional.verify_top_k_*`` budget).
        matches: The best match of every query graphlet with w > 0, in query-graphlet order.
    """

    kf_id: int
    streams: tuple[CandidateStream, ...]
    s_g: float
    s_f: float
    s_ft: float
    rank_g: int
    rank_ft: int
    verification: str
    matches: tuple[GraphletMatch, ...]


@message(version=1)
@dataclass(frozen=True, eq=False)
class TopologyRetrieval(Value):
    """Object- and functional-topology retrieval for a query keyframe (on ``/loop/topology``).

    Attributes:
        query_kf: Query keyframe (its ``/map/signature``).
        n_query_graphlets: Query graphlets compared (the first ``loop.functional.compare_graphlets``).
        n_keyframes: Keyframe signatures in the index before this one was added.
        n_scored: Keyframes whose S_G / S_FT were computed (the inverted index and the top-K bounds skip
            the rest; ``n_keyframes`` for an exhaustive scan).
        skipped: Empty, or why retrieval did not run (the reference's deficit gate).
        candidates: Every proposed keyframe, best S_FT first.
    """

    frame: int
    stamp_ns: int
    query_kf: int
    n_query_graphlets: int
    n_keyframes: int
    n_scored: int
    skipped: str
    candidates: tuple[TopologyCandidate, ...]
