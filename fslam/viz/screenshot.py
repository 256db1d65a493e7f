"""A headless screenshot of an .rrd in rerun's web viewer, driven by Playwright over Debian's chromium.

Optional: needs ``pip install playwright`` and ``apt-get install chromium`` (``playwright install`` is
not needed; the system browser is used). The web viewer and its gRPC server are bound to 127.0.0.1 and
stopped (the whole process group, since ``rerun --serve-web`` forks) when the shot is taken::

    python -m fslam.viz.screenshot run.rrd shot.png
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from fslam.log.errors import LogError
from fslam.viz.launch import LOCALHOST, serve_command, web_url

__all__ = ["CHROMIUM", "screenshot", "screenshot_available"]

CHROMIUM = "/usr/bin/chromium"
_ARGS = (
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)


def screenshot_available() -> str | None:
    """None when a shot can be taken here, else why not."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright is not installed (pip install playwright)"
    if not Path(CHROMIUM).exists() and shutil.which("chromium") is None:
        return f"no chromium at {CHROMIUM} (apt-get install chromium)"
    return None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind((LOCALHOST, 0))
        return int(s.getsockname()[1])


def _wait_port(port: int, timeout_s: float) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        with socket.socket() as s:
            if s.connect_ex((LOCALHOST, port)) == 0:
                return
        time.sleep(0.2)
    raise LogError(f"the rerun web viewer did not listen on {LOCALHOST}:{port} within {timeout_s:.0f} s")


def screenshot(
    rrd: str | Path,
    out: str | Path,
    *,
    wait_s: float = 25.0,
    max_wait_s: float = 180.0,
    poll_s: float = 4.0,
    min_bytes: int = 100_000,
    width: int = 1600,
    height: int = 1000,
) -> Path:
    """Serve ``rrd`` on 127.0.0.1, load it in headless chromium and save a PNG once the view settles.

    After ``wait_s``, a shot is taken every ``poll_s`` until two in a row are identical and at least
    ``min_bytes`` long (the loading splash and rerun's welcome page are smaller: the recording has not
    streamed in yet), or until ``max_wait_s``; the last shot is saved. A busy machine streams slowly, so a
    fixed wait alone gives the welcome page there.
    """
    why = screenshot_available()
    if why is not None:
        raise LogError(f"cannot take a screenshot: {why}")
    from playwright.sync_api import sync_playwright

    web, grpc = _free_port(), _free_port()
    server = subprocess.Popen(
        serve_command(Path(rrd), web_port=web, grpc_port=grpc),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        _wait_port(web, 30.0)
        _wait_port(grpc, 30.0)
        exe = CHROMIUM if Path(CHROMIUM).exists() else shutil.which("chromium")
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=exe, headless=True, args=list(_ARGS))
            page = browser.new_page(viewport={"width": width, "height": height})
            page.goto(
                web_url(web_port=web, grpc_port=grpc).replace("/?", "/?renderer=webgl&"), wait_until="load"
            )
            end = time.monotonic() + max_wait_s
            time.sleep(wait_s)
            shot = page.screenshot()
            while time.monotonic() < end:
                time.sleep(poll_s)
                prev, shot = shot, page.screenshot()
                if shot == prev and len(shot) >= min_bytes:
                    break
            Path(out).write_bytes(shot)
            browser.close()
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(timeout=30)
    return Path(out)


if __name__ == "__main__":  # pragma: no cover - manual tool
    print(screenshot(sys.argv[1], sys.argv[2]))
