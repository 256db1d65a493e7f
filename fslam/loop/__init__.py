"""Loop closure: visual place recognition over keyframes and geometric verification of candidate pairs."""

from __future__ import annotations

from fslam.loop.errors import LoopError
from fslam.loop.retrieval import BowConfig, BowIndex, RetrievalCandidate, Vocabulary, train_vocabulary

__all__ = [
    "BowConfig",
    "BowIndex",
    "LoopError",
    "RetrievalCandidate",
    "Vocabulary",
    "train_vocabulary",
]
