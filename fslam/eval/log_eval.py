"""Evaluate a log: ATE of its trajectory and Recall@K of its final functional graph.

World geometry is recomposed from the log as the replay contract says it must be
(:func:`keyframe_poses`): every keyframe pose is the latest optimised pose (the last
``/optimize/poses`` that has the keyframe, a Sim(3) when its ``scale`` is not 1) where the optimiser
has one, and otherwise its reference keyframe's latest pose composed with the recorded ``T_kf_cam``;
"odometry" is the same composition with no optimised pose at all. The trajectories and the predicted
graph's node boxes (rebuilt from each node's anchor keyframe) use the same poses. The ground truth
comes from the log (``/gt/pose`` per frame, ``ground_truth/fungraph/*`` attachments), so a log
evaluates on its own.
"""

from __future__ import annotations

import enum
import json
import math
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from fslam.config import setting
from fslam.eval.ate import AlignMode, AteConfig, AteResult, Trajectory, compute_ate
from fslam.eval.errors import EvalError
from fslam.eval.profiles import EvalConfig
from fslam.geom.sim3 import Sim3
from fslam.graph.model import AABB, EdgeStatus, FunctionalGraph, GraphEdge, GraphNode
from fslam.log.reader import Log
from fslam.msgs import GraphSnapshot, PoseUpdate, SnapshotNode, TrackingResult, codec_for

__all__ = [
    "GraphReadout",
    "LogEvalConfig",
    "LogEvaluation",
    "PoseSetting",
    "TrajectorySet",
    "evaluate_log",
    "final_snapshot",
    "keyframe_poses",
    "log_ground_truth_graph",
    "log_predicted_graph",
    "log_trajectories",
    "node_world_box",
    "optimized_keyframe_poses",
]


class PoseSetting(enum.StrEnum):
    """How predictions are brought into the ground-truth frame for graph metrics."""

    GT = "gt"  # the run used ground-truth poses: no alignment
    ESTIMATED = "estimated"  # align with the Sim(3) of the ATE step


class GraphReadout(enum.StrEnum):
    """Which form of the predicted graph is evaluated and exported."""

    OU = "ou"  # the paper's readout: O-C-U chains collapsed to element → object relations
    OCU = "ocu"  # the mapper's internal O-C-U hierarchy as it is


class FrameSet(enum.StrEnum):
    """Which poses enter the ATE."""

    KEYFRAMES = "keyframes"  # as Functional-SLAM writes its TUM trajectory
    ALL = "all"


@dataclass(frozen=True)
class LogEvalConfig:
    """``fslam eval``."""

    ate: AteConfig = field(default_factory=AteConfig)
    frames: FrameSet = setting(FrameSet.KEYFRAMES, "ATE over keyframes (paper protocol) or all frames.")
    pose_setting: PoseSetting = setting(
        PoseSetting.ESTIMATED, "Graph metrics: gt (no alignment) or estimated (ATE Sim(3) alignment)."
    )
    graph: EvalConfig = field(default_factory=EvalConfig)
    readout: GraphReadout = setting(
        GraphReadout.OU, "Graph readout: ou (O-C-U chains collapsed to unit → object) or ocu (internal)."
    )


@dataclass(frozen=True, eq=False)
class TrajectorySet:
    """A log's trajectories: estimate with loop closure, odometry only, and ground truth."""

    optimized: Trajectory
    odometry: Trajectory
    ground_truth: Trajectory | None
    n_pose_updates: int


@dataclass(frozen=True, eq=False)
class LogEvaluation:
    """Everything ``fslam eval`` measured on one log."""

    path: str
    frames: FrameSet
    ate: dict[str, AteResult]
    trajectories: TrajectorySet
    graph: tuple[Any, ...]
    graph_note: str

    def to_json(self) -> dict[str, Any]:
        """A JSON-serialisable form."""
        return {
            "path": self.path,
            "frames": self.frames.value,
            "pose_updates": self.trajectories.n_pose_updates,
            "ate": {
                k: {
                    "align": r.align.value,
                    "n_pairs": r.n_pairs,
                    "rmse_m": r.rmse_m,
                    "rmse_mm": r.rmse_mm,
                    "mean_m": r.mean_m,
                    "median_m": r.median_m,
                    "max_m": r.max_m,
                    "scale": float(r.alignment.scale),
                }
                for k, r in self.ate.items()
            },
            "graph": [json.loads(s.to_json()) if hasattr(s, "to_json") else s for s in self.graph],
            "graph_note": self.graph_note,
        }


def _gt_poses(log: Log) -> dict[int, tuple[int, np.ndarray]]:
    from fslam.log.channels import GtPose

    codec = codec_for(GtPose)
    out = {}
    for m in log.iter_raw(["/gt/pose"]):
        g = codec.decode(m.data)
        out[g.frame] = (g.stamp_ns, g.T_world_cam)
    return out


def optimized_keyframe_poses(updates: Sequence[PoseUpdate]) -> dict[int, Sim3]:
    """Each keyframe's pose in the last update that has it (``p_world = scale · R p_kf + t``)."""
    out: dict[int, Sim3] = {}
    for u in updates:
        for k, T, scale in zip(u.kf_ids, u.T_world_kf, u.scale, strict=True):
            out[int(k)] = Sim3.from_T(np.asarray(T, dtype=np.float64), float(scale))
    return out


def keyframe_poses(tracks: Sequence[TrackingResult], updates: Sequence[PoseUpdate] = ()) -> dict[int, Sim3]:
    """The latest world pose of every keyframe: optimised where an update has it, else the chain.

    A keyframe that some ``/optimize/poses`` update holds takes its pose from the last such update
    (with the update's Sim(3) scale). Any other keyframe is its reference keyframe's latest pose
    composed with the recorded ``T_kf_cam`` of the frame that created it; the first keyframe (and a
    chain restart, whose reference is unknown) starts from its tracking-time ``T_world_cam``. With no
    updates this is the odometry-only composition. Keyframes that only the optimiser knows (no
    tracking result in ``tracks``) are included with their optimised pose.

    Args:
        tracks: ``/track/result`` messages in frame order.
        updates: ``/optimize/poses`` messages in frame order.
    """
    latest = optimized_keyframe_poses(updates)
    out: dict[int, Sim3] = {}
    for t in tracks:
        if not t.is_keyframe:
            continue
        k = t.new_kf_id
        opt = latest.get(k)
        if opt is not None:
            out[k] = opt
        elif k == t.kf_id or t.kf_id not in out:  # the first keyframe (or a chain restart)
            out[k] = Sim3.from_T(np.asarray(t.T_world_cam, dtype=np.float64))
        else:
            out[k] = out[t.kf_id].compose(Sim3.from_T(np.asarray(t.T_kf_cam, dtype=np.float64)))
    for k, pose in latest.items():
        out.setdefault(k, pose)
    return out


def _read(log: Log, topic: str) -> list[Any]:
    return log.read_topic(topic) if topic in log.logical_topics() else []


def log_trajectories(log: Log, *, frames: FrameSet = FrameSet.KEYFRAMES) -> TrajectorySet:
    """Recompose the estimated trajectories of a log (see :func:`keyframe_poses`)."""
    tracks: list[TrackingResult] = _read(log, "/track/result")
    if not tracks:
        raise EvalError(f"{log.path}: no /track/result channel; nothing to evaluate")
    updates: list[PoseUpdate] = _read(log, "/optimize/poses")
    opt = keyframe_poses(tracks, updates)
    odo = keyframe_poses(tracks)
    kf_frame = {t.new_kf_id: t for t in tracks if t.is_keyframe}
    if frames is FrameSet.KEYFRAMES:
        ks = sorted(kf_frame)
        stamps = np.array([kf_frame[k].stamp_ns for k in ks])
        frame_ids = [kf_frame[k].frame for k in ks]
        T_opt = np.stack([opt[k].rigid() for k in ks])
        T_odo = np.stack([odo[k].rigid() for k in ks])
    else:
        usable = [t for t in tracks if t.kf_id in kf_frame]
        stamps = np.array([t.stamp_ns for t in usable])
        frame_ids = [t.frame for t in usable]
        T_opt = np.stack([opt[t.kf_id].apply_to_pose(t.T_kf_cam) for t in usable])
        T_odo = np.stack([odo[t.kf_id].apply_to_pose(t.T_kf_cam) for t in usable])
    gt_poses = _gt_poses(log)
    gt = None
    if gt_poses:
        have = [f for f in frame_ids if f in gt_poses]
        if have:
            gt = Trajectory.from_poses(
                np.array([gt_poses[f][0] for f in have]), np.stack([gt_poses[f][1] for f in have])
            )
    return TrajectorySet(
        Trajectory.from_poses(stamps, T_opt), Trajectory.from_poses(stamps, T_odo), gt, len(updates)
    )


def final_snapshot(snapshots: Sequence[GraphSnapshot]) -> GraphSnapshot | None:
    """The last snapshot marked ``final`` (the end of the run), else the last one; None when empty."""
    finals = [s for s in snapshots if s.final]
    if finals:
        return finals[-1]
    return snapshots[-1] if snapshots else None


def _finite3(v: tuple[float, float, float]) -> bool:
    return all(math.isfinite(x) for x in v)


def node_world_box(node: SnapshotNode, poses: dict[int, Sim3]) -> tuple[AABB, str] | None:
    """A snapshot node's world box and where it came from, or None when it has no geometry.

    An anchored node (``anchor_kf >= 0`` with a finite anchor box and a known keyframe pose) gets the
    world AABB of its anchor box's 8 corners under the latest pose of its anchor keyframe
    (``"anchor"``); any other node keeps the world box logged with the snapshot (``"logged"``).
    """
    if node.anchor_kf >= 0 and _finite3(node.box_min_anchor) and _finite3(node.box_max_anchor):
        pose = poses.get(node.anchor_kf)
        if pose is not None:
            box = AABB(node.box_min_anchor, node.box_max_anchor, frame=f"kf{node.anchor_kf}")
            return box.transformed(pose.rigid(), pose.scale, frame="world"), "anchor"
    if _finite3(node.box_min_world) and _finite3(node.box_max_world):
        return AABB(node.box_min_world, node.box_max_world, frame="world"), "logged"
    return None


def log_predicted_graph(log: Log, readout: GraphReadout = GraphReadout.OU) -> FunctionalGraph | None:
    """The final functional graph of a log, its geometry recomposed from the latest keyframe poses.

    The snapshot is the final one on ``/map/graph`` (:func:`final_snapshot`); node boxes come from
    :func:`node_world_box` with :func:`keyframe_poses` of the log. Nodes without any geometry (and
    the edges that touch them) are left out; ``meta`` counts them. With the ``ou`` readout (default) the
    O-C-U chains are collapsed to element → object relations (:meth:`FunctionalGraph.collapse_ocu`).
    None without a mapper.
    """
    if "/map/graph" not in log.logical_topics():
        return None
    s = final_snapshot(log.read_topic("/map/graph"))
    if s is None:
        return None
    poses = keyframe_poses(_read(log, "/track/result"), _read(log, "/optimize/poses"))
    nodes = []
    for n in s.nodes:
        placed = node_world_box(n, poses)
        if placed is None:
            continue
        box, how = placed
        extra = {"anchor_kf": n.anchor_kf, "geom_source": n.geom_source.value, "world_box": how}
        nodes.append(GraphNode(n.node_id, n.label, n.role, box, extra=extra))
    kept = {n.node_id for n in nodes}
    edges = [
        GraphEdge(
            e.src,
            e.dst,
            e.edge_type,
            e.relation_text,
            status=EdgeStatus.COMMITTED if e.status.value == "committed" else EdgeStatus.TENTATIVE,
            evidence_score=float(e.support),
            committed_kf=e.committed_kf,
            extra={"collapsed_text": e.collapsed_text} if e.collapsed_text else {},
        )
        for e in s.edges
        if e.status.value != "removed" and e.src in kept and e.dst in kept
    ]
    meta = {
        "log": str(log.path),
        "frame": s.frame,
        "final": s.final,
        "nodes_without_geometry": len(s.nodes) - len(nodes),
    }
    graph = FunctionalGraph(nodes, edges, frame="world", meta={**meta, "readout": readout.value})
    return graph.collapse_ocu() if readout is GraphReadout.OU else graph


def log_ground_truth_graph(log: Log) -> Any | None:
    """The ground-truth graph attached to a log (FunGraph3D format), or None when there is none."""
    from fslam.graph.annotations import build_ground_truth, read_annotation_records, read_relation_records
    from fslam.graph.ply import read_ply_xyz

    att = log.attachments()
    ann = next(
        (
            a
            for n, a in att.items()
            if n.startswith("ground_truth/fungraph/") and n.endswith(".annotations.json")
        ),
        None,
    )
    rel = next(
        (
            a
            for n, a in att.items()
            if n.startswith("ground_truth/fungraph/") and n.endswith(".relations.json")
        ),
        None,
    )
    ply = next(
        (a for n, a in att.items() if n.startswith("ground_truth/fungraph/scans/") and n.endswith(".ply")),
        None,
    )
    if ann is None or rel is None or ply is None:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        paths = {}
        for key, a in (("ann", ann), ("rel", rel), ("ply", ply)):
            p = Path(tmp) / Path(a.name).name
            p.write_bytes(a.data)
            paths[key] = p
        annotations = read_annotation_records(paths["ann"])
        relations = read_relation_records(paths["rel"])
        scene_id = paths["ply"].stem
        points = read_ply_xyz(paths["ply"])
    return build_ground_truth(scene_id, annotations, relations, points, frame="world")


def evaluate_log(
    log: Log, config: LogEvalConfig | None = None, *, ground_truth: Trajectory | None = None
) -> LogEvaluation:
    """ATE (optimised and odometry-only) and, when the log has a graph and ground truth, graph Recall@K.

    Args:
        log: The log.
        config: Evaluation settings.
        ground_truth: A ground-truth trajectory from outside the log (e.g. a TUM file, on the log's
            stamps); it replaces the log's ``/gt/pose`` for the ATE (and the graph alignment).
    """
    cfg = config if config is not None else LogEvalConfig()
    traj = log_trajectories(log, frames=cfg.frames)
    if ground_truth is not None:
        traj = replace(traj, ground_truth=ground_truth)
    ate: dict[str, AteResult] = {}
    if traj.ground_truth is not None:
        ate["optimized"] = compute_ate(traj.optimized, traj.ground_truth, cfg.ate)
        ate["odometry"] = compute_ate(traj.odometry, traj.ground_truth, cfg.ate)
    pred = log_predicted_graph(log, cfg.readout)
    note = ""
    results: tuple[Any, ...] = ()
    if pred is None:
        note = "no /map/graph channel: the log has no mapper output to evaluate"
    else:
        gt = log_ground_truth_graph(log)
        if gt is None:
            note = "no ground-truth graph attached (ground_truth/fungraph/*)"
        else:
            from fslam.eval.protocol import GraphEvaluator

            T, scale = None, 1.0
            if (
                cfg.pose_setting is PoseSetting.ESTIMATED
                and "optimized" in ate
                and cfg.ate.align is not AlignMode.NONE
            ):
                S = ate["optimized"].alignment
                T, scale = S.rigid(), float(S.scale)
            results = GraphEvaluator(cfg.graph).evaluate_scene_profiles(gt, pred, T_gt_pred=T, scale=scale)
    return LogEvaluation(str(log.path), cfg.frames, ate, traj, results, note)
