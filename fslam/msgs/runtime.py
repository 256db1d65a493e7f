"""Runtime messages written by the runner: cassette records and stage timings."""

from __future__ import annotations

from dataclasses import dataclass

from fslam.msgs.base import Value, message

__all__ = ["CassetteEntry", "CassetteRecord", "FrameTick", "StageTiming"]


@dataclass(frozen=True, eq=False)
class CassetteEntry(Value):
    """One external call (LLM, tagger, segmenter, neural backbone) and its response.

    The cassette key is a content hash of ``request_json``; ``occurrence`` counts identical requests
    before this one, so repeated prompts replay in recorded order.

    Attributes:
        service: Service name (``llm``, ``tagger``, ``segmenter`` ...).
        key: SHA-256 hex of the canonical request.
        occurrence: Index among identical requests of the run.
        request_json: Canonical JSON of the request (no secrets).
        response: Response bytes.
        media_type: Media type of ``response``.
        error: Error text when the call failed (the failure is replayed too), else empty.
        response_ref: In a log, the logical topic whose message of the same frame is the response
            (encoded), when the stage output it as is (the segmenter's ``/perceive/detections``);
            ``response`` is then empty, so the log holds it once. Empty otherwise (and in v1 records).
        response_sha256: SHA-256 hex of the referenced response bytes (checked when it is resolved).
    """

    service: str
    key: str
    occurrence: int
    request_json: str
    response: bytes
    media_type: str
    error: str
    response_ref: str = ""
    response_sha256: str = ""


@message(version=2)  # v2: entries may reference a stage output instead of holding the response
@dataclass(frozen=True, eq=False)
class CassetteRecord(Value):
    """The external calls a stage made for one frame (on ``/<stage>/cassette``)."""

    frame: int
    stamp_ns: int
    stage: str
    entries: tuple[CassetteEntry, ...]


@message(version=1)
@dataclass(frozen=True, eq=False)
class StageTiming(Value):
    """Wall-clock time a stage spent on a frame (on ``/<stage>/timing``; ignored by diff)."""

    frame: int
    stamp_ns: int
    stage: str
    wall_ns: int
    replayed: bool


@message(version=1)
@dataclass(frozen=True, eq=False)
class FrameTick(Value):
    """One per frame on ``/source/frame``: the frame clock a replay steps its stages by."""

    frame: int
    stamp_ns: int
