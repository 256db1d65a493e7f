"""``fslam bench log --part bytes``: only the kitchen bytes are measured; the other sections are kept."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from fslam.bench import log_suite
from fslam.bench.suites import BenchError, run_suite


def _fake_bytes(tmp: Path, frames: int) -> dict[str, Any]:
    groups = {
        g: {"payload_kb_per_frame": 1.0, "zstd_kb_per_frame": 0.5} for g in (*log_suite.BYTE_GROUPS, "small")
    }
    return {
        "frames": frames,
        "file_mb": 3.0,
        "file_mb_per_frame": 0.3,
        "attachments_mb": 1.0,
        "frames_mb_per_frame": 0.2,
        "groups": groups,
    }


def test_bytes_part_keeps_the_other_sections(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The earlier throughput sections and their environment survive; the kitchen section is replaced."""
    monkeypatch.setattr(log_suite, "_kitchen_bytes", _fake_bytes)
    out = tmp_path / "log"
    out.mkdir()
    earlier_env = {"fslam": "0.0.9", "git": {"commit": "abc", "dirty": False}}
    earlier = {
        "suite": "log",
        "environment": earlier_env,
        "config": {"frames": 150},
        "results": {"frames": 150, "small_read": {"x": 1}, "kitchen_bytes": {"frames": 1}},
    }
    (out / "results.json").write_text(json.dumps(earlier))
    run_suite("log", tmp_path, part="bytes", force=True)
    got = json.loads((out / "results.json").read_text())
    assert got["results"]["small_read"] == {"x": 1} and got["results"]["frames"] == 150
    assert got["results"]["kitchen_bytes"]["frames"] == 100
    assert got["config"]["part"] == "bytes" and got["config"]["kept_from"] == earlier_env
    readme = (out / "README.md").read_text()
    assert "**0.300 MB per frame**" in readme and "without them 0.200 MB per frame" in readme
    # a second bytes run keeps pointing at the run that measured the kept sections
    run_suite("log", tmp_path, part="bytes", force=True)
    assert json.loads((out / "results.json").read_text())["config"]["kept_from"] == earlier_env


def test_unknown_part_is_refused(tmp_path: Path) -> None:
    """A part the log suite does not have is a BenchError naming the choices."""
    with pytest.raises(BenchError, match="all, bytes"):
        run_suite("log", tmp_path, part="speed")


def test_log_bytes_counts_attachments_as_stored(tmp_path: Path) -> None:
    """A compressed attachment counts with its stored size; the per-frame size without it is the rest."""
    from fslam import msgs
    from fslam.log import LogWriter
    from tests.log.helpers import run_info

    big = json.dumps([{"id": i, "label": "knob"} for i in range(30_000)]).encode()
    path = tmp_path / "a.mcap"
    w = LogWriter(path, run_info())
    w.add_attachment("gt/ann.json", "application/json", big)
    for i in range(4):
        w.write("/source/frame", msgs.FrameTick(i, 1000 + i), stage="source")
        w.end_frame(i)
    w.close()
    out = log_suite.log_bytes(path)
    assert out["attachments_uncompressed_mb"] == pytest.approx(len(big) / 1e6)
    assert 0 < out["attachments_mb"] < out["attachments_uncompressed_mb"] / 5
    size = path.stat().st_size
    assert out["frames_mb_per_frame"] == pytest.approx((size - out["attachments_mb"] * 1e6) / 4 / 1e6)
