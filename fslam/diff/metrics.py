"""Metric deltas of two runs: ATE RMSE and node / triplet Recall@K, where ground truth exists.

Both runs are evaluated exactly as ``fslam eval`` does (:func:`fslam.eval.log_eval.evaluate_log`, default
:class:`~fslam.eval.log_eval.LogEvalConfig`): ATE over keyframes against ``/gt/pose``, and the graph
metrics of every evaluation profile against the ground-truth graph attached to the log
(``ground_truth/fungraph/*``). A metric that a run cannot compute is ``None`` on that side and has no
delta; when neither run has any, the section is skipped with the reason.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from fslam.log.reader import Log

__all__ = ["MetricDelta", "MetricsDiff", "diff_metrics"]


@dataclass(frozen=True)
class MetricDelta:
    """One metric in both runs.

    Attributes:
        name: Display name (``ATE RMSE (loop-closed)``, ``openfungraph node R@3 overall`` ...).
        group: ``ate``, ``node`` or ``triplet``.
        profile: Evaluation profile (empty for ATE).
        k: K of Recall@K (0 for ATE).
        category: ``optimized`` / ``odometry`` (ATE), a node category, or a triplet metric.
        unit: ``m`` (ATE) or ``ratio`` (recalls in [0, 1]).
        a: Value in A (None when A cannot compute it).
        b: Value in B.
    """

    name: str
    group: str
    profile: str
    k: int
    category: str
    unit: str
    a: float | None
    b: float | None

    @property
    def delta(self) -> float | None:
        """``b - a`` (None unless both exist)."""
        return None if self.a is None or self.b is None else self.b - self.a


@dataclass(frozen=True)
class MetricsDiff:
    """Metric deltas of two runs (or why they were skipped).

    Attributes:
        available: At least one metric exists in either run.
        reason: Why not, when not available.
        notes: Per run, why its graph metrics are missing (``fslam eval``'s note), if they are.
        rows: The metrics.
    """

    available: bool
    reason: str
    notes: tuple[str, str]
    rows: tuple[MetricDelta, ...]

    def to_json(self) -> dict[str, Any]:
        """A JSON-serialisable form (schema in docs/inspect.md)."""
        return {
            "available": self.available,
            "reason": self.reason,
            "notes": {"a": self.notes[0], "b": self.notes[1]},
            "rows": [
                {
                    "name": r.name,
                    "group": r.group,
                    "profile": r.profile,
                    "k": r.k,
                    "category": r.category,
                    "unit": r.unit,
                    "a": r.a,
                    "b": r.b,
                    "delta": r.delta,
                }
                for r in self.rows
            ],
        }


def _values(log: Log) -> tuple[dict[tuple[str, str, int, str], float | None], str]:
    """{(group, profile, k, category): value} of a run, and its note (or why it has none)."""
    from fslam.eval.errors import EvalError
    from fslam.eval.log_eval import evaluate_log

    try:
        ev = evaluate_log(log)
    except EvalError as exc:
        return {}, str(exc)
    out: dict[tuple[str, str, int, str], float | None] = {}
    for name, r in ev.ate.items():
        out[("ate", "", 0, name)] = float(r.rmse_m)
    for res in ev.graph:
        for n in res.nodes:
            for cat, rec in n.categories.items():
                out[("node", res.profile, n.k, cat)] = rec.value
        for t in res.triplets:
            for metric in ("node_assoc", "edge_pred", "overall"):
                out[("triplet", res.profile, t.k, metric)] = t.metric(metric).value
    note = ev.graph_note
    if not ev.ate:
        note = "; ".join(x for x in ("no ground-truth poses (/gt/pose)", note) if x)
    return out, note


def _name(group: str, profile: str, k: int, category: str) -> str:
    if group == "ate":
        return "ATE RMSE (loop-closed)" if category == "optimized" else "ATE RMSE (odometry only)"
    return f"{profile} {group} R@{k} {category}"


def diff_metrics(a: Log, b: Log) -> MetricsDiff:
    """ATE RMSE and node / triplet Recall@K of both runs, with deltas (``b - a``)."""
    va, note_a = _values(a)
    vb, note_b = _values(b)
    keys = list(va) + [k for k in vb if k not in va]
    rows = tuple(
        MetricDelta(
            name=_name(*k),
            group=k[0],
            profile=k[1],
            k=k[2],
            category=k[3],
            unit="m" if k[0] == "ate" else "ratio",
            a=va.get(k),
            b=vb.get(k),
        )
        for k in keys
    )
    if not rows:
        reason = f"a: {note_a or 'no metrics'}; b: {note_b or 'no metrics'}"
        return MetricsDiff(False, reason, (note_a, note_b), ())
    return MetricsDiff(True, "", (note_a, note_b), rows)
