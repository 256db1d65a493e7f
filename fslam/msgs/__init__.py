"""Stage messages: frozen dataclasses with versioned schemas and exact protobuf encode/decode."""

from __future__ import annotations

from fslam.msgs.base import (
    MESSAGE_TYPES,
    CameraIntrinsics,
    Mask,
    Role,
    message,
    messages_equal,
    schema_name,
    schema_version,
)
from fslam.msgs.codec import MessageCodec, codec_for, file_descriptor_set
from fslam.msgs.errors import MessageError
from fslam.msgs.lift import NodeObservation, ObservationSet, RelationEvidence
from fslam.msgs.loop import CandidateStream, LoopCandidate, LoopCandidates, Verification, VerificationResult
from fslam.msgs.mapper import (
    AssociationCandidate,
    AssociationDecision,
    AssociationOutcome,
    AssociationSet,
    EdgeStatus,
    EdgeUpdate,
    GraphOp,
    GraphSnapshot,
    GraphUpdate,
    NodeUpdate,
    SnapshotEdge,
    SnapshotNode,
)
from fslam.msgs.optimize import PoseUpdate
from fslam.msgs.perceive import (
    Detection,
    DetectionSet,
    EdgeType,
    LlmCallKind,
    LlmExchange,
    RelationHint,
    RelationStatus,
    RemoteHint,
    Tags,
)
from fslam.msgs.runtime import CassetteEntry, CassetteRecord, FrameTick, StageTiming
from fslam.msgs.sensor import Frame, GroundTruthMasks
from fslam.msgs.track import (
    KeyframeFeatures,
    PointMap,
    PointMapSource,
    TrackingResult,
    TrackStatus,
    pointmap_from_depth,
)

__all__ = [
    "MESSAGE_TYPES",
    "AssociationCandidate",
    "AssociationDecision",
    "AssociationOutcome",
    "AssociationSet",
    "CameraIntrinsics",
    "CandidateStream",
    "CassetteEntry",
    "CassetteRecord",
    "Detection",
    "DetectionSet",
    "EdgeStatus",
    "EdgeType",
    "EdgeUpdate",
    "Frame",
    "FrameTick",
    "GraphOp",
    "GraphSnapshot",
    "GraphUpdate",
    "GroundTruthMasks",
    "KeyframeFeatures",
    "LlmCallKind",
    "LlmExchange",
    "LoopCandidate",
    "LoopCandidates",
    "Mask",
    "MessageCodec",
    "MessageError",
    "NodeObservation",
    "NodeUpdate",
    "ObservationSet",
    "PointMap",
    "PointMapSource",
    "PoseUpdate",
    "RelationEvidence",
    "RelationHint",
    "RelationStatus",
    "RemoteHint",
    "Role",
    "SnapshotEdge",
    "SnapshotNode",
    "StageTiming",
    "Tags",
    "TrackStatus",
    "TrackingResult",
    "Verification",
    "VerificationResult",
    "codec_for",
    "file_descriptor_set",
    "message",
    "messages_equal",
    "pointmap_from_depth",
    "schema_name",
    "schema_version",
]
