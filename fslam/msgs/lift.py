"""Lift-stage messages: node observations with 3D support and relation evidence (paper Eq. 1).

Geometry is stored in the camera frame of the observation's frame; the mapper composes it with the
latest optimised pose of the frame's reference keyframe (the replay contract: geometry is relative).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fslam.msgs.base import CameraIntrinsics, Role, Value, message
from fslam.msgs.perceive import EdgeType, RelationStatus

__all__ = [
    "DroppedDetection",
    "NodeObservation",
    "ObservationSet",
    "OcuChain",
    "RelationEvidence",
    "RemoteEvidence",
]


@dataclass(frozen=True, eq=False)
class NodeObservation(Value):
    """One detection lifted to 3D support in the camera frame of its frame (mapper.md §3).

    Attributes:
        det_id: Detection id within the frame.
        label: Normalised label (lower case, ``_``/``-`` as spaces, whitespace collapsed).
        raw_label: Label as the segmenter produced it.
        role: O, C or U.
        score: Detection confidence s.
        box_xyxy: Pixel box (x0, y0, x1, y1).
        touches_border: The box lies within the border margin of an image edge (truncation).
        mask_area_px: Mask area |m| in pixels.
        n_points_valid: Mask pixels with a finite point and confidence above the threshold.
        n_points: Support points after the depth box-plot filter and DBSCAN (|P|, paper Eq. 2's g).
        points_cam: K×3 float32 support points in the camera frame (metres), voxel-downsampled to at
            most ``lift.max_points``; centroid and box below are computed from all ``n_points``.
        centroid_cam: Centroid of the support (metres, camera frame).
        box_min_cam: Axis-aligned box minimum in the camera frame.
        box_max_cam: Axis-aligned box maximum in the camera frame.
        mean_confidence: Mean geometric confidence c̄ of the valid points inside the mask.
        view_score: q = s · c̄ · |m| / |I| (paper Eq. 2).
        iqr_filtered: The depth box-plot filter removed points.
        dbscan_applied: DBSCAN cleaning replaced the support (keyframes only by default).
        allowed_parents: Labels the functional-structure gate δ allows as parents (empty for O).
        preferred_parents: Preferred parent labels (owner mode, mapper.md §7.2).
        fallback_parents: Fallback parent labels.
        preferred_parent_role: ``C``, ``O`` or empty.
        is_direct_unit: The unit is listed directly on an object.
        owner_mode: ``prefer_carrier``, ``prefer_object`` or empty.
        local_parent_dets: Detections that are δ-allowed parents with box or mask overlap.
        strong_parent_dets: Parent detections whose edge is selected, or mask containment ≥ 0.6, or box
            containment ≥ 0.5 (mapper.md §3).
        subtype: Semantic subtype ``child@parent`` from the chosen 2D edge (empty when none).
        subtype_conf: Its confidence: 1.0 selected / confirmed_mask, 0.85 confirmed, 0 none.
        owner_label: Label of the owning object (through the carrier for a unit on a carrier).
    """

    det_id: int
    label: str
    raw_label: str
    role: Role
    score: float
    box_xyxy: tuple[float, float, float, float]
    touches_border: bool
    mask_area_px: int
    n_points_valid: int
    n_points: int
    points_cam: np.ndarray
    centroid_cam: tuple[float, float, float]
    box_min_cam: tuple[float, float, float]
    box_max_cam: tuple[float, float, float]
    mean_confidence: float
    view_score: float
    iqr_filtered: bool
    dbscan_applied: bool
    allowed_parents: tuple[str, ...]
    preferred_parents: tuple[str, ...]
    fallback_parents: tuple[str, ...]
    preferred_parent_role: str
    is_direct_unit: bool
    owner_mode: str
    local_parent_dets: tuple[int, ...]
    strong_parent_dets: tuple[int, ...]
    subtype: str
    subtype_conf: float
    owner_label: str


@dataclass(frozen=True, eq=False)
class RelationEvidence(Value):
    """Detection-level relation evidence (n_parent ← n_child, η), paper Eq. 1.

    Attributes:
        child_det: Child (carrier or element) detection id.
        parent_det: Parent (object or carrier) detection id.
        edge_type: O-C, C-U or O-U.
        gate: The functional-structure gate δ (0 or 1), from the LLM hierarchy of the frame.
        min_score: min(s_parent, s_child).
        mask_overlap: |m_child ∩ m_parent| / |m_child|.
        eta: δ · min_score · mask_overlap.
        contain: Fraction of the child box inside the parent box (the 2D rules' signal).
        mask_contain: The 2D rules' morphological mask containment (NaN where it was not computed).
        pass_thr: ``contain`` reached the rules' containment threshold.
        selected: The 2D rules chose this parent for the child.
        status: The 2D rules' decision for this child and edge type.
        assign_strength: 1.0 when this is the chosen edge of a ``confirmed_mask`` / selected decision,
            0.85 for ``confirmed``, else 0 (mapper.md §7.1).
        relation_text: Relation text from the LLM structure.
    """

    child_det: int
    parent_det: int
    edge_type: EdgeType
    gate: int
    min_score: float
    mask_overlap: float
    eta: float
    contain: float
    mask_contain: float
    pass_thr: bool
    selected: bool
    status: RelationStatus
    assign_strength: float
    relation_text: str


@dataclass(frozen=True, eq=False)
class OcuChain(Value):
    """An O-C-U chain of the frame: a unit, its chosen carrier and the carrier's chosen object."""

    unit_det: int
    carrier_det: int
    object_det: int


@dataclass(frozen=True, eq=False)
class RemoteEvidence(Value):
    """Remote 2D evidence (mapper.md §2.4): one LLM remote candidate with both endpoints detected.

    Attributes:
        from_det: Best detection of the source (controller) label.
        to_det: Best detection of the target label.
        from_label: Source label.
        to_label: Target label.
        relation_text: Relation text ρ.
        relation_key: ``src|relation|dst`` (normalised).
        from_score: Source detection score.
        to_score: Target detection score.
        evidence: min(from_score, to_score).
    """

    from_det: int
    to_det: int
    from_label: str
    to_label: str
    relation_text: str
    relation_key: str
    from_score: float
    to_score: float
    evidence: float


@dataclass(frozen=True, eq=False)
class DroppedDetection(Value):
    """A detection the lift did not turn into an observation, and why."""

    det_id: int
    label: str
    reason: str


@message(version=2)
@dataclass(frozen=True, eq=False)
class ObservationSet(Value):
    """The frame's functional observation Z_t = (N_t, B_t).

    Attributes:
        kf_id: Reference keyframe of the frame at tracking time.
        is_keyframe: The frame became a keyframe (DBSCAN cleaning ran).
        camera: Intrinsics the boxes and points refer to.
        observations: N_t.
        evidence: B_t (every δ-allowed pair with overlapping masks or boxes).
        chains: O-C-U chains of the frame's chosen edges.
        remote: Remote 2D evidence.
        dropped: Detections that did not become observations.
    """

    frame: int
    stamp_ns: int
    kf_id: int
    is_keyframe: bool
    camera: CameraIntrinsics
    observations: tuple[NodeObservation, ...]
    evidence: tuple[RelationEvidence, ...]
    chains: tuple[OcuChain, ...]
    remote: tuple[RemoteEvidence, ...]
    dropped: tuple[DroppedDetection, ...]
