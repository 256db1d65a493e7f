"""The node geometry life cycle at keyframes: anchor candidate → provisional → stable (paper Eq. 2).

Runs once per keyframe, for the nodes matched in that keyframe's own frame, in the order of the
reference's ``commit_keyframe`` (mapper.md §1, steps 2–4):

1. a second EMA update of the node's world box (the first is association's, per frame);
2. anchor-candidate selection by the paper's lexicographic key Q_view = (not border, q, |P|) (§6.1),
   with the reference's freeze of a non-stable candidate once provisional support has started
   (``AnchorConfig.freeze_candidate``), so C and U effectively anchor at their first keyframe;
3. pre-stable accumulation in the candidate keyframe's frame (§6.2), promotion to a stable anchor after
   the border rules, quality minima, keyframe support and the two world-geometry checks (§6.3), and
   fusion of later keyframes into the stable geometry (§6.4) behind the acceptance tests (§6.5);
4. for stable nodes, auxiliary anchors and re-anchoring (§6.7; both safeguards, on by default).

Node geometry is always stored in the camera frame of a keyframe and read out through the *current*
pose of that keyframe (:meth:`fslam.map.nodes.KeyframePoses.T_world_kf`), so a back-end correction of
an anchor keyframe moves the node's world geometry exactly as it moves the keyframe. Observations of
other keyframes are brought into the anchor frame through the current poses as well: the reference
re-derives them from the frame's tracking-time pose (mapper.md §17.3), which would mix pre- and
post-optimisation poses.

With ``AnchorConfig.stabilization`` off (the ablation "w/o node stabilization") nodes never get
anchors: this module only runs the world-box EMA (and records ``last_seen_kf``), so every node keeps
the world-frame geometry fused at tracking-time poses.

Every decision a person might question is a :class:`~fslam.msgs.NodeEvent` in ``rec.node_events``.
Refusals of provisional support are counted in ``NodeTrack.reject_counts`` only, to keep the log small.
"""

from __future__ import annotations

from typing import cast

import numpy as np

from fslam.map.config import AnchorConfig
from fslam.map.errors import MapError
from fslam.map.nodes import AnchorGeom, FrameObs, NodeTrack, box_corners, transform
from fslam.map.state import FrameInput, FrameRecords, MapState
from fslam.msgs import CameraIntrinsics, NodeEvent, NodeEventKind, NodeObservation, Role

__all__ = [
    "acceptance_failure",
    "commit_keyframe_geometry",
    "downsample_local",
    "observation_quality",
    "reanchor_composite",
]

_DEFAULT = AnchorConfig()


# ---- public helpers ---------------------------------------------------------------------------------
def observation_quality(
    n_points: int, view_score: float, border: bool, *, cfg: AnchorConfig = _DEFAULT
) -> float:
    """The observation quality score of mapper.md §6.5.

    0.50·min(1, |P|/128) + 0.35·min(1, q/0.25) + 0.15·[not border] with the default weights.

    Args:
        n_points: Support point count |P|.
        view_score: View score q.
        border: The observation touches the image border.
        cfg: Where the weights and saturation points come from.
    """
    return (
        cfg.quality_w_points * min(1.0, float(n_points) / cfg.quality_points_norm)
        + cfg.quality_w_view * min(1.0, float(view_score) / cfg.quality_view_norm)
        + cfg.quality_w_border * (0.0 if border else 1.0)
    )


def reanchor_composite(geom: AnchorGeom, *, cfg: AnchorConfig = _DEFAULT) -> float:
    """The re-anchoring composite score of an anchor's own view (mapper.md §6.7), in [0, 1].

    clamp(q − 0.15·[border] + 0.10·min(1, view/0.3) + 0.10·min(1, points/200)), where q is the
    observation quality of the view's statistics (not the fused geometry's running maximum).
    """
    q = observation_quality(geom.n_points, geom.view_score, geom.border, cfg=cfg)
    s = (
        q
        - cfg.reanchor_border_penalty * (1.0 if geom.border else 0.0)
        + cfg.reanchor_view_w * min(1.0, geom.view_score / cfg.reanchor_view_norm)
        + cfg.reanchor_points_w * min(1.0, geom.n_points / cfg.reanchor_points_norm)
    )
    return min(1.0, max(0.0, s))


def downsample_local(points: np.ndarray, max_points: int, voxel_m: float) -> np.ndarray:
    """Decimate a local point set to at most ``max_points`` points (mapper.md §6.6).

    Only a set larger than ``max_points`` is touched: it is sorted lexicographically (x, then y, then
    z), the first point of every ``voxel_m`` voxel (rounded voxel index) is kept, and if more than
    ``max_points`` remain, ``max_points`` of them are picked at evenly spaced indices. Points are
    never averaged, so every output point is an input point.

    Args:
        points: N×3 points.
        max_points: The cap.
        voxel_m: Voxel size in metres (0 skips the voxel step).

    Returns:
        An M×3 float64 array, M ≤ max(N, max_points) and M ≤ max_points when N > max_points.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) <= max_points:
        return p.copy()
    order = np.argsort(p[:, 0], kind="stable")
    if np.any(np.diff(p[order, 0]) == 0.0):
        # ties in x: y and z decide (without ties the x order already is the lexicographic order)
        order = np.lexsort((p[:, 2], p[:, 1], p[:, 0]))
    p = p[order]
    if voxel_m > 0.0:
        p = p[_first_per_voxel(np.round(p / voxel_m).astype(np.int64))]
    if len(p) > max_points:
        p = p[np.linspace(0, len(p) - 1, max_points).astype(np.int64)]
    return p


def _first_per_voxel(keys: np.ndarray) -> np.ndarray:
    """Sorted indices of the first row of every distinct N×3 integer key."""
    lo = keys.min(axis=0)
    span = keys.max(axis=0) - lo + 1
    if float(span[0]) * float(span[1]) * float(span[2]) < 2.0**62:
        # one int64 per voxel: a 1-D unique is much faster than ``np.unique(axis=0)``
        k = keys - lo
        packed = (k[:, 0] * span[1] + k[:, 1]) * span[2] + k[:, 2]
        _, first = np.unique(packed, return_index=True)
    else:
        _, first = np.unique(keys, axis=0, return_index=True)
    return np.sort(first)


def acceptance_failure(ref: AnchorGeom, obs: AnchorGeom, role: Role, cfg: AnchorConfig) -> str:
    """The first acceptance test (mapper.md §6.5) an observation fails against a reference, or ''.

    Both geometries must be expressed in the same keyframe frame. The tests, in order: quality (a
    border view is allowed only for carriers), centre/scale, centroid, and box overlap-or-near.

    Args:
        ref: The provisional, candidate or fused geometry.
        obs: The observation, expressed in ``ref``'s frame.
        role: The node's role.
        cfg: The anchor config.

    Returns:
        '' when accepted, else ``<test>: <numbers>``.
    """
    if obs.border and role is not Role.C:
        return f"border: a border-touched view of a {role.value} node"
    if obs.n_points < cfg.min_points or obs.view_score < cfg.min_view_score:
        return (
            f"quality: points={obs.n_points} (min {cfg.min_points}) "
            f"view={obs.view_score:.4f} (min {cfg.min_view_score:.4f})"
        )
    s_ref = float(np.linalg.norm(ref.extent()))
    s_obs = float(np.linalg.norm(obs.extent()))
    big, small = max(s_ref, s_obs), min(s_ref, s_obs)
    d_centre = float(np.linalg.norm(0.5 * (obs.box_min + obs.box_max) - 0.5 * (ref.box_min + ref.box_max)))
    gate = max(cfg.accept_center_min_m, cfg.accept_center_scale * big)
    if d_centre > gate:
        return f"center: d={d_centre:.4f} > {gate:.4f} m"
    ratio = big / small if small > 0.0 else (1.0 if big == 0.0 else float("inf"))
    if ratio > cfg.accept_scale_ratio:
        return f"scale: ratio={ratio:.3f} > {cfg.accept_scale_ratio:.3f}"
    d_centroid = float(np.linalg.norm(obs.centroid - ref.centroid))
    gate = max(
        cfg.accept_centroid_min_m,
        cfg.accept_centroid_scale * max(s_ref, cfg.accept_centroid_extent_floor_m),
    )
    if d_centroid > gate:
        return f"centroid: d={d_centroid:.4f} > {gate:.4f} m"
    intersects = bool(np.all(obs.box_min <= ref.box_max) and np.all(obs.box_max >= ref.box_min))
    if not intersects:
        margin = cfg.accept_box_expand * np.maximum(ref.extent(), obs.extent())
        near = bool(
            np.all(obs.box_min >= ref.box_min - margin) and np.all(obs.box_max <= ref.box_max + margin)
        )
        if not near:
            return "box: the boxes neither intersect nor lie within the expanded reference box"
    return ""


# ---- the keyframe commit --------------------------------------------------------------------------
def commit_keyframe_geometry(state: MapState, fin: FrameInput, rec: FrameRecords) -> None:
    """The geometry part of the keyframe commit (mapper.md §1 ``commit_keyframe`` steps 2–4, §6).

    For every node matched in the keyframe's frame (the observations' ``node_id``), in detection
    order: the second world-box EMA, then — when node stabilisation is on — candidate selection,
    provisional accumulation, promotion and fusion, and auxiliary anchors and re-anchoring for stable
    nodes. Mutates the nodes of ``state`` and appends the decisions to ``rec.node_events``.

    Args:
        state: The mapper state; ``state.poses`` must hold the new keyframe.
        fin: The keyframe's frame input (``fin.new_kf_id`` ≥ 0).
        rec: The frame's records.

    Raises:
        MapError: ``fin`` is not a keyframe.
    """
    kf = fin.new_kf_id
    if kf < 0:
        raise MapError(f"map, frame {fin.frame}: keyframe geometry committed on a frame that is no keyframe")
    cfg = state.cfg.anchor
    seen: set[str] = set()
    for fo in fin.observations:
        node = state.nodes.get(fo.node_id) if fo.node_id else None
        if node is None or node.node_id in seen:
            continue
        seen.add(node.node_id)
        _ema_world_box(node, fo, cfg.ema_alpha)
        node.last_seen_kf = kf
        if not cfg.stabilization:
            continue
        here = _obs_geom(state, fin, fo, kf)
        if not node.stable:
            _consider_candidate(node, here, cfg, rec)
            _consider_provisional(state, fin, fo, node, cfg, rec)
            _maybe_promote(state, node, here, cfg, rec)
        if node.stable:
            _fuse(state, fin, fo, node, here, cfg, rec)
            if cfg.aux_anchors:
                _consider_aux(node, here, cfg, rec)
                if cfg.reanchor:
                    _maybe_reanchor(state, node, kf, cfg, rec)


# ---- steps -----------------------------------------------------------------------------------------
def _ema_world_box(node: NodeTrack, fo: FrameObs, alpha: float) -> None:
    lo = np.asarray(fo.box_min_world, dtype=np.float64)
    hi = np.asarray(fo.box_max_world, dtype=np.float64)
    if node.box_min_world_est is None or node.box_max_world_est is None:
        node.box_min_world_est, node.box_max_world_est = lo.copy(), hi.copy()
    else:
        node.box_min_world_est = (1.0 - alpha) * node.box_min_world_est + alpha * lo
        node.box_max_world_est = (1.0 - alpha) * node.box_max_world_est + alpha * hi
    node.diag_world_est = float(np.linalg.norm(node.box_max_world_est - node.box_min_world_est))


def _view_key(g: AnchorGeom) -> tuple[bool, float, int]:
    return (not g.border, g.view_score, g.n_points)


def _fmt_key(g: AnchorGeom) -> str:
    return f"(not_border={not g.border}, q={g.view_score:.4f}, |P|={g.n_points})"


def _consider_candidate(node: NodeTrack, obs: AnchorGeom, cfg: AnchorConfig, rec: FrameRecords) -> None:
    """§6.1: replace the candidate when the view is lexicographically better (unless frozen)."""
    cur = node.candidate
    if cfg.freeze_candidate and node.provisional is not None:
        return
    if cur is not None and _view_key(obs) <= _view_key(cur):
        return
    node.candidate = obs.copy()
    node.provisional = None
    reason = "first" if cur is None else f"{_fmt_key(obs)} beats {_fmt_key(cur)} of kf {cur.kf_id}"
    _event(rec, node, NodeEventKind.CANDIDATE, reason, obs.det_id, obs.kf_id)


def _consider_provisional(
    state: MapState, fin: FrameInput, fo: FrameObs, node: NodeTrack, cfg: AnchorConfig, rec: FrameRecords
) -> None:
    """§6.2: support the candidate from a later keyframe, accumulating geometry for C and U."""
    cand = node.candidate
    kf = fin.new_kf_id
    if cand is None or cand.kf_id not in state.poses:
        return
    accumulate = cfg.accumulates(node.role)
    if accumulate and node.provisional is None:
        node.provisional = cand.copy()
        node.provisional.support_kfs = [cand.kf_id]
    prov = node.provisional if accumulate else None
    if kf in (prov.support_kfs if prov is not None else cand.support_kfs):
        return
    local = _obs_geom(state, fin, fo, cand.kf_id)
    why = acceptance_failure(prov if prov is not None else cand, local, node.role, cfg)
    if why:
        _count(node, "provisional_" + why.split(":", 1)[0])
        return
    if kf not in cand.support_kfs:
        cand.support_kfs.append(kf)
    if prov is not None:
        _merge_points(prov, local, cfg)
        prov.view_score = max(prov.view_score, local.view_score)
        prov.n_points = max(prov.n_points, local.n_points)
        prov.border = prov.border and local.border
        prov.quality = max(prov.quality, local.quality)
        prov.support_kfs.append(kf)
        reason = f"accumulated in kf {cand.kf_id}: support={prov.support_kfs} points={len(prov.points)}"
    else:
        reason = f"supports the candidate of kf {cand.kf_id}: support={cand.support_kfs}"
    _event(rec, node, NodeEventKind.PROVISIONAL, reason, local.det_id, kf)


def _maybe_promote(
    state: MapState, node: NodeTrack, here: AnchorGeom, cfg: AnchorConfig, rec: FrameRecords
) -> None:
    """§6.3: promote the candidate (or its provisional accumulation) to the stable anchor."""
    role = node.role
    min_obs = int(cfg.min_obs.get(role))
    if node.obs_count < min_obs:
        return
    cand = node.candidate
    if cand is None:
        _refuse(rec, node, here, "no_candidate")
        return
    prov = node.provisional
    use_prov = prov is not None and len(prov.support_kfs) >= 2
    src = cast(AnchorGeom, prov) if use_prov else cand
    name = "provisional" if use_prov else "candidate"
    why = _promotion_failure(state, node, src, cand.kf_id, cfg)
    if why:
        _refuse(rec, node, here, f"{why} (source={name})")
        return
    anchor = src.copy()
    anchor.kf_id = cand.kf_id
    # the fused geometry holds at most fused_max_points; centroid and box stay those of all the support
    anchor.points = downsample_local(anchor.points, cfg.fused_max_points, cfg.fused_voxel_m)
    anchor.quality = observation_quality(src.n_points, src.view_score, src.border, cfg=cfg)
    node.anchor = anchor
    node.stable = True
    # the reference sets the fused local geometry to the source at promotion (geometry source
    # ``stable_anchor_fused`` from then on)
    node.fused = True
    reason = (
        f"source={name} support={anchor.support_kfs} points={len(anchor.points)} |P|={anchor.n_points} "
        f"view={anchor.view_score:.4f} border={anchor.border} quality={anchor.quality:.3f} obs={node.obs_count}"
    )
    _event(rec, node, NodeEventKind.PROMOTE, reason, here.det_id, anchor.kf_id)


def _promotion_failure(
    state: MapState, node: NodeTrack, src: AnchorGeom, cand_kf: int, cfg: AnchorConfig
) -> str:
    role = node.role
    if src.border:
        if role is not Role.C:
            return f"border: a border-touched source of a {role.value} node"
        if (
            node.obs_count < cfg.border_c_obs
            or src.n_points < cfg.border_c_points
            or src.view_score < cfg.border_c_view
        ):
            return (
                f"border_carrier: obs={node.obs_count} (min {cfg.border_c_obs}) |P|={src.n_points} "
                f"(min {cfg.border_c_points}) view={src.view_score:.4f} (min {cfg.border_c_view:.4f})"
            )
    if src.n_points < cfg.min_points or src.view_score < cfg.min_view_score:
        return (
            f"quality: |P|={src.n_points} (min {cfg.min_points}) "
            f"view={src.view_score:.4f} (min {cfg.min_view_score:.4f})"
        )
    min_kf = int(cfg.min_kf_support.get(role))
    if len(src.support_kfs) < min_kf:
        return f"support: {len(src.support_kfs)} < {min_kf} keyframes {src.support_kfs}"
    if cand_kf not in state.poses:
        return f"no_pose: keyframe {cand_kf} has no pose"
    T = state.poses.T_world_kf(cand_kf)
    floor = cfg.verify_diag_floor_m
    if node.box_min_world_est is not None and node.box_max_world_est is not None:
        wc = transform(T, box_corners(src.box_min, src.box_max))
        lo, hi = wc.min(axis=0), wc.max(axis=0)
        est_lo, est_hi = node.box_min_world_est, node.box_max_world_est
        d = float(np.linalg.norm(0.5 * (lo + hi) - 0.5 * (est_lo + est_hi)))
        diag = max(float(np.linalg.norm(hi - lo)), float(np.linalg.norm(est_hi - est_lo)), floor)
        gate = max(cfg.center_gate.get(role), cfg.verify_diag_scale * diag)
        if d > gate:
            return f"world_center: d={d:.4f} > {gate:.4f} m"
    if node.centroid_world_est is not None:
        c = transform(T, src.centroid.reshape(1, 3))[0]
        d = float(np.linalg.norm(c - node.centroid_world_est))
        gate = max(
            cfg.centroid_gate.get(role),
            cfg.verify_diag_scale * max(node.diag_world_est, floor),
            cfg.verify_centroid_floor_m,
        )
        if d > gate:
            return f"world_centroid: d={d:.4f} > {gate:.4f} m"
    return ""


def _fuse(
    state: MapState,
    fin: FrameInput,
    fo: FrameObs,
    node: NodeTrack,
    here: AnchorGeom,
    cfg: AnchorConfig,
    rec: FrameRecords,
) -> None:
    """§6.4: fuse this keyframe's observation into the stable geometry, in the anchor's frame."""
    a = cast(AnchorGeom, node.anchor)
    kf = fin.new_kf_id
    if kf in a.support_kfs:
        return
    if a.kf_id not in state.poses:
        _event(rec, node, NodeEventKind.FUSE_REJECT, f"no_pose: anchor kf {a.kf_id}", here.det_id, kf)
        return
    local = _obs_geom(state, fin, fo, a.kf_id)
    why = acceptance_failure(a, local, node.role, cfg)
    if why:
        _count(node, "fuse_" + why.split(":", 1)[0])
        _event(rec, node, NodeEventKind.FUSE_REJECT, why, here.det_id, kf)
        return
    _merge_points(a, local, cfg)
    a.support_kfs.append(kf)
    a.quality = max(a.quality, local.quality)
    node.fused = True
    reason = f"into kf {a.kf_id}: points={len(a.points)} support={a.support_kfs} quality={a.quality:.3f}"
    _event(rec, node, NodeEventKind.FUSE, reason, here.det_id, kf)


def _consider_aux(node: NodeTrack, obs: AnchorGeom, cfg: AnchorConfig, rec: FrameRecords) -> None:
    """§6.7: keep this keyframe's view as an auxiliary anchor (at most ``aux_budget``, by quality)."""
    a = cast(AnchorGeom, node.anchor)
    if obs.kf_id == a.kf_id or obs.n_points < cfg.aux_min_points or obs.quality < cfg.aux_min_quality:
        return
    aux = node.aux_anchors
    same = next((i for i, g in enumerate(aux) if g.kf_id == obs.kf_id), -1)
    if not aux:
        why = "first"
    elif same >= 0:
        why = "same_keyframe"
    elif obs.coverage_cell >= 0 and obs.coverage_cell not in {g.coverage_cell for g in aux}:
        why = "coverage"
    elif len(aux) < cfg.aux_budget:
        why = "budget"
    elif obs.quality > min(g.quality for g in aux) + cfg.aux_beat_margin:
        why = "beats_worst"
    else:
        return
    entry = obs.copy()
    if same >= 0:
        aux[same] = entry
    else:
        aux.append(entry)
    # stable sort: among equal qualities the earlier entries stay
    aux.sort(key=lambda g: -g.quality)
    del aux[cfg.aux_budget :]
    if not any(g is entry for g in aux):
        return
    reason = f"{why}: quality={entry.quality:.3f} cell={entry.coverage_cell} kept={[g.kf_id for g in aux]}"
    _event(rec, node, NodeEventKind.AUX_ANCHOR, reason, entry.det_id, entry.kf_id)


def _maybe_reanchor(state: MapState, node: NodeTrack, kf: int, cfg: AnchorConfig, rec: FrameRecords) -> None:
    """§6.7: move the stable geometry to a clearly better non-border auxiliary anchor."""
    a = cast(AnchorGeom, node.anchor)
    if len(a.support_kfs) < cfg.reanchor_min_support or kf - node.last_reanchor_kf < cfg.reanchor_cooldown_kf:
        return
    options = [g for g in node.aux_anchors if not g.border and g.kf_id != a.kf_id and g.kf_id in state.poses]
    if not options or a.kf_id not in state.poses:
        return
    scores = [reanchor_composite(g, cfg=cfg) for g in options]
    i = int(np.argmax(scores))
    best, s_best = options[i], scores[i]
    s_primary = reanchor_composite(a, cfg=cfg)
    if s_best < s_primary + cfg.reanchor_margin:
        return
    # through world coordinates under the current poses: old anchor frame → world → new anchor frame
    T = np.linalg.inv(state.poses.T_world_kf(best.kf_id)) @ state.poses.T_world_kf(a.kf_id)
    pts = transform(T, a.points)
    corners = transform(T, box_corners(a.box_min, a.box_max))
    lo, hi = (pts.min(axis=0), pts.max(axis=0)) if len(pts) else (corners.min(axis=0), corners.max(axis=0))
    old_kf = a.kf_id
    node.anchor = AnchorGeom(
        best.kf_id,
        pts,
        transform(T, a.centroid.reshape(1, 3))[0],
        lo,
        hi,
        best.view_score,
        best.n_points,
        best.border,
        max(a.quality, best.quality),
        list(a.support_kfs),
        best.frame,
        best.det_id,
        best.coverage_cell,
    )
    node.aux_anchors.remove(best)
    node.last_reanchor_kf = kf
    reason = (
        f"kf {old_kf} -> {best.kf_id}: composite {s_best:.3f} >= {s_primary:.3f} + {cfg.reanchor_margin:.3f}"
    )
    _event(rec, node, NodeEventKind.REANCHOR, reason, best.det_id, best.kf_id)


# ---- geometry plumbing -----------------------------------------------------------------------------
def _obs_geom(state: MapState, fin: FrameInput, fo: FrameObs, target_kf: int) -> AnchorGeom:
    """The observation expressed in the camera frame of ``target_kf`` under the current poses.

    In its own keyframe the lifted centroid and box (computed from all support points) are used; in
    another keyframe the box is the AABB of the transformed points.
    """
    o = cast(NodeObservation, fo.obs)
    cfg = state.cfg.anchor
    kf = fin.new_kf_id
    pts = np.asarray(o.points_cam, dtype=np.float64).reshape(-1, 3)
    c = np.asarray(o.centroid_cam, dtype=np.float64)
    lo = np.asarray(o.box_min_cam, dtype=np.float64)
    hi = np.asarray(o.box_max_cam, dtype=np.float64)
    if target_kf == kf:
        pts = pts.copy()
    else:
        T_world_cam = state.poses.T_world_kf(kf) if kf in state.poses else fin.T_world_cam
        T = np.linalg.inv(state.poses.T_world_kf(target_kf)) @ T_world_cam
        corners = transform(T, box_corners(lo, hi))
        pts = transform(T, pts)
        c = transform(T, c.reshape(1, 3))[0]
        lo, hi = (pts.min(axis=0), pts.max(axis=0)) if len(pts) else (corners.min(0), corners.max(0))
    border = bool(o.touches_border)
    return AnchorGeom(
        target_kf,
        pts,
        c,
        lo.copy(),
        hi.copy(),
        float(o.view_score),
        int(o.n_points),
        border,
        observation_quality(int(o.n_points), float(o.view_score), border, cfg=cfg),
        [kf],
        fin.frame,
        int(o.det_id),
        _coverage_cell(o.box_xyxy, fin.camera, cfg.aux_coverage_grid),
    )


def _merge_points(g: AnchorGeom, local: AnchorGeom, cfg: AnchorConfig) -> None:
    """Concatenate, downsample (§6.6) and recompute centroid and box from the points."""
    pts = downsample_local(
        np.concatenate([g.points, local.points], axis=0), cfg.fused_max_points, cfg.fused_voxel_m
    )
    if len(pts) == 0:
        return
    g.points = pts
    g.centroid = pts.mean(axis=0)
    g.box_min = pts.min(axis=0)
    g.box_max = pts.max(axis=0)


def _coverage_cell(box_xyxy: tuple[float, float, float, float], camera: CameraIntrinsics, grid: int) -> int:
    """Row-major index of the grid cell of the 2D box centre (-1 without an image size)."""
    if camera.width <= 0 or camera.height <= 0:
        return -1
    x0, y0, x1, y1 = (float(v) for v in box_xyxy)
    col = min(grid - 1, max(0, int(np.floor(grid * 0.5 * (x0 + x1) / camera.width))))
    row = min(grid - 1, max(0, int(np.floor(grid * 0.5 * (y0 + y1) / camera.height))))
    return row * grid + col


# ---- records ----------------------------------------------------------------------------------------
def _event(
    rec: FrameRecords, node: NodeTrack, kind: NodeEventKind, reason: str, det_id: int, kf_id: int
) -> None:
    rec.node_events.append(
        NodeEvent(node.node_id, kind, reason, int(det_id), int(kf_id), "", node.label, node.role)
    )


def _refuse(rec: FrameRecords, node: NodeTrack, here: AnchorGeom, why: str) -> None:
    _count(node, "promote_" + why.split(":", 1)[0].split(" ", 1)[0])
    _event(rec, node, NodeEventKind.PROMOTE_REJECT, why, here.det_id, here.kf_id)


def _count(node: NodeTrack, key: str) -> None:
    node.reject_counts[key] = node.reject_counts.get(key, 0) + 1
