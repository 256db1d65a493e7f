"""Builders for the local-edge tests: nodes, observations, relation evidence and a per-frame driver."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from fslam.map.config import LocalConfig, MapConfig
from fslam.map.local_edges import (
    commit_local_edges,
    prune_tentative,
    refresh_tentative_local_edges,
    rehydrate_oc_edges,
    update_local_posteriors,
)
from fslam.map.nodes import FrameObs, NodeTrack
from fslam.map.state import FrameInput, FrameRecords, MapState
from fslam.msgs import (
    CameraIntrinsics,
    EdgeEvent,
    EdgeEventKind,
    EdgeType,
    LocalPosteriorUpdate,
    NodeObservation,
    RelationEvidence,
    RelationStatus,
    Role,
)

CAMERA = CameraIntrinsics(640, 480, 500.0, 500.0, 320.0, 240.0)

_TYPES = {(Role.C, Role.O): EdgeType.OC, (Role.U, Role.C): EdgeType.CU, (Role.U, Role.O): EdgeType.OU}


def make_state(**local: Any) -> MapState:
    """A map state whose local config overrides the given fields."""
    return MapState(cfg=MapConfig(local=replace(LocalConfig(), **local)))


def make_obs(
    det_id: int,
    label: str,
    role: Role,
    *,
    box: tuple[float, float, float, float] = (100.0, 100.0, 120.0, 120.0),
    allowed: Sequence[str] = (),
    preferred: Sequence[str] = (),
    fallback: Sequence[str] = (),
    owner_mode: str = "",
    centroid: Sequence[float] = (0.0, 0.0, 1.0),
) -> NodeObservation:
    """A lifted observation with the owner context given and neutral geometry."""
    c = tuple(float(x) for x in centroid)
    return NodeObservation(
        det_id=det_id,
        label=label,
        raw_label=label,
        role=role,
        score=0.9,
        box_xyxy=box,
        touches_border=False,
        mask_area_px=400,
        n_points_valid=64,
        n_points=64,
        points_cam=np.zeros((1, 3), dtype=np.float32),
        centroid_cam=c,
        box_min_cam=c,
        box_max_cam=c,
        mean_confidence=1.0,
        view_score=0.1,
        iqr_filtered=False,
        dbscan_applied=False,
        allowed_parents=tuple(allowed),
        preferred_parents=tuple(preferred),
        fallback_parents=tuple(fallback),
        preferred_parent_role="C" if owner_mode == "prefer_carrier" else "",
        is_direct_unit=owner_mode == "prefer_object",
        owner_mode=owner_mode,
        local_parent_dets=(),
        strong_parent_dets=(),
        subtype="",
        subtype_conf=0.0,
        owner_label="",
    )


def frame_obs(
    obs: NodeObservation,
    node_id: str,
    *,
    box_min: Sequence[float] = (-0.5, -0.5, 0.5),
    box_max: Sequence[float] = (0.5, 0.5, 1.5),
) -> FrameObs:
    """An observation already associated with ``node_id`` (world geometry: a box around its centroid)."""
    lo, hi = np.asarray(box_min, dtype=np.float64), np.asarray(box_max, dtype=np.float64)
    return FrameObs(
        obs=obs,
        points_world=np.asarray([obs.centroid_cam], dtype=np.float64),
        centroid_world=np.asarray(obs.centroid_cam, dtype=np.float64),
        box_min_world=lo,
        box_max_world=hi,
        diag_world=float(np.linalg.norm(hi - lo)),
        node_id=node_id,
    )


def evidence(
    child_det: int,
    parent_det: int,
    edge_type: EdgeType,
    *,
    eta: float = 0.0,
    selected: bool = False,
    pass_thr: bool = False,
    contain: float = 0.0,
    mask: float = float("nan"),
    assign: float = 0.0,
    gate: int = 1,
) -> RelationEvidence:
    """Relation evidence (child det → parent det) with the given signals."""
    return RelationEvidence(
        child_det=child_det,
        parent_det=parent_det,
        edge_type=edge_type,
        gate=gate,
        min_score=0.9,
        mask_overlap=eta / 0.9,
        eta=eta,
        contain=contain,
        mask_contain=mask,
        pass_thr=pass_thr,
        selected=selected,
        status=RelationStatus.CONFIRMED if selected else RelationStatus.NONE,
        assign_strength=assign,
        relation_text="",
    )


def frame_input(
    frame: int, observations: list[FrameObs], evid: Sequence[RelationEvidence], *, new_kf_id: int = -1
) -> FrameInput:
    """A frame input with identity pose and no chains, remote evidence or LLM result."""
    return FrameInput(
        frame=frame,
        stamp_ns=frame * 1_000_000,
        kf_id=max(new_kf_id, 0),
        new_kf_id=new_kf_id,
        T_world_cam=np.eye(4),
        camera=CAMERA,
        observations=observations,
        evidence=tuple(evid),
        chains=(),
        remote=(),
        frame_result={},
        scene_locked=False,
    )


@dataclass
class Scene:
    """Nodes with fixed detection ids and a driver that runs the local-edge schedule one frame at a time.

    ``step`` observes the given nodes (all by default), associates each observation with its node as
    association would (``node_id``, ``observed_frames``), builds the evidence, runs the per-frame
    functions in the mapper's order and, on a keyframe, the commit.
    """

    state: MapState
    dets: dict[str, int] = field(default_factory=dict)
    obs_kw: dict[str, dict[str, Any]] = field(default_factory=dict)
    records: list[FrameRecords] = field(default_factory=list)
    n_kf: int = 0

    def node(self, node_id: str, role: Role, label: str, **obs_kw: Any) -> None:
        """Add a persistent node; ``obs_kw`` go to every observation of it (owner context, box)."""
        self.state.nodes[node_id] = NodeTrack(node_id=node_id, role=role, label=label, first_seen_frame=0)
        self.dets[node_id] = len(self.dets)
        self.obs_kw[node_id] = obs_kw

    def fin(
        self,
        frame: int,
        support: Mapping[tuple[str, str], float | Mapping[str, Any]],
        *,
        seen: Sequence[str] | None = None,
        new_kf_id: int = -1,
    ) -> FrameInput:
        """The frame input: ``support`` maps (child, parent) to η or to evidence keyword arguments."""
        ids = sorted(self.dets) if seen is None else list(seen)
        fos = []
        for nid in ids:
            t = self.state.nodes[nid]
            fos.append(frame_obs(make_obs(self.dets[nid], t.label, t.role, **self.obs_kw[nid]), nid))
            t.observed_frames.append(frame)
            t.last_seen_frame = frame
            t.obs_count += 1
            t.visible_count += 1
        evid = []
        for (child, parent), s in sorted(support.items()):
            et = _TYPES[(self.state.nodes[child].role, self.state.nodes[parent].role)]
            kw = {"eta": float(s)} if isinstance(s, (int, float)) else dict(s)
            evid.append(evidence(self.dets[child], self.dets[parent], et, **kw))
        return frame_input(frame, fos, evid, new_kf_id=new_kf_id)

    def step(
        self,
        frame: int,
        support: Mapping[tuple[str, str], float | Mapping[str, Any]] | None = None,
        *,
        seen: Sequence[str] | None = None,
        keyframe: bool = False,
    ) -> FrameRecords:
        """Run one frame (and its keyframe commit) in the mapper's order; returns its records."""
        fin = self.fin(frame, support or {}, seen=seen, new_kf_id=self.n_kf if keyframe else -1)
        rec = FrameRecords()
        update_local_posteriors(self.state, fin, rec)
        refresh_tentative_local_edges(self.state, fin, rec)
        prune_tentative(self.state, frame, rec)
        rehydrate_oc_edges(self.state, fin, rec)
        if keyframe:
            commit_local_edges(self.state, self.n_kf, frame, rec)
            self.n_kf += 1
        self.records.append(rec)
        return rec

    def edge_of(self, child: str) -> Any:
        """The child's local edge (None when it has none)."""
        return self.state.edges.local.get(child)

    def events(self, kind: EdgeEventKind | None = None) -> list[EdgeEvent]:
        """Every edge event so far (of one kind)."""
        return [e for r in self.records for e in r.edge_events if kind is None or e.kind is kind]


def update_for(rec: FrameRecords, child: str) -> LocalPosteriorUpdate:
    """The posterior update of a child in a frame's records."""
    (u,) = [x for x in rec.local_updates if x.child == child]
    return u


def u_of(upd: LocalPosteriorUpdate, parent: str) -> float:
    """u_t of a parent in a posterior update (0 when absent)."""
    return float(upd.u[upd.parents.index(parent)]) if parent in upd.parents else 0.0


def r_of(upd: LocalPosteriorUpdate, parent: str) -> float:
    """r_t of a parent in a posterior update (0 when absent)."""
    return float(upd.r[upd.parents.index(parent)]) if parent in upd.parents else 0.0
