"""Errors of the perceive stage's LLM front end."""

from __future__ import annotations

import re

from fslam.errors import FslamError
from fslam.external import ExternalCallError

__all__ = ["LlmAuthError", "LlmCallError", "MalformedReplyError", "PerceiveError", "parse_call_error"]


class PerceiveError(FslamError):
    """The perceive stage cannot go on (an LLM endpoint rejected the key, a malformed input)."""


class MalformedReplyError(PerceiveError):
    """An assistant reply holds no parseable JSON object."""


class LlmCallError(ExternalCallError):
    """A live LLM call failed after its retries; the cassette records the message and replays it.

    The message starts with ``llm <status> after <n> attempt(s)`` so that a replayed failure yields the
    same :class:`~fslam.msgs.LlmExchange` status and attempt count as the live one
    (:func:`parse_call_error`).

    Attributes:
        status: ``http_429``, ``http_500``, ``timeout``, ``connection``, ``malformed_body``,
            ``malformed``, ``truncated``, ``not_found`` ...
        attempts: HTTP attempts made.
    """

    def __init__(self, status: str, attempts: int, detail: str) -> None:
        self.status = status
        self.attempts = attempts
        self.detail = detail
        super().__init__(f"llm {status} after {attempts} attempt(s): {detail}")


class LlmAuthError(LlmCallError):
    """The endpoint answered 401 or 403: the API key is missing, wrong or not allowed (never retried)."""


_ERROR_HEAD = re.compile(r"^llm (?P<status>[a-z0-9_]+) after (?P<attempts>\d+) attempt\(s\)")


def parse_call_error(text: str) -> tuple[str, int]:
    """Status and attempt count of a recorded :class:`LlmCallError` message (``("error", 1)`` if foreign)."""
    m = _ERROR_HEAD.match(text)
    if m is None:
        return "error", 1
    return m.group("status"), int(m.group("attempts"))
