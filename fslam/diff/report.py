"""The whole diff of two runs: channels, graph, first divergent decision and metric deltas.

:func:`diff_runs` is what ``fslam diff`` prints; :meth:`RunDiff.to_json` is its ``--json`` output, whose
schema is documented in ``docs/inspect.md`` (section "fslam diff"). Two runs are identical when every
compared channel is byte-identical, the graphs have no change and no decision diverges.
"""

from __future__ import annotations

import fnmatch
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from fslam.diff.channels import DEFAULT_IGNORE, DiffResult, diff_logs
from fslam.diff.decisions import DecisionDiff, first_divergent_decision
from fslam.diff.graph import GRAPH_TOPIC, GraphDiff, GraphDiffConfig, diff_graphs
from fslam.diff.metrics import MetricsDiff, diff_metrics
from fslam.log.reader import Log

__all__ = ["SCHEMA", "RunDiff", "diff_runs"]

#: Identifier of the ``fslam diff --json`` schema (docs/inspect.md).
SCHEMA = "fslam.diff/2"


@dataclass(frozen=True)
class RunDiff:
    """Everything ``fslam diff`` compares.

    Attributes:
        channels: The channel-by-channel diff.
        graph: The graph diff.
        decisions: The decision scan (first divergent decision, config keys that differ).
        metrics: Metric deltas, None when not asked for.
    """

    channels: DiffResult
    graph: GraphDiff
    decisions: DecisionDiff
    metrics: MetricsDiff | None

    @property
    def identical(self) -> bool:
        """Channels, graph and decisions all agree."""
        return self.channels.identical and self.graph.identical and self.decisions.identical

    def to_json(self, limit: int | None = None) -> dict[str, Any]:
        """The ``--json`` document; ``limit`` caps the graph's lists of nodes and edges."""
        doc = self.channels.to_json()
        doc["channels_identical"] = doc["identical"]
        doc["identical"] = self.identical
        return {
            "schema": SCHEMA,
            **doc,
            "graph": self.graph.to_json(limit),
            "decisions": self.decisions.to_json(),
            "metrics": None if self.metrics is None else self.metrics.to_json(),
        }


def diff_runs(
    a: Log,
    b: Log,
    *,
    ignore: Sequence[str] = DEFAULT_IGNORE,
    graph: GraphDiffConfig | None = None,
    metrics: bool = True,
) -> RunDiff:
    """Compare two runs: channels, graph (final or ``graph.at_frame``), decisions, metrics.

    Args:
        a: First run.
        b: Second run.
        ignore: fnmatch patterns of physical topics to skip; an ignored ``/map/graph`` skips the graph
            diff, ignored decision channels are left out of the decision scan.
        graph: Graph diff options (correspondence, gates, ``at_frame``).
        metrics: Evaluate both runs for metric deltas.
    """
    cfg = graph if graph is not None else GraphDiffConfig()
    channels = diff_logs(a, b, ignore=ignore)
    if any(fnmatch.fnmatchcase(GRAPH_TOPIC, p) for p in ignore):
        g = GraphDiff(available=False, reason=f"{GRAPH_TOPIC} is ignored (--ignore)", config=cfg)
    else:
        g = diff_graphs(a, b, cfg)
    decisions = first_divergent_decision(a, b, ignore=ignore)
    m = diff_metrics(a, b) if metrics else None
    return RunDiff(channels, g, decisions, m)
