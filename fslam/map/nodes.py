"""Node state: persistent nodes, their anchor-keyframe geometry, and its readout under the latest poses.

A node keeps its canonical geometry in the camera frame of its anchor keyframe (paper § Anchor-Keyframe-
Based Geometry); its world geometry is recomposed on demand from the *current* pose of that keyframe, so a
loop-closure correction moves the node exactly as it moves the keyframe. Before a node is promoted, its
geometry is the candidate or provisional anchor (also keyframe-relative) or, failing those, the world EMA
at tracking-time poses (mapper.md §4, §5.2).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from fslam.msgs import CameraIntrinsics, GeomSource, PoseUpdate, Role

__all__ = [
    "AnchorGeom",
    "FrameObs",
    "KeyframePoses",
    "NodeTrack",
    "box_corners",
    "geom_maturity",
    "node_id_for",
    "transform",
]

#: Maturity of each geometry source (mapper.md §9.1).
_MATURITY: dict[GeomSource, float] = {
    GeomSource.STABLE_ANCHOR_FUSED: 1.0,
    GeomSource.STABLE_ANCHOR: 0.9,
    GeomSource.PROVISIONAL_ANCHOR: 0.65,
    GeomSource.CANDIDATE_ANCHOR: 0.55,
    GeomSource.WORLD_BBOX: 0.30,
    GeomSource.WORLD_CENTROID: 0.20,
    GeomSource.NONE: 0.0,
}


def node_id_for(role: Role, frame: int, det_id: int) -> str:
    """The lineage id of a node born from detection ``det_id`` of ``frame``."""
    return f"{role.value}-{frame:06d}-{det_id:02d}"


def geom_maturity(source: GeomSource) -> float:
    """The geometric maturity m(v) of a geometry source."""
    return _MATURITY[source]


def _count_key(kv: tuple[str, float]) -> tuple[float, str]:
    return (-kv[1], kv[0])


def _ranked2(counts: dict[str, float]) -> list[tuple[str, float]]:
    """``sorted(counts.items(), key=_count_key)`` of a two-entry histogram, with sorted's one comparison."""
    a, b = counts.items()
    return [b, a] if _count_key(b) < _count_key(a) else [a, b]


def transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4×4 transform to N×3 points (float64)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return p @ T[:3, :3].T + T[:3, 3]


def box_corners(box_min: np.ndarray, box_max: np.ndarray) -> np.ndarray:
    """The 8 corners of an axis-aligned box (8×3)."""
    lo, hi = np.asarray(box_min, dtype=np.float64), np.asarray(box_max, dtype=np.float64)
    idx = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    return np.where(idx == 0, lo, hi)


class KeyframePoses:
    """Keyframe poses: tracking-time, and the latest (optimised where the back end has one).

    A keyframe's latest pose is the optimiser's when an update covered it; otherwise its reference
    keyframe's latest pose composed with the recorded ``T_kf_cam``, so keyframes added after an update
    follow the correction of their reference.
    """

    def __init__(self) -> None:
        self.tracking: dict[int, np.ndarray] = {}
        self.latest: dict[int, np.ndarray] = {}
        self._ref: dict[int, tuple[int, np.ndarray]] = {}
        self.optimised: set[int] = set()

    def __contains__(self, kf_id: int) -> bool:
        return kf_id in self.latest

    def add_keyframe(
        self, kf_id: int, ref_kf: int, T_ref_kf: np.ndarray, T_world_kf_tracking: np.ndarray
    ) -> None:
        """Register a new keyframe measured against ``ref_kf`` (itself for the first keyframe)."""
        T_ref_kf = np.asarray(T_ref_kf, dtype=np.float64)
        self.tracking[kf_id] = np.asarray(T_world_kf_tracking, dtype=np.float64)
        if ref_kf == kf_id or ref_kf not in self.latest:
            self.latest[kf_id] = self.tracking[kf_id].copy()
        else:
            self.latest[kf_id] = self.latest[ref_kf] @ T_ref_kf
            self._ref[kf_id] = (ref_kf, T_ref_kf)

    def apply(self, update: PoseUpdate) -> list[int]:
        """Apply an optimiser update; returns the keyframes whose pose changed."""
        changed = []
        for k, T, s in zip(update.kf_ids, update.T_world_kf, update.scale, strict=True):
            M = np.array(T, dtype=np.float64)
            if float(s) != 1.0:
                M[:3, :3] *= float(s)
            k = int(k)
            if k not in self.latest or not np.array_equal(self.latest[k], M):
                changed.append(k)
            self.latest[k] = M
            self.optimised.add(k)
        # keyframes the update did not cover follow their reference keyframe
        for k in sorted(self._ref):
            if k in self.optimised:
                continue
            ref, T_ref_kf = self._ref[k]
            if ref in self.latest:
                M = self.latest[ref] @ T_ref_kf
                if not np.array_equal(self.latest[k], M):
                    changed.append(k)
                self.latest[k] = M
        return sorted(set(changed))

    def T_world_kf(self, kf_id: int) -> np.ndarray:
        """The latest pose of a keyframe."""
        return self.latest[kf_id]


@dataclass
class AnchorGeom:
    """Keyframe-relative geometry: an anchor candidate, a provisional accumulation, or a stable anchor.

    Attributes:
        kf_id: The keyframe whose camera frame the geometry is expressed in.
        points: N×3 float64 points in that frame.
        centroid: Centroid (3,).
        box_min: Box minimum (3,).
        box_max: Box maximum (3,).
        view_score: Best view score q.
        n_points: Support point count |P| of the source observation(s).
        border: Every contributing observation touched the border.
        quality: Observation quality score (mapper.md §6.5).
        support_kfs: Keyframes whose observations support this geometry.
        frame: Frame of the observation that set it.
        det_id: Its detection.
        coverage_cell: Cell of the observation's 2D box centre in a coarse image grid (auxiliary
            anchors' coverage hint, mapper.md §6.7; -1 unknown).
    """

    kf_id: int
    points: np.ndarray
    centroid: np.ndarray
    box_min: np.ndarray
    box_max: np.ndarray
    view_score: float
    n_points: int
    border: bool
    quality: float
    support_kfs: list[int] = field(default_factory=list)
    frame: int = -1
    det_id: int = -1
    coverage_cell: int = -1

    def copy(self) -> AnchorGeom:
        """A deep copy."""
        return AnchorGeom(
            self.kf_id,
            self.points.copy(),
            self.centroid.copy(),
            self.box_min.copy(),
            self.box_max.copy(),
            self.view_score,
            self.n_points,
            self.border,
            self.quality,
            list(self.support_kfs),
            self.frame,
            self.det_id,
            self.coverage_cell,
        )

    def extent(self) -> np.ndarray:
        """Box extent."""
        return self.box_max - self.box_min


@dataclass
class FrameObs:
    """An observation of the current frame with its world geometry under the current poses.

    Attributes:
        obs: The lifted observation (``/lift/observations``).
        points_world: K×3 world points.
        centroid_world: World centroid.
        box_min_world: World AABB minimum.
        box_max_world: World AABB maximum.
        diag_world: Norm of the world extent.
        node_id: Node it was associated with (set by association).
    """

    obs: object  # fslam.msgs.NodeObservation (kept untyped to avoid a runtime import cycle in annotations)
    points_world: np.ndarray
    centroid_world: np.ndarray
    box_min_world: np.ndarray
    box_max_world: np.ndarray
    diag_world: float
    node_id: str = ""


@dataclass
class NodeTrack:
    """A persistent node (mapper.md §4).

    World estimates (``centroid_world_est``, ``box_*_world_est``) are EMAs at the poses of the frames
    that observed the node; the anchor geometry (``candidate``, ``provisional``, ``anchor``) is
    keyframe-relative and is read out through :class:`KeyframePoses`.
    """

    node_id: str
    role: Role
    label: str
    first_seen_frame: int
    label_counts: dict[str, float] = field(default_factory=dict)
    origin: str = "standard"
    obs_count: int = 0
    visible_count: int = 0
    last_seen_frame: int = -1
    last_seen_kf: int = -1
    observed_frames: deque[int] = field(default_factory=lambda: deque(maxlen=256))
    centroid_world_est: np.ndarray | None = None
    box_min_world_est: np.ndarray | None = None
    box_max_world_est: np.ndarray | None = None
    diag_world_est: float = 0.0
    best_view_score: float = 0.0
    best_view_frame: int = -1
    last_box: tuple[float, float, float, float] | None = None
    last_T_world_cam: np.ndarray | None = None
    last_camera: CameraIntrinsics | None = None
    last_depth: float = float("nan")
    candidate: AnchorGeom | None = None
    provisional: AnchorGeom | None = None
    anchor: AnchorGeom | None = None
    stable: bool = False
    fused: bool = False
    aux_anchors: list[AnchorGeom] = field(default_factory=list)
    last_reanchor_kf: int = -(10**9)
    subtype_counts: dict[str, float] = field(default_factory=dict)
    owner_label: str = ""
    parent_competition_losses: int = 0
    last_loss_margin: float = 0.0
    last_loss_winner: str = ""
    reject_counts: dict[str, int] = field(default_factory=dict)

    # ---- labels -------------------------------------------------------------------------------------
    def dominant_label(self, dominance: float) -> str:
        """The top label if its count ≥ ``dominance`` × max(1, the runner-up's count), else ``label``."""
        lc = self.label_counts
        if not lc:
            return self.label
        if len(lc) == 1:
            ((top, n),) = lc.items()
            return top if n >= dominance * 1.0 else self.label  # max(1.0, 0.0): no runner-up
        ranked = _ranked2(lc) if len(lc) == 2 else sorted(lc.items(), key=_count_key)
        top, n = ranked[0]
        second = ranked[1][1]
        return top if n >= dominance * max(1.0, second) else self.label

    def subtype(self) -> str:
        """The argmax of the subtype histogram (empty when none)."""
        sc = self.subtype_counts
        if not sc:
            return ""
        if len(sc) == 1:
            return next(iter(sc))
        return (_ranked2(sc) if len(sc) == 2 else sorted(sc.items(), key=_count_key))[0][0]

    # ---- geometry -----------------------------------------------------------------------------------
    def candidate_assoc_ready(self, *, min_obs: int, min_points: int, min_view: float) -> bool:
        """A candidate anchor is usable for association: not border-touched, or a mature border carrier."""
        c = self.candidate
        if c is None:
            return False
        if not c.border:
            return True
        return (
            self.role is Role.C
            and self.obs_count >= min_obs
            and c.n_points >= min_points
            and c.view_score >= min_view
        )

    def geom_source(self, poses: KeyframePoses, *, assoc_ready: bool) -> GeomSource:
        """Where the node's geometry comes from (mapper.md §4, priority order)."""
        if self.stable and self.anchor is not None and self.anchor.kf_id in poses:
            return GeomSource.STABLE_ANCHOR_FUSED if self.fused else GeomSource.STABLE_ANCHOR
        if (
            self.candidate is not None
            and self.provisional is not None
            and len(self.provisional.support_kfs) >= 2
            and self.provisional.kf_id in poses
        ):
            return GeomSource.PROVISIONAL_ANCHOR
        if self.candidate is not None and assoc_ready and self.candidate.kf_id in poses:
            return GeomSource.CANDIDATE_ANCHOR
        if self.box_min_world_est is not None and self.diag_world_est > 0:
            return GeomSource.WORLD_BBOX
        if self.centroid_world_est is not None:
            return GeomSource.WORLD_CENTROID
        return GeomSource.NONE

    def local_geom(self, source: GeomSource) -> AnchorGeom | None:
        """The keyframe-relative geometry behind a source (None for the world sources)."""
        if source in (GeomSource.STABLE_ANCHOR_FUSED, GeomSource.STABLE_ANCHOR):
            return self.anchor
        if source is GeomSource.PROVISIONAL_ANCHOR:
            return self.provisional
        if source is GeomSource.CANDIDATE_ANCHOR:
            return self.candidate
        return None

    def predict_points_world(self, poses: KeyframePoses, source: GeomSource) -> np.ndarray | None:
        """Predicted world points: local points plus box corners through the current keyframe pose."""
        g = self.local_geom(source)
        if g is not None:
            T = poses.T_world_kf(g.kf_id)
            pts = np.concatenate([g.points, box_corners(g.box_min, g.box_max)], axis=0)
            return transform(T, pts)
        if source is GeomSource.WORLD_BBOX:
            return box_corners(self.box_min_world_est, self.box_max_world_est)  # type: ignore[arg-type]
        if source is GeomSource.WORLD_CENTROID:
            return np.asarray(self.centroid_world_est, dtype=np.float64).reshape(1, 3)
        return None

    def predict_centroid_world(self, poses: KeyframePoses, source: GeomSource) -> np.ndarray | None:
        """Predicted world centroid under the current poses (the world EMA for unanchored nodes)."""
        g = self.local_geom(source)
        if g is not None:
            return transform(poses.T_world_kf(g.kf_id), g.centroid.reshape(1, 3))[0]
        if self.centroid_world_est is not None:
            return np.asarray(self.centroid_world_est, dtype=np.float64)
        return None

    def world_box(self, poses: KeyframePoses, source: GeomSource) -> tuple[np.ndarray, np.ndarray] | None:
        """World AABB: the anchor box's corners through the current pose, or the world EMA box."""
        g = self.local_geom(source)
        if g is not None:
            c = transform(poses.T_world_kf(g.kf_id), box_corners(g.box_min, g.box_max))
            return c.min(axis=0), c.max(axis=0)
        if self.box_min_world_est is not None and self.box_max_world_est is not None:
            return self.box_min_world_est.copy(), self.box_max_world_est.copy()
        if self.centroid_world_est is not None:
            return self.centroid_world_est.copy(), self.centroid_world_est.copy()
        return None
