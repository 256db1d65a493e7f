"""Rich tables of a :class:`~fslam.diff.report.RunDiff` (the human output of ``fslam diff``; nothing is
printed here)."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

from rich.console import RenderableType
from rich.table import Table
from rich.text import Text

from fslam.diff.decisions import CandidateTerms, DecisionDiff, DecisionSide
from fslam.diff.graph import EdgeView, FieldChange, GraphDiff, NodeView
from fslam.diff.metrics import MetricsDiff
from fslam.diff.report import RunDiff

__all__ = ["DEFAULT_LIMIT", "diff_renderables"]

#: Rows per table of changes unless ``--limit`` says otherwise.
DEFAULT_LIMIT = 20
_DASH = "—"
_TERMS = ("S", "O", "D", "L", "T", "C_par", "P", "τ", "gate")


def _n(x: Any, digits: int = 3) -> str:
    if x is None:
        return _DASH
    if isinstance(x, bool):
        return str(x).lower()
    if isinstance(x, float):
        return _DASH if not math.isfinite(x) else f"{x:.{digits}f}"
    return str(x)


def _value(v: Any) -> str:
    if v is None:
        return _DASH
    if isinstance(v, (list, tuple)) and all(isinstance(x, (int, float)) for x in v):
        return "(" + ", ".join(_n(float(x)) for x in v) + ")"
    if isinstance(v, (dict, list, tuple)):
        return json.dumps(v, separators=(",", ":"))
    return _n(v) if not isinstance(v, str) else (v or '""')


def _config_value(v: Any) -> str:
    """A config value as written in TOML-ish form (exact numbers; absent keys as a dash)."""
    if v is None:
        return _DASH
    return v if isinstance(v, str) else json.dumps(v)


class _Rows:
    """A rich table of plain-text cells (never parsed as markup: reasons and texts may hold brackets)."""

    def __init__(self, title: str, columns: Sequence[str]) -> None:
        self.table = Table(title=title, title_justify="left", show_edge=False, pad_edge=False)
        for c in columns:
            self.table.add_column(c, no_wrap=True, overflow="ignore")

    def add(self, *cells: str) -> None:
        self.table.add_row(*(Text(c) for c in cells))


def _capped(
    title: str, columns: Sequence[str], rows: Sequence[Sequence[str]], limit: int
) -> list[RenderableType]:
    """A table of the first ``limit`` rows, and a line saying how many were left out."""
    out: list[RenderableType] = []
    if not rows:
        return out
    if limit > 0:
        t = _Rows(title, columns)
        for r in rows[:limit]:
            t.add(*r)
        out.append(t.table)
    if len(rows) > limit:
        what = f"{title}: " if limit == 0 else "  … "
        out.append(Text(f"{what}{len(rows) - limit} more (raise --limit, or use --json)"))
    return out


def _changes(cs: Sequence[FieldChange]) -> str:
    return "; ".join(f"{c.field}: {_value(c.a)} → {_value(c.b)}" for c in cs)


def _node_row(n: NodeView) -> tuple[str, ...]:
    return (n.node_id, n.label, n.role, n.parent or _DASH, _value(n.centroid), n.placed)


def _edge_name(e: EdgeView) -> str:
    return f"{e.src} → {e.dst}"


def _graph(g: GraphDiff, limit: int) -> list[RenderableType]:
    if not g.available:
        return [Text(f"graph: skipped — {g.reason}")]
    assert g.a is not None and g.b is not None and g.mode is not None
    when = "final" if g.config.at_frame is None else f"at frame {g.config.at_frame}"
    head = (
        f"graph ({when}: snapshot of frame {g.a.frame} in A, {g.b.frame} in B; "
        f"correspondence by {g.mode.value}: {g.mode_reason}"
        + (f", gate {g.config.match_dist_m} m" if g.mode.value == "geometry" else "")
        + f"; geometry tolerance {g.config.tol_m} m)"
    )
    out: list[RenderableType] = [Text(head)]
    t = _Rows("", ("", "A", "B", "matched", "added", "removed", "changed"))
    t.add(
        "nodes",
        str(len(g.a.nodes)),
        str(len(g.b.nodes)),
        str(len(g.matched)),
        str(len(g.added_nodes)),
        str(len(g.removed_nodes)),
        str(len(g.changed_nodes)),
    )
    t.add(
        "edges",
        str(len(g.a.edges)),
        str(len(g.b.edges)),
        str(g.matched_edges),
        str(len(g.added_edges)),
        str(len(g.removed_edges)),
        str(len(g.changed_edges)),
    )
    out.append(t.table)
    out += _capped(
        "changed nodes",
        ("A", "B", "label", "role", "centroid Δ m", "box Δ m", "what"),
        [
            (c.a, c.b, c.label, c.role, _n(c.centroid_shift_m), _n(c.box_shift_m), _changes(c.changes))
            for c in g.changed_nodes
        ],
        limit,
    )
    node_cols = ("node", "label", "role", "parent", "world centroid", "geometry")
    out += _capped("nodes only in A (removed)", node_cols, [_node_row(n) for n in g.removed_nodes], limit)
    out += _capped("nodes only in B (added)", node_cols, [_node_row(n) for n in g.added_nodes], limit)
    out += _capped(
        "changed edges",
        ("edge (A)", "edge (B)", "type", "what"),
        [(_edge_name(c.a), _edge_name(c.b), c.a.edge_type, _changes(c.changes)) for c in g.changed_edges],
        limit,
    )
    edge_cols = ("child → parent", "type", "status", "relation")
    for title, edges in (
        ("edges only in A (removed)", g.removed_edges),
        ("edges only in B (added)", g.added_edges),
    ):
        out += _capped(
            title, edge_cols, [(_edge_name(e), e.edge_type, e.status, e.relation_text) for e in edges], limit
        )
    return out


def _terms(c: CandidateTerms | None) -> list[str]:
    if c is None:
        return [_DASH] * len(_TERMS)
    gate = c.gate + (" *" if c.assigned else "")
    return [
        _n(c.score),
        _n(c.overlap),
        _n(c.dist_term),
        _n(c.label_term),
        _n(c.subtype_term),
        _n(c.parent_term),
        _n(c.penalty),
        _n(c.tau_m),
        gate,
    ]


def _fields(a: DecisionSide | None, b: DecisionSide | None, title: str) -> Table:
    fa: Mapping[str, Any] = a.fields if a is not None else {}
    fb: Mapping[str, Any] = b.fields if b is not None else {}
    t = _Rows(title, ("", "A", "B"))
    t.add("decision", a.outcome if a is not None else "(none)", b.outcome if b is not None else "(none)")
    for k in list(fa) + [k for k in fb if k not in fa]:
        t.add(k, _value(fa.get(k)) if k in fa else _DASH, _value(fb.get(k)) if k in fb else _DASH)
    pa = a.posterior if a is not None else None
    pb = b.posterior if b is not None else None
    if pa is not None or pb is not None:
        keys = list(pa or {}) + [k for k in (pb or {}) if k not in (pa or {})]
        for k in keys:
            t.add(
                f"posterior.{k}",
                _value((pa or {}).get(k)) if pa and k in pa else _DASH,
                _value((pb or {}).get(k)) if pb and k in pb else _DASH,
            )
    return t.table


def _decisions(d: DecisionDiff) -> list[RenderableType]:
    out: list[RenderableType] = []
    if d.first is None:
        out.append(Text(f"decisions: none diverges ({len(d.topics)} channels, {d.frames_compared} frames)"))
    else:
        f = d.first
        out.append(
            Text(
                f"first divergent decision: frame {f.frame}, stage {f.stage.value}, {f.kind.value} — "
                f"{f.describe()}"
                + (f" ({f.others_in_frame} more in this frame)" if f.others_in_frame else "")
            )
        )
        out.append(_fields(f.a, f.b, ""))
        if f.candidates:
            t = _Rows(
                "candidates (* = assigned)",
                ("stage", "node", *(f"A {x}" for x in _TERMS), *(f"B {x}" for x in _TERMS)),
            )
            for c in f.candidates:
                t.add(str(c.stage), c.node_id, *_terms(c.a), *_terms(c.b))
            out.append(t.table)
    if d.config_changes:
        t = _Rows("config keys that differ", ("key", "A", "B"))
        for c in d.config_changes:
            t.add(c.key, _config_value(c.a), _config_value(c.b))
        out.append(t.table)
    else:
        out.append(Text("config: identical"))
    return out


def _metrics(m: MetricsDiff) -> list[RenderableType]:
    if not m.available:
        return [Text(f"metrics: skipped — {m.reason}")]
    t = _Rows("metrics (Δ = B − A)", ("metric", "A", "B", "Δ"))
    for r in m.rows:
        if r.unit == "m":
            cells = [_n(None if v is None else 1000 * v, 1) for v in (r.a, r.b, r.delta)]
            t.add(r.name + " mm", *cells)
        else:
            cells = [_n(None if v is None else 100 * v, 1) for v in (r.a, r.b, r.delta)]
            t.add(r.name + " %", *cells)
    out: list[RenderableType] = [t.table]
    for side, note in zip("AB", m.notes, strict=True):
        if note:
            out.append(Text(f"{side}: {note}"))
    return out


def diff_renderables(d: RunDiff, limit: int = DEFAULT_LIMIT) -> list[RenderableType]:
    """The human report: channel summary and table, graph, first divergent decision, metrics."""
    ch = d.channels
    out: list[RenderableType] = []
    if d.identical:
        out.append(Text(f"identical: {len(ch.channels)} channels"))
    elif ch.identical:
        out.append(Text(f"different: channels identical ({len(ch.channels)}), graph or decisions differ"))
    else:
        out.append(
            Text(
                f"different: {len(ch.differing())} of {len(ch.channels)} channels, first at frame {ch.first_frame}"
            )
        )
        t = _Rows("", ("topic", "status", "first frame", "A", "B", "what"))
        for c in ch.differing():
            t.add(c.topic, c.status.value, str(c.first_frame), str(c.count_a), str(c.count_b), c.reason)
        out.append(t.table)
    out += _graph(d.graph, limit)
    out += _decisions(d.decisions)
    if d.metrics is not None:
        out += _metrics(d.metrics)
    return out
