"""One cassette for every external call (LLM, tagger, segmenter, neural backbones).

Semantics follow vcrpy's, as users of record/replay tools expect them (ecosystem.md §6): the key is
the SHA-256 of the canonical JSON of the request (service, model, prompt, parameters, input hashes);
identical requests are told apart by an occurrence index and replay in recorded order. Modes:

* ``replay``: log only; a miss is a :class:`CassetteMissError` naming stage, frame and key, and says
  whether the request was never recorded or recorded fewer times than now asked.
* ``record``: always call the live backend and store the result.
* ``fill``: replay what the log holds, call live only on a miss.

Failures of live calls are stored too (``error``), so a replay sees the same failure. Secrets are
scrubbed from everything stored.

A response that the stage also outputs as is (the segmenter's detections, with their masks, on
``/perceive/detections``) is stored once: :meth:`Cassette.take` replaces it in the cassette record by a
reference to that output (``response_ref``, ``response_sha256``), and :meth:`Cassette.load` resolves
the reference from the output the log holds for the same frame, checking the hash.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
from collections import defaultdict, deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from fslam import msgs
from fslam.config import setting
from fslam.external import REDACTED, CassetteResponse, canonical_json, request_key
from fslam.msgs import CassetteEntry
from fslam.pipeline.errors import CassetteMissError, ExternalCallError, PipelineError

# CassetteResponse, canonical_json, request_key and REDACTED live in fslam.external (the call interface
# that algorithm packages use) and are re-exported here.
__all__ = [
    "REDACTED",
    "Cassette",
    "CassetteConfig",
    "CassetteMode",
    "CassetteResponse",
    "canonical_json",
    "request_key",
]


#: Media type prefix of a response that is an fslam protobuf message (``…; schema=fslam.DetectionSet``).
PROTOBUF_MEDIA = "application/x-protobuf; schema="


class CassetteMode(enum.StrEnum):
    """How external calls are served."""

    AUTO = "auto"  # record for `fslam record`, replay for `fslam replay`
    REPLAY = "replay"
    RECORD = "record"
    FILL = "fill"


@dataclass(frozen=True)
class CassetteConfig:
    """External-call cache."""

    mode: CassetteMode = setting(
        CassetteMode.AUTO, "auto (record when recording, replay when replaying), replay, record or fill."
    )


class Cassette:
    """The external-call cache of one run.

    Recorded entries are given up front (``entries``) or, in a replay that streams the parent log,
    loaded frame by frame with :meth:`load` and dropped with :meth:`forget_before` once they fall
    behind; an entry is released as soon as a call uses it. A streaming cassette has a ``census``
    for its misses: it returns the frames at which the log recorded a key, by occurrence, so that a
    miss can still say whether the request was never recorded, recorded fewer times, or recorded at
    a frame outside the loaded window.

    Args:
        mode: ``replay``, ``record`` or ``fill`` (not ``auto``).
        entries: Recorded entries (from the parent log) to serve from.
        secrets: Secret values to scrub from anything stored.
        census: For a streaming cassette: ``key -> {occurrence: frame}`` over the whole log.
    """

    def __init__(
        self,
        mode: CassetteMode,
        entries: Iterable[CassetteEntry] = (),
        secrets: Iterable[str] = (),
        *,
        census: Callable[[str], Mapping[int, int]] | None = None,
    ) -> None:
        if mode is CassetteMode.AUTO:
            raise PipelineError("cassette mode 'auto' must be resolved to replay, record or fill")
        self.mode = mode
        self._recorded: dict[str, dict[int, CassetteEntry]] = {}
        for e in entries:
            self._recorded.setdefault(e.key, {})[e.occurrence] = e
        self._counts = {k: len(v) for k, v in self._recorded.items()}  # of the entries given up front
        self._loaded: deque[tuple[int, str, int]] = deque()  # (frame, key, occurrence) in load order
        self._census = census
        self._seen: dict[str, int] = defaultdict(int)
        self._secrets = {s for s in secrets if s}
        self._pending: dict[str, list[CassetteEntry]] = defaultdict(list)

    def load(
        self,
        frame: int,
        entries: Iterable[CassetteEntry],
        referents: Mapping[str, Any] | None = None,
        *,
        damaged: bool = False,
    ) -> None:
        """Add the entries the log recorded at ``frame`` (a streaming replay loads them ahead of use).

        Args:
            frame: The frame the entries were recorded at.
            entries: Its cassette entries.
            referents: The log's messages of that frame by logical topic; an entry that references a
                stage output (``response_ref``) gets its response from there.
            damaged: The frame lies in a damaged chunk a replay skips (``--skip-damaged``): a reference
                that cannot be resolved stays unresolved (an error only if a call asks for it).

        Raises:
            PipelineError: A referenced message is missing or does not match the entry's hash.
        """
        for e in entries:
            if e.response_ref:
                try:
                    e = resolve_reference(e, frame, referents or {})
                except PipelineError:
                    if not damaged:
                        raise
            self._recorded.setdefault(e.key, {})[e.occurrence] = e
            self._loaded.append((frame, e.key, e.occurrence))

    def forget_before(self, frame: int) -> None:
        """Drop the loaded entries recorded before ``frame`` that no call has used."""
        while self._loaded and self._loaded[0][0] < frame:
            _, key, occurrence = self._loaded.popleft()
            held = self._recorded.get(key)
            if held is not None:
                held.pop(occurrence, None)
                if not held:
                    del self._recorded[key]

    def held(self) -> int:
        """Recorded entries currently held (loaded or given, not yet used or forgotten)."""
        return sum(len(v) for v in self._recorded.values())

    def _miss_reason(self, key: str, occurrence: int, frame: int) -> str:
        if self._census is None:
            have, at = self._counts.get(key, 0), None
        else:
            frames = self._census(key)
            have, at = len(frames), frames.get(occurrence)
        if have == 0:
            return "the log has no such request"
        if at is None:
            return f"the log holds this request {have} time(s) and this is call {occurrence + 1}"
        return (
            f"the log holds call {occurrence + 1} of this request at frame {at}, outside the frames a "
            "streaming replay keeps loaded around this one (the replay asks for it out of the recorded order)"
        )

    def add_secret(self, value: str) -> None:
        """Register a secret value (e.g. an API key read from the environment) to scrub."""
        if value:
            self._secrets.add(value)

    def _scrub(self, text: str) -> str:
        for s in self._secrets:
            text = text.replace(s, REDACTED)
        return text

    def _scrub_bytes(self, data: bytes) -> bytes:
        for s in self._secrets:
            data = data.replace(s.encode(), REDACTED.encode())
        return data

    def call(
        self,
        *,
        stage: str,
        frame: int,
        service: str,
        request: Mapping[str, Any],
        live: Callable[[], tuple[bytes, str]] | None,
    ) -> CassetteResponse:
        """Serve one external call.

        Args:
            stage: Calling stage (for errors and the per-frame record).
            frame: Current frame (for errors).
            service: Service name; part of the key.
            request: JSON-serialisable request (no secrets).
            live: Performs the call, returning ``(response bytes, media type)``; raises
                :class:`ExternalCallError` on a failure to record. None when no backend is configured.
        """
        request_json = self._scrub(canonical_json(dict(request)))
        key = request_key(service, request_json)
        occurrence = self._seen[key]
        self._seen[key] += 1
        held = self._recorded.get(key)
        recorded = None if held is None else held.pop(occurrence, None)  # each occurrence is used once
        if held is not None and not held:
            del self._recorded[key]
        if self.mode is not CassetteMode.RECORD and recorded is not None:
            if recorded.response_ref:
                raise PipelineError(
                    f"stage '{stage}', frame {frame}: the cassette entry for {service} key {key} refers to "
                    f"{recorded.response_ref}, which was not resolved (load the entry with its frame's messages)"
                )
            entry = recorded
        elif self.mode is CassetteMode.REPLAY:
            why = self._miss_reason(key, occurrence, frame)
            raise CassetteMissError(
                f"stage '{stage}', frame {frame}: cassette miss for {service} key {key} ({why}); "
                "replay with --cassette fill and a configured backend, or re-record"
            )
        else:
            if live is None:
                raise PipelineError(
                    f"stage '{stage}', frame {frame}: no live backend is configured for service '{service}'"
                )
            try:
                data, media_type = live()
                error = ""
            except ExternalCallError as exc:
                data, media_type, error = b"", "", str(exc)
            entry = CassetteEntry(
                service=service,
                key=key,
                occurrence=occurrence,
                request_json=request_json,
                response=self._scrub_bytes(data),
                media_type=media_type,
                error=self._scrub(error),
            )
        self._pending[stage].append(entry)
        return CassetteResponse(entry.response, entry.media_type, entry.error)

    def take(self, stage: str, outputs: Mapping[str, Any] | None = None) -> tuple[CassetteEntry, ...]:
        """The entries a stage used since the last call (for its ``/<stage>/cassette`` record).

        With ``outputs`` (the stage's output messages of the frame, by logical topic), an entry whose
        response is one of them, encoded (media type ``application/x-protobuf; schema=<its schema>``),
        references that output instead of holding the bytes a second time.
        """
        entries = tuple(self._pending.pop(stage, ()))
        if not outputs:
            return entries
        return tuple(reference_outputs(e, outputs) for e in entries)


def reference_outputs(entry: CassetteEntry, outputs: Mapping[str, Any]) -> CassetteEntry:
    """``entry`` with its response replaced by a reference to the output message it equals, if any."""
    if entry.error or not entry.response or not entry.media_type.startswith(PROTOBUF_MEDIA):
        return entry
    schema = entry.media_type[len(PROTOBUF_MEDIA) :]
    for topic, msg in outputs.items():
        if msgs.schema_name(type(msg)) != schema:
            continue
        if msgs.codec_for(type(msg)).encode(msg) == entry.response:
            digest = hashlib.sha256(entry.response).hexdigest()
            return dataclasses.replace(entry, response=b"", response_ref=topic, response_sha256=digest)
    return entry


def resolve_reference(entry: CassetteEntry, frame: int, referents: Mapping[str, Any]) -> CassetteEntry:
    """``entry`` with the response its ``response_ref`` names, taken from ``referents`` (that frame's messages).

    Raises:
        PipelineError: The referenced message is missing, or its bytes do not match ``response_sha256``.
    """
    ref = entry.response_ref
    # the entry and the output it references were written by the same stage (its /<stage>/cassette)
    where = f"/{_stage_of(ref)}/cassette, frame {frame}: the {entry.service} entry {entry.key[:16]}… refers to {ref}"
    msg = referents.get(ref)
    if msg is None:
        raise PipelineError(f"{where}, which the log does not hold at that frame (damaged or missing)")
    data = msgs.codec_for(type(msg)).encode(msg)
    if hashlib.sha256(data).hexdigest() != entry.response_sha256:
        raise PipelineError(f"{where}, but that message does not match the entry's SHA-256 (damaged log)")
    return dataclasses.replace(entry, response=data, response_ref="", response_sha256="")


def _stage_of(topic: str) -> str:
    return topic.strip("/").split("/", 1)[0]
