"""Builders for the remote-relation and consolidation tests: states, nodes, observations, evidence, edges."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from fslam.map.config import ConsolidationConfig, MapConfig, RemoteConfig
from fslam.map.graph import PersistentEdge
from fslam.map.nodes import FrameObs, NodeTrack
from fslam.map.remote import (
    process_templates,
    refresh_tentative_remote_edges,
    resolve_backlog,
    update_remote_posteriors,
)
from fslam.map.state import FrameInput, FrameRecords, MapState
from fslam.msgs import (
    CameraIntrinsics,
    EdgeRetention,
    EdgeStatus,
    EdgeType,
    NodeObservation,
    RemoteEvidence,
    Role,
)

CAMERA = CameraIntrinsics(640, 480, 500.0, 500.0, 320.0, 240.0)


def make_state(
    *,
    remote: dict[str, Any] | None = None,
    consolidation: dict[str, Any] | None = None,
    skip_labels: tuple[str, ...] = (),
) -> MapState:
    """A mapper state with overridden remote / consolidation settings."""
    cfg = MapConfig(
        remote=RemoteConfig(**(remote or {})),
        consolidation=ConsolidationConfig(**(consolidation or {})),
        skip_labels=skip_labels,
    )
    return MapState(cfg)


def add_node(
    state: MapState,
    node_id: str,
    role: Role,
    label: str,
    *,
    centroid: Sequence[float] = (0.0, 0.0, 0.0),
    half: float | Sequence[float] = 0.05,
    frames: Iterable[int] = (0,),
    best_view: float = 0.0,
    stable: bool = False,
    origin: str = "standard",
) -> NodeTrack:
    """A node with a world EMA box of half-size ``half`` around ``centroid``, observed in ``frames``."""
    fr = sorted(frames)
    c = np.asarray(centroid, dtype=np.float64)
    h = np.broadcast_to(np.asarray(half, dtype=np.float64), (3,))
    node = NodeTrack(node_id=node_id, role=role, label=label, first_seen_frame=fr[0] if fr else 0)
    node.label_counts = {label: float(max(1, len(fr)))}
    node.obs_count = node.visible_count = len(fr)
    node.observed_frames.extend(fr)
    node.last_seen_frame = fr[-1] if fr else -1
    node.centroid_world_est = c.copy()
    node.box_min_world_est = c - h
    node.box_max_world_est = c + h
    node.diag_world_est = float(np.linalg.norm(2 * h))
    node.best_view_score = best_view
    node.stable = stable
    node.origin = origin
    state.nodes[node_id] = node
    return node


def observe(state: MapState, node_id: str, frame: int) -> None:
    """Count one more matched frame on a node, as association does."""
    n = state.nodes[node_id]
    n.obs_count += 1
    n.visible_count += 1
    n.observed_frames.append(frame)
    n.last_seen_frame = frame
    n.label_counts[n.label] = n.label_counts.get(n.label, 0.0) + 1.0


def make_obs(det_id: int, label: str, role: Role, *, score: float = 0.9) -> NodeObservation:
    """A lifted observation (only the fields remote relations read are meaningful)."""
    p = np.zeros((1, 3), dtype=np.float32)
    return NodeObservation(
        det_id=det_id,
        label=label,
        raw_label=label,
        role=role,
        score=score,
        box_xyxy=(0.0, 0.0, 10.0, 10.0),
        touches_border=False,
        mask_area_px=100,
        n_points_valid=1,
        n_points=1,
        points_cam=p,
        centroid_cam=(0.0, 0.0, 0.0),
        box_min_cam=(0.0, 0.0, 0.0),
        box_max_cam=(0.0, 0.0, 0.0),
        mean_confidence=0.9,
        view_score=0.1,
        iqr_filtered=False,
        dbscan_applied=False,
        allowed_parents=(),
        preferred_parents=(),
        fallback_parents=(),
        preferred_parent_role="",
        is_direct_unit=False,
        owner_mode="",
        local_parent_dets=(),
        strong_parent_dets=(),
        subtype="",
        subtype_conf=0.0,
        owner_label="",
    )


def frame_obs(
    det_id: int, label: str, role: Role, node_id: str, centroid: Sequence[float], *, score: float = 0.9
) -> FrameObs:
    """An observation of the frame with its world centroid, associated to ``node_id``."""
    c = np.asarray(centroid, dtype=np.float64)
    return FrameObs(
        obs=make_obs(det_id, label, role, score=score),
        points_world=c.reshape(1, 3),
        centroid_world=c,
        box_min_world=c - 0.05,
        box_max_world=c + 0.05,
        diag_world=float(np.linalg.norm([0.1, 0.1, 0.1])),
        node_id=node_id,
    )


def remote_ev(
    from_det: int,
    to_det: int,
    from_label: str,
    to_label: str,
    relation: str = "controls",
    *,
    s_from: float = 0.9,
    s_to: float = 0.8,
) -> RemoteEvidence:
    """Remote 2D evidence for one LLM candidate."""
    return RemoteEvidence(
        from_det=from_det,
        to_det=to_det,
        from_label=from_label,
        to_label=to_label,
        relation_text=relation,
        relation_key=f"{from_label}|{relation}|{to_label}",
        from_score=s_from,
        to_score=s_to,
        evidence=min(s_from, s_to),
    )


def frame_input(
    frame: int,
    observations: Sequence[FrameObs] = (),
    remote: Sequence[RemoteEvidence] = (),
    *,
    frame_result: dict[str, Any] | None = None,
    new_kf_id: int = -1,
) -> FrameInput:
    """The mapper input of one frame."""
    return FrameInput(
        frame=frame,
        stamp_ns=frame * 100_000_000,
        kf_id=0,
        new_kf_id=new_kf_id,
        T_world_cam=np.eye(4),
        camera=CAMERA,
        observations=list(observations),
        evidence=(),
        chains=(),
        remote=tuple(remote),
        frame_result=frame_result or {},
        scene_locked=False,
    )


def run_remote_frame(state: MapState, fin: FrameInput) -> FrameRecords:
    """The per-frame remote steps in the mapper's order (mapper.md §1, steps 7–10)."""
    rec = FrameRecords()
    update_remote_posteriors(state, fin, rec)
    resolve_backlog(state, fin, rec)
    refresh_tentative_remote_edges(state, fin, rec)
    process_templates(state, fin, rec)
    return rec


def edge(
    src: str,
    dst: str,
    edge_type: EdgeType,
    *,
    status: EdgeStatus = EdgeStatus.TENTATIVE,
    edge_id: str | None = None,
    relation: str = "",
    support: int = 2,
    evidence: float = 1.0,
    margin: float = 1.0,
    frame: int = 0,
) -> PersistentEdge:
    """A persistent edge (local: child → parent; remote: controller → target)."""
    return PersistentEdge(
        edge_id=edge_id or f"e:{src}>{dst}",
        src=src,
        dst=dst,
        edge_type=edge_type,
        relation_text=relation,
        status=status,
        retention=EdgeRetention.TTL,
        committed_kf=0 if status is EdgeStatus.COMMITTED else -1,
        support_count=support,
        evidence_score=evidence,
        first_seen_frame=frame,
        last_seen_frame=frame,
        last_update_source="test",
        margin=margin,
        latest_margin=margin,
        recent_support_count=support,
        switch_count=0,
    )
