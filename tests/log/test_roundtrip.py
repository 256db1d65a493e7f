"""Every message type through a real MCAP file, over every compression, read back exactly."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from mcap.reader import make_reader

from fslam import msgs
from fslam.log import Compression, ImageFormat, LogConfig, open_log
from tests.conftest import rerun_cli
from tests.log.helpers import every_type, write_log


@pytest.mark.parametrize("compression", list(Compression), ids=[c.value for c in Compression])
@pytest.mark.parametrize("image_format", list(ImageFormat), ids=[f.value for f in ImageFormat])
def test_every_type_round_trips(tmp_path: Path, compression: Compression, image_format: ImageFormat) -> None:
    """Write 5 frames of every type; reading gives back equal messages, grouped by frame."""
    items = every_type(5)
    path = write_log(
        tmp_path / "all.mcap",
        items,
        LogConfig(
            compression=compression, image_format=image_format, small_chunk_bytes=4096, bulk_chunk_bytes=16384
        ),
    )
    log = open_log(path)
    assert not log.truncated
    topics = sorted({t for t, _ in items})
    got = {(f.frame, t): m for f in log.iter_frames(topics) for t, m in f.messages.items()}
    assert len(got) == len(items)
    for t, m in items:
        assert msgs.messages_equal(got[(m.frame, t)], m), (t, m.frame)


def test_mcap_library_reads_our_files(tmp_path: Path) -> None:
    """The mcap library's own reader sees every message, in log-time order, with the right counts."""
    items = every_type(3)
    path = write_log(tmp_path / "all.mcap", items, LogConfig(small_chunk_bytes=2048))
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        seen = [(c.topic, m.log_time) for _, c, m in reader.iter_messages(log_time_order=True)]
    times = [t for _, t in seen]
    assert times == sorted(times)
    logical = {c.topic: c.metadata["fslam.topic"] for c in summary.channels.values()}
    assert {logical[t] for t, _ in seen} == {t for t, _ in items}
    assert summary.statistics is not None and summary.statistics.message_count == len(seen)


def test_rerun_mcap_check_accepts_our_files(tmp_path: Path) -> None:
    """``rerun mcap check`` (the rerun CLI) finds no issue in a log with every type."""
    path = write_log(tmp_path / "all.mcap", every_type(3))
    r = subprocess.run([rerun_cli(), "mcap", "check", str(path)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    rows = [line for line in r.stdout.splitlines() if line.startswith(("ok", "warn", "error", "fail"))]
    assert rows and all(line.startswith("ok") for line in rows), r.stdout


def test_small_channels_never_share_chunks_with_bulk_payloads(tmp_path: Path) -> None:
    """Images, depth, masks and features go to bulk chunks, observations to mid; no chunk mixes the lanes."""
    path = write_log(
        tmp_path / "all.mcap",
        every_type(6),
        LogConfig(small_chunk_bytes=2048, mid_chunk_bytes=4096, bulk_chunk_bytes=8192),
    )
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    lane = {cid: c.metadata["fslam.lane"] for cid, c in summary.channels.items()}
    assert {lane[c] for c in lane} == {"small", "mid", "bulk"}
    assert {summary.channels[c].topic for c in lane if lane[c] == "bulk"} >= {"/sensor/rgb", "/sensor/depth"}
    assert {summary.channels[c].topic for c in lane if lane[c] == "mid"} == {"/test/observationset"}
    for ci in summary.chunk_indexes:
        lanes = {lane[cid] for cid in ci.message_index_offsets}
        assert len(lanes) == 1, f"chunk at {ci.chunk_start_offset} mixes {lanes}"
