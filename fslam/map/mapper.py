"""The mapper's schedule: what runs per frame, per keyframe and at the end of a run (mapper.md §1).

``update_frame`` runs on every frame (on keyframes only once the scene is locked in the runtime-optimised
variant), ``commit_keyframe`` on every keyframe after it, and ``flush`` once at the end. Each step is a
function over the explicit :class:`~fslam.map.state.MapState`; the decisions land in the frame's
:class:`~fslam.map.state.FrameRecords`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fslam.map import association, cabinet, consolidation, final_adjust, geometry, local_edges, remote
from fslam.map.config import MapConfig
from fslam.map.errors import MapError
from fslam.map.nodes import FrameObs, transform
from fslam.map.readout import keyframe_signature, snapshot
from fslam.map.state import FrameInput, FrameRecords, MapState
from fslam.msgs import (
    EdgeType,
    FrameResult,
    GraphSnapshot,
    KeyframeSignature,
    ObservationSet,
    PoseUpdate,
    TrackingResult,
)

__all__ = ["MapStep", "Mapper", "frame_observations", "relation_text_counts"]


def _norm(label: str) -> str:
    return " ".join(str(label).lower().replace("_", " ").replace("-", " ").split())


def relation_text_counts(result: dict[str, Any]) -> list[tuple[str, str, str, str]]:
    """(edge type, child label, parent label, text) of every relation text in ``present``."""
    out: list[tuple[str, str, str, str]] = []
    for entry in result.get("present", ()) or ():
        obj = _norm(entry.get("object", ""))
        if not obj:
            continue
        for car in entry.get("functional_carriers", ()) or ():
            c = _norm(car.get("carrier", ""))
            if not c:
                continue
            if car.get("oc_relation"):
                out.append((EdgeType.OC.value, c, obj, str(car["oc_relation"])))
            for unit in car.get("interactive_units", ()) or ():
                u = _norm(unit.get("unit", ""))
                if u and unit.get("cu_relation"):
                    out.append((EdgeType.CU.value, u, c, str(unit["cu_relation"])))
                if u and unit.get("ou_relation"):
                    out.append((EdgeType.OU.value, u, obj, str(unit["ou_relation"])))
        for unit in entry.get("direct_interactive_units", ()) or ():
            u = _norm(unit.get("unit", ""))
            if u and unit.get("ou_relation"):
                out.append((EdgeType.OU.value, u, obj, str(unit["ou_relation"])))
    return out


def frame_observations(obs: ObservationSet, T_world_cam: np.ndarray) -> list[FrameObs]:
    """The frame's observations with their world geometry under ``T_world_cam``."""
    out = []
    for o in obs.observations:
        pts = transform(T_world_cam, o.points_cam)
        c = transform(T_world_cam, np.asarray(o.centroid_cam, dtype=np.float64).reshape(1, 3))[0]
        if len(pts):
            lo, hi = pts.min(axis=0), pts.max(axis=0)
        else:
            lo = hi = c.copy()
        ext = hi - lo
        out.append(FrameObs(o, pts, c, lo, hi, math.sqrt(float(ext.dot(ext)))))  # np.linalg.norm's arithmetic
    return out


@dataclass
class MapStep:
    """What one mapper step produced.

    Attributes:
        records: The frame's decisions.
        snapshot: The graph snapshot (keyframes and the end of the run).
        signature: The keyframe's functional place signature.
        updated: ``update_frame`` ran (False when the frame had no observations or was skipped).
        kf_id: Keyframe of the frame (its new keyframe, else its reference).
    """

    records: FrameRecords = field(default_factory=FrameRecords)
    snapshot: GraphSnapshot | None = None
    signature: KeyframeSignature | None = None
    updated: bool = False
    kf_id: int = -1


class Mapper:
    """The online functional graph over an explicit :class:`MapState`."""

    def __init__(self, cfg: MapConfig) -> None:
        self.cfg = cfg
        self.state = MapState(cfg)
        self.last_kf = -1
        self.last_stamp = 0

    # ---- inputs ---------------------------------------------------------------------------------------
    def apply_poses(self, update: PoseUpdate) -> list[int]:
        """Apply an optimiser update to the keyframe poses (node world geometry follows its anchors)."""
        return self.state.poses.apply(update)

    def _register(self, track: TrackingResult) -> None:
        if track.is_keyframe:
            self.state.poses.add_keyframe(track.new_kf_id, track.kf_id, track.T_kf_cam, track.T_world_cam)

    def _T_world_cam(self, track: TrackingResult) -> np.ndarray:
        poses = self.state.poses
        if not self.cfg.anchor.stabilization:
            return np.asarray(track.T_world_cam, dtype=np.float64)
        if track.is_keyframe and track.new_kf_id in poses:
            return poses.T_world_kf(track.new_kf_id)
        if track.kf_id in poses:
            return poses.T_world_kf(track.kf_id) @ np.asarray(track.T_kf_cam, dtype=np.float64)
        return np.asarray(track.T_world_cam, dtype=np.float64)

    # ---- the schedule -------------------------------------------------------------------------------
    def step(
        self,
        frame: int,
        stamp_ns: int,
        track: TrackingResult,
        observations: ObservationSet | None,
        frame_result: FrameResult | None,
        poses: Sequence[PoseUpdate] = (),
    ) -> MapStep:
        """One frame: apply poses, ``update_frame`` and, on a keyframe, ``commit_keyframe``."""
        st = self.state
        for u in poses:
            self.apply_poses(u)
        self._register(track)
        out = MapStep(kf_id=track.new_kf_id if track.is_keyframe else track.kf_id)
        self.last_stamp = stamp_ns
        st.last_frame = frame
        result: dict[str, Any] = {}
        if frame_result is not None:
            try:
                result = json.loads(frame_result.result_json) if frame_result.result_json else {}
            except json.JSONDecodeError as exc:
                raise MapError(f"map, frame {frame}: /perceive/frame_result is not JSON ({exc})") from None
            st.scene_locked = st.scene_locked or bool(frame_result.scene_locked)
        skip = self.cfg.keyframes_only_after_lock and st.scene_locked and not track.is_keyframe
        if observations is not None and not skip:
            if observations.frame != frame:
                raise MapError(f"map, frame {frame}: /lift/observations carries frame {observations.frame}")
            T_world_cam = self._T_world_cam(track)
            fin = FrameInput(
                frame,
                stamp_ns,
                track.kf_id,
                track.new_kf_id if track.is_keyframe else -1,
                T_world_cam,
                observations.camera,
                frame_observations(observations, T_world_cam),
                observations.evidence,
                observations.chains,
                observations.remote,
                result,
                st.scene_locked,
            )
            update_frame(st, fin, out.records)
            out.updated = True
            if track.is_keyframe:
                visible = [fo.node_id for fo in fin.observations if fo.node_id]
                out.signature = keyframe_signature(st, frame, stamp_ns, track.new_kf_id, visible)
                commit_keyframe(st, fin, out.records)
        elif track.is_keyframe:
            # a keyframe without perception still commits what the posteriors support
            commit_edges(st, track.new_kf_id, frame, out.records)
        if track.is_keyframe:
            self.last_kf = track.new_kf_id
            out.snapshot = snapshot(st, frame, stamp_ns, track.new_kf_id, final=False)
            if st.final_display:
                out.snapshot = final_adjust.display_snapshot(st, out.snapshot)
        return out

    def finish(self, frame: int, stamp_ns: int, poses: Sequence[PoseUpdate] = ()) -> MapStep:
        """The end of the run: late pose updates, ``flush_graph`` and the final snapshot."""
        for u in poses:
            self.apply_poses(u)
        out = MapStep(kf_id=self.last_kf)
        flush(self.state, frame, self.last_kf, out.records)
        out.snapshot = snapshot(self.state, frame, stamp_ns, self.last_kf, final=True)
        if self.state.final_display:
            out.snapshot = final_adjust.display_snapshot(self.state, out.snapshot)
        return out


def update_frame(state: MapState, fin: FrameInput, rec: FrameRecords) -> None:
    """The per-frame update (mapper.md §1 ``update_frame``, steps 1–15)."""
    for kind, child, parent, text in relation_text_counts(fin.frame_result):
        counts = state.relation_texts.setdefault((kind, child, parent), {})
        counts[text] = counts.get(text, 0) + 1
    state.frame_matches = {}
    association.associate(state, fin, rec)
    state.recent_obs.append((fin.frame, dict(state.frame_matches)))
    while len(state.recent_obs) > state.cfg.obs_ring_frames:
        state.recent_obs.popleft()
    local_edges.update_local_posteriors(state, fin, rec)
    local_edges.refresh_tentative_local_edges(state, fin, rec)
    if state.cfg.remote.enabled:
        remote.update_remote_posteriors(state, fin, rec)
        remote.resolve_backlog(state, fin, rec)
        remote.refresh_tentative_remote_edges(state, fin, rec)
        remote.process_templates(state, fin, rec)
    if not state.cfg.commit_keyframes_only:
        # the paper commits a relation once its posterior is ready; the reference waits for a keyframe
        commit_edges(state, fin.new_kf_id if fin.new_kf_id >= 0 else fin.kf_id, fin.frame, rec)
    local_edges.prune_tentative(state, fin.frame, rec)
    if state.cfg.cabinet.enabled:
        cabinet.update_groups(state, fin, rec)
    local_edges.rehydrate_oc_edges(state, fin, rec)
    consolidation.purge_labels(state, fin.frame, rec)


def commit_edges(state: MapState, kf_id: int, frame: int, rec: FrameRecords) -> None:
    """Posterior-ready local edges and stable remote pairs become committed edges."""
    local_edges.commit_local_edges(state, kf_id, frame, rec)
    if state.cfg.remote.enabled:
        remote.commit_remote_edges(state, kf_id, frame, rec)


def commit_keyframe(state: MapState, fin: FrameInput, rec: FrameRecords) -> None:
    """The per-keyframe commit (mapper.md §1 ``commit_keyframe``): geometry, cabinets, edges, purge,
    consolidation (and, with ``map.final.realtime``, the final adjustments)."""
    geometry.commit_keyframe_geometry(state, fin, rec)
    if state.cfg.cabinet.enabled:
        cabinet.commit_keyframe(state, fin, rec)
    commit_edges(state, fin.new_kf_id, fin.frame, rec)
    consolidation.purge_labels(state, fin.frame, rec)
    state.n_keyframes_committed += 1
    c = state.cfg.consolidation
    if c.enabled and state.n_keyframes_committed % c.every_kf == 0:
        consolidation.consolidate(state, fin.frame, rec)
    if c.orphan_prune:
        consolidation.prune_orphans(state, fin.frame, rec)
    if state.cfg.cabinet.enabled:
        cabinet.follow_merges(state, rec)
    if state.cfg.final.realtime:
        final_adjust.apply(state, fin.frame, rec)


def flush(state: MapState, frame: int, kf_id: int, rec: FrameRecords) -> None:
    """The end of the run (mapper.md §1 ``flush_graph``): consolidation, a final commit pass, the cabinet
    prune, purge, the final adjustments."""
    if state.cfg.consolidation.enabled:
        consolidation.consolidate(state, frame, rec)
    if kf_id >= 0:
        commit_edges(state, kf_id, frame, rec)
    if state.cfg.cabinet.enabled:
        cabinet.flush(state, frame, rec)
    consolidation.purge_labels(state, frame, rec)
    final_adjust.apply(state, frame, rec)
