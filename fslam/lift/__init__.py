"""The lift stage's algorithms: detections → node observations with 3D support, relation evidence η.

* :mod:`fslam.lift.support`: mask → 3D support (confidence threshold, depth box-plot filter, DBSCAN,
  bounded voxel subsample);
* :mod:`fslam.lift.structure`: the frame's hierarchy (the gate δ, owner modes, preferred and fallback
  parents);
* :mod:`fslam.lift.dbscan`: DBSCAN labels (scikit-learn's, computed from one KD-tree pair query);
* :mod:`fslam.lift.evidence`: η (paper Eq. 1), O-C-U chains, remote 2D evidence;
* :mod:`fslam.lift.lift`: :func:`lift_frame`, the whole frame.
"""

from __future__ import annotations

from fslam.lift.config import LiftConfig
from fslam.lift.dbscan import DbscanBackend, dbscan_labels
from fslam.lift.errors import LiftError
from fslam.lift.evidence import (
    MaskedDet,
    assign_strength,
    box_contain,
    frame_evidence,
    is_strong,
    mask_overlap,
    ocu_chains,
    relation_key,
    remote_evidence,
)
from fslam.lift.lift import lift_frame, resolve_pointmap, touches_border
from fslam.lift.structure import (
    PREFER_CARRIER,
    PREFER_OBJECT,
    FrameStructure,
    OwnerContext,
    edge_type_for,
    normalize_label,
)
from fslam.lift.support import (
    DbscanParams,
    FramePoints,
    Support,
    dbscan_clean,
    depth_box_filter,
    lift_support,
    mask_points,
    voxel_downsample,
)

__all__ = [
    "PREFER_CARRIER",
    "PREFER_OBJECT",
    "DbscanBackend",
    "DbscanParams",
    "FramePoints",
    "FrameStructure",
    "LiftConfig",
    "LiftError",
    "MaskedDet",
    "OwnerContext",
    "Support",
    "assign_strength",
    "box_contain",
    "dbscan_clean",
    "dbscan_labels",
    "depth_box_filter",
    "edge_type_for",
    "frame_evidence",
    "is_strong",
    "lift_frame",
    "lift_support",
    "mask_overlap",
    "mask_points",
    "normalize_label",
    "ocu_chains",
    "relation_key",
    "remote_evidence",
    "resolve_pointmap",
    "touches_border",
    "voxel_downsample",
]
