"""Lift-stage messages: node observations with 3D support and relation evidence (paper Eq. 1)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fslam.msgs.base import Role, Value, message
from fslam.msgs.perceive import EdgeType

__all__ = ["NodeObservation", "ObservationSet", "RelationEvidence"]


@dataclass(frozen=True, eq=False)
class NodeObservation(Value):
    """One detection lifted to 3D support in the camera frame of its frame.

    Attributes:
        det_id: Detection id within the frame.
        label: Normalised label.
        role: O, C or U.
        score: Detection confidence s.
        points_cam: N×3 float32 support points in the camera frame (metres).
        centroid_cam: Centroid of the support (metres, camera frame).
        box_min_cam: Axis-aligned box minimum in the camera frame.
        box_max_cam: Axis-aligned box maximum in the camera frame.
        mask_area_px: Mask area |m| in pixels.
        mean_confidence: Mean geometric confidence of the valid points inside the mask.
        view_score: q = s · mean confidence · |m| / |I| (paper Eq. 2).
        touches_border: The detection is truncated by the image border.
    """

    det_id: int
    label: str
    role: Role
    score: float
    points_cam: np.ndarray
    centroid_cam: tuple[float, float, float]
    box_min_cam: tuple[float, float, float]
    box_max_cam: tuple[float, float, float]
    mask_area_px: int
    mean_confidence: float
    view_score: float
    touches_border: bool


@dataclass(frozen=True, eq=False)
class RelationEvidence(Value):
    """Detection-level relation evidence (n_parent ← n_child, η), paper Eq. 1.

    Attributes:
        parent_det: Parent (object or carrier) detection id.
        child_det: Child (carrier or element) detection id.
        edge_type: O-C, C-U, O-U or remote.
        gate: The functional-structure gate δ (0 or 1).
        min_score: min(s_parent, s_child).
        mask_overlap: |m_child ∩ m_parent| / |m_child|.
        eta: δ · min_score · mask_overlap.
        relation_text: Relation text of the candidate.
    """

    parent_det: int
    child_det: int
    edge_type: EdgeType
    gate: int
    min_score: float
    mask_overlap: float
    eta: float
    relation_text: str


@message(version=1)
@dataclass(frozen=True, eq=False)
class ObservationSet(Value):
    """The frame's functional observation Z_t = (N_t, B_t).

    Attributes:
        kf_id: Reference keyframe of the frame at tracking time.
        observations: N_t.
        evidence: B_t.
    """

    frame: int
    stamp_ns: int
    kf_id: int
    observations: tuple[NodeObservation, ...]
    evidence: tuple[RelationEvidence, ...]
