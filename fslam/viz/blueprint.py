"""The default layout: map, camera, functional graph, association table, posterior plots, loop panel, logs.

With two runs (prefixes ``/a`` and ``/b``) each run gets one column of the same views, side by side.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

__all__ = ["blueprint"]

_LOGS = (
    ("map/association", "Association"),
    ("map/nodes", "Node events"),
    ("map/edges", "Edge events"),
    ("loop", "Loop"),
    ("optimize", "Optimizer"),
    ("track", "Tracking"),
    ("perceive", "Perception"),
)
_PLOTS = (
    ("posterior/r", "Edge posterior r_t"),
    ("posterior/margin", "Posterior margin"),
    ("track/inliers", "Tracking inliers"),
    ("track/match_frac", "Match fraction"),
    ("perceive/detections", "Detections"),
    ("map/nodes", "Nodes"),
    ("optimize", "Pose-graph error"),
)


def _run(rrb: Any, p: str, title: str) -> Any:
    image = f"{p}/world/camera/image"
    camera = rrb.Tabs(
        rrb.Spatial2DView(
            origin=image,
            contents=[f"{image}/rgb", f"{image}/masks", f"{image}/detections"],
            name=f"{title}RGB + masks",
        ),
        rrb.Spatial2DView(origin=image, contents=[f"{image}/depth"], name=f"{title}Depth"),
    )
    graph = rrb.GraphView(origin=f"{p}/graph", name=f"{title}Functional graph")
    tables = rrb.Tabs(
        rrb.TextDocumentView(
            origin=f"{p}/decisions/association", contents="$origin", name=f"{title}Association"
        ),
        rrb.TextDocumentView(origin=f"{p}/decisions/loop", contents="$origin", name=f"{title}Loops"),
        rrb.TextDocumentView(origin=f"{p}/llm", name=f"{title}LLM"),
    )
    plots = rrb.Tabs(*(rrb.TimeSeriesView(origin=f"{p}/plots/{o}", name=f"{title}{n}") for o, n in _PLOTS))
    logs = rrb.Tabs(*(rrb.TextLogView(origin=f"{p}/logs/{o}", name=f"{title}{n}") for o, n in _LOGS))
    trail = rrb.VisibleTimeRange(
        "frame", start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.cursor_relative(seq=0)
    )
    space = rrb.Tabs(
        rrb.Spatial3DView(origin=f"{p}/world", name=f"{title}Map", line_grid=rrb.LineGrid3D(visible=True)),
        rrb.Spatial3DView(
            origin=f"{p}/world",
            contents=[
                f"{p}/world/trajectory/estimate/now",
                f"{p}/world/trajectory/ground_truth/now",
                f"{p}/world/trajectory/keyframes",
            ],
            name=f"{title}Trajectory so far",
            time_ranges=trail,
        ),
    )
    return rrb.Vertical(
        rrb.Horizontal(
            space,
            rrb.Vertical(camera, graph, row_shares=[1, 1]),
            column_shares=[3, 2],
        ),
        rrb.Horizontal(tables, rrb.Vertical(plots, logs), column_shares=[1, 1]),
        row_shares=[3, 2],
    )


def blueprint(rrb: Any, prefixes: Sequence[str]) -> Any:
    """The default blueprint for runs under ``prefixes`` (``[""]`` for one run)."""
    if len(prefixes) == 1:
        body = _run(rrb, prefixes[0], "")
    else:
        body = rrb.Horizontal(*(_run(rrb, p, f"{p.strip('/')}: ") for p in prefixes))
    return rrb.Blueprint(
        body,
        rrb.TimePanel(timeline="frame", expanded=False),
        rrb.BlueprintPanel(expanded=False),
        rrb.SelectionPanel(expanded=False),
        collapse_panels=False,
    )
