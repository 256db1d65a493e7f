"""Builders for the node-geometry tests: poses, point cubes, observations, nodes and keyframe inputs."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fslam.map.config import AnchorConfig, MapConfig
from fslam.map.geometry import commit_keyframe_geometry, observation_quality
from fslam.map.nodes import AnchorGeom, FrameObs, NodeTrack, transform
from fslam.map.state import FrameInput, FrameRecords, MapState
from fslam.msgs import CameraIntrinsics, NodeEvent, NodeEventKind, NodeObservation, PoseUpdate, Role

CAMERA = CameraIntrinsics(640, 480, 500.0, 500.0, 320.0, 240.0)
#: A box around the image centre (coverage cell 4 of the 3×3 grid).
BOX_CENTRE = (280.0, 200.0, 360.0, 280.0)


def pose(t: Sequence[float] = (0.0, 0.0, 0.0), yaw_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
    """A 4×4 rigid transform: rotation about y (yaw) then about z (roll), and a translation."""
    a, b = np.radians(yaw_deg), np.radians(roll_deg)
    Ry = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    Rz = np.array([[np.cos(b), -np.sin(b), 0.0], [np.sin(b), np.cos(b), 0.0], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = Rz @ Ry
    T[:3, 3] = np.asarray(t, dtype=np.float64)
    return T


def cube(centre: Sequence[float], size: float, n_side: int = 4) -> np.ndarray:
    """n_side³ points on a regular grid filling a cube (N×3 float64)."""
    g = np.linspace(-size / 2, size / 2, n_side)
    xs, ys, zs = np.meshgrid(g, g, g, indexing="ij")
    return np.stack([xs.ravel(), ys.ravel(), zs.ravel()], axis=1) + np.asarray(centre, dtype=np.float64)


def make_obs(
    det_id: int,
    points_cam: np.ndarray,
    *,
    role: Role = Role.O,
    label: str = "mug",
    view_score: float = 0.2,
    n_points: int | None = None,
    border: bool = False,
    box_xyxy: tuple[float, float, float, float] = BOX_CENTRE,
    centroid: Sequence[float] | None = None,
) -> NodeObservation:
    """A lifted observation whose centroid and box are those of ``points_cam`` unless given."""
    p = np.asarray(points_cam, dtype=np.float32).reshape(-1, 3)
    p64 = p.astype(np.float64)
    c = p64.mean(axis=0) if centroid is None else np.asarray(centroid, dtype=np.float64)
    n = len(p) if n_points is None else n_points
    return NodeObservation(
        det_id=det_id,
        label=label,
        raw_label=label,
        role=role,
        score=0.9,
        box_xyxy=box_xyxy,
        touches_border=border,
        mask_area_px=1000,
        n_points_valid=n,
        n_points=n,
        points_cam=p,
        centroid_cam=(float(c[0]), float(c[1]), float(c[2])),
        box_min_cam=tuple(float(v) for v in p64.min(axis=0)),
        box_max_cam=tuple(float(v) for v in p64.max(axis=0)),
        mean_confidence=0.9,
        view_score=view_score,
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


def seen_from(
    world_points: np.ndarray, T_world_cam: np.ndarray, det_id: int = 0, **kw: object
) -> NodeObservation:
    """An observation of world points from a camera at ``T_world_cam``."""
    return make_obs(det_id, transform(np.linalg.inv(T_world_cam), world_points), **kw)


def make_state(**anchor: object) -> MapState:
    """A mapper state whose anchor config overrides ``anchor``."""
    return MapState(MapConfig(anchor=AnchorConfig(**anchor)))


def make_node(state: MapState, node_id: str, role: Role = Role.O, label: str = "mug") -> NodeTrack:
    """A node registered in ``state``."""
    node = NodeTrack(node_id=node_id, role=role, label=label, first_seen_frame=0)
    state.nodes[node_id] = node
    return node


def local_geom(
    kf_id: int,
    points: np.ndarray,
    *,
    n_points: int | None = None,
    view_score: float = 0.2,
    border: bool = False,
    support: Sequence[int] = (),
    centroid: Sequence[float] | None = None,
) -> AnchorGeom:
    """Keyframe-relative geometry of a point set (box and centroid from the points unless given)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = len(p) if n_points is None else n_points
    c = p.mean(axis=0) if centroid is None else np.asarray(centroid, dtype=np.float64)
    return AnchorGeom(
        kf_id,
        p,
        c,
        p.min(axis=0),
        p.max(axis=0),
        view_score,
        n,
        border,
        observation_quality(n, view_score, border),
        list(support) or [kf_id],
    )


def make_stable(node: NodeTrack, anchor: AnchorGeom) -> None:
    """Make a node stable on ``anchor`` (as a promotion would)."""
    node.anchor = anchor
    node.stable = True
    node.fused = True


def frame_obs(obs: NodeObservation, T_world_cam: np.ndarray, node_id: str) -> FrameObs:
    """The observation's world geometry under ``T_world_cam`` (as the mapper builds it)."""
    pts = transform(T_world_cam, obs.points_cam)
    c = transform(T_world_cam, np.asarray(obs.centroid_cam, dtype=np.float64).reshape(1, 3))[0]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    return FrameObs(obs, pts, c, lo, hi, float(np.linalg.norm(hi - lo)), node_id)


def associate(node: NodeTrack, fo: FrameObs, frame: int, alpha: float = 0.3) -> None:
    """The per-frame bookkeeping association does for a matched node (counts and world EMAs)."""
    node.obs_count += 1
    node.visible_count += 1
    node.last_seen_frame = frame
    if node.centroid_world_est is None or node.box_min_world_est is None or node.box_max_world_est is None:
        node.centroid_world_est = fo.centroid_world.copy()
        node.box_min_world_est, node.box_max_world_est = fo.box_min_world.copy(), fo.box_max_world.copy()
    else:
        node.centroid_world_est = (1 - alpha) * node.centroid_world_est + alpha * fo.centroid_world
        node.box_min_world_est = (1 - alpha) * node.box_min_world_est + alpha * fo.box_min_world
        node.box_max_world_est = (1 - alpha) * node.box_max_world_est + alpha * fo.box_max_world
    node.diag_world_est = float(np.linalg.norm(node.box_max_world_est - node.box_min_world_est))


def keyframe_input(
    state: MapState,
    kf: int,
    T_world_kf: np.ndarray,
    matches: Sequence[tuple[NodeTrack, NodeObservation]],
    *,
    frame: int | None = None,
) -> FrameInput:
    """Register keyframe ``kf`` (its own reference), run association's bookkeeping, build its input."""
    if kf not in state.poses:
        state.poses.add_keyframe(kf, kf, np.eye(4), T_world_kf)
    T = state.poses.T_world_kf(kf)
    frame = 10 * kf if frame is None else frame
    fos = [frame_obs(o, T, n.node_id) for n, o in matches]
    for (n, _), fo in zip(matches, fos, strict=True):
        associate(n, fo, frame)
    return FrameInput(frame, 1000 * frame, kf, kf, T, CAMERA, fos, (), (), (), {}, False)


def run_keyframe(
    state: MapState, kf: int, T_world_kf: np.ndarray, matches: Sequence[tuple[NodeTrack, NodeObservation]]
) -> FrameRecords:
    """One keyframe: its input and ``commit_keyframe_geometry``; returns the records."""
    fin = keyframe_input(state, kf, T_world_kf, matches)
    rec = FrameRecords()
    commit_keyframe_geometry(state, fin, rec)
    return rec


def events(rec: FrameRecords, kind: NodeEventKind | None = None) -> list[NodeEvent]:
    """The node events of a frame (of one kind)."""
    return [e for e in rec.node_events if kind is None or e.kind is kind]


def pose_update(
    kf_ids: Sequence[int], T_world_kf: Sequence[np.ndarray], scales: Sequence[float] | None = None
) -> PoseUpdate:
    """An optimiser update of some keyframes."""
    k = len(kf_ids)
    return PoseUpdate(
        frame=0,
        stamp_ns=0,
        apply_at_frame=0,
        kf_ids=tuple(kf_ids),
        T_world_kf=np.stack([np.asarray(T, dtype=np.float64) for T in T_world_kf]),
        scale=np.asarray(scales if scales is not None else [1.0] * k, dtype=np.float64),
        n_loop_factors=0,
        loop_pairs=np.zeros((0, 2), dtype=np.int64),
        loop_weights=np.zeros(0, dtype=np.float64),
        iterations=0,
        error_before=0.0,
        error_after=0.0,
    )
