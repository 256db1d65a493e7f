"""Open a written .rrd: the native viewer (``--spawn``) or the web viewer bound to 127.0.0.1 (``--serve``)."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

from fslam.log.errors import LogError

__all__ = ["LOCALHOST", "rerun_executable", "serve_command", "spawn_command", "web_url"]

LOCALHOST = "127.0.0.1"


def rerun_executable() -> str:
    """The ``rerun`` CLI of the installed rerun-sdk (next to this interpreter, else on PATH)."""
    here = Path(sys.executable).parent / "rerun"
    if here.exists():
        return str(here)
    exe = shutil.which("rerun")
    if exe is None:
        raise LogError("the rerun CLI (installed with rerun-sdk) is not on PATH; open the .rrd yourself")
    return exe


def spawn_command(rrd: Path) -> list[str]:
    """The native viewer on ``rrd``."""
    return [rerun_executable(), str(rrd)]


def serve_command(rrd: Path, *, web_port: int = 9090, grpc_port: int = 9876) -> list[str]:
    """The web viewer on ``rrd``, its HTTP and gRPC servers bound to 127.0.0.1 only."""
    return [
        rerun_executable(),
        "--serve-web",
        "--bind",
        LOCALHOST,
        "--web-viewer-port",
        str(web_port),
        "--port",
        str(grpc_port),
        str(rrd),
    ]


def web_url(*, web_port: int = 9090, grpc_port: int = 9876) -> str:
    """The URL that opens the served recording in a browser."""
    return f"http://{LOCALHOST}:{web_port}/?url=rerun%2Bhttp%3A%2F%2F{LOCALHOST}%3A{grpc_port}%2Fproxy"
