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
    """

    service: str
    key: str
    occurrence: int
    request_json: str
    response: bytes
    media_type: str
    error: str


@message(version=1)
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
