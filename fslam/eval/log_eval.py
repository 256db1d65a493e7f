"""Evaluate a log: ATE of its trajectory and Recall@K of its final functional graph.

Trajectories are recomposed from the log as the replay contract says geometry must be: every keyframe
pose is the latest optimised pose (``/optimize/poses``) where the optimiser has one, and otherwise its
reference keyframe's latest pose composed with the recorded ``T_kf_cam``; "odometry" is the same
composition with no optimised pose at all. The ground truth comes from the log (``/gt/pose`` per frame,
``ground_truth/fungraph/*`` attachments), so a log evaluates on its own.
"""

from __future__ import annotations

import enum
import json
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fslam.config import setting
from fslam.eval.ate import AlignMode, AteConfig, AteResult, Trajectory, compute_ate
from fslam.eval.errors import EvalError
from fslam.eval.profiles import EvalConfig
from fslam.graph.model import AABB, EdgeStatus, FunctionalGraph, GraphEdge, GraphNode
from fslam.log.reader import Log
from fslam.msgs import GraphSnapshot, PoseUpdate, TrackingResult, codec_for

__all__ = [
    "LogEvalConfig",
    "LogEvaluation",
    "PoseSetting",
    "TrajectorySet",
    "evaluate_log",
    "log_ground_truth_graph",
    "log_predicted_graph",
    "log_trajectories",
]


class PoseSetting(enum.StrEnum):
    """How predictions are brought into the ground-truth frame for graph metrics."""

    GT = "gt"  # the run used ground-truth poses: no alignment
    ESTIMATED = "estimated"  # align with the Sim(3) of the ATE step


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


def log_trajectories(log: Log, *, frames: FrameSet = FrameSet.KEYFRAMES) -> TrajectorySet:
    """Recompose the estimated trajectories of a log (see the module docstring)."""
    tracks: list[TrackingResult] = (
        log.read_topic("/track/result") if "/track/result" in log.logical_topics() else []
    )
    if not tracks:
        raise EvalError(f"{log.path}: no /track/result channel; nothing to evaluate")
    updates: list[PoseUpdate] = (
        log.read_topic("/optimize/poses") if "/optimize/poses" in log.logical_topics() else []
    )
    final: dict[int, np.ndarray] = {}
    if updates:
        last = updates[-1]
        final = {int(k): np.asarray(T) for k, T in zip(last.kf_ids, last.T_world_kf, strict=True)}
    opt: dict[int, np.ndarray] = {}
    odo: dict[int, np.ndarray] = {}
    kf_frame: dict[int, TrackingResult] = {}
    for t in tracks:
        if not t.is_keyframe:
            continue
        k = t.new_kf_id
        kf_frame[k] = t
        if k == t.kf_id or t.kf_id not in opt:  # the first keyframe (or a chain restart)
            odo[k] = np.asarray(t.T_world_cam)
            opt[k] = final.get(k, np.asarray(t.T_world_cam))
        else:
            odo[k] = odo[t.kf_id] @ t.T_kf_cam
            opt[k] = final.get(k, opt[t.kf_id] @ t.T_kf_cam)
    if frames is FrameSet.KEYFRAMES:
        ks = sorted(opt)
        stamps = np.array([kf_frame[k].stamp_ns for k in ks])
        frame_ids = [kf_frame[k].frame for k in ks]
        T_opt = np.stack([opt[k] for k in ks])
        T_odo = np.stack([odo[k] for k in ks])
    else:
        usable = [t for t in tracks if t.kf_id in opt]
        stamps = np.array([t.stamp_ns for t in usable])
        frame_ids = [t.frame for t in usable]
        T_opt = np.stack([opt[t.kf_id] @ t.T_kf_cam for t in usable])
        T_odo = np.stack([odo[t.kf_id] @ t.T_kf_cam for t in usable])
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


def log_predicted_graph(log: Log) -> FunctionalGraph | None:
    """The final functional graph of a log (its last ``/map/graph`` snapshot), or None without a mapper."""
    if "/map/graph" not in log.logical_topics():
        return None
    snaps: list[GraphSnapshot] = log.read_topic("/map/graph")
    if not snaps:
        return None
    s = snaps[-1]
    nodes = [
        GraphNode(n.node_id, n.label, n.role, AABB(n.box_min_world, n.box_max_world, frame="world"))
        for n in s.nodes
    ]
    edges = [
        GraphEdge(
            e.src,
            e.dst,
            e.edge_type,
            e.relation_text,
            status=EdgeStatus.COMMITTED if e.status.value == "committed" else EdgeStatus.TENTATIVE,
            evidence_score=float(e.support),
        )
        for e in s.edges
        if e.status.value != "removed"
    ]
    return FunctionalGraph(nodes, edges, frame="world", meta={"log": str(log.path), "frame": s.frame})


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


def evaluate_log(log: Log, config: LogEvalConfig | None = None) -> LogEvaluation:
    """ATE (optimised and odometry-only) and, when the log has a graph and ground truth, graph Recall@K."""
    cfg = config if config is not None else LogEvalConfig()
    traj = log_trajectories(log, frames=cfg.frames)
    ate: dict[str, AteResult] = {}
    if traj.ground_truth is not None:
        ate["optimized"] = compute_ate(traj.optimized, traj.ground_truth, cfg.ate)
        ate["odometry"] = compute_ate(traj.odometry, traj.ground_truth, cfg.ate)
    pred = log_predicted_graph(log)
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
