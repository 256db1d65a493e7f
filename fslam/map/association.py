"""Functional-context-constrained node association (paper Eq. 3 and supplementary; mapper.md §5).

Each frame's observations N_t are matched role by role (O, C, U) to the persistent nodes V_{t−1} of the
same role. In ``functional`` mode (the paper) a node's geometry is read out under the current keyframe
poses and projected into the frame; the stage-1 score of an (observation i, node j) pair is

    S₁ = w_O·O + w_D·max(0, 1 − d/τ) + w_L·L + w_T·T + w_C·C_par − w_P·P

after the gates of mapper.md §5.3, and one Hungarian assignment per role picks the matches. Stage 2
matches the leftovers to newborn-like nodes by distance alone (§5.6); every observation still unmatched
becomes a node. ``openfungraph`` mode is the "w/o node stabilisation" ablation: greedy world-frame 3D-box
fusion with label similarity, no projection and no functional context.

Every candidate matrix, with each term, the gate that stopped each pair and the assignment, is written
to :class:`~fslam.msgs.AssociationBlock`; each observation's outcome to an
:class:`~fslam.msgs.AssociationRecord`.

Speed: node geometry is indexed in :class:`_GeomIndex` (``MapState.assoc_index``), one row per node,
keyframe-relative, so each frame transforms all node centroids in one vectorised pass under the latest
poses and culls the nodes whose bounding sphere lies outside the view frustum before any per-pair work.
The cull is exact (a culled node cannot produce a projected box), so it never changes a decision. The
index rebuilds the rows of nodes that were added or observed since the last frame (those are the only
nodes whose geometry the keyframe stages change), and every row the frame actually uses is checked
against the node; a mismatch rebuilds the whole index and reruns the frame. Code that changes the
geometry of a node *not* observed in the previous frame should call :func:`invalidate_geometry`.
The competition ledger is counted in bulk (:meth:`fslam.map.state.PairLedger.bump_node`): observations
with the same competitors share one sorted list and its integer codes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from fslam.map.config import AssocConfig, AssocMode
from fslam.map.nodes import FrameObs, NodeTrack
from fslam.map.observe import birth, update_track
from fslam.map.state import FrameInput, FrameRecords, MapState
from fslam.msgs import (
    AssocGate,
    AssociationBlock,
    AssociationOutcome,
    AssociationRecord,
    CameraIntrinsics,
    GeomSource,
    NodeEvent,
    NodeEventKind,
    NodeObservation,
    Role,
)

__all__ = [
    "adaptive_tau",
    "associate",
    "historical_parent",
    "invalidate_geometry",
    "label_alias_similarity",
    "label_soft_score",
    "subtype_term",
]

_EPS_Z = 1e-6  # points at or behind this depth do not project (mapper.md §5.2)
_EPS_BOX = 1e-6  # a projected box this thin is no box
_INVALID = 1e9
_ROLES = (Role.O, Role.C, Role.U)
_ROLE_CODE = {Role.O: 0, Role.C: 1, Role.U: 2}
_SOURCES = tuple(GeomSource)  # priority order, the index of carrier_rerank_base
_ANCHORED = (
    GeomSource.STABLE_ANCHOR_FUSED,
    GeomSource.STABLE_ANCHOR,
    GeomSource.PROVISIONAL_ANCHOR,
    GeomSource.CANDIDATE_ANCHOR,
)

# How far a pair got through the gates; a birth's reason is the gate of its furthest candidate.
_GATE_RANK = {
    AssocGate.NO_CENTROID: 0,
    AssocGate.NOT_CANDIDATE: 1,
    AssocGate.NO_BOX: 2,
    AssocGate.MIN_IOU: 3,
    AssocGate.LABEL: 4,
    AssocGate.OVERLAP: 5,
    AssocGate.DISTANCE: 6,
    AssocGate.PARENT_CONFLICT: 7,
    AssocGate.LOST: 8,
    AssocGate.PASSED: 9,
}


# ---- scalar definitions (the matrices below vectorise exactly these) ------------------------------------
def label_alias_similarity(a: str, b: str, cfg: AssocConfig) -> float:
    """Alias similarity of two labels: 1 when equal, ``label_alias_sim`` within an alias group, else 0."""
    if a == b:
        return 1.0
    for group in cfg.label_alias_groups:
        if a in group and b in group:
            return cfg.label_alias_sim
    return 0.0


def label_soft_score(track: NodeTrack, label: str, cfg: AssocConfig) -> float:
    """The label term L (mapper.md §5.4): dominant / current-label tier / in the history / otherwise."""
    if not label:
        return cfg.label_other
    if label == track.dominant_label(cfg.label_dominance):
        return cfg.label_same
    if label == track.label:
        return cfg.label_current
    if label in track.label_counts:
        return cfg.label_seen
    return cfg.label_other


def subtype_term(
    obs_subtype: str, obs_conf: float, node_subtype: str, node_conf: float, cfg: AssocConfig
) -> float:
    """The subtype term T: neutral without a reliable subtype on either side, 1 equal, 0 conflicting."""
    if not obs_subtype or obs_conf <= 0.0 or not node_subtype or node_conf <= 0.0:
        return cfg.subtype_neutral
    return 1.0 if obs_subtype == node_subtype else 0.0


def adaptive_tau(role: Role, diag: float, cfg: AssocConfig) -> float:
    """τ = clamp(tau_scale · diag, τ_min(role), τ_max(role)); τ_max when the diagonal is not positive."""
    if not diag > 0.0:
        return cfg.tau_max.get(role)
    return min(cfg.tau_max.get(role), max(cfg.tau_scale * diag, cfg.tau_min.get(role)))


def historical_parent(state: MapState, node_id: str) -> tuple[str, str, int]:
    """A node's historical parent: (parent id, ``stable`` or ``top1``, support frames); empty when none."""
    post = state.local_posteriors.get(node_id)
    if post is None:
        return "", "", 0
    if post.stable_parent:
        pid, source = post.stable_parent, "stable"
    elif post.core.top1:
        pid, source = post.core.top1, "top1"
    else:
        return "", "", 0
    return pid, source, post.core.support(pid)


def invalidate_geometry(state: MapState, node_ids: list[str] | None = None) -> None:
    """Tell association that these nodes' geometry changed (all nodes when ``node_ids`` is None)."""
    idx = state.assoc_index
    if not isinstance(idx, _GeomIndex):
        return
    if node_ids is None:
        state.assoc_index = None
    else:
        idx.dirty.update(node_ids)


# ---- small vectorised geometry ---------------------------------------------------------------------------
def _obs(fo: FrameObs) -> NodeObservation:
    return fo.obs  # type: ignore[return-value]  # a NodeObservation (FrameObs keeps it untyped)


def _apply(R: np.ndarray, t: np.ndarray, P: np.ndarray) -> np.ndarray:
    """R·p + t elementwise (batched over leading axes), in a fixed order of operations per element."""
    x, y, z = P[..., 0], P[..., 1], P[..., 2]
    return np.stack(
        [
            R[..., 0, 0] * x + R[..., 0, 1] * y + R[..., 0, 2] * z + t[..., 0],
            R[..., 1, 0] * x + R[..., 1, 1] * y + R[..., 1, 2] * z + t[..., 1],
            R[..., 2, 0] * x + R[..., 2, 1] * y + R[..., 2, 2] * z + t[..., 2],
        ],
        axis=-1,
    )


def _boxes_from_cam(pc: np.ndarray, cam: CameraIntrinsics) -> np.ndarray:
    """k×P×3 camera-frame points → k×4 clamped pixel boxes (NaN rows: no box; mapper.md §5.2)."""
    x, y, z = pc[..., 0], pc[..., 1], pc[..., 2]
    ok = np.isfinite(pc).all(axis=-1) & (z > _EPS_Z)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.clip(cam.fx * x / z + cam.cx, 0.0, cam.width - 1.0)
        v = np.clip(cam.fy * y / z + cam.cy, 0.0, cam.height - 1.0)
    x0 = np.where(ok, u, np.inf).min(axis=-1)
    x1 = np.where(ok, u, -np.inf).max(axis=-1)
    y0 = np.where(ok, v, np.inf).min(axis=-1)
    y1 = np.where(ok, v, -np.inf).max(axis=-1)
    out = np.stack([x0, y0, x1, y1], axis=-1)
    bad = ~((x1 - x0 > _EPS_BOX) & (y1 - y0 > _EPS_BOX))
    out[bad] = np.nan
    return out


def _overlap(a: np.ndarray, border: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """IoU and the border-aware overlap O of boxes ``a`` (n×4) against ``b`` (m×4, NaN rows: no box).

    O = IoU, or max(IoU, intersection / area of ``a``) for the rows of ``a`` that touch the border.
    """
    b = np.where(np.isnan(b), 0.0, b)
    iw = np.minimum(a[:, 2, None], b[None, :, 2]) - np.maximum(a[:, 0, None], b[None, :, 0])
    ih = np.minimum(a[:, 3, None], b[None, :, 3]) - np.maximum(a[:, 1, None], b[None, :, 1])
    inter = np.where((iw > 0) & (ih > 0), iw * ih, 0.0)
    area_a = (np.maximum(a[:, 2] - a[:, 0], 0.0) * np.maximum(a[:, 3] - a[:, 1], 0.0))[:, None]
    area_b = (np.maximum(b[:, 2] - b[:, 0], 0.0) * np.maximum(b[:, 3] - b[:, 1], 0.0))[None, :]
    union = area_a + area_b - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        iou = np.where(union > 0, inter / union, 0.0)
        own = np.where(area_a > 0, inter / area_a, 0.0)
    return iou, np.where(border[:, None], np.maximum(iou, own), iou)


def _dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distances n×m between points a (n×3) and b (m×3)."""
    dx = a[:, 0, None] - b[None, :, 0]
    dy = a[:, 1, None] - b[None, :, 1]
    dz = a[:, 2, None] - b[None, :, 2]
    return np.sqrt(dx * dx + dy * dy + dz * dz)


def _max_col_norm(R: np.ndarray) -> np.ndarray:
    return np.sqrt((R * R).sum(axis=-2)).max(axis=-1)


# ---- the node-geometry index -----------------------------------------------------------------------------
_CORNER_SEL = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=bool)


def _corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return np.where(_CORNER_SEL, np.asarray(hi, dtype=np.float64), np.asarray(lo, dtype=np.float64))


@dataclass
class _Entry:
    """A node's row: its geometry and the semantics association reads, as of the last rebuild."""

    slot: int
    track: NodeTrack
    source: GeomSource
    points: np.ndarray  # support points in the geometry frame (keyframe-local or world)
    objs: tuple[object, ...]  # the objects the row was built from (checked by identity)
    scal: tuple[object, ...]  # and the scalars
    dom: str
    cur: str
    labels: frozenset[str]
    sub: str
    sub_ok: bool
    nsup: int
    aux: tuple[tuple[float, float, float, bool, float], ...]  # weak stable anchor: its auxiliary anchors
    gsig: tuple[object, ...]  # source and identity of the keyframe-local geometry
    keep: tuple[object, ...]  # keeps the objects of ``gsig``'s ids alive, so the ids stay unique


def _objs(t: NodeTrack) -> tuple[object, ...]:
    return (
        t.anchor,
        t.provisional,
        t.candidate,
        t.centroid_world_est,
        t.box_min_world_est,
        t.box_max_world_est,
    )


def _scal(t: NodeTrack) -> tuple[object, ...]:
    return (
        t.stable,
        t.fused,
        t.obs_count,
        t.label,
        t.last_seen_frame,
        t.diag_world_est,
        len(t.aux_anchors),
        len(t.label_counts),
        len(t.subtype_counts),
    )


def _assoc_ready(track: NodeTrack, state: MapState) -> bool:
    a = state.cfg.anchor
    return track.candidate_assoc_ready(
        min_obs=a.assoc_ready_obs, min_points=a.assoc_ready_points, min_view=a.assoc_ready_view
    )


class _GeomIndex:
    """One row per node: role, geometry frame (keyframe or world), centroid, radius, corners, EMA box, counts.

    Rows are rebuilt for added nodes, for nodes association updated (the keyframe stages then change
    exactly those), for nodes whose observation count moved elsewhere (a merge), and on request
    (:func:`invalidate_geometry`). Every row a frame uses is checked against its node first.
    """

    def __init__(self, params: tuple[object, ...]) -> None:
        self.params = params
        self.cap = 0
        self.role = np.zeros(0, np.int8)
        self.kf = np.zeros(0, np.int64)
        self.cen = np.zeros((0, 3))
        self.has_cen = np.zeros(0, bool)
        self.rad = np.zeros(0)
        self.corners = np.zeros((0, 8, 3))
        self.has_corners = np.zeros(0, bool)
        self.in_box = np.zeros(0, bool)
        self.ema_lo = np.zeros((0, 3))
        self.ema_hi = np.zeros((0, 3))
        self.has_ema = np.zeros(0, bool)
        self.obs_count = np.zeros(0, np.int64)
        self.last_seen = np.zeros(0, np.int64)
        self.diag = np.zeros(0)
        self.tau = np.zeros(0)
        self.stable = np.zeros(0, bool)
        self.src = np.zeros(0, np.int8)
        self.has_last = np.zeros(0, bool)
        self.lbox = np.zeros((0, 4))
        self.ldepth = np.zeros(0)
        self.lK = np.zeros((0, 4))
        self.lT = np.zeros((0, 4, 4))
        self.tracks: list[NodeTrack | None] = []
        self.ids: list[str] = []
        self.entries: dict[str, _Entry] = {}
        self.free: list[int] = []
        self.dirty: set[str] = set()
        self.volatile: set[str] = set()
        self.fresh: set[str] = set()  # rows rebuilt by the last sync

    def _grow(self) -> None:
        new = max(64, 2 * self.cap)
        extra = new - self.cap

        def pad(a: np.ndarray, fill: float | int | bool) -> np.ndarray:
            return np.concatenate([a, np.full((extra, *a.shape[1:]), fill, dtype=a.dtype)])

        for name, fill in (
            ("role", -1),
            ("kf", -1),
            ("cen", 0.0),
            ("has_cen", False),
            ("rad", 0.0),
            ("corners", 0.0),
            ("has_corners", False),
            ("in_box", False),
            ("ema_lo", 0.0),
            ("ema_hi", 0.0),
            ("has_ema", False),
            ("obs_count", -1),
            ("last_seen", -1),
            ("diag", 0.0),
            ("tau", 0.0),
            ("stable", False),
            ("src", 0),
            ("has_last", False),
            ("lbox", 0.0),
            ("ldepth", 0.0),
            ("lK", 1.0),
            ("lT", 0.0),
        ):
            setattr(self, name, pad(getattr(self, name), fill))
        self.tracks += [None] * extra
        self.ids += [""] * extra
        self.free += list(range(new - 1, self.cap - 1, -1))
        self.cap = new

    def _remove(self, node_id: str) -> None:
        e = self.entries.pop(node_id)
        s = e.slot
        self.role[s] = -1
        self.has_cen[s] = self.has_corners[s] = self.has_ema[s] = False
        self.ids[s] = ""
        self.tracks[s] = None
        self.obs_count[s] = -1
        self.free.append(s)
        self.volatile.discard(node_id)

    def put(self, node_id: str, track: NodeTrack, state: MapState) -> None:
        """(Re)build the row of a node from its current state."""
        poses, cfg = state.poses, state.cfg.assoc
        old = self.entries.get(node_id)
        if old is not None:
            s = old.slot
        else:
            if not self.free:
                self._grow()
            s = self.free.pop()
        source = track.geom_source(poses, assoc_ready=_assoc_ready(track, state))
        g = track.local_geom(source)
        keep: tuple[object, ...] = ()
        gsig: tuple[object, ...] = (source,)
        if g is not None:
            keep = (g, g.points, g.centroid, g.box_min, g.box_max)
            gsig = (source, g.kf_id, *map(id, keep))
        pts = np.zeros((0, 3))
        if old is not None and g is not None and old.gsig == gsig:
            pts = old.points  # the keyframe-local geometry is unchanged: its row stays
        else:
            cen: np.ndarray | None = None
            corners: np.ndarray | None = None
            kf = -1
            if g is not None:
                kf = int(g.kf_id)
                cen = np.asarray(g.centroid, dtype=np.float64).reshape(3)
                corners = _corners(g.box_min, g.box_max)
                pts = np.asarray(g.points, dtype=np.float64).reshape(-1, 3)
            elif source is GeomSource.WORLD_BBOX:
                if track.centroid_world_est is not None:
                    cen = np.asarray(track.centroid_world_est, dtype=np.float64).reshape(3)
                corners = _corners(track.box_min_world_est, track.box_max_world_est)  # type: ignore[arg-type]
            elif source is GeomSource.WORLD_CENTROID:
                cen = np.asarray(track.centroid_world_est, dtype=np.float64).reshape(3)
            self.kf[s] = kf
            self.has_cen[s] = cen is not None
            self.has_corners[s] = corners is not None
            in_box = corners is not None
            if corners is not None:
                self.corners[s] = corners
                if pts.shape[0]:
                    in_box = bool((pts >= corners[0]).all() and (pts <= corners[7]).all())
            self.in_box[s] = in_box
            rad = 0.0
            if cen is not None:
                self.cen[s] = cen
                # the farthest point of a box from any fixed point is a corner
                allp = corners if in_box else (pts if corners is None else np.concatenate([pts, corners]))
                if allp is not None and allp.shape[0]:
                    d = allp - cen
                    r = math.sqrt(float((d * d).sum(axis=1).max()))
                    rad = r if math.isfinite(r) else math.inf
            self.rad[s] = rad
        # a cabinet aggregate (mapper.md §11) is never observed: no role, so never a candidate
        self.role[s] = -1 if track.origin == "aggregate" else _ROLE_CODE[track.role]
        lo_w, hi_w = track.box_min_world_est, track.box_max_world_est
        self.has_ema[s] = lo_w is not None and hi_w is not None
        if lo_w is not None and hi_w is not None:
            self.ema_lo[s], self.ema_hi[s] = lo_w, hi_w
        self.ids[s] = node_id
        self.tracks[s] = track
        self.obs_count[s] = track.obs_count
        self.last_seen[s] = track.last_seen_frame
        self.diag[s] = track.diag_world_est
        self.tau[s] = adaptive_tau(track.role, track.diag_world_est, cfg)
        self.stable[s] = track.stable
        self.src[s] = _SOURCES.index(source)
        k = track.last_camera
        has_last = (
            track.last_box is not None
            and track.last_T_world_cam is not None
            and k is not None
            and track.last_depth > _EPS_Z
        )
        self.has_last[s] = has_last
        if has_last and k is not None:
            self.lbox[s] = track.last_box
            self.ldepth[s] = track.last_depth
            self.lK[s] = (k.fx, k.fy, k.cx, k.cy)
            self.lT[s] = track.last_T_world_cam
        sub = track.subtype()
        a = track.anchor
        aux: tuple[tuple[float, float, float, bool, float], ...] = ()
        if (
            track.stable
            and a is not None
            and track.aux_anchors
            and (
                a.border
                or a.n_points < cfg.multi_anchor_weak_points
                or a.view_score < cfg.multi_anchor_weak_view
            )
        ):
            aux = tuple(
                (
                    float(x.quality),
                    float(x.n_points),
                    float(x.view_score),
                    bool(x.border),
                    float(x.centroid[2]),
                )
                for x in track.aux_anchors
            )
        self.entries[node_id] = _Entry(
            slot=s,
            track=track,
            source=source,
            points=pts,
            objs=_objs(track),
            scal=_scal(track),
            dom=track.dominant_label(cfg.label_dominance),
            cur=track.label,
            labels=frozenset(track.label_counts),
            sub=sub,
            sub_ok=bool(sub) and track.subtype_counts.get(sub, 0.0) > 0.0,
            nsup=len(g.support_kfs) if g is not None else 0,
            aux=aux,
            gsig=gsig,
            keep=keep,
        )
        anchored = (track.anchor, track.provisional, track.candidate)
        if any(x is not None and x.kf_id not in poses for x in anchored):
            self.volatile.add(node_id)
        else:
            self.volatile.discard(node_id)

    def sync(self, state: MapState) -> None:
        """Follow added, removed and dirty nodes."""
        nodes = state.nodes
        if self.entries.keys() != nodes.keys():
            gone = sorted(self.entries.keys() - nodes.keys())
            for nid in gone:
                self._remove(nid)
            self.dirty.update(nodes.keys() - self.entries.keys())
            if gone:
                # a merge removes its loser and adds the loser's counts to the survivor
                counts = np.fromiter(
                    (-1 if t is None else t.obs_count for t in self.tracks), dtype=np.int64, count=self.cap
                )
                self.dirty.update(self.ids[s] for s in np.flatnonzero(counts != self.obs_count).tolist())
        self.fresh = set()
        for nid in sorted(self.dirty | self.volatile):
            t = nodes.get(nid)
            if t is not None:
                self.put(nid, t, state)
                self.fresh.add(nid)
        self.dirty.clear()

    def valid(self, slots: np.ndarray, state: MapState) -> bool:
        """Every row in ``slots`` still describes its node (rows this frame's sync rebuilt do)."""
        nodes, ids, entries, fresh = state.nodes, self.ids, self.entries, self.fresh
        for s in slots.tolist():
            if ids[s] in fresh:
                continue
            e = entries[ids[s]]
            t = nodes.get(ids[s])
            if (
                t is not e.track
                or _scal(t) != e.scal
                or any(a is not b for a, b in zip(_objs(t), e.objs, strict=True))
            ):
                return False
        return True


def _index(state: MapState) -> _GeomIndex:
    a = state.cfg.anchor
    params = (a.assoc_ready_obs, a.assoc_ready_points, a.assoc_ready_view)
    idx = state.assoc_index
    if not isinstance(idx, _GeomIndex) or idx.params != params:
        idx = _GeomIndex(params)
        state.assoc_index = idx
    idx.sync(state)
    return idx


class _StaleIndexError(Exception):
    """An index row no longer matches its node: rebuild the index and rerun the frame."""


# ---- per-frame geometry ----------------------------------------------------------------------------------
class _FrameGeom:
    """The index under this frame's poses: world centroids, the frustum cull, projected boxes."""

    def __init__(self, state: MapState, fin: FrameInput, idx: _GeomIndex, *, check: bool) -> None:
        self.state = state
        self.idx = idx
        self.check = check
        self.cam = fin.camera
        T_wc = np.asarray(fin.T_world_cam, dtype=np.float64)
        self.T_cw = np.linalg.inv(T_wc)
        live = (idx.role >= 0) & idx.has_cen
        anch = live & (idx.kf >= 0)
        self.kfs = np.unique(idx.kf[anch])
        self.T_wk = {int(k): state.poses.T_world_kf(int(k)) for k in self.kfs.tolist()}
        self.wc = np.full((idx.cap, 3), np.nan)
        rad_w = idx.rad.copy()
        world = live & (idx.kf < 0)
        self.wc[world] = idx.cen[world]
        if self.kfs.size:
            Ts = np.stack([self.T_wk[int(k)] for k in self.kfs.tolist()])
            pos = np.searchsorted(self.kfs, idx.kf[anch])
            Rs = Ts[:, :3, :3]
            self.wc[anch] = _apply(Rs[pos], Ts[pos, :3, 3], idx.cen[anch])
            rad_w[anch] = idx.rad[anch] * _max_col_norm(Rs)[pos]  # per keyframe, then per row: the same norms
        self.live = live
        # exact cull: a sphere wholly outside one frustum half-space has no projected box
        cc = _apply(self.T_cw[:3, :3], self.T_cw[:3, 3], np.where(live[:, None], self.wc, 0.0))
        r = rad_w * float(_max_col_norm(self.T_cw[:3, :3]))
        c = self.cam
        keep = cc[:, 2] + r > _EPS_Z
        for nx, ny, nz in (
            (c.fx, 0.0, c.cx),
            (-c.fx, 0.0, c.width - 1.0 - c.cx),
            (0.0, c.fy, c.cy),
            (0.0, -c.fy, c.height - 1.0 - c.cy),
        ):
            norm = math.sqrt(nx * nx + ny * ny + nz * nz)
            keep &= (nx * cc[:, 0] + ny * cc[:, 1] + nz * cc[:, 2]) / norm >= -r
        self.visible = live & keep
        self._box = np.full((idx.cap, 4), np.nan)
        self._done = np.zeros(idx.cap, dtype=bool)
        self._c_labels: set[str] | None = None
        self._tree: tuple[cKDTree, np.ndarray] | None = None

    def role_slots(self, role: Role, *, visible: bool) -> np.ndarray:
        mask = (self.visible if visible else self.live) & (self.idx.role == _ROLE_CODE[role])
        return np.flatnonzero(mask)

    def sort_slots(self, slots: np.ndarray) -> np.ndarray:
        """Slots in node-id order, checked against their nodes."""
        ids = self.idx.ids
        out = np.array(sorted(slots.tolist(), key=lambda s: ids[s]), dtype=np.int64)
        if self.check and not self.idx.valid(out, self.state):
            raise _StaleIndexError
        return out

    def boxes(self, slots: np.ndarray) -> np.ndarray:
        """Projected boxes (k×4, NaN rows: no box) of index rows."""
        idx = self.idx
        need = slots[~self._done[slots]]
        self._done[need] = True
        todo = need[self.visible[need] & idx.has_corners[need]]
        if todo.size:
            R, t = self._cam_from_geom(todo)
            cc = _apply(R[:, None], t[:, None], idx.corners[todo])
            fast = idx.in_box[todo] & (cc[..., 2] > _EPS_Z).all(axis=1)
            if fast.any():
                self._box[todo[fast]] = _boxes_from_cam(cc[fast], self.cam)
            for k in np.flatnonzero(~fast).tolist():
                s = int(todo[k])
                pts = np.concatenate([idx.entries[idx.ids[s]].points, idx.corners[s]])
                self._box[s] = _boxes_from_cam(_apply(R[k], t[k], pts)[None], self.cam)[0]
        return self._box[slots]

    def _cam_from_geom(self, slots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # one product per distinct keyframe, gathered per row (by index on many rows: the same matrices)
        kfs = self.idx.kf[slots]
        if kfs.size <= 64:
            M = {-1: self.T_cw}
            for k in sorted(set(kfs.tolist()) - {-1}):
                M[k] = self.T_cw @ self.T_wk[k]
            Ms = np.stack([M[k] for k in kfs.tolist()])
        else:
            uniq, inv = np.unique(kfs, return_inverse=True)
            Ms = np.stack([self.T_cw if k == -1 else self.T_cw @ self.T_wk[k] for k in uniq.tolist()])
            Ms = Ms[inv.reshape(-1)]
        return Ms[:, :3, :3], Ms[:, :3, 3]

    def tree(self) -> tuple[cKDTree, np.ndarray]:
        """A k-d tree over the predicted centroids of every node (built once per frame), and its rows."""
        if self._tree is None:
            pool = np.flatnonzero(self.live)
            self._tree = (cKDTree(self.wc[pool] if pool.size else np.zeros((0, 3))), pool)
        return self._tree

    def c_labels_seen(self) -> set[str]:
        """Labels of every carrier node ever observed (the 'visible preferred parent' test, §5.5)."""
        if self._c_labels is None:
            # the index holds every node (its role fixed at birth); labels and counts are read live
            nodes, ids = self.state.nodes, self.idx.ids
            slots = np.flatnonzero(self.idx.role == _ROLE_CODE[Role.C]).tolist()
            carrier = Role.C
            carriers = map(nodes.__getitem__, map(ids.__getitem__, slots))
            self._c_labels = {t.label for t in carriers if t.role is carrier and t.obs_count > 0}
        return self._c_labels


# ---- observations and columns ----------------------------------------------------------------------------
@dataclass
class _Obs:
    fos: list[FrameObs]
    obs: list[NodeObservation]
    det: np.ndarray
    box: np.ndarray
    border: np.ndarray
    cen: np.ndarray
    depth: np.ndarray
    labels: list[str]
    sub: list[str]
    sub_ok: np.ndarray


def _obs_set(fos: list[FrameObs]) -> _Obs:
    obs = [_obs(fo) for fo in fos]
    return _Obs(
        fos=fos,
        obs=obs,
        det=np.array([int(o.det_id) for o in obs], dtype=np.int64),
        box=np.array([o.box_xyxy for o in obs], dtype=np.float64).reshape(-1, 4),
        border=np.array([bool(o.touches_border) for o in obs], dtype=bool),
        cen=np.array([np.asarray(fo.centroid_world, dtype=np.float64) for fo in fos]).reshape(-1, 3),
        depth=np.array([float(o.centroid_cam[2]) for o in obs]),
        labels=[o.label for o in obs],
        sub=[o.subtype for o in obs],
        sub_ok=np.array([bool(o.subtype) and o.subtype_conf > 0.0 for o in obs], dtype=bool),
    )


@dataclass
class _Cols:
    ids: list[str]
    slots: np.ndarray
    entries: list[_Entry]
    tracks: list[NodeTrack]
    sources: list[GeomSource]
    wc: np.ndarray
    box: np.ndarray
    has_box: np.ndarray
    diag: np.ndarray
    tau: np.ndarray
    obs_count: np.ndarray
    last_seen: np.ndarray
    stable: np.ndarray
    src: np.ndarray
    dom: list[str]
    cur: list[str]
    sub: list[str]
    sub_ok: np.ndarray


def _cols(fr: _FrameGeom, slots: np.ndarray, *, boxes: bool = True) -> _Cols:
    idx = fr.idx
    ids = [idx.ids[s] for s in slots.tolist()]
    entries = [idx.entries[i] for i in ids]
    box = fr.boxes(slots) if boxes else np.full((len(ids), 4), np.nan)
    return _Cols(
        ids=ids,
        slots=slots,
        entries=entries,
        tracks=[e.track for e in entries],
        sources=[e.source for e in entries],
        wc=fr.wc[slots],
        box=box,
        has_box=~np.isnan(box[:, 0]),
        diag=idx.diag[slots],
        tau=idx.tau[slots],
        obs_count=idx.obs_count[slots],
        last_seen=idx.last_seen[slots],
        stable=idx.stable[slots],
        src=idx.src[slots],
        dom=[e.dom for e in entries],
        cur=[e.cur for e in entries],
        sub=[e.sub for e in entries],
        sub_ok=np.array([e.sub_ok for e in entries], dtype=bool),
    )


# ---- terms -----------------------------------------------------------------------------------------------
def _codes(*lists: list[str]) -> tuple[list[str], list[np.ndarray]]:
    """Integer codes of strings: the distinct values in first-seen order, and each list coded."""
    table: dict[str, int] = {}
    coded = [np.array([table.setdefault(x, len(table)) for x in lst], dtype=np.int64) for lst in lists]
    return list(table), coded


def _alias_matrix(a: list[str], b: list[str], cfg: AssocConfig) -> np.ndarray:
    """Alias similarity of every label pair (computed once per distinct pair)."""
    ua, (ia,) = _codes(a)
    ub, (ib,) = _codes(b)
    small = np.array([[label_alias_similarity(x, y, cfg) for y in ub] for x in ua]).reshape(len(ua), len(ub))
    return small[ia[:, None], ib[None, :]]


def _label_matrix(ob: _Obs, cols: _Cols, cfg: AssocConfig) -> np.ndarray:
    """L for every pair (vectorises :func:`label_soft_score`)."""
    table, (o, dom, cur) = _codes(ob.labels, cols.dom, cols.cur)
    # seen[k, j]: distinct label k is in node j's label history
    seen = np.array([[lab in e.labels for e in cols.entries] for lab in table], dtype=bool).reshape(
        len(table), -1
    )
    L = np.where(seen[o], cfg.label_seen, cfg.label_other)
    L = np.where(o[:, None] == cur[None, :], cfg.label_current, L)
    L = np.where(o[:, None] == dom[None, :], cfg.label_same, L)
    empty = np.array([not lab for lab in ob.labels], dtype=bool)
    return np.where(empty[:, None], cfg.label_other, L).reshape(len(ob.labels), len(cols.ids))


def _subtype_matrix(ob: _Obs, cols: _Cols, cfg: AssocConfig) -> np.ndarray:
    """T for every pair (vectorises :func:`subtype_term`)."""
    _, (a, b) = _codes(ob.sub, cols.sub)
    both = ob.sub_ok[:, None] & cols.sub_ok[None, :]
    same = a[:, None] == b[None, :]
    return np.where(both, np.where(same, 1.0, 0.0), cfg.subtype_neutral).reshape(len(ob.sub), len(cols.ids))


@dataclass
class _Parent:
    c_par: np.ndarray  # C_par
    flag: np.ndarray  # a hard conflict may be raised for the pair
    soft: np.ndarray  # per column: stable historical parent with enough support (stage-1 softening)
    pen: np.ndarray  # penalty P


def _parent_obs(fo: FrameObs, by_det: dict[int, FrameObs]) -> list[FrameObs]:
    """The current parent observations of a unit (mapper.md §5.5)."""
    o = _obs(fo)
    dets = o.strong_parent_dets or o.local_parent_dets
    cand = [by_det[d] for d in sorted(set(dets)) if d in by_det and d != o.det_id]
    if o.preferred_parent_role:
        f = [p for p in cand if _obs(p).role.value == o.preferred_parent_role]
        cand = f or cand
    if o.allowed_parents:
        f = [p for p in cand if _obs(p).label in o.allowed_parents]
        cand = f or cand
    return cand


def _parent_terms(fr: _FrameGeom, role: Role, ob: _Obs, cols: _Cols, by_det: dict[int, FrameObs]) -> _Parent:
    """C_par, the conflict flags and the penalty P of every pair (mapper.md §5.5)."""
    state, cfg, idx = fr.state, fr.state.cfg.assoc, fr.idx
    n, m = len(ob.obs), len(cols.ids)
    C = np.zeros((n, m))
    flag = np.zeros((n, m), dtype=bool)
    P = np.zeros((n, m))
    soft = np.zeros(m, dtype=bool)
    if role is Role.O:
        return _Parent(C, flag, soft, P)
    hps = [historical_parent(state, nid) for nid in cols.ids]
    hp_ids = sorted({h[0] for h in hps if h[0] and h[0] in state.nodes})
    if not hp_ids:
        return _Parent(C, flag, soft, P)
    pos = {h: k for k, h in enumerate(hp_ids)}
    col_hp = np.array([pos.get(h[0], -1) for h in hps], dtype=np.int64)
    hp_tracks = [state.nodes[h] for h in hp_ids]
    src_stable = np.array([h[1] == "stable" for h in hps], dtype=bool)
    support = np.array([h[2] for h in hps], dtype=np.int64)
    soft = src_stable & (support >= cfg.parent_soften_min_support) & (col_hp >= 0)

    if role is Role.U:
        parents = [_parent_obs(fo, by_det) for fo in ob.fos]
        pdets = sorted({int(_obs(p).det_id) for ps in parents for p in ps})
        if pdets:
            pfo = [by_det[d] for d in pdets]
            pset = _obs_set(pfo)
            hp_slots = np.array(
                [idx.entries[h].slot if h in idx.entries else -1 for h in hp_ids], dtype=np.int64
            )
            has_geom = np.array([s >= 0 and bool(idx.has_cen[s]) for s in hp_slots.tolist()], dtype=bool)
            hwc = np.where(has_geom[:, None], fr.wc[np.maximum(hp_slots, 0)], 0.0)
            hbox = np.full((len(hp_ids), 4), np.nan)
            if has_geom.any():
                hbox[has_geom] = fr.boxes(hp_slots[has_geom])
            htau = np.array([adaptive_tau(t.role, t.diag_world_est, cfg) for t in hp_tracks])
            _, pov = _overlap(pset.box, pset.border, hbox)
            dgeo = np.maximum(0.0, 1.0 - _dist(pset.cen, hwc) / htau[None, :])
            geom = np.where(has_geom[None, :], np.maximum(pov, dgeo), 0.0)
            _, (p_role, h_role) = _codes([_obs(p).role.value for p in pfo], [t.role.value for t in hp_tracks])
            _, (p_lab, h_lab) = _codes(pset.labels, [t.label for t in hp_tracks])
            same_role = p_role[:, None] == h_role[None, :]
            same_label = p_lab[:, None] == h_lab[None, :]
            compat = (
                cfg.parent_geom_w * geom + cfg.parent_role_w * same_role + cfg.parent_label_w * same_label
            )
            row_of = {d: k for k, d in enumerate(pdets)}
            has_hp = col_hp >= 0
            may_flag = has_hp & (src_stable | (support >= cfg.parent_conflict_min_support))
            may_flag &= has_geom[np.maximum(col_hp, 0)]
            member = np.zeros((n, len(pdets)), dtype=bool)  # the parent observations of each row
            for i, ps in enumerate(parents):
                member[i, [row_of[int(_obs(p).det_id)] for p in ps]] = True
            rows = member.any(axis=1)
            if rows.any():
                # each row's best compatibility over its parent observations, per historical parent
                best = np.where(member[rows][:, :, None], compat[None, :, :], -np.inf).max(axis=1)
                C[rows] = np.where(has_hp[None, :], best[:, np.maximum(col_hp, 0)], 0.0)
                flag[rows] = may_flag

    hp_labels = [t.label for t in hp_tracks]
    memo: dict[tuple[object, ...], np.ndarray] = {}  # P per column, per distinct parent spec
    hp_ok, hp_col = col_hp >= 0, np.maximum(col_hp, 0)
    for i, o in enumerate(ob.obs):
        if not o.allowed_parents:
            continue
        key = (o.allowed_parents, o.preferred_parents, o.fallback_parents, o.owner_mode)
        row = memo.get(key)
        if row is None:
            pen = np.array([_penalty(fr, o, lab, cfg) for lab in hp_labels])
            row = memo[key] = np.where(hp_ok, pen[hp_col], 0.0)
        P[i] = row
    return _Parent(C, flag, soft, P)


def _penalty(fr: _FrameGeom, o: NodeObservation, parent_label: str, cfg: AssocConfig) -> float:
    """P of an observation against a historical parent with this label (mapper.md §5.5)."""
    p = 0.0 if parent_label in o.allowed_parents else 1.0
    if o.preferred_parents:
        if parent_label in o.preferred_parents:
            p -= cfg.penalty_preferred
        elif (
            parent_label in o.fallback_parents
            and o.owner_mode == "prefer_carrier"
            and any(lab in fr.c_labels_seen() for lab in o.preferred_parents)
        ):
            p += cfg.penalty_fallback
    return max(0.0, p)


def _recent_boxes(fr: _FrameGeom, cols: _Cols, frame: int) -> np.ndarray:
    """The recent-box prior of each column (m×4, NaN: none; mapper.md §5.3 step 7).

    The node's last box corners, back-projected at its last centroid depth with its last intrinsics,
    moved to the world with its last pose and projected into this frame.
    """
    cfg, idx = fr.state.cfg.assoc, fr.idx
    out = np.full((len(cols.ids), 4), np.nan)
    gap = frame - cols.last_seen
    near = (cols.obs_count >= cfg.recent_min_obs) & (gap > 0) & (gap <= cfg.recent_gap_frames)
    near &= idx.has_last[cols.slots]
    rows = np.flatnonzero(near)
    if rows.size:
        sl = cols.slots[rows]
        b, z, K, T = idx.lbox[sl], idx.ldepth[sl][:, None], idx.lK[sl], idx.lT[sl]
        u = b[:, [0, 2, 0, 2]]
        v = b[:, [1, 1, 3, 3]]
        pts = np.stack(
            [(u - K[:, 2:3]) / K[:, 0:1] * z, (v - K[:, 3:4]) / K[:, 1:2] * z, np.broadcast_to(z, u.shape)],
            axis=-1,
        )
        world = _apply(T[:, None, :3, :3], T[:, None, :3, 3], pts)
        out[rows] = _boxes_from_cam(_apply(fr.T_cw[:3, :3], fr.T_cw[:3, 3], world), fr.cam)
    return out


# ---- blocks and assignment -------------------------------------------------------------------------------
@dataclass
class _Block:
    role: Role
    stage: int
    ob: _Obs
    rows: np.ndarray  # indices into ob
    ids: list[str]
    gate: np.ndarray
    overlap: np.ndarray
    dist: np.ndarray
    tau: np.ndarray
    D: np.ndarray
    L: np.ndarray
    T: np.ndarray
    C: np.ndarray
    P: np.ndarray
    adjust: np.ndarray
    score: np.ndarray
    assigned: np.ndarray
    competes: np.ndarray  # pairs that enter the competition ledger

    def message(self) -> AssociationBlock:
        def f32(a: np.ndarray) -> np.ndarray:
            return np.ascontiguousarray(a, dtype=np.float32).reshape(len(self.rows), len(self.ids))

        return AssociationBlock(
            role=self.role,
            stage=self.stage,
            obs_det_ids=self.ob.det[self.rows].astype(np.int32),
            node_ids=tuple(self.ids),
            overlap=f32(self.overlap),
            dist_m=f32(self.dist),
            tau_m=f32(self.tau),
            dist_term=f32(self.D),
            label_term=f32(self.L),
            subtype_term=f32(self.T),
            parent_term=f32(self.C),
            penalty=f32(self.P),
            adjust=f32(self.adjust),
            score=f32(self.score),
            gate=np.ascontiguousarray(self.gate, dtype=np.int8),
            assigned=self.assigned.astype(np.int32),
        )


def _set_gate(G: np.ndarray, cond: np.ndarray, code: AssocGate) -> None:
    G[(G == AssocGate.PASSED) & cond] = code


def _hungarian(valid: np.ndarray, score: np.ndarray) -> np.ndarray:
    """Column per row of the optimal one-to-one assignment over valid pairs (-1: none)."""
    n = valid.shape[0]
    out = np.full(n, -1, dtype=np.int64)
    r_any = np.flatnonzero(valid.any(axis=1))
    c_any = np.flatnonzero(valid.any(axis=0))
    if not r_any.size:
        return out
    sub = valid[np.ix_(r_any, c_any)]
    cost = np.where(sub, -score[np.ix_(r_any, c_any)], _INVALID)
    r, c = linear_sum_assignment(cost)
    keep = sub[r, c]
    out[r_any[r[keep]]] = c_any[c[keep]]
    return out


def _greedy(valid: np.ndarray, score: np.ndarray, det: np.ndarray, ids: list[str]) -> np.ndarray:
    """Greedy one-to-one assignment by descending score (ties: detection id, then node id)."""
    out = np.full(valid.shape[0], -1, dtype=np.int64)
    pairs = sorted(
        ((float(score[i, j]), int(i), int(j)) for i, j in zip(*np.nonzero(valid), strict=True)),
        key=lambda p: (-p[0], int(det[p[1]]), ids[p[2]]),
    )
    used: set[int] = set()
    for _, i, j in pairs:
        if out[i] < 0 and j not in used:
            out[i] = j
            used.add(j)
    return out


def _finish(block: _Block, valid: np.ndarray) -> None:
    """Mark the valid pairs the assignment did not take as LOST."""
    lost = valid.copy()
    hit = block.assigned >= 0
    lost[np.flatnonzero(hit), block.assigned[hit]] = False
    block.gate[lost] = AssocGate.LOST


# ---- stage 1 ---------------------------------------------------------------------------------------------
def _stage1(
    fr: _FrameGeom, fin: FrameInput, role: Role, ob: _Obs, cols: _Cols, by_det: dict[int, FrameObs]
) -> _Block:
    cfg = fr.state.cfg.assoc
    n, m = len(ob.obs), len(cols.ids)
    G = np.zeros((n, m), dtype=np.int8)
    _set_gate(G, np.broadcast_to(~cols.has_box[None, :], (n, m)), AssocGate.NO_BOX)
    iou, ov = _overlap(ob.box, ob.border, cols.box)
    if cfg.min_iou > 0.0:
        _set_gate(G, iou < cfg.min_iou, AssocGate.MIN_IOU)
    if cfg.hard_label_gate:
        sim = _alias_matrix(ob.labels, cols.dom, cfg)
        _set_gate(G, (sim < cfg.label_gate_similarity) & (ov < cfg.label_gate_overlap), AssocGate.LABEL)
    d = _dist(ob.cen, cols.wc)
    tau = np.broadcast_to(cols.tau[None, :], (n, m))
    rb = _recent_boxes(fr, cols, fin.frame)
    recent = np.where(np.isnan(rb[:, 0])[None, :], np.nan, _overlap(ob.box, ob.border, rb)[1])
    o_eff, tau_e = ov.copy(), tau.copy()
    rescue = np.zeros((n, m), dtype=bool)
    if cfg.continuity:
        rok = recent >= cfg.recent_min_overlap
        if role is Role.C:
            mature = cols.stable | (cols.src < len(_ANCHORED)) | (cols.obs_count >= cfg.continuity_c_min_obs)
            near = mature[None, :] & ((ov <= 0.0) | (d > tau))
            m1 = near & (ov <= 0.0) & rok
            o_eff = np.where(m1, cfg.continuity_c_overlap_w * recent, o_eff)
            boost = np.concatenate([np.asarray(cfg.continuity_c_source_boost, dtype=np.float64), np.zeros(3)])
            boost = boost[cols.src]
            b = np.where(near & (o_eff > 0.0), boost[None, :], 0.0)
            b = b + np.where(
                near & rok, cfg.continuity_c_tau_boost * np.minimum(1.0, np.nan_to_num(recent)), 0.0
            )
            tau_e = np.where(near, tau * (1.0 + b), tau)
            rescue = near & (m1 | (b > 0.0))
        else:
            m1 = (ov <= 0.0) & (cols.obs_count >= cfg.recent_min_obs)[None, :] & rok
            o_eff = np.where(m1, recent, o_eff)
            rescue = m1
    if cfg.require_overlap:
        _set_gate(G, o_eff <= 0.0, AssocGate.OVERLAP)
    _set_gate(G, d > tau_e, AssocGate.DISTANCE)

    D = np.maximum(0.0, 1.0 - d / tau_e)
    L = _label_matrix(ob, cols, cfg)
    T = _subtype_matrix(ob, cols, cfg)
    par = _parent_terms(fr, role, ob, cols, by_det)
    S = (
        cfg.w_overlap * o_eff
        + cfg.w_dist * D
        + cfg.w_label * L
        + cfg.w_subtype * T
        + cfg.w_parent * par.c_par
        - cfg.w_penalty * par.pen
    )
    if cfg.parent_conflict:
        softened = (role is Role.U) & rescue & par.soft[None, :]
        _set_gate(G, par.flag & (par.c_par < cfg.parent_conflict_thr1) & ~softened, AssocGate.PARENT_CONFLICT)
    valid = G == AssocGate.PASSED

    adjust = np.zeros((n, m))
    if role is Role.C and cfg.carrier_rerank:
        adjust -= _carrier_rerank(cols, valid, recent, cfg)
    if cfg.multi_anchor_assist:
        adjust += _multi_anchor_bonus(ob, cols, valid, cfg)
    S = S + adjust

    assigned = _hungarian(valid, S)
    reached_geo = (G != AssocGate.NO_BOX) & (G != AssocGate.NO_CENTROID)
    reached_d = reached_geo & (G != AssocGate.MIN_IOU) & (G != AssocGate.LABEL)
    reached_t = reached_d & (G != AssocGate.OVERLAP) & (G != AssocGate.DISTANCE)
    nan = np.nan
    block = _Block(
        role=role,
        stage=1,
        ob=ob,
        rows=np.arange(n),
        ids=cols.ids,
        gate=G,
        overlap=np.where(reached_d, o_eff, np.where(reached_geo, ov, nan)),
        dist=np.where(reached_d, d, nan),
        tau=np.where(reached_d, tau_e, nan),
        D=np.where(reached_t, D, nan),
        L=np.where(reached_t, L, nan),
        T=np.where(reached_t, T, nan),
        C=np.where(reached_t, par.c_par, nan),
        P=np.where(reached_t, par.pen, nan),
        adjust=np.where(valid, adjust, nan),
        score=np.where(valid, S, nan),
        assigned=assigned,
        competes=np.broadcast_to(cols.has_box[None, :], (n, m)).copy(),
    )
    _finish(block, valid)
    return block


def _carrier_rerank(cols: _Cols, valid: np.ndarray, recent: np.ndarray, cfg: AssocConfig) -> np.ndarray:
    """Penalty of the carrier geometry-confidence re-rank (mapper.md §5.3, post-hoc)."""
    n, m = valid.shape
    pen = np.zeros((n, m))
    rows = valid.sum(axis=1) >= 2
    if not rows.any():
        return pen
    base = np.asarray(cfg.carrier_rerank_base, dtype=np.float64)[cols.src]
    nsup = [e.nsup for e in cols.entries]
    node = (
        base
        + cfg.carrier_rerank_obs_w * np.minimum(cols.obs_count, 4) / 4.0
        + cfg.carrier_rerank_support_w * np.minimum(np.array(nsup), 3) / 3.0
        + cfg.carrier_rerank_stable_w * cols.stable
    )
    conf = np.clip(
        node[None, :] + cfg.carrier_rerank_recent_w * np.minimum(1.0, np.nan_to_num(recent)), 0.0, 1.0
    )
    best = np.where(valid, conf, -np.inf).max(axis=1, keepdims=True)
    pays = (~cols.stable) | (cols.obs_count <= cfg.carrier_rerank_mature_obs)
    pen = np.where(valid & rows[:, None] & pays[None, :], cfg.carrier_rerank_w * (best - conf), 0.0)
    return pen


def _multi_anchor_bonus(ob: _Obs, cols: _Cols, valid: np.ndarray, cfg: AssocConfig) -> np.ndarray:
    """Bonus of stable nodes with a weak primary anchor from their auxiliary anchors (mapper.md §5.3)."""
    n, m = valid.shape
    out = np.zeros((n, m))
    wq, wp, wv = cfg.multi_anchor_support_w
    for j, e in enumerate(cols.entries):
        if not e.aux or not valid[:, j].any():
            continue
        best = np.zeros(n)
        for quality, n_points, view, border, depth in e.aux:
            sup = (
                wq * quality
                + wp * min(1.0, n_points / cfg.multi_anchor_points_ref)
                + wv * min(1.0, view / cfg.multi_anchor_view_ref)
            )
            s = np.full(n, sup)
            s = np.where(ob.border & (not border), s * cfg.multi_anchor_border_factor, s)
            s = np.where(
                np.abs(ob.depth - depth) > cfg.multi_anchor_depth_m, s * cfg.multi_anchor_depth_factor, s
            )
            best = np.maximum(best, s)
        out[:, j] = np.where(valid[:, j], cfg.multi_anchor_max * np.clip(best, 0.0, 1.0), 0.0)
    return out


# ---- stage 2 ---------------------------------------------------------------------------------------------
def _stage2(
    fr: _FrameGeom,
    role: Role,
    ob: _Obs,
    rows: np.ndarray,
    taken: set[str],
    by_det: dict[int, FrameObs],
) -> _Block | None:
    cfg = fr.state.cfg.assoc
    cap = cfg.stage2_cap.get(role)
    if not fr.role_slots(role, visible=False).size:
        return None
    sub = _Obs(
        fos=[ob.fos[i] for i in rows],
        obs=[ob.obs[i] for i in rows],
        det=ob.det[rows],
        box=ob.box[rows],
        border=ob.border[rows],
        cen=ob.cen[rows],
        depth=ob.depth[rows],
        labels=[ob.labels[i] for i in rows],
        sub=[ob.sub[i] for i in rows],
        sub_ok=ob.sub_ok[rows],
    )
    tree, pool = fr.tree()
    hits = tree.query_ball_point(sub.cen, r=cap * (1.0 + 1e-6) + 1e-9)
    near = np.array(sorted({int(pool[k]) for h in hits for k in h}), dtype=np.int64)
    near = near[fr.idx.role[near] == _ROLE_CODE[role]]
    # membership by the same arithmetic as the gate, not by the tree's rounding
    found = near[(_dist(sub.cen, fr.wc[near]) <= cap).any(axis=0)] if near.size else near
    if not found.size:
        return None
    cols = _cols(fr, fr.sort_slots(found))
    n, m = len(rows), len(cols.ids)
    G = np.zeros((n, m), dtype=np.int8)
    newborn = (cols.obs_count <= cfg.stage2_newborn_obs.get(role)) | (cols.diag <= 0.0) | ~cols.has_box
    cand = newborn & np.array([i not in taken for i in cols.ids], dtype=bool)
    _set_gate(G, np.broadcast_to(~cand[None, :], (n, m)), AssocGate.NOT_CANDIDATE)
    _, ov = _overlap(sub.box, sub.border, cols.box)
    if cfg.hard_label_gate:
        sim = _alias_matrix(sub.labels, cols.dom, cfg)
        _set_gate(G, (sim < cfg.label_gate_similarity) & (ov < cfg.label_gate_overlap), AssocGate.LABEL)
    d = _dist(sub.cen, cols.wc)
    tau_b = np.maximum(1e-6, np.minimum(cfg.stage2_factor * cols.tau, cap))
    tau = np.broadcast_to(tau_b[None, :], (n, m))
    _set_gate(G, d > tau, AssocGate.DISTANCE)
    D = np.maximum(0.0, 1.0 - d / tau)
    L = _label_matrix(sub, cols, cfg)
    T = _subtype_matrix(sub, cols, cfg)
    par = _parent_terms(fr, role, sub, cols, by_det)
    S = (
        cfg.stage2_w_dist * D
        + cfg.stage2_w_label * L
        + cfg.stage2_w_subtype * T
        + cfg.stage2_w_parent * par.c_par
        - cfg.stage2_w_penalty * par.pen
    )
    if cfg.parent_conflict:
        _set_gate(G, par.flag & (par.c_par < cfg.parent_conflict_thr2), AssocGate.PARENT_CONFLICT)
    valid = G == AssocGate.PASSED
    assigned = _hungarian(valid, S)
    reached_o = G != AssocGate.NOT_CANDIDATE
    reached_d = reached_o & (G != AssocGate.LABEL)
    reached_t = reached_d & (G != AssocGate.DISTANCE)
    nan = np.nan
    block = _Block(
        role=role,
        stage=2,
        ob=ob,
        rows=rows,
        ids=cols.ids,
        gate=G,
        overlap=np.where(reached_o, ov, nan),
        dist=np.where(reached_d, d, nan),
        tau=np.where(reached_d, tau, nan),
        D=np.where(reached_t, D, nan),
        L=np.where(reached_t, L, nan),
        T=np.where(reached_t, T, nan),
        C=np.where(reached_t, par.c_par, nan),
        P=np.where(reached_t, par.pen, nan),
        adjust=np.where(valid, 0.0, nan),
        score=np.where(valid, S, nan),
        assigned=assigned,
        competes=cand[None, :] & (d <= cap),
    )
    _finish(block, valid)
    return block


# ---- openfungraph mode -----------------------------------------------------------------------------------
def _box_intersection(lo_a: np.ndarray, hi_a: np.ndarray, lo_b: np.ndarray, hi_b: np.ndarray) -> np.ndarray:
    """Intersection volumes n×m of axis-aligned boxes."""
    ext = np.minimum(hi_a[:, None], hi_b[None]) - np.maximum(lo_a[:, None], lo_b[None])
    return np.clip(ext, 0.0, None).prod(axis=2).reshape(len(lo_a), len(lo_b))


def _ofg(fr: _FrameGeom, role: Role, ob: _Obs) -> _Block:
    """World-frame 3D-box fusion with label similarity, greedy (the "w/o node stabilisation" ablation)."""
    cfg = fr.state.cfg.assoc
    idx = fr.idx
    n = len(ob.obs)
    lo_o = np.array([np.asarray(fo.box_min_world, dtype=np.float64) for fo in ob.fos]).reshape(-1, 3)
    hi_o = np.array([np.asarray(fo.box_max_world, dtype=np.float64) for fo in ob.fos]).reshape(-1, 3)
    pool = np.flatnonzero((idx.role == _ROLE_CODE[role]) & idx.has_ema)
    found: list[int] = []
    if pool.size:
        lo_n, hi_n = idx.ema_lo[pool], idx.ema_hi[pool]
        half_n = 0.5 * np.sqrt(((hi_n - lo_n) ** 2).sum(axis=1))
        half_o = 0.5 * np.sqrt(((hi_o - lo_o) ** 2).sum(axis=1))
        # two boxes can only intersect when their centres are within the sum of their half-diagonals
        tree = cKDTree(0.5 * (lo_n + hi_n))
        hits = tree.query_ball_point(
            0.5 * (lo_o + hi_o), r=(half_o + float(half_n.max())) * (1.0 + 1e-6) + 1e-9
        )
        found = sorted({int(pool[k]) for h in hits for k in h})
    near = np.array(found, dtype=np.int64)
    inter = _box_intersection(lo_o, hi_o, idx.ema_lo[near], idx.ema_hi[near])
    # columns: the nodes whose world box meets some observation's box
    slots = fr.sort_slots(near[(inter > 0.0).any(axis=0)])
    cols = _cols(fr, slots, boxes=False)
    m = len(cols.ids)
    lo_n, hi_n = idx.ema_lo[slots], idx.ema_hi[slots]
    inter = _box_intersection(lo_o, hi_o, lo_n, hi_n)
    vol_o = np.clip(hi_o - lo_o, 0.0, None).prod(axis=1)
    vol_n = np.clip(hi_n - lo_n, 0.0, None).prod(axis=1)
    small = np.minimum(vol_o[:, None], vol_n[None, :])
    with np.errstate(divide="ignore", invalid="ignore"):
        ov3 = np.where(small > 0.0, inter / small, 0.0).reshape(n, m)
    sim = _alias_matrix(ob.labels, cols.dom, cfg)
    G = np.zeros((n, m), dtype=np.int8)
    _set_gate(G, sim < cfg.ofg_min_label_sim, AssocGate.LABEL)
    _set_gate(G, ov3 < cfg.ofg_min_overlap, AssocGate.OVERLAP)
    valid = G == AssocGate.PASSED
    S = ov3 + sim
    nan = np.full((n, m), np.nan)
    block = _Block(
        role=role,
        stage=1,
        ob=ob,
        rows=np.arange(n),
        ids=cols.ids,
        gate=G,
        overlap=ov3,
        dist=nan,
        tau=nan,
        D=nan,
        L=sim,
        T=nan,
        C=nan,
        P=nan,
        adjust=nan,
        score=np.where(valid, S, np.nan),
        assigned=_greedy(valid, S, ob.det, cols.ids),
        competes=ov3 > 0.0,
    )
    _finish(block, valid)
    return block


# ---- the frame -------------------------------------------------------------------------------------------
@dataclass
class _Decision:
    node_id: str = ""
    stage: int = 0
    score: float = math.nan
    runner_up: str = ""
    runner_up_score: float = math.nan
    competitors: list[list[str]] = field(default_factory=list)  # sorted node ids, per stage
    gates: list[tuple[int, int, AssocGate]] = field(default_factory=list)  # (rank, -stage, gate)
    lost: list[tuple[int, float, str]] = field(default_factory=list)  # (stage, score, node) valid losers


_RANK = np.array([_GATE_RANK[AssocGate(c)] for c in range(len(AssocGate))], dtype=np.int64)


def _collect(block: _Block, decisions: dict[int, _Decision]) -> None:
    ids, G, S = block.ids, block.gate, block.score
    valid = (G == AssocGate.LOST) | (G == AssocGate.PASSED)
    best = _RANK[G].argmax(axis=1) if ids else None
    assigned = block.assigned
    # a row's runner-up: its best valid pair other than the assigned one, ties to the smaller node id
    # (columns are in node-id order, and argmax keeps the first of equal maxima)
    rest = valid.copy()
    hit = np.flatnonzero(assigned >= 0)
    rest[hit, assigned[hit]] = False
    has_ru = rest.any(axis=1)
    ru = np.where(rest, S, -np.inf).argmax(axis=1) if ids else None
    exact = bool(np.isfinite(S[rest]).all())
    shared: dict[bytes, list[str]] = {}  # rows with the same competitors share one list
    competes = block.competes
    for r, i in enumerate(block.rows.tolist()):
        dec = decisions[int(block.ob.det[i])]
        key = competes[r].tobytes()
        comp = shared.get(key)
        if comp is None:
            comp = shared[key] = [ids[j] for j in np.flatnonzero(competes[r]).tolist()]
        dec.competitors.append(comp)
        if best is not None:
            g = AssocGate(int(G[r, best[r]]))
            dec.gates.append((_GATE_RANK[g], -block.stage, g))
        a = int(assigned[r])
        if not has_ru[r]:
            j0 = -1
        elif exact and ru is not None:
            j0 = int(ru[r])
        else:
            j0 = min(np.flatnonzero(rest[r]).tolist(), key=lambda j: (-float(S[r, j]), ids[j]))
        if a >= 0:
            dec.node_id, dec.stage, dec.score = ids[a], block.stage, float(S[r, a])
            if j0 >= 0:
                dec.runner_up, dec.runner_up_score = ids[j0], float(S[r, j0])
        elif j0 >= 0:
            dec.lost.append((block.stage, float(S[r, j0]), ids[j0]))


def _run(
    state: MapState, fin: FrameInput, idx: _GeomIndex, fos: list[FrameObs], *, check: bool
) -> tuple[dict[int, _Decision], list[_Block]]:
    cfg = state.cfg.assoc
    fr = _FrameGeom(state, fin, idx, check=check)
    by_det = {int(_obs(fo).det_id): fo for fo in fos}
    decisions = {int(_obs(fo).det_id): _Decision() for fo in fos}
    blocks: list[_Block] = []
    for role in _ROLES:
        rfos = [fo for fo in fos if _obs(fo).role is role]
        if not rfos:
            continue
        ob = _obs_set(rfos)
        if cfg.mode is AssocMode.OPENFUNGRAPH:
            b1 = _ofg(fr, role, ob)
            blocks.append(b1)
            _collect(b1, decisions)
            continue
        surv = fr.role_slots(role, visible=True)
        # beyond the largest possible τ a pair can only fail the distance gate: such nodes stay out of
        # the matrices, but as projectable candidates they still enter the ledger
        near = _within(fr, ob.cen, surv, _reach(role, cfg))
        if cfg.ledger_all_projectable and not near.all():
            rest = surv[~near]
            far = sorted(map(idx.ids.__getitem__, rest[~np.isnan(fr.boxes(rest)[:, 0])].tolist()))
            for fo in rfos:
                decisions[int(_obs(fo).det_id)].competitors.append(far)
        cols = _cols(fr, fr.sort_slots(surv[near]))
        b1 = _stage1(fr, fin, role, ob, cols, by_det)
        blocks.append(b1)
        _collect(b1, decisions)
        left = np.flatnonzero(b1.assigned < 0)
        if cfg.stage2 and left.size:
            taken = {cols.ids[j] for j in b1.assigned.tolist() if j >= 0}
            b2 = _stage2(fr, role, ob, left, taken, by_det)
            if b2 is not None:
                blocks.append(b2)
                _collect(b2, decisions)
    return decisions, blocks


_TREE_MIN = 2048  # below this many nodes the dense distance matrix is cheaper than a k-d tree query


def _within(fr: _FrameGeom, cen: np.ndarray, slots: np.ndarray, reach: float) -> np.ndarray:
    """Which of the index rows ``slots`` have a predicted centroid within ``reach`` of a point of ``cen``.

    The dense test ``(_dist(cen, wc) <= reach).any(axis=0)``; on a large map the frame's k-d tree
    (:meth:`_FrameGeom.tree`) first narrows the rows to those within a slightly larger radius, and the
    dense test runs on them alone (the same arithmetic per pair, so the same answer).
    """
    wc = fr.wc
    if slots.size < _TREE_MIN or not np.isfinite(cen).all() or not np.isfinite(wc[fr.live]).all():
        return (_dist(cen, wc[slots]) <= reach).any(axis=0)
    tree, pool = fr.tree()
    cand = np.zeros(fr.idx.cap, dtype=bool)
    for hit in tree.query_ball_point(cen, r=reach * (1.0 + 1e-6) + 1e-9):
        cand[pool[hit]] = True
    out = cand[slots]
    k = np.flatnonzero(out)
    if k.size:
        out[k] = (_dist(cen, wc[slots[k]]) <= reach).any(axis=0)
    return out


def _reach(role: Role, cfg: AssocConfig) -> float:
    """The largest τ a stage-1 pair of this role can have (τ_max, grown by the carrier continuity boost)."""
    boost = 0.0
    if cfg.continuity and role is Role.C:
        boost = max(cfg.continuity_c_source_boost) + cfg.continuity_c_tau_boost
    return cfg.tau_max.get(role) * (1.0 + boost) * (1.0 + 1e-9)


def _reason(dec: _Decision) -> str:
    if dec.node_id:
        return f"stage{dec.stage}"
    if not dec.gates:
        return "no_candidate"
    return max(dec.gates)[2].name.lower()


def associate(state: MapState, fin: FrameInput, rec: FrameRecords) -> None:
    """Associate the frame's observations with the persistent nodes and update the nodes.

    Matching is role-wise (objects, carriers and units only against nodes of their own role). In
    ``functional`` mode: stage 1 over the projectable nodes (mapper.md §5.3, one Hungarian per role),
    stage 2 over the leftovers and the newborn-like nodes within the role's τ_b cap (§5.6); in
    ``openfungraph`` mode: greedy world-box fusion. Every observation left unmatched is born as a node
    with a lineage id; then every observation updates its node (:func:`fslam.map.observe.update_track`).

    Sets ``fo.node_id`` of each observation and ``state.frame_matches`` (cleared first), counts the
    competition ledger (§5.7: every other same-role candidate of an observation — projectable in
    stage 1, newborn-like within the cap in stage 2, box-overlapping in openfungraph mode — against its
    final node), and appends to ``rec`` one :class:`~fslam.msgs.AssociationBlock` per role and stage
    (when ``map.log_association``), one :class:`~fslam.msgs.AssociationRecord` per observation and a
    birth :class:`~fslam.msgs.NodeEvent` per new node.

    Block columns are, in stage 1, the same-role nodes whose bounding sphere meets the view frustum and
    whose predicted centroid lies within the role's largest possible τ of one of the role's
    observations; in stage 2 the nodes within the role's τ_b cap of a leftover observation; in
    openfungraph mode the nodes whose world box meets an observation's. Every other node fails
    ``NO_BOX`` or ``DISTANCE`` by construction (so a birth's reason is taken over the columns).
    """
    fos = sorted(fin.observations, key=lambda fo: int(_obs(fo).det_id))
    state.frame_matches.clear()
    idx = _index(state)
    try:
        decisions, blocks = _run(state, fin, idx, fos, check=True)
    except _StaleIndexError:
        state.assoc_index = None
        idx = _index(state)
        decisions, blocks = _run(state, fin, idx, fos, check=False)

    if state.cfg.log_association:
        rec.assoc_blocks.extend(b.message() for b in blocks)
    ledger = state.competition
    unions: dict[tuple[int, ...], tuple[list[str], np.ndarray]] = {}  # observations sharing competitors
    for fo in fos:
        o = _obs(fo)
        det = int(o.det_id)
        dec = decisions[det]
        reason = _reason(dec)
        if dec.node_id:
            track = state.nodes[dec.node_id]
            outcome = AssociationOutcome.MATCHED
            ru, ru_score = dec.runner_up, dec.runner_up_score
        else:
            track = birth(state, fo, fin)
            outcome = AssociationOutcome.NEW
            lost = sorted(dec.lost, key=lambda x: (x[0], -x[1], x[2]))
            ru, ru_score = (lost[0][2], lost[0][1]) if lost else ("", math.nan)
            rec.node_events.append(
                NodeEvent(
                    node_id=track.node_id,
                    kind=NodeEventKind.BIRTH,
                    reason=f"unmatched: {reason}",
                    det_id=det,
                    kf_id=-1,
                    other="",
                    label=track.label,
                    role=track.role,
                )
            )
        fo.node_id = track.node_id
        state.frame_matches[det] = track.node_id
        update_track(state, track, fo, fin)
        rec.assoc_records.append(
            AssociationRecord(
                det_id=det,
                role=o.role,
                label=o.label,
                outcome=outcome,
                node_id=track.node_id,
                stage=dec.stage,
                score=dec.score,
                runner_up=ru,
                runner_up_score=ru_score,
                reason=reason,
            )
        )
        # MapState.note_competition, batched: one count per unordered pair and observation, in key order
        key = tuple(map(id, dec.competitors))  # the lists live until the frame ends: ids are unique
        hit = unions.get(key)
        if hit is None:
            comp = dec.competitors
            others = comp[0] if len(comp) == 1 else sorted(set().union(*comp))
            hit = unions[key] = (others, ledger.codes(others))
        ledger.bump_node(track.node_id, *hit)
    idx.dirty.update(state.frame_matches.values())
