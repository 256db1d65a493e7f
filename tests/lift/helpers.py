"""Hand-built lift inputs: a small pinhole camera, a pointmap, detections from boxes, a hierarchy."""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import numpy as np

from fslam.lift import LiftConfig, lift_frame
from fslam.msgs import (
    CameraIntrinsics,
    Detection,
    DetectionSet,
    EdgeType,
    FrameResult,
    Mask,
    ObservationSet,
    RelationHint,
    RelationStatus,
    RemoteHint,
    Role,
    TrackingResult,
    TrackStatus,
    pointmap_from_depth,
)

W, H = 64, 48
CAMERA = CameraIntrinsics(W, H, 50.0, 50.0, (W - 1) / 2, (H - 1) / 2)


def plane(depth_m: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Points of a fronto-parallel plane at ``depth_m`` and confidence 1 everywhere."""
    xyz, conf = pointmap_from_depth(
        np.full((H, W), depth_m, np.float32), CAMERA, min_depth_m=0.1, max_depth_m=10.0
    )
    return xyz, conf


def box_mask(box: tuple[int, int, int, int]) -> np.ndarray:
    """H×W mask of an inclusive pixel box (x0, y0, x1, y1)."""
    m = np.zeros((H, W), bool)
    x0, y0, x1, y1 = box
    m[y0 : y1 + 1, x0 : x1 + 1] = True
    return m


def det(
    det_id: int,
    label: str,
    role: Role,
    box: tuple[int, int, int, int],
    score: float = 0.9,
    mask: np.ndarray | None = None,
) -> Detection:
    """A detection whose mask is its box unless given."""
    m = box_mask(box) if mask is None else mask
    x0, y0, x1, y1 = box
    return Detection(
        det_id,
        label,
        label,
        role,
        score,
        (float(x0), float(y0), float(x1), float(y1)),
        Mask.from_bool(m),
        False,
        1,
    )


def hint(
    child: int,
    parent: int,
    kind: EdgeType,
    *,
    contain: float = 1.0,
    mask_contain: float = 0.0,
    status: RelationStatus = RelationStatus.CONFIRMED,
    selected: bool = True,
) -> RelationHint:
    """A 2D relation candidate."""
    return RelationHint(child, parent, kind, contain, mask_contain, status, selected, "")


def detections(
    dets: Sequence[Detection],
    relations: Sequence[RelationHint] = (),
    remote: Sequence[RemoteHint] = (),
    frame: int = 3,
) -> DetectionSet:
    """The frame's detection set."""
    return DetectionSet(frame, frame * 1000, W, H, "kitchen", tuple(dets), tuple(relations), tuple(remote))


def present(
    objects: dict[str, dict[str, list[str]]],
    direct: dict[str, list[str]] | None = None,
    relation: str = "pull to open",
) -> list[dict[str, Any]]:
    """A ``present`` list: ``{object: {carrier: [units]}}`` plus ``{object: [direct units]}``."""
    direct = direct or {}
    out = []
    for obj in sorted(set(objects) | set(direct)):
        carriers = [
            {
                "carrier": car,
                "oc_relation": "part of",
                "interactive_units": [
                    {"unit": u, "cu_relation": relation, "ou_relation": relation} for u in units
                ],
            }
            for car, units in objects.get(obj, {}).items()
        ]
        units = [{"unit": u, "ou_relation": relation} for u in direct.get(obj, [])]
        out.append({"object": obj, "functional_carriers": carriers, "direct_interactive_units": units})
    return out


def frame_result(
    objects: list[dict[str, Any]], remote: Sequence[tuple[str, str, str]] = (), frame: int = 3
) -> FrameResult:
    """A FrameResult with this hierarchy."""
    data = {
        "present": objects,
        "remote_relation_candidates": [
            {"from_object": a, "to_object": b, "relation": r} for a, b, r in remote
        ],
    }
    return FrameResult(frame, frame * 1000, "kitchen", True, json.dumps(data, sort_keys=True))


def tracking(is_keyframe: bool = False, frame: int = 3) -> TrackingResult:
    """A tracking result of the frame against keyframe 1."""
    eye = np.eye(4)
    return TrackingResult(
        frame,
        frame * 1000,
        1,
        2 if is_keyframe else -1,
        is_keyframe,
        eye,
        eye,
        TrackStatus.OK,
        0,
        0,
        1.0,
        -1,
        "",
    )


def run(
    dets: DetectionSet,
    fr: FrameResult,
    xyz: np.ndarray | None = None,
    conf: np.ndarray | None = None,
    *,
    is_keyframe: bool = False,
    **cfg: Any,
) -> ObservationSet:
    """Lift the frame (a plane at 1 m with confidence 1 unless given)."""
    pxyz, pconf = plane()
    return lift_frame(
        dets,
        fr,
        tracking(is_keyframe, frame=dets.frame),
        pxyz if xyz is None else xyz,
        pconf if conf is None else conf,
        CAMERA,
        LiftConfig(**cfg),
    )
