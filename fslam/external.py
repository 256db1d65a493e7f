"""The external-call interface: what algorithm packages and the runner's cassette share.

An external call (LLM, tagger, segmenter, neural backbone) is a JSON request to a named service, keyed by
:func:`request_key` over :func:`canonical_json` of the request, answered by a :class:`CassetteResponse`.
Algorithm packages make calls through a :class:`CallServer`; the runner's
:class:`~fslam.pipeline.StageContext` is one (it serves from the run's
:class:`~fslam.pipeline.Cassette`), so no algorithm package needs to import :mod:`fslam.pipeline`.
A live call that fails raises :class:`ExternalCallError`; the cassette records the failure and replays it.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

from fslam.errors import FslamError

__all__ = [
    "REDACTED",
    "CallServer",
    "CassetteResponse",
    "ExternalCallError",
    "LiveCall",
    "canonical_json",
    "request_key",
]

#: What replaces a secret (an API key) in anything stored or reported.
REDACTED = "<redacted>"

#: Performs a live call: returns ``(response bytes, media type)``; raises :class:`ExternalCallError` on a
#: failure that is to be recorded.
LiveCall = Callable[[], tuple[bytes, str]]


class ExternalCallError(FslamError):
    """A live external call failed; the failure is recorded in the cassette and replayed."""


@dataclass(frozen=True)
class CassetteResponse:
    """What an external call returned (or how it failed)."""

    response: bytes
    media_type: str
    error: str = ""

    @property
    def ok(self) -> bool:
        """The call succeeded."""
        return not self.error

    def text(self) -> str:
        """The response as UTF-8 text."""
        return self.response.decode("utf-8")


def canonical_json(obj: Any) -> str:
    """Deterministic JSON: sorted keys, no whitespace, UTF-8 kept."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False)


def request_key(service: str, request_json: str) -> str:
    """The cassette key of a request."""
    return hashlib.sha256(f"{service}\n{request_json}".encode()).hexdigest()


class CallServer(Protocol):
    """Serves the external calls of one stage at one frame (from a cassette, or live).

    :class:`~fslam.pipeline.StageContext` implements it over the run's cassette.
    """

    def call(self, service: str, request: Mapping[str, Any], live: LiveCall | None) -> CassetteResponse:
        """Serve one call.

        Args:
            service: Service name; part of the key.
            request: JSON-serialisable request (no secrets).
            live: Performs the call; None when no live backend is configured.
        """
        ...

    def add_secret(self, value: str) -> None:
        """Register a secret value (an API key) so that it is scrubbed from anything stored."""
        ...
