"""Inspection of recorded runs: why a node or a loop decision is the way it is (``fslam why``)."""

from __future__ import annotations

from fslam.inspect.errors import InspectError
from fslam.inspect.why import LoopHistory, NodeFate, NodeHistory, PairResult, loop_history, node_history

__all__ = [
    "InspectError",
    "LoopHistory",
    "NodeFate",
    "NodeHistory",
    "PairResult",
    "loop_history",
    "node_history",
]
