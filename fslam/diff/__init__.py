"""Run diffs: channel by channel, graph to graph, decision to decision, and metric deltas.

:func:`diff_logs` compares channels (the first differing frame per channel); :func:`diff_graphs` the
final (or any keyframe's) graphs under a node correspondence; :func:`first_divergent_decision` scans
the decision channels for the first decision that differs; :func:`diff_metrics` evaluates both runs;
:func:`diff_runs` does all four (``fslam diff``).
"""

from __future__ import annotations

from fslam.diff.channels import ChannelDiff, ChannelStatus, DiffResult, diff_logs
from fslam.diff.decisions import (
    DecisionDiff,
    DecisionKind,
    DecisionStage,
    DivergentDecision,
    config_changes,
    first_divergent_decision,
)
from fslam.diff.errors import DiffError
from fslam.diff.graph import GraphDiff, GraphDiffConfig, MatchMode, diff_graphs, lineage_relation
from fslam.diff.metrics import MetricsDiff, diff_metrics
from fslam.diff.report import RunDiff, diff_runs

__all__ = [
    "ChannelDiff",
    "ChannelStatus",
    "DecisionDiff",
    "DecisionKind",
    "DecisionStage",
    "DiffError",
    "DiffResult",
    "DivergentDecision",
    "GraphDiff",
    "GraphDiffConfig",
    "MatchMode",
    "MetricsDiff",
    "RunDiff",
    "config_changes",
    "diff_graphs",
    "diff_logs",
    "diff_metrics",
    "diff_runs",
    "first_divergent_decision",
    "lineage_relation",
]
