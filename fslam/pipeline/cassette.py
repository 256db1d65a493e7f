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
"""

from __future__ import annotations

import enum
from collections import defaultdict
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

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

    Args:
        mode: ``replay``, ``record`` or ``fill`` (not ``auto``).
        entries: Recorded entries (from the parent log) to serve from.
        secrets: Secret values to scrub from anything stored.
    """

    def __init__(
        self, mode: CassetteMode, entries: Iterable[CassetteEntry] = (), secrets: Iterable[str] = ()
    ) -> None:
        if mode is CassetteMode.AUTO:
            raise PipelineError("cassette mode 'auto' must be resolved to replay, record or fill")
        self.mode = mode
        self._recorded: dict[str, dict[int, CassetteEntry]] = defaultdict(dict)
        for e in entries:
            self._recorded[e.key][e.occurrence] = e
        self._seen: dict[str, int] = defaultdict(int)
        self._secrets = {s for s in secrets if s}
        self._pending: dict[str, list[CassetteEntry]] = defaultdict(list)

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
        recorded = self._recorded.get(key, {}).get(occurrence)
        if self.mode is not CassetteMode.RECORD and recorded is not None:
            entry = recorded
        elif self.mode is CassetteMode.REPLAY:
            have = len(self._recorded.get(key, {}))
            why = (
                "the log has no such request"
                if have == 0
                else f"the log holds this request {have} time(s) and this is call {occurrence + 1}"
            )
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

    def take(self, stage: str) -> tuple[CassetteEntry, ...]:
        """The entries a stage used since the last call (for its ``/<stage>/cassette`` record)."""
        return tuple(self._pending.pop(stage, ()))
