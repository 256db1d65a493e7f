"""Loop closure: visual and functional-topology place recognition over keyframes, geometric verification."""

from __future__ import annotations

from fslam.loop.errors import LoopError
from fslam.loop.functional import (
    FunctionalLoopConfig,
    GraphletScore,
    TopologyIndex,
    TopologyQuery,
    TopologyScore,
    pair_scores,
)
from fslam.loop.retrieval import BowConfig, BowIndex, RetrievalCandidate, Vocabulary, train_vocabulary

__all__ = [
    "BowConfig",
    "BowIndex",
    "FunctionalLoopConfig",
    "GraphletScore",
    "LoopError",
    "RetrievalCandidate",
    "TopologyIndex",
    "TopologyQuery",
    "TopologyScore",
    "Vocabulary",
    "pair_scores",
    "train_vocabulary",
]
