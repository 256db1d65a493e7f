"""An OpenAI-compatible chat-completions client with retries, and the callers that route it through a cassette.

Call flow of :meth:`LlmClient.complete` for one cassette request (see :func:`~fslam.perceive.prompts.build_request`):

1. POST the body to ``<base_url>/chat/completions`` (on HTTP 404, once, ``<base_url>/v1/chat/completions``;
   the path that worked is remembered), bearer key from the environment variable ``api_key_env``.
2. Transport retries: HTTP 429/500/502/503/504 (``retry_statuses``), connection errors and timeouts are
   retried up to ``max_attempts`` per path, sleeping ``backoff_initial_s · backoff_factor^(n-1)`` (at
   most ``backoff_max_s``) plus a jitter of up to ``backoff_jitter`` of that, drawn from the request hash
   (no wall-clock randomness), or the server's ``Retry-After`` (at most ``retry_after_max_s``).
   401/403 are never retried. Any other status fails at once.
3. Reply retries: a body that is not chat-completions JSON, a reply cut off (``finish_reason ==
   "length"``) or content without a parseable JSON object (after stripping Markdown fences, else the
   outermost brace span) is asked again with the token budget grown by ``token_growth`` (capped at
   ``max_tokens_cap``), up to ``parse_attempts`` replies (``scene_parse_attempts`` for scene
   classification).
4. A final failure raises :class:`~fslam.perceive.errors.LlmCallError` (an
   :class:`~fslam.external.ExternalCallError`), so the cassette records and replays it.

The API key is only ever placed in the ``Authorization`` header; it is not part of the request the
cassette hashes and stores, it is scrubbed from every error message, and the callers register it as a
secret with the cassette.
"""

from __future__ import annotations

import email.utils
import hashlib
import http.client
import ipaddress
import json
import math
import os
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol
from urllib.parse import urlsplit

from fslam.errors import ConfigError
from fslam.external import (
    REDACTED,
    CallServer,
    CassetteResponse,
    ExternalCallError,
    canonical_json,
    request_key,
)
from fslam.msgs import LlmCallKind
from fslam.perceive.config import CONFIG_PREFIX, LlmConfig
from fslam.perceive.errors import LlmAuthError, LlmCallError, MalformedReplyError
from fslam.perceive.prompts import request_body, request_kind
from fslam.perceive.sanitize import parse_reply_json

__all__ = [
    "ENVELOPE_MEDIA_TYPE",
    "LLM_SERVICE",
    "HttpReply",
    "LlmCall",
    "LlmCaller",
    "LlmClient",
    "LlmReply",
    "Transport",
    "context_caller",
    "decode_envelope",
    "live_caller",
    "parse_retry_after",
    "urllib_transport",
]

#: Cassette service name of every LLM call.
LLM_SERVICE = "llm"
#: Media type of what the cassette stores for a successful call (:meth:`LlmReply.envelope`).
ENVELOPE_MEDIA_TYPE = "application/vnd.fslam.llm-reply+json"


@dataclass(frozen=True)
class HttpReply:
    """One HTTP response: status, headers (lower-case names) and body."""

    status: int
    headers: Mapping[str, str]
    body: bytes


class Transport(Protocol):
    """POSTs one request; raises ``TimeoutError`` on a timeout and ``ConnectionError`` when unreachable."""

    def __call__(self, url: str, headers: Mapping[str, str], body: bytes, timeout_s: float) -> HttpReply:
        """Send ``body`` to ``url`` and return the response (any status)."""
        ...


def _is_loopback(host: str | None) -> bool:
    if host is None:
        return False
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def urllib_transport(url: str, headers: Mapping[str, str], body: bytes, timeout_s: float) -> HttpReply:
    """The standard-library transport (``urllib.request``); loopback hosts bypass any proxy."""
    parts = urlsplit(url)
    if parts.scheme not in ("http", "https"):
        raise ConfigError(
            f"'{CONFIG_PREFIX}.base_url': {parts.scheme}:// endpoints are not supported, use http(s)"
        )
    proxies = urllib.request.ProxyHandler({} if _is_loopback(parts.hostname) else None)
    opener = urllib.request.build_opener(proxies)
    req = urllib.request.Request(url, data=body, headers=dict(headers), method="POST")
    try:
        with opener.open(req, timeout=timeout_s) as resp:
            return HttpReply(resp.status, {k.lower(): v for k, v in resp.headers.items()}, resp.read())
    except urllib.error.HTTPError as exc:
        try:
            data = exc.read()
        except (OSError, http.client.HTTPException):
            data = b""
        return HttpReply(exc.code, {k.lower(): v for k, v in (exc.headers or {}).items()}, data)
    except urllib.error.URLError as exc:
        if isinstance(exc.reason, TimeoutError):
            raise TimeoutError(str(exc.reason)) from None
        raise ConnectionError(str(exc.reason)) from None
    except TimeoutError as exc:
        raise TimeoutError(str(exc) or "timed out") from None
    except (OSError, http.client.HTTPException) as exc:
        raise ConnectionError(f"{type(exc).__name__}: {exc}") from None


def parse_retry_after(value: str | None, now: float) -> float | None:
    """Seconds to wait from a ``Retry-After`` header (delta seconds or an HTTP date), or None."""
    if value is None:
        return None
    v = value.strip()
    try:
        seconds = float(v)
    except ValueError:
        try:
            seconds = email.utils.parsedate_to_datetime(v).timestamp() - now
        except (TypeError, ValueError, IndexError, OverflowError):
            return None
    return max(0.0, seconds) if math.isfinite(seconds) else None


@dataclass(frozen=True)
class LlmReply:
    """A successful reply.

    Attributes:
        content: The assistant message content as received.
        parsed: The JSON object read from it (not yet sanitised).
        finish_reason: As the endpoint gave it.
        attempts: HTTP attempts made in total.
        max_tokens: Token budget of the request that succeeded.
        model: Model the endpoint says answered.
        usage: Token usage as reported.
    """

    content: str
    parsed: dict[str, Any] = field(compare=False)
    finish_reason: str
    attempts: int
    max_tokens: int
    model: str
    usage: dict[str, Any] = field(compare=False)

    def envelope(self) -> bytes:
        """What the cassette stores: canonical JSON of content, finish reason, attempts, budget, usage."""
        return canonical_json(
            {
                "attempts": self.attempts,
                "content": self.content,
                "finish_reason": self.finish_reason,
                "max_tokens": self.max_tokens,
                "model": self.model,
                "usage": self.usage,
            }
        ).encode()


def decode_envelope(data: bytes) -> dict[str, Any]:
    """Inverse of :meth:`LlmReply.envelope` (raises ``ValueError`` on anything else)."""
    value = json.loads(data.decode("utf-8"))
    if not isinstance(value, dict) or not isinstance(value.get("content"), str):
        raise ValueError("not an fslam LLM reply envelope")
    return value


def _snippet(data: bytes | str, n: int = 160) -> str:
    text = data.decode("utf-8", "replace") if isinstance(data, bytes) else data
    text = " ".join(text.split())
    return repr(text if len(text) <= n else text[:n] + "…")


class LlmClient:
    """A synchronous OpenAI-compatible chat-completions client.

    Args:
        cfg: The LLM config (``base_url``, ``model``, ``api_key_env``, retry and budget settings).
        transport: Sends one HTTP request; default :func:`urllib_transport`. Tests and the in-process
            simulated LLM inject their own.
        sleep: Sleeps between retries (tests inject a recorder; nothing sleeps for real there).
        environ: Where the API key is looked up; default ``os.environ``.
        clock: Wall-clock seconds, used only to turn an HTTP-date ``Retry-After`` into a delay.
    """

    def __init__(
        self,
        cfg: LlmConfig,
        *,
        transport: Transport | None = None,
        sleep: Callable[[float], None] = time.sleep,
        environ: Mapping[str, str] | None = None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.cfg = cfg
        self._transport: Transport = transport or urllib_transport
        self._sleep = sleep
        self._environ = os.environ if environ is None else environ
        self._clock = clock
        self._path: str | None = None

    @property
    def base_url(self) -> str:
        """The configured base URL without a trailing slash (empty when not configured)."""
        return self.cfg.base_url.strip().rstrip("/")

    def secret(self) -> str:
        """The API key from the environment, or empty (register it with the cassette; never log it)."""
        return self._environ.get(self.cfg.api_key_env, "").strip()

    def live(self, request: Mapping[str, Any]) -> tuple[bytes, str]:
        """:meth:`complete` in the form a cassette's ``live`` callable has."""
        return self.complete(request).envelope(), ENVELOPE_MEDIA_TYPE

    def complete(self, request: Mapping[str, Any]) -> LlmReply:
        """Make one call (with its retries) for a cassette request.

        Raises:
            ConfigError: No endpoint is configured, or the key variable is unset and a key is required.
            LlmAuthError: The endpoint answered 401 / 403.
            LlmCallError: Every attempt failed; the message names the status, the attempts and the URL.
        """
        if not self.base_url:
            raise ConfigError(
                f"'{CONFIG_PREFIX}.base_url' is not set, but a live LLM call is needed (recording, or a cassette "
                f"miss in fill mode); set it to an OpenAI-compatible endpoint, e.g. "
                f"--set {CONFIG_PREFIX}.base_url=https://api.deepseek.com"
            )
        key = self.secret()
        if not key and self.cfg.require_api_key:
            raise ConfigError(
                f"environment variable {self.cfg.api_key_env} is not set; it must hold the API key for "
                f"{self.base_url} ('{CONFIG_PREFIX}.api_key_env' names the variable; set "
                f"'{CONFIG_PREFIX}.require_api_key = false' for an endpoint without authentication)"
            )
        body = request_body(request)
        kind = request_kind(request)
        tries = (
            self.cfg.scene_parse_attempts if kind is LlmCallKind.SCENE_CLASSIFY else self.cfg.parse_attempts
        )
        budget = int(body.get("max_tokens") or self.cfg.max_tokens)
        rkey = request_key(LLM_SERVICE, canonical_json(dict(request)))
        headers = {"Content-Type": "application/json", "Accept": "application/json", "User-Agent": "fslam"}
        if key:
            headers["Authorization"] = f"Bearer {key}"
        attempts = 0
        status, detail = "malformed", ""
        for _ in range(tries):
            payload = canonical_json({**body, "max_tokens": budget}).encode()
            reply, attempts = self._post(payload, headers, rkey, attempts, key)
            try:
                content, finish, data = _read_completion(reply.body)
            except ValueError as exc:
                status, detail = (
                    "malformed_body",
                    self._scrub(f"{self._url()} sent a body that is not a chat completion: {exc}", key),
                )
                budget = self._grow(budget)
                continue
            if finish == "length":
                status = "truncated"
                detail = f"reply cut off at {budget} tokens (finish_reason 'length'): {_snippet(content)}"
                budget = self._grow(budget)
                continue
            try:
                parsed = parse_reply_json(content)
            except MalformedReplyError as exc:
                status, detail = "malformed", str(exc)
                budget = self._grow(budget)
                continue
            usage = data.get("usage") if isinstance(data.get("usage"), dict) else {}
            model = data.get("model") if isinstance(data.get("model"), str) else str(body.get("model", ""))
            return LlmReply(content, parsed, finish, attempts, budget, model, usage)
        raise LlmCallError(status, attempts, self._scrub(f"{detail} (after {tries} reply attempt(s))", key))

    def _grow(self, budget: int) -> int:
        return min(self.cfg.max_tokens_cap, max(budget + 1, math.ceil(budget * self.cfg.token_growth)))

    def _url(self, path: str | None = None) -> str:
        return self.base_url + (path or self._path or "/chat/completions")

    def _scrub(self, text: str, key: str) -> str:
        return text.replace(key, REDACTED) if key else text

    def retry_delay(self, rkey: str, attempt: int, retry_after: float | None) -> float:
        """Sleep before the retry after failed attempt ``attempt`` (1-based) of the request with key ``rkey``."""
        if retry_after is not None:
            return min(retry_after, self.cfg.retry_after_max_s)
        base = min(
            self.cfg.backoff_max_s, self.cfg.backoff_initial_s * self.cfg.backoff_factor ** (attempt - 1)
        )
        u = int(hashlib.sha256(f"{rkey}:{attempt}".encode()).hexdigest()[:8], 16) / 2**32
        return base * (1.0 + self.cfg.backoff_jitter * u)

    def _post(
        self, payload: bytes, headers: Mapping[str, str], rkey: str, attempts: int, key: str
    ) -> tuple[HttpReply, int]:
        if self._path is not None:
            paths = [self._path]
        else:
            paths = ["/chat/completions"] + (["/v1/chat/completions"] if self.cfg.v1_fallback else [])
        tried: list[str] = []
        for pi, path in enumerate(paths):
            url = self.base_url + path
            tried.append(url)
            for n in range(self.cfg.max_attempts):
                attempts += 1
                retry_after: float | None = None
                try:
                    reply = self._transport(url, headers, payload, self.cfg.timeout_s)
                except TimeoutError:
                    status, detail = "timeout", f"no reply from {url} within {self.cfg.timeout_s:g} s"
                except (ConnectionError, OSError) as exc:
                    status, detail = "connection", f"cannot reach {url}: {exc}"
                else:
                    if 200 <= reply.status < 300:
                        self._path = path
                        return reply, attempts
                    if reply.status == 404 and pi + 1 < len(paths):
                        break
                    if reply.status in (401, 403):
                        raise LlmAuthError(
                            f"http_{reply.status}",
                            attempts,
                            self._scrub(
                                f"{url} rejected the request with HTTP {reply.status}: the API key in the environment "
                                f"variable {self.cfg.api_key_env} (named by '{CONFIG_PREFIX}.api_key_env') is "
                                f"missing, wrong or not allowed for this endpoint; reply {_snippet(reply.body)}",
                                key,
                            ),
                        )
                    status = f"http_{reply.status}"
                    where = " and ".join(tried) if reply.status == 404 else url
                    detail = f"{where} answered HTTP {reply.status}: {_snippet(reply.body)}"
                    if reply.status not in self.cfg.retry_statuses:
                        raise LlmCallError(status, attempts, self._scrub(detail, key))
                    retry_after = parse_retry_after(reply.headers.get("retry-after"), self._clock())
                if n + 1 < self.cfg.max_attempts:
                    self._sleep(self.retry_delay(rkey, attempts, retry_after))
            else:
                raise LlmCallError(status, attempts, self._scrub(detail, key))
        raise LlmCallError("http_404", attempts, f"no chat-completions endpoint at {' or '.join(tried)}")


def _read_completion(body: bytes) -> tuple[str, str, dict[str, Any]]:
    try:
        data = json.loads(body.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        raise ValueError(f"invalid JSON {_snippet(body)}") from None
    if not isinstance(data, dict):
        raise ValueError(f"JSON is not an object {_snippet(body)}")
    choices = data.get("choices")
    if not isinstance(choices, list) or not choices or not isinstance(choices[0], dict):
        raise ValueError(f"no choices {_snippet(body)}")
    message = choices[0].get("message")
    content = message.get("content") if isinstance(message, dict) else None
    if not isinstance(content, str):
        raise ValueError(f"choice has no message content {_snippet(body)}")
    finish = choices[0].get("finish_reason")
    return content, finish if isinstance(finish, str) else "", data


#: How the reasoner makes a call: ``call(kind, request) -> CassetteResponse``.
LlmCall = Callable[[LlmCallKind, Mapping[str, Any]], CassetteResponse]


class LlmCaller:
    """A call route (an :data:`LlmCall`) that also says which secrets it registered.

    The reasoner scrubs these from the exchanges it reports, exactly as the cassette scrubs its entries,
    so that an exchange's ``request_json`` and ``cassette_key`` equal the cassette entry's.

    Args:
        fn: Makes the call.
        secrets: Secret values (API keys) registered for this route.
    """

    def __init__(self, fn: LlmCall, secrets: tuple[str, ...] = ()) -> None:
        self._fn = fn
        self.secrets = tuple(s for s in secrets if s)

    def __call__(self, kind: LlmCallKind, request: Mapping[str, Any]) -> CassetteResponse:
        """Make one call."""
        return self._fn(kind, request)


def context_caller(ctx: CallServer, client: LlmClient | None) -> LlmCaller:
    """Calls through a :class:`~fslam.external.CallServer`, in a stage its :class:`~fslam.pipeline.StageContext`.

    The context serves each call from the run's cassette; the client's key is registered with
    ``ctx.add_secret``.
    """
    secret = client.secret() if client is not None else ""
    ctx.add_secret(secret)

    def call(kind: LlmCallKind, request: Mapping[str, Any]) -> CassetteResponse:
        live = None if client is None else (lambda: client.live(request))
        return ctx.call(LLM_SERVICE, request, live)

    return LlmCaller(call, (secret,))


def live_caller(client: LlmClient) -> LlmCaller:
    """Calls the client directly, no cassette (a failure becomes an error response, as a cassette gives it)."""

    def call(kind: LlmCallKind, request: Mapping[str, Any]) -> CassetteResponse:
        try:
            data, media_type = client.live(request)
        except ExternalCallError as exc:
            return CassetteResponse(b"", "", str(exc))
        return CassetteResponse(data, media_type)

    return LlmCaller(call, (client.secret(),))
