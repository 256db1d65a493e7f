"""Evaluation of one log as the bench does it: ATE, graph metrics, timing, correction, channel digests."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["DEFAULT_EVALUATIONS", "EVALUATIONS", "channel_digests", "evaluate_run", "keyframe_correction"]


#: Evaluations a suite may ask for.
EVALUATIONS = ("ate", "graph", "runtime", "perturbation", "correction", "mapper")

#: Evaluations of a suite that names none.
DEFAULT_EVALUATIONS = ("ate", "graph", "runtime", "perturbation")

#: Bumped when the cached evaluation JSON changes shape.
_EVAL_FORMAT = 1


_EVALUATORS: dict[str, Any] = {}


def _evaluator(config: Any = None) -> Any:
    """The process's graph evaluator for an :class:`~fslam.eval.profiles.EvalConfig` (default: the defaults).

    One evaluator per distinct config and process, so the text encoders load once per process.
    """
    from fslam.eval.profiles import EvalConfig
    from fslam.eval.protocol import GraphEvaluator

    key = "default" if config is None or config == EvalConfig() else repr(config)
    if key not in _EVALUATORS:
        _EVALUATORS[key] = GraphEvaluator(EvalConfig() if config is None else config)
    return _EVALUATORS[key]


def _eval_config(pose_setting: str, eval_sets: Sequence[str] = ()) -> Any:
    """The :class:`~fslam.eval.log_eval.LogEvalConfig` of a run: its pose setting, then the suite's sets."""
    from fslam.config import apply_set
    from fslam.eval import log_eval

    cfg = log_eval.LogEvalConfig(pose_setting=log_eval.PoseSetting(pose_setting))
    return apply_set(cfg, list(eval_sets)) if eval_sets else cfg


def _slim(scene: dict[str, Any]) -> dict[str, Any]:
    """A scene result dict without its per-match lists (kept out of results.json)."""
    out = dict(scene)
    out["nodes"] = [{**n, "matches": {}} for n in scene["nodes"]]
    out["triplets"] = [{**t, "matches": []} for t in scene["triplets"]]
    return out


def _timing(log: Any) -> dict[str, Any]:
    modes = {s.name: str(s.mode.value) for s in log.run_info.stages}
    out: dict[str, Any] = {}
    topics = log.logical_topics()
    for stage, mode in modes.items():
        topic = f"/{stage}/timing"
        if topic not in topics:
            continue
        ms = [m.wall_ns / 1e6 for m in log.read_topic(topic)]
        if ms:
            out[stage] = {
                "ms_per_frame": float(np.mean(ms)),
                "ms_median": float(np.median(ms)),
                "frames": len(ms),
                "mode": mode,
            }
    return out


def keyframe_correction(log: Any) -> dict[str, Any]:
    """How far loop closure moved the keyframes of a log.

    Per keyframe, the distance between its tracking-time position (``T_world_cam`` of the
    ``/track/result`` that created it) and its final position (:func:`fslam.eval.log_eval.keyframe_poses`:
    the last optimised pose, else its reference chain), in millimetres, and the rotation between the two
    in degrees. Returns the count, max, mean and median distance, the max rotation and how many keyframes
    moved 5 cm or more.
    """
    from fslam.eval import log_eval

    topics = log.logical_topics()
    tracks = log.read_topic("/track/result") if "/track/result" in topics else []
    updates = log.read_topic("/optimize/poses") if "/optimize/poses" in topics else []
    final = log_eval.keyframe_poses(tracks, updates)
    dist, rot = [], []
    for t in tracks:
        pose = final.get(t.new_kf_id) if t.is_keyframe else None
        if pose is None:
            continue
        T = np.asarray(t.T_world_cam, dtype=np.float64)
        dist.append(1e3 * float(np.linalg.norm(pose.t - T[:3, 3])))
        c = (np.trace(T[:3, :3].T @ pose.R) - 1.0) / 2.0
        rot.append(float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))))
    d = np.asarray(dist)
    return {
        "keyframes": int(d.size),
        "max_mm": float(d.max()) if d.size else 0.0,
        "mean_mm": float(d.mean()) if d.size else 0.0,
        "median_mm": float(np.median(d)) if d.size else 0.0,
        "max_deg": float(max(rot)) if rot else 0.0,
        "moved_5cm": int(np.count_nonzero(d >= 50.0)),
    }


def channel_digests(log: Any, prefix: str = "/map/") -> dict[str, str]:
    """SHA-256 of every logical topic under ``prefix`` (timing channels excluded): frame, log time, bytes."""
    out: dict[str, str] = {}
    for topic, infos in sorted(log.logical_topics().items()):
        if not topic.startswith(prefix) or topic.endswith("/timing"):
            continue
        h = hashlib.sha256()
        for m in log.iter_raw([c.topic for c in infos]):
            h.update(f"{m.topic}:{m.sequence}:{m.log_time}:{len(m.data)}:".encode())
            h.update(m.data)
        out[topic] = h.hexdigest()
    return out


def _graph_size(log: Any) -> dict[str, Any]:
    """The final ``/map/graph`` snapshot's size: nodes per role, edges per type and status."""
    from fslam.eval import log_eval

    if "/map/graph" not in log.logical_topics():
        return {"available": False}
    s = log_eval.final_snapshot(log.read_topic("/map/graph"))
    if s is None:
        return {"available": False}
    roles: dict[str, int] = {}
    for n in s.nodes:
        roles[str(n.role.value)] = roles.get(str(n.role.value), 0) + 1
    edges: dict[str, int] = {}
    for e in s.edges:
        key = f"{e.edge_type.value}:{e.status.value}"
        edges[key] = edges.get(key, 0) + 1
    return {
        "available": True,
        "nodes": len(s.nodes),
        "roles": dict(sorted(roles.items())),
        "edges": dict(sorted(edges.items())),
        "committed_edges": sum(1 for e in s.edges if e.status.value == "committed"),
    }


def evaluate_run(
    path: Path,
    *,
    pose_setting: str = "estimated",
    evaluations: Sequence[str] = DEFAULT_EVALUATIONS,
    eval_sets: Sequence[str] = (),
) -> dict[str, Any]:
    """Evaluate one log as ``fslam eval`` does, sharing the process's graph evaluator.

    Args:
        path: The log.
        pose_setting: ``gt`` or ``estimated`` (graph alignment).
        evaluations: What to compute (:data:`EVALUATIONS`).
        eval_sets: ``fslam eval --set`` overrides (K values, profiles, ...).

    Returns a JSON-ready dict: ``ate`` (optimised / odometry, with the aligned trajectories for plots),
    ``graph`` (one slim scene result per profile, or a note saying why there is none), ``timing`` (mean
    ms/frame per stage), ``frames``, ``keyframes`` and ``pose_updates``; with ``correction``
    :func:`keyframe_correction`, with ``mapper`` the final graph's size and the ``/map/*`` channel digests
    (:func:`channel_digests`).
    """
    from fslam.eval import log_eval
    from fslam.eval.ate import AlignMode, compute_ate
    from fslam.log import open_log

    log = open_log(path)
    cfg = _eval_config(pose_setting, eval_sets)
    traj = log_eval.log_trajectories(log, frames=cfg.frames)
    ate: dict[str, Any] = {}
    ate_results = {}
    trajectory: dict[str, Any] = {}
    if traj.ground_truth is not None:
        for name, est in (("optimized", traj.optimized), ("odometry", traj.odometry)):
            r = compute_ate(est, traj.ground_truth, cfg.ate)
            ate_results[name] = r
            ate[name] = {
                "rmse_mm": r.rmse_mm,
                "mean_mm": r.mean_m * 1e3,
                "median_mm": r.median_m * 1e3,
                "max_mm": r.max_m * 1e3,
                "n_pairs": r.n_pairs,
                "scale": float(r.alignment.scale),
                "align": r.align.value,
            }
            est_xyz = r.alignment.apply(est.T_world_cam[r.est_index, :3, 3])
            trajectory[name] = np.round(est_xyz, 4).tolist()
        gt_xyz = traj.ground_truth.T_world_cam[ate_results["optimized"].gt_index, :3, 3]
        trajectory["ground_truth"] = np.round(gt_xyz, 4).tolist()
    graph: dict[str, Any] = {"available": False, "note": "", "profiles": {}}
    if "graph" in evaluations:
        pred = (
            log_eval.log_predicted_graph(log)
            if cfg.readout is log_eval.GraphReadout.OU
            else log_eval.log_predicted_graph(log, cfg.readout)
        )
        if pred is None:
            graph["note"] = "no /map/graph channel: the log has no mapper output to evaluate"
        else:
            gt = log_eval.log_ground_truth_graph(log)
            if gt is None:
                graph["note"] = "no ground-truth graph attached (ground_truth/fungraph/*)"
            else:
                T, scale = None, 1.0
                if (
                    cfg.pose_setting is log_eval.PoseSetting.ESTIMATED
                    and "optimized" in ate_results
                    and cfg.ate.align is not AlignMode.NONE
                ):
                    S = ate_results["optimized"].alignment
                    T, scale = S.rigid(), float(S.scale)
                results = _evaluator(cfg.graph).evaluate_scene_profiles(gt, pred, T_gt_pred=T, scale=scale)
                graph = {
                    "available": True,
                    "note": "",
                    "profiles": {r.profile: _slim(r.to_dict()) for r in results},
                }
    else:
        graph["note"] = "graph evaluation not requested by the suite"
    frames = next((c.count for c in log.channels() if c.logical_topic == "/source/frame"), 0)
    out = {
        "format": _EVAL_FORMAT,
        "ate": ate,
        "trajectory": trajectory,
        "graph": graph,
        "timing": _timing(log) if "runtime" in evaluations else {},
        "frames": int(frames),
        "keyframes": len(traj.optimized),
        "pose_updates": traj.n_pose_updates,
        "source": dict(log.run_info.source),
    }
    if "correction" in evaluations:
        out["correction"] = keyframe_correction(log)
    if "mapper" in evaluations:
        out["mapper"] = {**_graph_size(log), "digests": channel_digests(log)}
    return out
