"""The per-frame track update: birth of a node and the update of a node by one observation.

Every observation of a frame, a newborn node's included, updates its node once (mapper.md §4, §5.1):
counters, the label and subtype histograms, the world EMAs at the frame's poses, the best view and the
inputs of the recent-box prior. Anchor geometry is not touched here; it changes only at keyframes.
"""

from __future__ import annotations

import math
from collections import deque
from typing import cast

import numpy as np

from fslam.map.errors import MapError
from fslam.map.nodes import FrameObs, NodeTrack, node_id_for
from fslam.map.state import FrameInput, MapState
from fslam.msgs import NodeObservation

__all__ = ["birth", "update_track"]


def _obs(fo: FrameObs) -> NodeObservation:
    return cast(NodeObservation, fo.obs)


def birth(state: MapState, fo: FrameObs, fin: FrameInput) -> NodeTrack:
    """Create the node of an unmatched observation and add it to ``state.nodes``.

    The node gets the lineage id ``node_id_for(role, frame, det_id)`` and the label histogram
    ``{label: 1}``; its counters and world estimates stay empty until :func:`update_track` applies the
    same observation, which does not count the birth label a second time.

    Raises:
        MapError: A node with that lineage id exists already (one detection born twice).
    """
    obs = _obs(fo)
    node_id = node_id_for(obs.role, fin.frame, int(obs.det_id))
    if node_id in state.nodes:
        msg = f"map, frame {fin.frame}: detection {obs.det_id} would be born twice as node {node_id}"
        raise MapError(msg)
    track = NodeTrack(
        node_id=node_id,
        role=obs.role,
        label=obs.label,
        first_seen_frame=fin.frame,
        label_counts={obs.label: 1.0},
        observed_frames=deque(maxlen=state.cfg.observed_frames_ring),
    )
    state.nodes[node_id] = track
    return track


def _ema(old: np.ndarray | None, new: np.ndarray, alpha: float) -> np.ndarray:
    new = np.asarray(new, dtype=np.float64).reshape(3)
    if old is None:
        return new.copy()
    return (1.0 - alpha) * old + alpha * new


def update_track(state: MapState, track: NodeTrack, fo: FrameObs, fin: FrameInput) -> None:
    """Apply one observation of frame ``fin.frame`` to its node (mapper.md §4).

    Counts the observation, appends the frame to the observed-frames ring, adds the label (except for
    the birth observation, already counted by :func:`birth`) and resets ``label`` to the dominant label,
    moves the world EMAs of the centroid and box (new = (1 − α)·old + α·obs; the first observation
    initialises them) and the box diagonal, keeps the best view, adds ``subtype_conf`` to the subtype
    histogram, records the owner label, and stores the recent-box prior inputs (box, pose, camera and
    the camera-frame depth of the observation centroid).

    World arrays are replaced, never written in place, so that readers holding the old arrays (the
    association index) see a consistent value.
    """
    cfg = state.cfg
    obs = _obs(fo)
    is_birth_update = track.obs_count == 0
    track.obs_count += 1
    track.visible_count += 1
    track.last_seen_frame = max(track.last_seen_frame, fin.frame)
    if track.first_seen_frame < 0 or fin.frame < track.first_seen_frame:
        track.first_seen_frame = fin.frame
    if track.observed_frames.maxlen != cfg.observed_frames_ring:
        track.observed_frames = deque(track.observed_frames, maxlen=cfg.observed_frames_ring)
    if not track.observed_frames or track.observed_frames[-1] != fin.frame:
        track.observed_frames.append(fin.frame)

    if not is_birth_update or obs.label not in track.label_counts:
        track.label_counts[obs.label] = track.label_counts.get(obs.label, 0.0) + 1.0
    track.label = track.dominant_label(cfg.assoc.label_dominance)

    alpha = cfg.anchor.ema_alpha
    track.centroid_world_est = _ema(track.centroid_world_est, fo.centroid_world, alpha)
    track.box_min_world_est = _ema(track.box_min_world_est, fo.box_min_world, alpha)
    track.box_max_world_est = _ema(track.box_max_world_est, fo.box_max_world, alpha)
    ext = track.box_max_world_est - track.box_min_world_est
    track.diag_world_est = math.sqrt(float(ext.dot(ext)))  # np.linalg.norm's arithmetic, without its overhead

    if track.best_view_frame < 0 or obs.view_score > track.best_view_score:
        track.best_view_score = float(obs.view_score)
        track.best_view_frame = fin.frame

    if obs.subtype and obs.subtype_conf > 0.0:
        track.subtype_counts[obs.subtype] = track.subtype_counts.get(obs.subtype, 0.0) + float(
            obs.subtype_conf
        )
    if obs.owner_label:
        track.owner_label = obs.owner_label

    track.last_box = tuple(map(float, obs.box_xyxy))  # type: ignore[assignment]
    track.last_T_world_cam = np.array(fin.T_world_cam, dtype=np.float64)
    track.last_camera = fin.camera
    track.last_depth = float(obs.centroid_cam[2])
