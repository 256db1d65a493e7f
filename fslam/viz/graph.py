"""The functional graph in the world and as a graph view, from ``/map/graph`` snapshots.

Node boxes are recomposed exactly as ``fslam eval`` recomposes them
(:func:`fslam.eval.log_eval.node_world_box` under the keyframe poses known at the frame), then mapped
into the displayed world; they are re-logged at every snapshot and at every pose update.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from fslam.eval.log_eval import node_world_box

if TYPE_CHECKING:
    from fslam.geom.sim3 import Sim3
    from fslam.msgs import GraphSnapshot
    from fslam.viz.trajectories import DisplayFrame

__all__ = [
    "ROLE_CLASS",
    "ROLE_COLOR",
    "ROLE_NAME",
    "display_boxes",
    "log_graph",
    "log_graph_legends",
    "placed_nodes",
]

ROLE_CLASS = {"O": 1, "C": 2, "U": 3}
ROLE_COLOR = {"O": (70, 130, 230), "C": (240, 170, 40), "U": (230, 60, 60)}
ROLE_NAME = {"O": "object (O)", "C": "functional carrier (C)", "U": "interaction unit (U)"}
_COMMITTED = (40, 200, 90)
_TENTATIVE = (200, 200, 200)
_ANCHOR = (150, 150, 150)


def log_graph_legends(rr: Any, rec: Any, prefix: str) -> None:
    """The role legend (annotation context) of the node boxes."""
    ctx = rr.AnnotationContext(
        [rr.AnnotationInfo(id=i, label=ROLE_NAME[r], color=ROLE_COLOR[r]) for r, i in ROLE_CLASS.items()]
    )
    rec.log(f"{prefix}/world/nodes", ctx, static=True)


def placed_nodes(
    snapshot: GraphSnapshot, poses: dict[int, Sim3], view: DisplayFrame
) -> list[tuple[Any, np.ndarray, np.ndarray]]:
    """The snapshot's nodes that have geometry, with the min / max corners of their displayed box.

    The eval's world box (:func:`node_world_box`) is mapped by the display alignment like
    :meth:`fslam.graph.boxes.AABB.transformed` maps it (the axis-aligned box of its 8 mapped corners),
    for all nodes at once.
    """
    nodes, lo, hi = [], [], []
    for n in snapshot.nodes:
        placed = node_world_box(n, poses)
        if placed is None:
            continue
        nodes.append(n)
        lo.append(placed[0].min_xyz)
        hi.append(placed[0].max_xyz)
    if not nodes:
        return []
    lo_d, hi_d = display_boxes(lo, hi, view)
    return [(n, a, b) for n, a, b in zip(nodes, lo_d, hi_d, strict=True)]


def display_boxes(lo: Sequence[Any], hi: Sequence[Any], view: DisplayFrame) -> tuple[np.ndarray, np.ndarray]:
    """Min / max corners (N×3 each) of estimated axis-aligned boxes mapped into the displayed world.

    Like :meth:`fslam.graph.boxes.AABB.transformed`: the axis-aligned box of the 8 mapped corners.
    """
    lo_a, hi_a = (
        np.asarray(lo, dtype=np.float64).reshape(-1, 3),
        np.asarray(hi, dtype=np.float64).reshape(-1, 3),
    )
    pick = np.array([[(c >> k) & 1 for k in range(3)] for c in range(8)], dtype=bool)  # 8×3
    corners = np.where(pick[None], hi_a[:, None, :], lo_a[:, None, :])  # N×8×3
    S = view.S_world_est
    mapped = S.scale * (corners @ S.R.T) + S.t
    return mapped.min(axis=1), mapped.max(axis=1)


def log_graph(
    rr: Any, rec: Any, prefix: str, snapshot: GraphSnapshot, poses: dict[int, Sim3], view: DisplayFrame
) -> int:
    """Log node boxes, anchor lines, edge arrows and the graph view; returns the number of boxes."""
    placed = placed_nodes(snapshot, poses, view)
    world = f"{prefix}/world"
    if not placed:
        rec.log(f"{world}/nodes", rr.Clear(recursive=True))
        rec.log(f"{world}/edges", rr.Clear(recursive=True))
    else:
        lo = np.array([a for _, a, _ in placed])
        hi = np.array([b for _, _, b in placed])
        centers = (lo + hi) / 2.0
        half = (hi - lo) / 2.0
        rec.log(
            f"{world}/nodes",
            rr.Boxes3D(
                centers=centers,
                half_sizes=half,
                labels=[f"{n.label} {n.node_id}" for n, _, _ in placed],
                class_ids=[ROLE_CLASS[n.role.value] for n, _, _ in placed],
            ),
        )
        strips = []
        for (n, _, _), c in zip(placed, centers, strict=True):
            pose = poses.get(n.anchor_kf) if n.anchor_kf >= 0 else None
            if pose is not None:
                strips.append([c.tolist(), view.points(pose.t).tolist()])
        if strips:
            rec.log(f"{world}/nodes/anchors", rr.LineStrips3D(strips, colors=[_ANCHOR], radii=0.002))
        else:
            rec.log(f"{world}/nodes/anchors", rr.Clear(recursive=False))
        where = {n.node_id: c for (n, _, _), c in zip(placed, centers, strict=True)}
        for status, color in (("committed", _COMMITTED), ("tentative", _TENTATIVE)):
            es = [e for e in snapshot.edges if e.status.value == status and e.src in where and e.dst in where]
            path = f"{world}/edges/{status}"
            if not es:
                rec.log(path, rr.Clear(recursive=False))
                continue
            origins = np.array([where[e.src] for e in es])
            rec.log(
                path,
                rr.Arrows3D(
                    origins=origins,
                    vectors=np.array([where[e.dst] for e in es]) - origins,
                    labels=[f"{e.edge_type.value} {e.relation_text}".strip() for e in es],
                    colors=[color],
                    radii=0.004 if status == "committed" else 0.002,
                ),
            )
    _graph_view(rr, rec, prefix, snapshot)
    return len(placed)


def _graph_view(rr: Any, rec: Any, prefix: str, snapshot: GraphSnapshot) -> None:
    nodes = list(snapshot.nodes)
    if not nodes:
        rec.log(f"{prefix}/graph", rr.Clear(recursive=False))
        return
    ids = {n.node_id for n in nodes}
    edges = [e for e in snapshot.edges if e.status.value != "removed" and e.src in ids and e.dst in ids]
    rec.log(
        f"{prefix}/graph",
        rr.GraphNodes(
            node_ids=[n.node_id for n in nodes],
            labels=[f"{n.label} ({n.node_id})" for n in nodes],
            colors=[ROLE_COLOR[n.role.value] for n in nodes],
        ),
        rr.GraphEdges(edges=[(e.src, e.dst) for e in edges], graph_type="directed"),
    )
