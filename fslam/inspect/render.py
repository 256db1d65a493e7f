"""Rich tables of the ``fslam why`` histories (the CLI's human output; nothing is printed here)."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence

from rich.console import RenderableType
from rich.table import Table
from rich.text import Text

from fslam.inspect.why import (
    AssociationRow,
    EdgeEventRow,
    LoopHistory,
    NodeFate,
    NodeHistory,
    PairResult,
    PairTerms,
    ParentPosteriorRow,
)

__all__ = ["loop_renderables", "node_renderables"]

_DASH = "—"


def _n(x: float | None, digits: int = 3) -> str:
    if x is None or not math.isfinite(x):
        return _DASH
    return f"{x:.{digits}f}"


def _vec(v: Sequence[float], digits: int = 3) -> str:
    return "(" + ", ".join(_n(x, digits) for x in v) + ")"


class _Rows:
    """A rich table whose cells are plain text (never parsed as markup: reasons may hold brackets)."""

    def __init__(self, title: str, columns: Sequence[str]) -> None:
        self.table = Table(title=title, title_justify="left", show_edge=False, pad_edge=False)
        for c in columns:  # printed at their natural width: no wrapping to compute
            self.table.add_column(c, no_wrap=True, overflow="ignore")

    def add_row(self, *cells: str | Text) -> None:
        self.table.add_row(*(c if isinstance(c, Text) else Text(c) for c in cells))


def _table(title: str, columns: Sequence[str]) -> _Rows:
    return _Rows(title, columns)


def _competitors(ps: Sequence[PairTerms], limit: int = 3) -> str:
    parts = [f"{p.node_id} {_n(p.score)}" for p in ps[:limit]]
    if len(ps) > limit:
        parts.append(f"+{len(ps) - limit}")
    return ", ".join(parts) or _DASH


def _edge_runs(events: Sequence[EdgeEventRow]) -> list[list[EdgeEventRow]]:
    """Each edge's events (edges in order of first event), runs of identical events grouped."""
    by_edge: dict[str, list[EdgeEventRow]] = {}
    for e in events:
        by_edge.setdefault(e.edge_id, []).append(e)
    runs: list[list[EdgeEventRow]] = []
    for evs in by_edge.values():
        for e in evs:
            key = (e.kind, e.status, e.retention, e.src, e.dst, e.reason)
            prev = runs[-1][-1] if runs and runs[-1][-1].edge_id == e.edge_id else None
            if (
                prev is not None
                and (prev.kind, prev.status, prev.retention, prev.src, prev.dst, prev.reason) == key
            ):
                runs[-1].append(e)
            else:
                runs.append([e])
    return runs


def _fate(h: NodeHistory) -> str:
    if h.fate is NodeFate.MERGED and h.merged_into is not None:
        m = h.merged_into
        chain = " → ".join(h.merge_chain)
        where = f"merged into {m.survivor} at frame {m.frame} ({m.reason})"
        if len(h.merge_chain) > 1:
            where += f"; then on: {chain}"
        return where
    if h.fate is NodeFate.DELETED and h.deleted is not None:
        return f"deleted at frame {h.deleted.frame} ({h.deleted.reason})"
    if h.fate is NodeFate.NO_FINAL_SNAPSHOT:
        return "the log has no final snapshot (stopped or truncated)"
    if h.fate is NodeFate.NOT_IN_FINAL:
        return f"not in the final snapshot (frame {h.final_frame}), with no merge or delete event"
    return f"in the final graph (frame {h.final_frame})"


def _top(counts: Counter[str], limit: int = 3) -> str:
    parts = [f"{k} ×{n}" for k, n in counts.most_common(limit)]
    if len(counts) > limit:
        parts.append(f"+{len(counts) - limit}")
    return ", ".join(parts) or _DASH


def _gated_groups(rows: Sequence[AssociationRow]) -> _Rows:
    t = _table(
        "gated rows, grouped by stage and gate (--all lists each one; --json always does)",
        ("st", "gate", "rows", "frames", "observation labels", "observations went to", "max O", "min d", "τ"),
    )
    groups: dict[tuple[int, str], list[AssociationRow]] = {}
    for a in rows:
        groups.setdefault((a.stage, a.pair.gate.name), []).append(a)
    for (stage, gate), rs in sorted(groups.items()):
        overlaps = [a.pair.overlap for a in rs if math.isfinite(a.pair.overlap)]
        dists = [a.pair.dist_m for a in rs if math.isfinite(a.pair.dist_m)]
        taus = [a.pair.tau_m for a in rs if math.isfinite(a.pair.tau_m)]
        t.add_row(
            str(stage),
            gate,
            str(len(rs)),
            f"{rs[0].frame}–{rs[-1].frame}",
            _top(Counter(a.label for a in rs)),
            _top(Counter(a.final_node for a in rs if a.final_node)),
            _n(max(overlaps)) if overlaps else _DASH,
            _n(min(dists)) if dists else _DASH,
            f"{_n(min(taus))}–{_n(max(taus))}" if taus else _DASH,
        )
    return t


def node_renderables(h: NodeHistory, *, all_rows: bool = False) -> list[RenderableType]:
    """The node's history as text lines and tables, in reading order.

    Args:
        h: The history.
        all_rows: List every gated association row; by default gated rows are grouped by stage and gate
            (a busy node is a gated candidate of thousands of rows) and only won and lost rows are listed.
    """
    out: list[RenderableType] = []
    role = h.role.value if h.role is not None else "?"
    out.append(
        Text.assemble(("node ", "bold"), (h.node_id, "bold"), f"  role {role}, label {h.label!r}  ({h.log})")
    )
    b = h.birth
    if b is None:
        out.append(Text("born: no birth event on /map/events"))
    else:
        line = (
            f"born at frame {b.frame} (keyframe {b.kf_id}) from detection {b.det_id} {b.label!r}: {b.reason}"
        )
        out.append(Text(line))
        o = b.observation
        if o is not None:
            out.append(
                Text(
                    f"  observation: score {_n(o.score)}, box {_vec(o.box_xyxy, 0)} px"
                    f"{' (touches the border)' if o.touches_border else ''}, centroid {_vec(o.centroid_cam)} m "
                    f"in the camera, {o.n_points} points, view score {_n(o.view_score, 4)}"
                    + (f", subtype {o.subtype}" if o.subtype else "")
                )
            )
        if b.candidates:
            stages = sorted({p.stage for p in b.candidates})
            listed = "; ".join(
                f"stage {st}: "
                + ", ".join(f"{p.node_id} {p.gate.name}" for p in b.candidates if p.stage == st)
                for st in stages
            )
            out.append(Text(f"  candidates it did not match: {listed}"))
    out.append(Text(f"fate: {_fate(h)}"))
    s = h.state
    if s is not None:
        out.append(
            Text(
                f"{'final' if s.final else 'last'} snapshot (frame {s.frame}, keyframe {s.kf_id}): "
                f"{s.geom_source.value}, anchor keyframe {s.anchor_kf}, {'stable' if s.stable else 'not stable'}, "
                f"{s.n_obs} observations, frames {s.first_frame}–{s.last_frame}, centroid {_vec(s.centroid_world)} m"
            )
        )
    counts = h.counts()
    gated = Counter(a.pair.gate.name for a in h.associations if a.result is PairResult.GATED)
    out.append(
        Text(
            f"associations: {counts['won']} won, {counts['lost']} lost, {counts['gated']} gated"
            + (" (" + ", ".join(f"{g} {n}" for g, n in sorted(gated.items())) + ")" if gated else "")
        )
    )

    if h.events:
        t = _table(
            "life cycle (/map/events)",
            ("frame", "kf", "event", "det", "event kf", "other", "label", "reason"),
        )
        for e in h.events:
            t.add_row(
                str(e.frame),
                str(e.frame_kf),
                e.kind.value,
                str(e.det_id) if e.det_id >= 0 else "",
                str(e.kf_id) if e.kf_id >= 0 else "",
                e.other,
                e.label,
                e.reason,
            )
        out.append(t.table)
    listed = [a for a in h.associations if all_rows or a.result is not PairResult.GATED]
    if listed:
        t = _table(
            "association (/map/association): the node's cell in every row it was a candidate of"
            if all_rows
            else "association (/map/association): the node's cell in every row it won or lost",
            (
                "frame",
                "st",
                "det",
                "label",
                "result",
                "gate",
                "O",
                "d",
                "τ",
                "D",
                "L",
                "T",
                "C_par",
                "P",
                "adj",
                "S",
                "winner",
                "competitors",
                "observation went to",
            ),
        )
        for a in listed:
            p = a.pair
            style = {PairResult.WON: "green", PairResult.LOST: "yellow"}.get(a.result, "")
            t.add_row(
                str(a.frame),
                str(a.stage),
                str(a.det_id),
                a.label,
                Text(a.result.value, style=style),
                p.gate.name,
                _n(p.overlap),
                _n(p.dist_m),
                _n(p.tau_m),
                _n(p.dist_term),
                _n(p.label_term, 2),
                _n(p.subtype_term, 2),
                _n(p.parent_term),
                _n(p.penalty, 2),
                _n(p.adjust),
                _n(p.score),
                f"{a.winner} {_n(a.winner_score)}" if a.winner else _DASH,
                _competitors(a.competitors),
                f"{a.final_node} ({a.outcome}: {a.reason})" if a.final_node else _DASH,
            )
        out.append(t.table)
    gated_rows = [a for a in h.associations if a.result is PairResult.GATED]
    if gated_rows and not all_rows:
        out.append(_gated_groups(gated_rows).table)
    if h.edges:
        t = _table(
            "edges touching the node",
            (
                "edge",
                "type",
                "src → dst",
                "events",
                "frames",
                "first commit",
                "commit reason",
                "last",
                "final",
                "text",
            ),
        )
        for e in h.edges:
            t.add_row(
                e.edge_id,
                e.edge_type.value,
                f"{e.src} → {e.dst}",
                str(e.n_events),
                f"{e.first_frame}–{e.last_frame}",
                str(e.commit_frame) if e.commit_frame is not None else _DASH,
                e.commit_reason or _DASH,
                f"{e.last_kind.value} ({e.last_status.value})",
                e.final_status or _DASH,
                e.relation_text,
            )
        out.append(t.table)
        t = _table(
            "edge events (runs of identical events of an edge collapsed; --json lists each one)",
            ("frames", "edge", "event", "status", "retention", "src → dst", "r", "margin", "reason"),
        )
        for run in _edge_runs(h.edge_events):
            x = run[-1]
            frames = str(x.frame) if len(run) == 1 else f"{run[0].frame}–{x.frame} (×{len(run)})"
            t.add_row(
                frames,
                x.edge_id,
                x.kind.value,
                x.status.value,
                x.retention.value,
                f"{x.src} → {x.dst}",
                _n(x.support),
                _n(x.margin),
                x.reason,
            )
        out.append(t.table)
    if h.posterior:
        t = _table(
            "edge posterior over its parents (/map/edge_posterior): per parent u_t, r_t and support frames",
            (
                "frame",
                "parents",
                "top1",
                "top2",
                "margin",
                "latest",
                "stable parent",
                "stable",
                "ready",
                "switches",
            ),
        )
        for p in h.posterior:
            parents = "; ".join(
                f"{q}: u {_n(p.u[k])} r {_n(p.r[k])} n {p.support_frames[k]}" for k, q in enumerate(p.parents)
            )
            t.add_row(
                str(p.frame),
                parents or _DASH,
                p.top1,
                p.top2,
                _n(p.margin),
                _n(p.latest_margin),
                p.stable_parent or _DASH,
                "yes" if p.stable else "no",
                "yes" if p.commit_ready else "no",
                str(p.switches),
            )
        out.append(t.table)
    if h.posterior_as_parent:
        t = _table(
            "as a candidate parent in other children's posteriors (per child; --json has every update)",
            (
                "child",
                "updates",
                "frames",
                "last u_t",
                "last r_t",
                "support",
                "updates as top1",
                "child's top1",
                "child's stable parent",
            ),
        )
        by_child: dict[str, list[ParentPosteriorRow]] = {}
        for q in h.posterior_as_parent:
            by_child.setdefault(q.child, []).append(q)
        for child, qs in by_child.items():
            last = qs[-1]
            t.add_row(
                child,
                str(len(qs)),
                f"{qs[0].frame}–{last.frame}",
                _n(last.u),
                _n(last.r),
                str(last.support_frames),
                str(sum(q.top1 == h.node_id for q in qs)),
                last.top1 or _DASH,
                last.stable_parent or _DASH,
            )
        out.append(t.table)
    if h.remote:
        t = _table(
            "remote posteriors (/map/remote_posterior)",
            (
                "frame",
                "relation",
                "side",
                "partner",
                "ω_t",
                "score",
                "support",
                "top1",
                "stable",
                "margin",
                "source",
            ),
        )
        for r in h.remote:
            t.add_row(
                str(r.frame),
                r.relation_key,
                r.side,
                r.partner,
                _n(r.omega),
                _n(r.score),
                str(r.support_frames),
                "yes" if r.top1 else "",
                "yes" if r.stable else "",
                _n(r.margin),
                r.source,
            )
        out.append(t.table)
    if s is not None and s.edges:
        t = _table(
            f"edges in the {'final' if s.final else 'last'} snapshot",
            ("edge", "type", "src → dst", "status", "retention", "r", "margin", "committed kf", "text"),
        )
        for e in s.edges:
            t.add_row(
                e.edge_id,
                e.edge_type.value,
                f"{e.src} → {e.dst}",
                e.status.value,
                e.retention.value,
                _n(e.support),
                _n(e.margin),
                str(e.committed_kf) if e.committed_kf >= 0 else _DASH,
                e.relation_text,
            )
        out.append(t.table)
    return out


def loop_renderables(h: LoopHistory) -> list[RenderableType]:
    """The loop decisions of a query keyframe as text lines and tables."""
    out: list[RenderableType] = []
    streams = ", ".join(f"{s} {n}" for s, n in h.streams().items()) or "none"
    out.append(
        Text.assemble(
            ("keyframe ", "bold"),
            (str(h.kf_id), "bold"),
            f"  queried at frame {h.frame}: {len(h.candidates)} candidates ({streams})  ({h.log})",
        )
    )
    if h.candidates:
        t = _table(
            "candidates (/loop/candidates), verification (/loop/verification), gate (/optimize/loops)",
            (
                "stream",
                "rank",
                "kf",
                "score",
                "S_G",
                "S_F",
                "S_FT",
                "verified",
                "matches",
                "inliers",
                "frac",
                "detail",
                "gate",
                "Δt m",
                "Δrot rad",
                "path m",
            ),
        )
        for c in h.candidates:
            v, g = c.verification, c.gate
            verdict = (
                Text("accepted", style="green")
                if v is not None and v.accepted
                else Text(v.reason if v else "not verified")
            )
            gate = _DASH if g is None else Text(g.reason, style="green" if g.added else "red")
            t.add_row(
                c.stream.value,
                str(c.rank),
                str(c.kf_id),
                _n(c.score),
                _n(c.s_g),
                _n(c.s_f),
                _n(c.s_ft),
                verdict,
                str(v.n_matches) if v else "",
                str(v.n_inliers) if v else "",
                _n(v.inlier_frac, 2) if v else "",
                v.detail if v else "",
                gate,
                _n(g.trans_discrepancy_m) if g else "",
                _n(g.rot_discrepancy_rad) if g else "",
                _n(g.path_m, 2) if g else "",
            )
        out.append(t.table)
    if h.topology is not None:
        tp = h.topology
        out.append(
            Text(
                f"functional-topology retrieval (/loop/topology): skipped, {tp.skipped}"
                if tp.skipped
                else f"functional-topology retrieval (/loop/topology): {tp.n_query_graphlets} query graphlets, "
                f"{tp.n_scored} of {tp.n_keyframes} keyframes scored"
            )
        )
    shown: set[int] = set()
    for c in h.candidates:
        if not c.graphlets or c.kf_id in shown:
            continue
        shown.add(c.kf_id)
        t = _table(
            f"kf {c.kf_id}: best graphlet match h_g of each query graphlet g (w > 0)",
            ("g", "h_g", "query nodes", "matched nodes", "w", "S_sem", "S_shape", "ψ", "edges kept"),
        )
        for g in c.graphlets:
            t.add_row(
                str(g.query_graphlet),
                str(g.match_graphlet),
                " ".join(g.query_nodes),
                " ".join(g.match_nodes),
                _n(g.w),
                _n(g.s_sem),
                _n(g.s_shape),
                _n(g.psi, 2),
                f"{g.n_preserved}/{g.n_edges}",
            )
        out.append(t.table)
    for v in h.extra_verifications:
        out.append(Text(f"verified without being a candidate: kf {v.kf_match}: {v.reason} ({v.detail})"))
    for g in h.extra_gates:
        out.append(Text(f"gate decision on a pair that is not a candidate: kf {g.kf_match}: {g.reason}"))
    p = h.pose_update
    if p is None:
        out.append(Text("pose update: none (no loop of this keyframe entered the pose graph)"))
    else:
        factors = ", ".join(
            f"{f.kf_query}–{f.kf_match} weight {_n(f.weight, 2)} (final {_n(f.final_weight, 2)})"
            for f in p.factors
        )
        out.append(
            Text(
                f"pose update (/optimize/poses) at frame {p.frame}, applied at frame {p.apply_at_frame}: "
                f"{p.n_loop_factors} loop factors, {p.iterations} iterations, error {_n(p.error_before, 4)} → "
                f"{_n(p.error_after, 4)}; factors {factors or _DASH}; keyframe {h.kf_id} moved "
                f"{_n(p.kf_shift_m, 4)} m, {_n(p.kf_shift_rad, 4)} rad"
            )
        )
    if h.as_candidate:
        t = _table(
            f"keyframe {h.kf_id} as a candidate of other queries",
            ("frame", "query kf", "stream", "rank", "score", "verified", "gate"),
        )
        for a in h.as_candidate:
            verified = _DASH if a.accepted is None else ("accepted" if a.accepted else a.reason)
            gate = _DASH if a.added is None else ("added" if a.added else "refused")
            t.add_row(str(a.frame), str(a.query_kf), a.stream.value, str(a.rank), _n(a.score), verified, gate)
        out.append(t.table)
    return out
