"""Every decision on its own entity: association tables, edge posteriors, map events, loops, perception.

Per-frame documents (the association table, the loop panel, LLM exchanges) are logged on their frame;
text logs and scalar series are collected as columns (:class:`fslam.viz.columns.Columns`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from fslam.msgs.mapper import AssocGate

if TYPE_CHECKING:
    from fslam.msgs import AssociationSet, EdgePosteriorSet, MapEvents
    from fslam.viz.columns import Columns

__all__ = [
    "association_markdown",
    "association_pairs",
    "log_association",
    "log_map_events",
    "log_perception_text",
    "log_posteriors",
    "pair_result",
]


def _f(v: float) -> str:
    return "—" if not math.isfinite(float(v)) else f"{float(v):.3f}"


_TERMS = (
    ("O", "overlap"),
    ("d", "dist_m"),
    ("tau", "tau_m"),
    ("D", "dist_term"),
    ("L", "label_term"),
    ("T", "subtype_term"),
    ("C_par", "parent_term"),
    ("P", "penalty"),
    ("adjust", "adjust"),
    ("S", "score"),
)
_GATE_NAMES = np.array([g.name.lower() for g in AssocGate], dtype=object)


def pair_result(gate: int, won: bool) -> str:
    """Why a pair won or lost: ``winner``, ``passed`` (every gate passed, the assignment chose another
    pair: gate ``lost``, or not chosen) or the gate it failed."""
    if won:
        return "winner"
    g = AssocGate(int(gate))
    return "passed" if g is AssocGate.PASSED else g.name.lower()


def _results(gate: np.ndarray, assigned: np.ndarray) -> np.ndarray:
    """n×m result strings of a block (see :func:`pair_result`)."""
    out = _GATE_NAMES[gate.astype(np.int64)]
    out[gate == AssocGate.PASSED] = "passed"
    rows = np.flatnonzero(assigned >= 0)
    out[rows, assigned[rows]] = "winner"
    return out


def association_pairs(a: AssociationSet) -> dict[str, list[Any]]:
    """One row per (observation, candidate node) of every block, row-major: every term, gate and result."""
    cols: dict[str, list[Any]] = {k: [] for k in ("role", "stage", "obs", "node")}
    cols.update({k: [] for k, _ in _TERMS})
    cols["gate"], cols["result"] = [], []
    for b in a.blocks:
        n, m = len(b.obs_det_ids), len(b.node_ids)
        if n == 0 or m == 0:
            continue
        cols["role"] += [b.role.value] * (n * m)
        cols["stage"] += [int(b.stage)] * (n * m)
        cols["obs"] += np.repeat(np.asarray(b.obs_det_ids, dtype=np.int64), m).tolist()
        cols["node"] += list(b.node_ids) * n
        for key, attr in _TERMS:
            cols[key] += np.asarray(getattr(b, attr), dtype=np.float64).reshape(-1).tolist()
        gate = np.asarray(b.gate).reshape(n, m)
        cols["gate"] += _GATE_NAMES[gate.astype(np.int64)].reshape(-1).tolist()
        cols["result"] += _results(gate, np.asarray(b.assigned, dtype=np.int64)).reshape(-1).tolist()
    return cols


def _cells(m: np.ndarray) -> np.ndarray:
    out = np.char.mod("%.3f", np.asarray(m, dtype=np.float64)).astype(object)
    out[~np.isfinite(m)] = "—"
    return out


def association_markdown(a: AssociationSet) -> str:
    """The frame's association table: per observation its candidates, every term, winner and losers.

    Pairs that some term was computed for get a full row; pairs stopped by an early gate before any
    term (no centroid, no projected box, ...) are summarised per observation, with their nodes.
    """
    labels = {(r.role.value, r.det_id): r.label for r in a.records}
    lines = [f"## Association, frame {a.frame}", ""]
    if a.records:
        lines += [
            "| obs | role | label | outcome | node | stage | score | runner-up | runner-up score | reason |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in a.records:
            lines.append(
                f"| {r.det_id} | {r.role.value} | {r.label} | {r.outcome.value} | `{r.node_id}` | {r.stage} "
                f"| {_f(r.score)} | `{r.runner_up or '—'}` | {_f(r.runner_up_score)} | {r.reason} |"
            )
        lines.append("")
    for b in a.blocks:
        n, m = len(b.obs_det_ids), len(b.node_ids)
        lines += [
            f"### role {b.role.value}, stage {b.stage}: {n} observations × {m} nodes",
            "",
            "| obs | label | node | O | d (m) | τ (m) | D | L | T | C_par | P | adj | S | result |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        if n == 0 or m == 0:
            lines.append("")
            continue
        mats = [np.asarray(getattr(b, attr), dtype=np.float64).reshape(n, m) for _, attr in _TERMS]
        evaluated = np.any(np.stack([np.isfinite(x) for x in mats]), axis=0)
        cells = [_cells(x) for x in mats]
        res = _results(np.asarray(b.gate).reshape(n, m), np.asarray(b.assigned, dtype=np.int64))
        gated: list[str] = []
        for i, det in enumerate(b.obs_det_ids):
            label = labels.get((b.role.value, int(det)), "")
            early: dict[str, list[str]] = {}
            for j in range(m):
                if not evaluated[i, j]:
                    early.setdefault(res[i, j], []).append(b.node_ids[j])
                    continue
                mark = "**winner**" if res[i, j] == "winner" else res[i, j]
                row = " | ".join(c[i, j] for c in cells)
                lines.append(f"| {int(det)} | {label} | `{b.node_ids[j]}` | {row} | {mark} |")
            for gate, nodes in early.items():
                gated.append(f"- obs {int(det)} ({label}): {gate} × {len(nodes)}: " + ", ".join(nodes))
        if gated:
            lines += ["", "Stopped before any term:", "", *gated]
        lines.append("")
    return "\n".join(lines)


def log_association(rr: Any, rec: Any, prefix: str, a: AssociationSet, cols: Columns, stamp_ns: int) -> None:
    """The association table (markdown), its pairs as queryable values, and one text line per record."""
    rec.log(
        f"{prefix}/decisions/association",
        rr.TextDocument(association_markdown(a), media_type="text/markdown"),
    )
    pairs = association_pairs(a)
    if pairs["obs"]:
        rec.log(f"{prefix}/decisions/association/pairs", rr.AnyValues(**pairs))
    for r in a.records:
        text = f"frame {a.frame}: {r.role.value} obs {r.det_id} ({r.label}) {r.outcome.value} → {r.node_id}"
        if r.outcome.value == "matched":
            text += f" S={_f(r.score)} stage {r.stage}"
        if r.runner_up:
            text += f", runner-up {r.runner_up} S={_f(r.runner_up_score)}"
        text += f" [{r.reason}]"
        cols.add("text", f"{prefix}/logs/map/association", a.frame, stamp_ns, (text, "INFO"))


def log_posteriors(prefix: str, p: EdgePosteriorSet, cols: Columns) -> None:
    """r_t of every (child, parent) pair and the child's margin as scalar series."""
    for u in p.updates:
        for parent, r in zip(u.parents, np.asarray(u.r, dtype=np.float64), strict=True):
            cols.add(
                "scalar", f"{prefix}/plots/posterior/r/{u.child}/{parent}", p.frame, p.stamp_ns, float(r)
            )
        if math.isfinite(u.margin):
            cols.add(
                "scalar", f"{prefix}/plots/posterior/margin/{u.child}", p.frame, p.stamp_ns, float(u.margin)
            )


def log_map_events(prefix: str, ev: MapEvents, cols: Columns) -> None:
    """Node life-cycle events and edge events, each on its own text log."""
    for n in ev.nodes:
        level = "WARN" if n.kind.value in ("delete", "promote_reject", "fuse_reject") else "INFO"
        extra = f" ← {n.other}" if n.other else ""
        cols.add(
            "text",
            f"{prefix}/logs/map/nodes",
            ev.frame,
            ev.stamp_ns,
            (
                f"frame {ev.frame}: {n.kind.value} {n.node_id} ({n.role.value} {n.label}){extra}: {n.reason}",
                level,
            ),
        )
    for e in ev.edges:
        level = "WARN" if e.kind.value in ("remove", "expire", "blocked") else "INFO"
        cols.add(
            "text",
            f"{prefix}/logs/map/edges",
            ev.frame,
            ev.stamp_ns,
            (
                f"frame {ev.frame}: {e.kind.value} {e.src} → {e.dst} [{e.edge_type.value}] {e.relation_text!r} "
                f"{e.status.value}, r={_f(e.support)} margin={_f(e.margin)}: {e.reason}",
                level,
            ),
        )


def log_perception_text(
    rr: Any, rec: Any, prefix: str, m: dict[str, Any], f: int, stamp_ns: int, cols: Columns
) -> None:
    """Tags, 2D relation decisions and LLM exchanges."""
    tags = m.get("/perceive/tags")
    if tags is not None:
        cols.add(
            "text",
            f"{prefix}/logs/perceive/tags",
            f,
            stamp_ns,
            (f"frame {f}: " + ", ".join(tags.tags), "INFO"),
        )
    llm = m.get("/perceive/llm")
    if llm is not None and llm.exchanges:
        parts = [
            f"### {e.kind.value} ({e.status}, key {e.cassette_key[:12]}…)\n\n```json\n{e.parsed_json[:4000]}\n```"
            for e in llm.exchanges
        ]
        rec.log(f"{prefix}/llm/exchanges", rr.TextDocument("\n\n".join(parts), media_type="text/markdown"))
    dets = m.get("/perceive/detections")
    if dets is None:
        return
    for r in dets.relations:
        child, parent = dets.detections[r.child_det], dets.detections[r.parent_det]
        level = "WARN" if r.status.value.startswith("ambiguous") else "DEBUG"
        text = (
            f"frame {f}: {child.label}#{r.child_det} → {parent.label}#{r.parent_det} [{r.edge_type.value}] "
            f"{r.status.value} contain {r.contain:.2f} mask {r.mask_contain:.2f}"
            + (" selected" if r.selected else "")
        )
        cols.add("text", f"{prefix}/logs/perceive/relations", f, stamp_ns, (text, level))
    cols.add("scalar", f"{prefix}/plots/perceive/detections", f, stamp_ns, float(len(dets.detections)))
