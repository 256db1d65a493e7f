"""Builders for the association tests: a pinhole camera, box-shaped observations, nodes, frames."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fslam.map.association import associate
from fslam.map.config import AssocConfig, MapConfig
from fslam.map.nodes import AnchorGeom, FrameObs, NodeTrack, transform
from fslam.map.posterior import LocalParentPosterior
from fslam.map.state import FrameInput, FrameRecords, MapState
from fslam.msgs import AssociationBlock, AssociationRecord, CameraIntrinsics, NodeObservation, Role

CAMERA = CameraIntrinsics(640, 480, 500.0, 500.0, 320.0, 240.0)
EYE = np.eye(4)

Size = float | Sequence[float]


def pose(t: Sequence[float] = (0.0, 0.0, 0.0), yaw_deg: float = 0.0) -> np.ndarray:
    """A camera pose T_world_cam: rotation about y (yaw) and a translation; yaw 0 looks along +z."""
    a = np.radians(yaw_deg)
    T = np.eye(4)
    T[:3, :3] = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    T[:3, 3] = np.asarray(t, dtype=np.float64)
    return T


def box_points(centre: Sequence[float], size: Size, n: int = 3) -> np.ndarray:
    """n³ points on a grid filling an axis-aligned box (sizes per axis, or one size for a cube)."""
    s = np.broadcast_to(np.asarray(size, dtype=np.float64), (3,))
    axes = [np.linspace(-s[k] / 2, s[k] / 2, n) for k in range(3)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return g + np.asarray(centre, dtype=np.float64)


def project_box(points_cam: np.ndarray, cam: CameraIntrinsics = CAMERA) -> tuple[float, float, float, float]:
    """The clamped pixel box of camera-frame points (all in front of the camera)."""
    p = np.asarray(points_cam, dtype=np.float64)
    u = np.clip(cam.fx * p[:, 0] / p[:, 2] + cam.cx, 0.0, cam.width - 1.0)
    v = np.clip(cam.fy * p[:, 1] / p[:, 2] + cam.cy, 0.0, cam.height - 1.0)
    return (float(u.min()), float(v.min()), float(u.max()), float(v.max()))


def observation(
    det_id: int,
    role: Role,
    label: str,
    centre: Sequence[float],
    size: Size,
    *,
    T_true: np.ndarray = EYE,
    T_est: np.ndarray | None = None,
    box: tuple[float, float, float, float] | None = None,
    border: bool = False,
    subtype: str = "",
    subtype_conf: float = 0.0,
    allowed: tuple[str, ...] = (),
    preferred: tuple[str, ...] = (),
    fallback: tuple[str, ...] = (),
    preferred_role: str = "",
    owner_mode: str = "",
    strong: tuple[int, ...] = (),
    local: tuple[int, ...] = (),
    view_score: float = 0.1,
) -> FrameObs:
    """An observation of a world box seen from ``T_true``, lifted to the world with ``T_est``.

    The pixel box is the box's projection unless ``box`` is given; ``T_est`` (default ``T_true``) is the
    pose the mapper believes, so a pose error shows as a shift between the nodes and the observation.
    """
    T_est = T_true if T_est is None else T_est
    pts_cam = transform(np.linalg.inv(T_true), box_points(centre, size))
    c_cam = pts_cam.mean(axis=0)
    o = NodeObservation(
        det_id=det_id,
        label=label,
        raw_label=label,
        role=role,
        score=0.9,
        box_xyxy=project_box(pts_cam) if box is None else box,
        touches_border=border,
        mask_area_px=400,
        n_points_valid=len(pts_cam),
        n_points=len(pts_cam),
        points_cam=pts_cam.astype(np.float32),
        centroid_cam=(float(c_cam[0]), float(c_cam[1]), float(c_cam[2])),
        box_min_cam=tuple(float(v) for v in pts_cam.min(axis=0)),
        box_max_cam=tuple(float(v) for v in pts_cam.max(axis=0)),
        mean_confidence=0.9,
        view_score=view_score,
        iqr_filtered=False,
        dbscan_applied=False,
        allowed_parents=allowed,
        preferred_parents=preferred,
        fallback_parents=fallback,
        preferred_parent_role=preferred_role,
        is_direct_unit=False,
        owner_mode=owner_mode,
        local_parent_dets=local,
        strong_parent_dets=strong,
        subtype=subtype,
        subtype_conf=subtype_conf,
        owner_label="",
    )
    pts_w = transform(T_est, o.points_cam)
    c_w = transform(T_est, np.asarray(o.centroid_cam, dtype=np.float64).reshape(1, 3))[0]
    lo, hi = pts_w.min(axis=0), pts_w.max(axis=0)
    return FrameObs(o, pts_w, c_w, lo, hi, float(np.linalg.norm(hi - lo)))


def new_state(**assoc: object) -> MapState:
    """A mapper state with keyframe 0 at the origin and the association config ``assoc``."""
    st = MapState(MapConfig(assoc=AssocConfig(**assoc)))  # type: ignore[arg-type]
    st.poses.add_keyframe(0, 0, np.eye(4), np.eye(4))
    return st


def world_node(
    state: MapState,
    node_id: str,
    role: Role,
    label: str,
    centre: Sequence[float],
    size: Size,
    *,
    obs_count: int = 5,
    last_seen: int = -100,
    labels: dict[str, float] | None = None,
    subtypes: dict[str, float] | None = None,
    track_label: str | None = None,
) -> NodeTrack:
    """A node whose geometry is its world EMA box (``world_bbox`` source), added to ``state``."""
    c = np.asarray(centre, dtype=np.float64)
    s = np.broadcast_to(np.asarray(size, dtype=np.float64), (3,))
    t = NodeTrack(
        node_id=node_id,
        role=role,
        label=label if track_label is None else track_label,
        first_seen_frame=0,
        label_counts=dict(labels) if labels is not None else {label: float(obs_count)},
        obs_count=obs_count,
        visible_count=obs_count,
        last_seen_frame=last_seen,
        centroid_world_est=c.copy(),
        box_min_world_est=c - s / 2,
        box_max_world_est=c + s / 2,
        diag_world_est=float(np.linalg.norm(s)),
        subtype_counts=dict(subtypes or {}),
    )
    state.nodes[node_id] = t
    return t


def anchor_geom(state: MapState, kf: int, centre_world: Sequence[float], size: Size) -> AnchorGeom:
    """Keyframe-relative geometry of a world box, expressed in keyframe ``kf``'s frame."""
    pts = transform(np.linalg.inv(state.poses.T_world_kf(kf)), box_points(centre_world, size, n=4))
    return AnchorGeom(
        kf, pts, pts.mean(axis=0), pts.min(axis=0), pts.max(axis=0), 0.2, len(pts), False, 1.0, [kf]
    )


def set_parent(state: MapState, child: str, parent: str, *, stable: bool = True, support: int = 3) -> None:
    """Give ``child`` a historical parent: a stable one, or only the posterior's top-1."""
    post = LocalParentPosterior(child)
    post.core.scores[parent] = 3.0 * support
    post.core.support_frames[parent] = list(range(support))
    post.core.rank()
    if stable:
        post.stable_parent = parent
    state.local_posteriors[child] = post


def frame_input(frame: int, fos: list[FrameObs], T_world_cam: np.ndarray = EYE) -> FrameInput:
    """The frame's mapper input (no relation evidence)."""
    return FrameInput(frame, 1000 * frame, 0, -1, T_world_cam, CAMERA, fos, (), (), (), {}, False)


def run(state: MapState, frame: int, fos: list[FrameObs], T_world_cam: np.ndarray = EYE) -> FrameRecords:
    """Associate one frame; returns its records."""
    rec = FrameRecords()
    associate(state, frame_input(frame, fos, T_world_cam), rec)
    return rec


def block(rec: FrameRecords, role: Role, stage: int = 1) -> AssociationBlock:
    """The association block of a role and stage."""
    found = [b for b in rec.assoc_blocks if b.role is role and b.stage == stage]
    assert len(found) == 1, f"{len(found)} blocks for {role} stage {stage}"
    return found[0]


def cell(b: AssociationBlock, det: int, node_id: str, name: str) -> float:
    """One entry of a block matrix."""
    i = list(b.obs_det_ids).index(det)
    j = b.node_ids.index(node_id)
    return float(getattr(b, name)[i, j])


def record(rec: FrameRecords, det: int) -> AssociationRecord:
    """The association record of a detection."""
    (r,) = [r for r in rec.assoc_records if r.det_id == det]
    return r
