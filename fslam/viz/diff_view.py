"""``fslam diff --view``: a rerun recording that highlights what differs between two runs.

The compared graphs (final, or ``--at-frame``) are drawn in one world: run A's display frame (its
estimate aligned to ground truth as ``fslam eval`` aligns it) is applied to both runs, so a node that
moved between the runs is drawn where each run put it and nothing else is warped. Node boxes and edge
arrows are split by diff status into their own entities (``unchanged``, ``added``, ``removed``,
``changed``), each with its colour and an annotation context as legend; a changed node is drawn twice
(A's box and B's box) with an arrow from A's centroid to B's. The functional graph view holds the
union of both graphs, coloured the same way. On the ``frame`` timeline, every differing channel is a
text-log row at its first differing frame, and the first divergent decision is a warning row at its
frame, with a marker at the node, pair or keyframes it concerns. A markdown summary holds the counts,
the first divergent decision with both runs' score terms, the config keys and the metric deltas.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fslam.diff.errors import DiffError
from fslam.diff.graph import load_graph
from fslam.log.errors import LogError
from fslam.log.reader import Log, file_sha256
from fslam.viz.graph import display_boxes
from fslam.viz.trajectories import DisplayFrame, display_frame

if TYPE_CHECKING:
    from fslam.diff import RunDiff
    from fslam.diff.graph import EdgeView, NodeView

__all__ = ["DIFF_CLASS", "DIFF_COLOR", "DiffViewResult", "write_diff_rrd"]

#: Diff status → class id of the node boxes' annotation context.
DIFF_CLASS = {"unchanged": 1, "added": 2, "removed": 3, "changed": 4}
#: Diff status → colour (RGB) of boxes, arrows and graph-view nodes.
DIFF_COLOR = {
    "unchanged": (150, 150, 150),
    "added": (40, 200, 90),
    "removed": (230, 50, 50),
    "changed": (245, 160, 30),
}
_LEGEND = {
    "unchanged": "unchanged",
    "added": "added (only in B)",
    "removed": "removed (only in A)",
    "changed": "changed (matched, differs)",
}
_CHANGED_A = (250, 215, 150)  # a changed node's box in A: a lighter shade of ``changed``
_FOCUS = (220, 40, 220)
_TRAJ = {"a": (90, 140, 230), "b": (230, 120, 30)}


@dataclass(frozen=True)
class DiffViewResult:
    """What was written.

    Attributes:
        path: The .rrd file.
        recording_id: The rerun recording id (derived from both logs' content hashes).
        nodes: Boxes drawn per diff status.
        edges: Arrows drawn per diff status.
        channels: Differing channels put on the timeline.
        first_frame: Frame of the first divergent decision (None when no decision diverges).
    """

    path: Path
    recording_id: str
    nodes: Mapping[str, int]
    edges: Mapping[str, int]
    channels: int
    first_frame: int | None


def write_diff_rrd(result: RunDiff, a: Log, b: Log, out: str | Path) -> DiffViewResult:
    """Write the differences of ``result`` (the diff of ``a`` and ``b``) as an .rrd recording.

    Args:
        result: ``fslam.diff.diff_runs(a, b, ...)``.
        a: Run A (the one ``result`` was computed with as first log).
        b: Run B.
        out: Output .rrd path (must not exist).
    """
    import rerun as rr
    import rerun.blueprint as rrb

    out_path = Path(out)
    if out_path.exists():
        raise LogError(f"{out_path}: exists; choose another output for the diff recording")
    digests = f"{file_sha256(a.path)}:{file_sha256(b.path)}"
    recording_id = hashlib.sha256(f"fslam-diff-view:{digests}".encode()).hexdigest()[:32]
    rec = rr.RecordingStream("fslam diff", recording_id=recording_id, send_properties=False)
    rec.save(out_path, default_blueprint=_blueprint(rrb))
    rec.set_log_time_enabled(False)
    rec.send_recording_name(f"diff {a.path.name} → {b.path.name}")
    view = display_frame(a)
    rec.log("/diff/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for what in ("nodes", "edges"):
        rec.log(
            f"/diff/world/{what}",
            rr.AnnotationContext(
                [
                    rr.AnnotationInfo(id=i, label=_LEGEND[s], color=DIFF_COLOR[s])
                    for s, i in DIFF_CLASS.items()
                ]
            ),
            static=True,
        )
    g = result.graph
    nodes: dict[str, int] = dict.fromkeys(DIFF_CLASS, 0)
    edges: dict[str, int] = dict.fromkeys(DIFF_CLASS, 0)
    where_a: dict[str, np.ndarray] = {}
    where_b: dict[str, np.ndarray] = {}
    if g.available and g.a is not None and g.b is not None:
        where_a = _centers(g.a.nodes.values(), view)
        where_b = _centers(g.b.nodes.values(), view)
        nodes = _log_nodes(rr, rec, result, view)
        edges = _log_edges(rr, rec, result, where_a, where_b)
        _log_graph_view(rr, rec, result)
    _log_trajectories(rr, rec, a, b, view)
    n_channels = _log_channels(rr, rec, result)
    first = result.decisions.first
    if first is not None:
        _log_first_decision(rr, rec, result, a, b, view, where_a, where_b)
    rec.log(
        "/diff/summary",
        rr.TextDocument(summary_markdown(result, view), media_type="text/markdown"),
        static=True,
    )
    rec.disconnect()
    return DiffViewResult(
        out_path, recording_id, nodes, edges, n_channels, None if first is None else first.frame
    )


# -- the graph ---------------------------------------------------------------------------------------


def _boxed(vs: Iterable[NodeView]) -> list[NodeView]:
    return [v for v in vs if v.box_min is not None and v.box_max is not None]


def _centers(vs: Iterable[NodeView], view: DisplayFrame) -> dict[str, np.ndarray]:
    """Displayed centroid of every node with geometry (its box centre when it has only a box)."""
    out: dict[str, np.ndarray] = {}
    for v in vs:
        if v.centroid is not None:
            out[v.node_id] = view.points(np.asarray(v.centroid, dtype=np.float64))
        elif v.box_min is not None and v.box_max is not None:
            lo, hi = display_boxes([v.box_min], [v.box_max], view)
            out[v.node_id] = (lo[0] + hi[0]) / 2.0
    return out


def _boxes(
    rr: Any,
    rec: Any,
    view: DisplayFrame,
    path: str,
    vs: Sequence[NodeView],
    status: str,
    labels: Sequence[str],
    color: Any,
) -> int:
    if not vs:
        return 0
    lo, hi = display_boxes([v.box_min for v in vs], [v.box_max for v in vs], view)
    rec.log(
        path,
        rr.Boxes3D(
            centers=(lo + hi) / 2.0,
            half_sizes=(hi - lo) / 2.0,
            labels=list(labels),
            class_ids=[DIFF_CLASS[status]] * len(vs),
            colors=[color],
            # Unchanged nodes are context: thin, unlabelled outlines (their labels are in the graph view).
            radii=0.002 if status == "unchanged" else 0.004,
            fill_mode="majorwireframe",
            show_labels=status != "unchanged",
        ),
        static=True,
    )
    return len(vs)


def _log_nodes(rr: Any, rec: Any, result: RunDiff, view: DisplayFrame) -> dict[str, int]:
    g = result.graph
    assert g.a is not None and g.b is not None
    changed_b = {c.b: c for c in g.changed_nodes}
    added = {v.node_id for v in g.added_nodes}
    unchanged = [v for k, v in sorted(g.b.nodes.items()) if k not in added and k not in changed_b]
    counts = dict.fromkeys(DIFF_CLASS, 0)
    base = "/diff/world/nodes"
    for status, views, mark in (
        ("unchanged", unchanged, ""),
        ("added", g.added_nodes, "+ "),
        ("removed", g.removed_nodes, "− "),
    ):
        vs = _boxed(views)
        labels = [f"{mark}{v.label} {v.node_id}" for v in vs]
        counts[status] = _boxes(rr, rec, view, f"{base}/{status}", vs, status, labels, DIFF_COLOR[status])
    changes = list(g.changed_nodes)
    in_b = [g.b.nodes[c.b] for c in changes]
    in_a = [g.a.nodes[c.a] for c in changes]
    text = {c.b: change_text(c.changes) for c in changes}
    vb = _boxed(in_b)
    counts["changed"] = _boxes(
        rr,
        rec,
        view,
        f"{base}/changed/b",
        vb,
        "changed",
        [f"~ {v.label} {v.node_id}: {text[v.node_id]}" for v in vb],
        DIFF_COLOR["changed"],
    )
    va = _boxed(in_a)
    _boxes(rr, rec, view, f"{base}/changed/a", va, "changed", [f"A: {v.node_id}" for v in va], _CHANGED_A)
    ca, cb = _centers(in_a, view), _centers(in_b, view)
    pairs = [(ca[c.a], cb[c.b]) for c in changes if c.a in ca and c.b in cb]
    pairs = [(p, q) for p, q in pairs if float(np.linalg.norm(q - p)) > 0.0]
    if pairs:
        origins = np.array([p for p, _ in pairs])
        rec.log(
            f"{base}/changed/shift",
            rr.Arrows3D(
                origins=origins,
                vectors=np.array([q for _, q in pairs]) - origins,
                colors=[DIFF_COLOR["changed"]],
                radii=0.003,
            ),
            static=True,
        )
    return counts


def change_text(changes: Sequence[Any]) -> str:
    """``parent: C-1 → C-2, geometry: 0.12 m`` for a node's or edge's field changes."""
    parts = []
    for c in changes:
        if isinstance(c.a, (list, tuple)) or isinstance(c.b, (list, tuple)):
            parts.append(f"{c.field} moved")
        else:
            parts.append(f"{c.field}: {_short(c.a)} → {_short(c.b)}")
    return ", ".join(parts)


def _short(x: Any) -> str:
    if x is None or x == "":
        return "–"
    if isinstance(x, float):
        return f"{x:.3g}"
    return str(x)


def _edge_status(result: RunDiff) -> tuple[list[EdgeView], list[EdgeView], list[EdgeView], list[Any]]:
    """(unchanged B edges, added, removed, changed) of the graph diff."""
    g = result.graph
    assert g.b is not None
    skip = {id(e) for e in g.added_edges} | {id(c.b) for c in g.changed_edges}
    unchanged = [e for e in g.b.edges if id(e) not in skip]
    return unchanged, list(g.added_edges), list(g.removed_edges), list(g.changed_edges)


def _arrows(
    rr: Any,
    rec: Any,
    path: str,
    es: Sequence[EdgeView],
    where: Mapping[str, np.ndarray],
    status: str,
    prefix: str,
    labels: Sequence[str] | None = None,
) -> int:
    keep = [(i, e) for i, e in enumerate(es) if e.src in where and e.dst in where]
    if not keep:
        return 0
    origins = np.array([where[e.src] for _, e in keep])
    text = [
        labels[i] if labels is not None else f"{prefix}{e.edge_type} {e.relation_text}".strip()
        for i, e in keep
    ]
    rec.log(
        path,
        rr.Arrows3D(
            origins=origins,
            vectors=np.array([where[e.dst] for _, e in keep]) - origins,
            labels=text,
            class_ids=[DIFF_CLASS[status]] * len(keep),
            colors=[DIFF_COLOR[status]],
            radii=0.002 if status == "unchanged" else 0.005,
        ),
        static=True,
    )
    return len(keep)


def _log_edges(
    rr: Any, rec: Any, result: RunDiff, where_a: Mapping[str, np.ndarray], where_b: Mapping[str, np.ndarray]
) -> dict[str, int]:
    unchanged, added, removed, changed = _edge_status(result)
    base = "/diff/world/edges"
    return {
        "unchanged": _arrows(rr, rec, f"{base}/unchanged", unchanged, where_b, "unchanged", ""),
        "added": _arrows(rr, rec, f"{base}/added", added, where_b, "added", "+ "),
        "removed": _arrows(rr, rec, f"{base}/removed", removed, where_a, "removed", "− "),
        "changed": _arrows(
            rr,
            rec,
            f"{base}/changed",
            [c.b for c in changed],
            where_b,
            "changed",
            "~ ",
            labels=[f"~ {c.b.edge_type} {c.b.relation_text}: {change_text(c.changes)}" for c in changed],
        ),
    }


def _log_graph_view(rr: Any, rec: Any, result: RunDiff) -> None:
    """The union of both graphs: B's nodes and edges, plus A's removed nodes and edges (ids ``A:…``)."""
    g = result.graph
    assert g.a is not None and g.b is not None
    added = {v.node_id for v in g.added_nodes}
    changed = {c.b for c in g.changed_nodes}
    ids, labels, colors = [], [], []
    for k, v in sorted(g.b.nodes.items()):
        status = "added" if k in added else "changed" if k in changed else "unchanged"
        ids.append(k)
        labels.append(f"{v.label} ({k})")
        colors.append(DIFF_COLOR[status])
    for v in g.removed_nodes:
        ids.append(f"A:{v.node_id}")
        labels.append(f"{v.label} (A {v.node_id})")
        colors.append(DIFF_COLOR["removed"])
    if not ids:
        return
    known = set(ids)
    removed_ids = {v.node_id for v in g.removed_nodes}
    a_to_b = {m.a: m.b for m in g.matched}
    edge_list, edge_status = [], []
    unchanged, added_e, removed_e, changed_e = _edge_status(result)
    for status, es in (("unchanged", unchanged), ("added", added_e), ("changed", [c.b for c in changed_e])):
        for e in es:
            if e.src in known and e.dst in known:
                edge_list.append((e.src, e.dst))
                edge_status.append(status)
    for e in removed_e:
        src = f"A:{e.src}" if e.src in removed_ids else a_to_b.get(e.src, "")
        dst = f"A:{e.dst}" if e.dst in removed_ids else a_to_b.get(e.dst, "")
        if src in known and dst in known:
            edge_list.append((src, dst))
            edge_status.append("removed")
    rec.log(
        "/diff/graph",
        rr.GraphNodes(node_ids=ids, labels=labels, colors=colors),
        rr.GraphEdges(edges=edge_list, graph_type="directed"),
        static=True,
    )


def _log_trajectories(rr: Any, rec: Any, a: Log, b: Log, view: DisplayFrame) -> None:
    """Both runs' optimised keyframe trajectories (A's display frame), when they have tracking."""
    from fslam.eval.errors import EvalError
    from fslam.eval.log_eval import log_trajectories

    for name, log in (("a", a), ("b", b)):
        try:
            traj = log_trajectories(log)
        except EvalError:
            continue
        pts = view.points(np.asarray(traj.optimized.positions_m, dtype=np.float64))
        if len(pts) < 2:
            continue
        rec.log(
            f"/diff/world/trajectory/{name}",
            rr.LineStrips3D(
                [pts], colors=[_TRAJ[name]], radii=0.003, labels=[f"{name.upper()} {log.path.name}"]
            ),
            static=True,
        )


# -- the timeline ------------------------------------------------------------------------------------


def _log_channels(rr: Any, rec: Any, result: RunDiff) -> int:
    n = 0
    for c in result.channels.channels:
        if c.status.value == "identical":
            continue
        frame = c.first_frame if c.first_frame is not None else 0
        rec.set_time("frame", sequence=frame)
        rec.log(  # one entity per channel: rows of one frame would collapse in the store's index
            f"/diff/logs/channels{c.topic}",
            rr.TextLog(
                f"{c.topic}: {c.status.value} from frame {c.first_frame} ({c.reason}; "
                f"{c.count_a} vs {c.count_b} messages)",
                level="WARN",
            ),
        )
        n += 1
    return n


def _focus_points(
    result: RunDiff,
    a: Log,
    b: Log,
    view: DisplayFrame,
    where_a: Mapping[str, np.ndarray],
    where_b: Mapping[str, np.ndarray],
) -> list[tuple[np.ndarray, str]]:
    """Where the first divergent decision happened: its node(s), or its loop's keyframes."""
    first = result.decisions.first
    assert first is not None
    s = first.subject
    keys = ("node_id", "absorbed", "into", "child", "src", "dst")
    ids = [str(s[k]) for k in keys if s.get(k) not in (None, "")]
    ids += [c.node_id for c in first.candidates]
    for side in (first.a, first.b):
        if side is not None:
            ids += [str(side.fields[k]) for k in keys if side.fields.get(k) not in (None, "")]
    # Where the nodes were when the decision was taken (a node may be merged away by the end).
    then: list[Mapping[str, np.ndarray]] = []
    for log in (a, b):
        try:
            snap = load_graph(log, at_frame=first.frame)
        except DiffError:
            continue
        if snap is not None:
            then.append(_centers(snap.nodes.values(), view))
    out: list[tuple[np.ndarray, str]] = []
    seen: set[str] = set()
    for i in ids:
        if i in seen:
            continue
        seen.add(i)
        p = next((w[i] for w in (*then, where_b, where_a) if i in w), None)
        if p is not None:
            out.append((p, i))
    if s.get("type") == "loop":
        from fslam.eval.errors import EvalError
        from fslam.eval.log_eval import keyframe_poses

        for log in (a, b):
            try:
                poses = keyframe_poses(log.read_topic("/track/result"), log.read_topic("/optimize/poses"))
            except (EvalError, LogError):
                continue
            for k in (s.get("kf_query"), s.get("kf_match")):
                if isinstance(k, int) and k in poses and f"kf {k}" not in seen:
                    seen.add(f"kf {k}")
                    out.append((view.points(poses[k].t), f"kf {k}"))
            break
    return out


def _log_first_decision(
    rr: Any,
    rec: Any,
    result: RunDiff,
    a: Log,
    b: Log,
    view: DisplayFrame,
    where_a: Mapping[str, np.ndarray],
    where_b: Mapping[str, np.ndarray],
) -> None:
    first = result.decisions.first
    assert first is not None
    rec.set_time("frame", sequence=first.frame)
    oa = "–" if first.a is None else first.a.outcome
    ob = "–" if first.b is None else first.b.outcome
    rec.log(
        "/diff/logs/decision",
        rr.TextLog(
            f"first divergent decision at frame {first.frame}: {first.stage.value} {first.kind.value}, "
            f"{first.describe()}; A: {oa}; B: {ob}",
            level="WARN",
        ),
    )
    pts = _focus_points(result, a, b, view, where_a, where_b)
    if pts:
        rec.log(
            "/diff/world/first_decision",
            rr.Points3D(
                np.array([p for p, _ in pts]),
                labels=[f"first divergence (frame {first.frame}): {n}" for _, n in pts],
                colors=[_FOCUS],
                radii=0.03,
            ),
        )


# -- the summary -------------------------------------------------------------------------------------


def _cell(x: Any) -> str:
    if x is None:
        return "–"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, float):
        return f"{x:.4g}"
    return str(x).replace("|", "\\|")


def summary_markdown(result: RunDiff, view: DisplayFrame) -> str:
    """The summary document: counts, channels, the first divergent decision, config keys, metrics."""
    ch = result.channels
    lines = [
        f"# diff `{Path(ch.a).name}` → `{Path(ch.b).name}`",
        "",
        f"**{'identical' if result.identical else 'different'}**. Geometry drawn in A's frame: {view.note}.",
        "",
    ]
    g = result.graph
    if g.available:
        gj = g.to_json(0)["counts"]
        lines += [
            f"## Graph ({g.mode.value if g.mode else '?'} correspondence: {g.mode_reason})",
            "",
            "| | matched | added | removed | changed |",
            "|---|---|---|---|---|",
            f"| nodes | {gj['nodes_matched']} | {gj['nodes_added']} | {gj['nodes_removed']} "
            f"| {gj['nodes_changed']} |",
            f"| edges | {gj['edges_matched']} | {gj['edges_added']} | {gj['edges_removed']} "
            f"| {gj['edges_changed']} |",
            "",
        ]
    else:
        lines += ["## Graph", "", f"not compared: {g.reason}", ""]
    differing = [c for c in ch.channels if c.status.value != "identical"]
    lines += ["## Channels", ""]
    if differing:
        lines += ["| channel | status | first frame | reason |", "|---|---|---|---|"]
        lines += [
            f"| `{c.topic}` | {c.status.value} | {_cell(c.first_frame)} | {_cell(c.reason)} |"
            for c in differing
        ]
    else:
        lines.append(f"all {len(ch.channels)} compared channels are identical")
    lines.append("")
    first = result.decisions.first
    lines += ["## First divergent decision", ""]
    if first is None:
        lines += ["none: every compared decision agrees", ""]
    else:
        oa = "–" if first.a is None else first.a.outcome
        ob = "–" if first.b is None else first.b.outcome
        lines += [
            f"frame **{first.frame}**, stage `{first.stage.value}`, {first.kind.value}: {first.describe()}",
            "",
            f"- A: {oa}",
            f"- B: {ob}",
            "",
        ]
        if first.candidates:
            terms = ("S", "O", "D", "L", "T", "C_par", "P", "tau_m", "gate", "assigned")
            lines += [
                "| stage | node | " + " | ".join(f"{t} A / B" for t in terms) + " |",
                "|" + "---|" * (2 + len(terms)),
            ]
            for c in first.candidates:
                ja = {} if c.a is None else c.a.to_json()
                jb = {} if c.b is None else c.b.to_json()
                cells = [f"{_cell(ja.get(t))} / {_cell(jb.get(t))}" for t in terms]
                lines.append(f"| {c.stage} | {c.node_id} | " + " | ".join(cells) + " |")
            lines.append("")
    changes = result.decisions.config_changes
    lines += ["## Config keys that differ", ""]
    if changes:
        lines += ["| key | A | B |", "|---|---|---|"]
        lines += [f"| `{c.key}` | {_cell(c.a)} | {_cell(c.b)} |" for c in changes]
    else:
        lines.append("none")
    lines.append("")
    m = result.metrics
    if m is not None and m.available:
        lines += ["## Metrics", "", "| metric | A | B |", "|---|---|---|"]
        for r in m.rows:
            name = r.name + (f"@{r.k}" if r.k else "") + (f" ({r.profile})" if r.profile else "")
            lines.append(f"| {name} | {_cell(r.a)} | {_cell(r.b)} |")
        lines.append("")
    return "\n".join(lines)


def _blueprint(rrb: Any) -> Any:
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(
                origin="/diff/world", name="Graph diff", line_grid=rrb.LineGrid3D(visible=True)
            ),
            rrb.Vertical(
                rrb.GraphView(origin="/diff/graph", name="Functional graph (union)"),
                rrb.TextDocumentView(origin="/diff/summary", name="Summary"),
                rrb.TextLogView(origin="/diff/logs", name="Divergences"),
                row_shares=[2, 3, 1],
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="frame", expanded=False),
        rrb.BlueprintPanel(expanded=False),
        rrb.SelectionPanel(expanded=False),
        collapse_panels=False,
    )
