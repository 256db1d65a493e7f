"""Perceive-stage messages: tags, LLM exchanges, detections with masks and relation hints."""

from __future__ import annotations

import enum
from dataclasses import dataclass

from fslam.msgs.base import Mask, Role, Value, message

__all__ = [
    "Detection",
    "DetectionSet",
    "EdgeType",
    "FrameResult",
    "LlmCallKind",
    "LlmExchange",
    "LlmExchangeSet",
    "RelationHint",
    "RelationStatus",
    "RemoteHint",
    "Tags",
]


@message(version=1)
@dataclass(frozen=True, eq=False)
class Tags(Value):
    """Open-vocabulary tags of a frame (RAM++ or the simulated tagger).

    Attributes:
        tags: Normalised English tags, in the tagger's order.
        scores: One score per tag.
        tagger: Name of the tagger that produced them.
    """

    frame: int
    stamp_ns: int
    tags: tuple[str, ...]
    scores: tuple[float, ...]
    tagger: str


class LlmCallKind(enum.StrEnum):
    """The three LLM prompts of the reference (pipeline.md §8), and fslam's vision-tagger prompt."""

    SCENE_CLASSIFY = "scene_classify"
    ATLAS = "atlas"
    INCREMENTAL = "incremental"
    IMAGE_TAGS = "image_tags"  # perceive.tagger = "vision_llm" (fslam/perceive/vision_tagger.py)


@message(version=1)
@dataclass(frozen=True, eq=False)
class LlmExchange(Value):
    """One LLM request and its response, as the perceive stage used it.

    Secrets (API keys, auth headers) are never part of ``request_json``.

    Attributes:
        kind: Which prompt.
        model: Model name sent to the endpoint.
        cassette_key: Content hash of the request (the cassette key).
        occurrence: How many identical requests came before this one in the run.
        request_json: Canonical JSON of the cassette request: the chat-completions body and the prompt
            template (name, digest); its SHA-256 with the service name is ``cassette_key``.
        response_text: The assistant message content as received.
        parsed_json: The sanitised JSON the stage used (canonical), or empty when parsing failed.
        status: ``ok``, or the failure (``malformed``, ``truncated``, ``http_429``, ``timeout`` ...).
        attempts: HTTP attempts made (1 when replayed from the cassette, as recorded).
    """

    frame: int
    stamp_ns: int
    kind: LlmCallKind
    model: str
    cassette_key: str
    occurrence: int
    request_json: str
    response_text: str
    parsed_json: str
    status: str
    attempts: int


@message(version=1)
@dataclass(frozen=True, eq=False)
class LlmExchangeSet(Value):
    """The LLM exchanges of one frame (scene classification, atlas, incremental), in call order."""

    frame: int
    stamp_ns: int
    exchanges: tuple[LlmExchange, ...]


@message(version=1)
@dataclass(frozen=True, eq=False)
class FrameResult(Value):
    """The LLM stage's functional structure for a frame (the reference's ``frame_result``).

    It is the functional-structure gate δ of the 2D relation rules and the source of relation texts.

    Attributes:
        scene_type: Locked scene type (``unknown`` before the lock).
        scene_locked: A scene is locked.
        result_json: Canonical JSON: ``present`` objects with carriers and units and their relation
            texts, ``remote_relation_candidates``, known / unknown / observed tags, roles.
    """

    frame: int
    stamp_ns: int
    scene_type: str
    scene_locked: bool
    result_json: str


class EdgeType(enum.StrEnum):
    """Functional edge types."""

    OC = "O-C"
    CU = "C-U"
    OU = "O-U"
    REMOTE = "remote"


class RelationStatus(enum.StrEnum):
    """Per-child decision of the 2D relation rules (mapper.md §2)."""

    NONE = "none"
    CONFIRMED = "confirmed"
    CONFIRMED_MASK = "confirmed_mask"
    AMBIGUOUS = "ambiguous"
    AMBIGUOUS_NO_MASK = "ambiguous_no_mask"


@dataclass(frozen=True, eq=False)
class Detection(Value):
    """One text-prompted detection.

    Attributes:
        det_id: Index within the frame's detection set.
        label: Normalised label (the prompt text).
        raw_label: Label as produced before normalisation (synonyms, noise).
        role: Role of the prompt in the O-C-U structure.
        score: Detector probability.
        box_xyxy: Pixel box (x0, y0, x1, y1).
        mask: Full-resolution binary mask (a parent's mask covers its children).
        touches_border: The box touches the image border.
        prompt_stage: 1 (objects and carriers) or 2 (interaction units).
    """

    det_id: int
    label: str
    raw_label: str
    role: Role
    score: float
    box_xyxy: tuple[float, float, float, float]
    mask: Mask
    touches_border: bool
    prompt_stage: int


@dataclass(frozen=True, eq=False)
class RelationHint(Value):
    """A 2D local-relation candidate between two detections of the frame.

    Attributes:
        child_det: Child detection id.
        parent_det: Parent detection id.
        edge_type: O-C, C-U or O-U.
        contain: Fraction of the child box inside the (padded) parent box.
        mask_contain: Fraction of the child mask inside the parent mask.
        status: Decision of the relation rules for this child.
        selected: This candidate is the chosen parent.
        relation_text: Functional relation text from the LLM structure.
    """

    child_det: int
    parent_det: int
    edge_type: EdgeType
    contain: float
    mask_contain: float
    status: RelationStatus
    selected: bool
    relation_text: str


@dataclass(frozen=True, eq=False)
class RemoteHint(Value):
    """A remote relation candidate seen in 2D (controller → target) within the frame."""

    from_det: int
    to_det: int
    from_label: str
    to_label: str
    relation_text: str
    evidence: float


@message(version=2)
@dataclass(frozen=True, eq=False)
class DetectionSet(Value):
    """All detections of a frame with their relation hints.

    v2 stores each mask's packed bits zstd-compressed (``fslam.Mask.bits_zstd``); v1 logs, with raw
    ``bits``, decode to the same masks.

    Attributes:
        image_width: Width of the image the boxes and masks refer to.
        image_height: Height of that image.
        scene_type: Locked scene type (``unknown`` before the scene lock).
        detections: The detections.
        relations: Local relation candidates.
        remote: Remote relation candidates.
    """

    frame: int
    stamp_ns: int
    image_width: int
    image_height: int
    scene_type: str
    detections: tuple[Detection, ...]
    relations: tuple[RelationHint, ...]
    remote: tuple[RemoteHint, ...]
