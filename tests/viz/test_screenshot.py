"""A headless screenshot of the viewer on a synthetic run, wherever playwright and chromium are installed."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest

from fslam.viz.screenshot import screenshot, screenshot_available


def test_headless_screenshot_renders_the_recording(tmp_path: Path, tiny_rrd: Path) -> None:
    """The web viewer renders the recording (a full-size PNG, not the 9 kB loading splash)."""
    why = screenshot_available()
    if why is not None:
        pytest.skip(why)
    png = screenshot(tiny_rrd, tmp_path / "shot.png", wait_s=20.0)
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert struct.unpack(">II", data[16:24]) == (1600, 1000)
    assert len(data) > 100_000
