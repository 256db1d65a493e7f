"""The lift of one frame: detections → node observations N_t and relation evidence B_t (mapper.md §3).

:func:`lift_frame` is a pure function of the frame's detections, its ``FrameResult`` hierarchy, its
tracking result and its resolved pointmap. Per detection, in the reference's order: label
normalisation and ``skip_labels``; the mask's 3D support (:mod:`fslam.lift.support`); the border rule;
then, over the detections that became observations, the relation evidence (:mod:`fslam.lift.evidence`),
the owner context (:mod:`fslam.lift.structure`), local and strong parents, and the semantic subtype.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

from fslam.lift.config import LiftConfig
from fslam.lift.errors import LiftError
from fslam.lift.evidence import (
    MaskedDet,
    chosen_parent,
    frame_evidence,
    is_strong,
    ocu_chains,
    parents_of,
    remote_evidence,
)
from fslam.lift.structure import FrameStructure, OwnerContext, normalize_label
from fslam.lift.support import FramePoints, Support, lift_support, voxel_downsample
from fslam.msgs import (
    CameraIntrinsics,
    Detection,
    DetectionSet,
    DroppedDetection,
    EdgeType,
    Frame,
    FrameResult,
    NodeObservation,
    ObservationSet,
    PointMap,
    RelationEvidence,
    Role,
    TrackingResult,
)

__all__ = ["lift_frame", "resolve_pointmap", "touches_border"]


def resolve_pointmap(pointmap: PointMap, sensor: Frame) -> tuple[np.ndarray, np.ndarray]:
    """The frame's camera-frame points (H×W×3, NaN invalid) and confidence (H×W), resolved once."""
    try:
        return pointmap.resolve(sensor.depth_m(), sensor.camera)
    except ValueError as exc:
        raise LiftError(f"lift, frame {sensor.frame}: cannot resolve /track/pointmap: {exc}") from None


def touches_border(box: tuple[float, float, float, float], width: int, height: int, margin: float) -> bool:
    """The box lies within ``margin`` pixels of an image edge (mapper.md §3 step 8)."""
    x0, y0, x1, y1 = box
    return x0 <= margin or y0 <= margin or x1 >= width - 1 - margin or y1 >= height - 1 - margin


def _bits(det: Detection, frame: int, width: int, height: int) -> np.ndarray:
    """The detection's packed mask bytes, checked against the detection set's image size."""
    m = det.mask
    if m.width != width or m.height != height:
        raise LiftError(
            f"lift, frame {frame}, detection {det.det_id} ({det.label}): mask is {m.width}×{m.height}, "
            f"the detection set's image is {width}×{height}"
        )
    bits = np.frombuffer(m.bits, dtype=np.uint8)
    if bits.size * 8 < width * height:
        raise LiftError(f"lift, frame {frame}, detection {det.det_id} ({det.label}): mask data is truncated")
    return bits


def _pointmap_pixels(bits: np.ndarray, img_w: int, img_h: int, fp: FramePoints) -> np.ndarray:
    """Mask pixels on a pointmap grid of another size (nearest-neighbour resize)."""
    mask = np.unpackbits(bits, count=img_w * img_h).reshape(img_h, img_w)
    small = cv2.resize(mask, (fp.width, fp.height), interpolation=cv2.INTER_NEAREST)
    return np.flatnonzero(small)


def _best_strong(evidence: Sequence[RelationEvidence], kind: EdgeType, cfg: LiftConfig) -> int | None:
    cands = [e for e in evidence if e.edge_type is kind and e.gate and is_strong(e, cfg)]
    if not cands:
        return None
    best = min(
        cands,
        key=lambda e: (
            not e.selected,
            -e.assign_strength,
            -(e.mask_contain if not math.isnan(e.mask_contain) else -1.0),
            -e.contain,
            -e.mask_overlap,
            e.parent_det,
        ),
    )
    return best.parent_det


def _owner(
    d: MaskedDet,
    own: Sequence[RelationEvidence],
    labels: dict[int, str],
    structure: FrameStructure,
    cfg: LiftConfig,
    contexts: dict[tuple[str, Role], OwnerContext],
) -> OwnerContext:
    base = contexts.get((d.label, d.role))
    if base is None:
        base = contexts[(d.label, d.role)] = structure.owner_context(d.label, d.role)
    if d.role is not Role.U:
        return base
    ou = _best_strong(own, EdgeType.OU, cfg)
    cu = _best_strong(own, EdgeType.CU, cfg)
    return structure.override_owner(
        d.label, base, labels[ou] if ou is not None else None, labels[cu] if cu is not None else None
    )


def _subtype(
    d: MaskedDet, by_child: dict[int, list[RelationEvidence]], labels: dict[int, str]
) -> tuple[str, float, str]:
    """(subtype ``child@parent``, its confidence, owner label) from the chosen 2D edge (mapper.md §5.4)."""

    def chosen(child: int, kind: EdgeType) -> RelationEvidence | None:
        return chosen_parent(by_child.get(child, ()), child, kind)

    if d.role is Role.C:
        e = chosen(d.det_id, EdgeType.OC)
        if e is None:
            return "", 0.0, ""
        return f"{d.label}@{labels[e.parent_det]}", e.assign_strength, labels[e.parent_det]
    if d.role is not Role.U:
        return "", 0.0, ""
    e = chosen(d.det_id, EdgeType.CU)
    if e is not None:
        oc = chosen(e.parent_det, EdgeType.OC)
        owner = labels[oc.parent_det] if oc is not None else ""
        return f"{d.label}@{labels[e.parent_det]}", e.assign_strength, owner
    e = chosen(d.det_id, EdgeType.OU)
    if e is not None:
        return f"{d.label}@{labels[e.parent_det]}", e.assign_strength, labels[e.parent_det]
    return "", 0.0, ""


def _allowed(
    cache: dict[tuple[str, Role], tuple[str, ...]], structure: FrameStructure, d: MaskedDet
) -> tuple[str, ...]:
    """The sorted allowed parent labels of a detection's (label, role), computed once per frame."""
    got = cache.get((d.label, d.role))
    if got is None:
        got = cache[(d.label, d.role)] = tuple(sorted(structure.allowed_parents(d.label, d.role)))
    return got


def _f3(v: np.ndarray) -> tuple[float, float, float]:
    x, y, z = v.tolist()  # the same exact float conversions as float(v[i]), in one call
    return (x, y, z)


def lift_frame(
    detections: DetectionSet,
    frame_result: FrameResult,
    tracking: TrackingResult,
    xyz_cam: np.ndarray,
    confidence: np.ndarray,
    camera: CameraIntrinsics,
    cfg: LiftConfig | None = None,
) -> ObservationSet:
    """Lift one frame's detections to node observations and relation evidence.

    Args:
        detections: ``/perceive/detections`` of the frame (masks, relation hints).
        frame_result: ``/perceive/frame_result`` of the frame (the hierarchy: δ, owner priors, texts,
            remote candidates).
        tracking: ``/track/result`` of the frame (reference keyframe, keyframe decision).
        xyz_cam: H×W×3 camera-frame points of the frame (NaN invalid), e.g. from :func:`resolve_pointmap`.
        confidence: H×W confidence of those points.
        camera: Intrinsics the boxes and points refer to.
        cfg: Lift settings (defaults: the reference's).

    Returns:
        The frame's ``ObservationSet`` (Z_t = (N_t, B_t), chains, remote evidence, dropped detections).

    Raises:
        LiftError: Inputs of different frames, a malformed hierarchy, pointmap or mask.
    """
    cfg = cfg or LiftConfig()
    frame = detections.frame
    for name, msg in (("/perceive/frame_result", frame_result), ("/track/result", tracking)):
        if msg.frame != frame:
            raise LiftError(f"lift, frame {frame}: {name} is of frame {msg.frame}")
    if xyz_cam.ndim != 3 or xyz_cam.shape[2] != 3 or confidence.shape != xyz_cam.shape[:2]:
        raise LiftError(
            f"lift, frame {frame}: pointmap shape {xyz_cam.shape} and confidence shape "
            f"{confidence.shape} do not match (H×W×3 and H×W)"
        )
    structure = FrameStructure.from_frame_result(frame_result, skip_labels=cfg.skip_labels)
    fp = FramePoints.build(xyz_cam, confidence, cfg.point_conf_thr)
    img_w, img_h = int(detections.image_width), int(detections.image_height)
    skip = {normalize_label(s) for s in cfg.skip_labels}
    linked = {i for h in detections.relations if h.selected for i in (h.child_det, h.parent_det)}

    dropped: list[DroppedDetection] = []
    kept: list[tuple[Detection, MaskedDet, Support, bool]] = []
    for det in detections.detections:
        label = normalize_label(det.label)
        if label in skip:
            dropped.append(DroppedDetection(det.det_id, label, "skip_label: listed in lift.skip_labels"))
            continue
        bits = _bits(det, frame, img_w, img_h)
        md = MaskedDet.build(det.det_id, label, det.role, float(det.score), det.box_xyxy, bits, img_w, img_h)
        pixels = md.pixels
        same_grid = fp.width == img_w and fp.height == img_h
        pm_pixels = pixels if same_grid or not pixels.size else _pointmap_pixels(bits, img_w, img_h, fp)
        support = lift_support(fp, pm_pixels, cfg, is_keyframe=tracking.is_keyframe)
        if support.drop:
            dropped.append(DroppedDetection(det.det_id, label, support.drop))
            continue
        border = touches_border(det.box_xyxy, img_w, img_h, cfg.border_margin_px)
        if border and det.det_id not in linked and not cfg.keep_border_no_link:
            dropped.append(
                DroppedDetection(
                    det.det_id, label, "border_no_link: touches the border without a selected edge"
                )
            )
            continue
        kept.append((det, md, support, border))

    masked = [md for _, md, _, _ in kept]
    labels = {md.det_id: md.label for md in masked}
    evidence = frame_evidence(masked, detections.relations, structure, cfg)
    by_child: dict[int, list[RelationEvidence]] = {}
    for e in evidence:
        by_child.setdefault(e.child_det, []).append(e)
    parents = parents_of(evidence, cfg)
    image_area = float(img_w * img_h)

    contexts: dict[tuple[str, Role], OwnerContext] = {}
    observations: list[NodeObservation] = []
    allowed: dict[tuple[str, Role], tuple[str, ...]] = {}
    for det, md, sup, border in kept:
        pts = sup.points
        own = by_child.get(md.det_id, [])
        owner = _owner(md, own, labels, structure, cfg, contexts)
        subtype, subtype_conf, owner_label = _subtype(md, by_child, labels)
        local, strong = parents.get(md.det_id, ([], []))
        sample = np.ascontiguousarray(voxel_downsample(pts, cfg.voxel_m, cfg.max_points), dtype=np.float32)
        observations.append(
            NodeObservation(
                det_id=md.det_id,
                label=md.label,
                raw_label=det.raw_label,
                role=md.role,
                score=md.score,
                box_xyxy=det.box_xyxy,
                touches_border=border,
                mask_area_px=md.area,
                n_points_valid=sup.n_valid,
                n_points=len(pts),
                points_cam=sample,
                centroid_cam=_f3(pts.mean(axis=0, dtype=np.float64)),
                box_min_cam=_f3(pts.min(axis=0)),
                box_max_cam=_f3(pts.max(axis=0)),
                mean_confidence=sup.mean_confidence,
                view_score=md.score * sup.mean_confidence * md.area / image_area,
                iqr_filtered=sup.iqr_filtered,
                dbscan_applied=sup.dbscan_applied,
                allowed_parents=_allowed(allowed, structure, md),
                preferred_parents=owner.preferred,
                fallback_parents=owner.fallback,
                preferred_parent_role=owner.preferred_role,
                is_direct_unit=owner.is_direct_unit,
                owner_mode=owner.mode,
                local_parent_dets=tuple(local),
                strong_parent_dets=tuple(strong),
                subtype=subtype,
                subtype_conf=subtype_conf,
                owner_label=owner_label,
            )
        )

    remote = remote_evidence([(o.det_id, o.label, o.score) for o in observations], structure.remote)
    return ObservationSet(
        frame=frame,
        stamp_ns=detections.stamp_ns,
        kf_id=tracking.kf_id,
        is_keyframe=tracking.is_keyframe,
        camera=camera,
        observations=tuple(observations),
        evidence=tuple(evidence),
        chains=tuple(ocu_chains(evidence)),
        remote=tuple(remote),
        dropped=tuple(sorted(dropped, key=lambda d: d.det_id)),
    )
