"""A simulated LLM server for tests and offline use. It is not a language model.

:class:`SimulatedLlmServer` answers OpenAI-compatible chat-completions requests on 127.0.0.1 with a
:class:`~fslam.perceive.sim_llm.SimulatedLlm`, a deterministic responder that looks the prompt's tags up in
the functional knowledge table (:mod:`fslam.perceive.knowledge`). No model runs and nothing is learned from
the image, so its answers are those of the in-process simulated back end (``perceive.llm_backend =
"simulated"``), only reached over HTTP. It exists to exercise the real HTTP client without a network or an
API key: retries and ``Retry-After``, timeouts, malformed, truncated or fenced replies, the ``/v1`` fallback
and 401s, each injected per request by a :class:`Fault`.

A user may run it, for example to try ``perceive.llm_backend = "http"`` offline::

    with SimulatedLlmServer(faults=[Fault(status=429, retry_after="2")]) as server:
        cfg = LlmConfig(base_url=server.url)
        ...
    server.requests  # what the server received, headers included

fslam cannot tell who answers an HTTP endpoint, so ``fslam record`` and ``fslam info`` report such a
run's LLM as live. A log whose LLM answers should be labelled simulated is recorded with
``perceive.llm_backend = "simulated"`` instead. Only the loopback address is ever bound; port 0 picks a
free ephemeral port.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from types import TracebackType
from typing import Any

from fslam.perceive.sim_llm import SimulatedLlm

__all__ = ["Fault", "ReceivedRequest", "SimulatedLlmServer"]

LOOPBACK = "127.0.0.1"


@dataclass(frozen=True)
class Fault:
    """How the server answers one request (the default is a normal answer).

    Attributes:
        status: HTTP status to answer with; anything but 200 sends a JSON error body.
        retry_after: ``Retry-After`` header value sent with a non-200 status.
        delay_s: Wait this long before answering (longer than the client timeout → a timeout).
        body: Send these raw bytes with status 200 instead of a chat completion (malformed bodies).
        truncate: Cut the assistant content in half and report ``finish_reason "length"``.
        fence: Wrap the assistant content in a Markdown ```json fence.
        prose: Wrap the assistant content in a sentence before and after.
        echo_auth: The error body repeats the request's Authorization header (a careless server).
    """

    status: int = 200
    retry_after: str | None = None
    delay_s: float = 0.0
    body: bytes | None = None
    truncate: bool = False
    fence: bool = False
    prose: bool = False
    echo_auth: bool = False


@dataclass(frozen=True)
class ReceivedRequest:
    """One request the server received: path, headers (lower-case names), parsed JSON body (or None)."""

    path: str
    headers: Mapping[str, str]
    body: Any

    @property
    def max_tokens(self) -> int | None:
        """The request's token budget."""
        return self.body.get("max_tokens") if isinstance(self.body, dict) else None


class SimulatedLlmServer:
    """A simulated chat-completions server on ``127.0.0.1`` (a :class:`SimulatedLlm`, not a model).

    For tests and offline use: it answers from the knowledge table, see the module docstring.

    Args:
        llm: The simulated LLM (default: a plain one).
        faults: Per accepted request, in order, how to answer; after they run out, ``default``.
        default: How to answer once ``faults`` are used up.
        paths: Paths served; any other path gets 404 (to exercise the client's ``/v1`` fallback).
        api_key: When set, a request without ``Authorization: Bearer <api_key>`` gets 401.
        port: Port to bind (0: an ephemeral one).
    """

    def __init__(
        self,
        llm: SimulatedLlm | None = None,
        *,
        faults: Iterable[Fault] = (),
        default: Fault = Fault(),
        paths: Iterable[str] = ("/chat/completions", "/v1/chat/completions"),
        api_key: str | None = None,
        port: int = 0,
    ) -> None:
        self.llm = llm or SimulatedLlm()
        self._faults = list(faults)
        self.default = default
        self.paths = tuple(paths)
        self.api_key = api_key
        self.requests: list[ReceivedRequest] = []
        self._lock = threading.Lock()
        self._port = port
        self._server: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        """Base URL to configure the client with (``http://127.0.0.1:<port>``)."""
        if self._server is None:
            raise RuntimeError("SimulatedLlmServer is not running; use it as a context manager")
        return f"http://{LOOPBACK}:{self._server.server_address[1]}"

    def push_faults(self, *faults: Fault) -> None:
        """Queue more faults for the next requests."""
        with self._lock:
            self._faults.extend(faults)

    def _next_fault(self) -> Fault:
        with self._lock:
            return self._faults.pop(0) if self._faults else self.default

    def _record(self, req: ReceivedRequest) -> None:
        with self._lock:
            self.requests.append(req)

    def __enter__(self) -> SimulatedLlmServer:
        server = ThreadingHTTPServer((LOOPBACK, self._port), _make_handler(self))
        server.daemon_threads = True
        self._server = server
        self._thread = threading.Thread(
            target=server.serve_forever, kwargs={"poll_interval": 0.02}, name="sim-llm-server", daemon=True
        )
        self._thread.start()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self._server = None
        self._thread = None

    def respond(self, path: str, headers: Mapping[str, str], raw: bytes) -> tuple[int, dict[str, str], bytes]:
        """Status, headers and body for one request (what the HTTP handler sends)."""
        try:
            body: Any = json.loads(raw.decode("utf-8"))
        except ValueError:
            body = None
        self._record(ReceivedRequest(path, dict(headers), body))
        if path not in self.paths:
            return _error(404, f"no route {path}")
        if self.api_key is not None and headers.get("authorization") != f"Bearer {self.api_key}":
            return _error(401, "invalid API key")
        fault = self._next_fault()
        if fault.delay_s > 0:
            time.sleep(fault.delay_s)
        if fault.status != 200:
            message = f"simulated HTTP {fault.status}"
            if fault.echo_auth:
                message += f"; you sent Authorization: {headers.get('authorization', '')}"
            status, hdrs, data = _error(fault.status, message)
            if fault.retry_after is not None:
                hdrs["Retry-After"] = fault.retry_after
            return status, hdrs, data
        if fault.body is not None:
            return 200, {"Content-Type": "application/json"}, fault.body
        if not isinstance(body, dict):
            return _error(400, "request body is not a JSON object")
        reply = self.llm.complete(body)
        choice = reply["choices"][0]
        content = choice["message"]["content"]
        if fault.truncate:
            content = content[: len(content) // 2]
            choice["finish_reason"] = "length"
        if fault.fence:
            content = f"```json\n{content}\n```"
        if fault.prose:
            content = f"Sure! Here is the JSON you asked for:\n{content}\nLet me know if you need more."
        choice["message"]["content"] = content
        return 200, {"Content-Type": "application/json"}, json.dumps(reply).encode()


def _error(status: int, message: str) -> tuple[int, dict[str, str], bytes]:
    body = json.dumps({"error": {"message": message, "type": "simulated", "code": status}}).encode()
    return status, {"Content-Type": "application/json"}, body


def _make_handler(owner: SimulatedLlmServer) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def do_POST(self) -> None:
            length = int(self.headers.get("Content-Length") or 0)
            raw = self.rfile.read(length) if length > 0 else b""
            headers = {k.lower(): v for k, v in self.headers.items()}
            status, hdrs, data = owner.respond(self.path, headers, raw)
            try:
                self.send_response(status)
                for k, v in hdrs.items():
                    self.send_header(k, v)
                self.send_header("Content-Length", str(len(data)))
                self.send_header("Connection", "close")
                self.end_headers()
                self.wfile.write(data)
            except (BrokenPipeError, ConnectionResetError):
                pass  # the client gave up (timeout tests)
            self.close_connection = True

        def do_GET(self) -> None:
            status, _hdrs, data = _error(405, "use POST")
            self.send_response(status)
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)

        def log_message(self, format: str, *args: Any) -> None:
            return

    return Handler
