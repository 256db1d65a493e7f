"""Damaged chunks: named (file, offset, channels, frames), skipped on request, dropped by repair."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest

from fslam.log import DamagedChunkError, open_log
from fslam.log.damage import DAMAGE_METADATA
from fslam.log.reader import LogFile
from fslam.log.writer import Compression
from tests.conftest import CliResult, sha256
from tests.log.damage_helpers import corrupt_chunk, counts_by_topic, record_tiny
from tests.log.helpers import every_type, write_log


@pytest.fixture(scope="module")
def tiny_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The small synthetic log (read only)."""
    return record_tiny(tmp_path_factory.mktemp("tiny") / "tiny.mcap")


def _tick_chunk(path: Path, nth: int = 1) -> tuple[int, int]:
    lf = LogFile(path)
    chunks = [
        ci
        for ci in lf.chunk_indexes
        if any(lf.channels_by_id[c].topic == "/source/frame" for c in ci.message_index_offsets)
    ]
    return chunks[nth].chunk_start_offset, chunks[nth].chunk_length


def test_damaged_small_chunk_replay_skip_and_repair(
    tmp_path: Path, tiny_log: Path, cli: Callable[..., CliResult]
) -> None:
    """Replay stops naming the chunk; --skip-damaged records it; repair keeps every other chunk."""
    offset, length = _tick_chunk(tiny_log)
    bad = tmp_path / "bad.mcap"
    corrupt_chunk(tiny_log, bad, offset, length)
    before = sha256(bad)

    out = tmp_path / "out.mcap"
    r = cli("replay", bad, "--from", "track", "-o", out)
    assert r.exit_code == 1 and "Traceback" not in r.stderr + r.stdout
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert f"chunk at byte {offset}" in r.stderr and "/source/frame" in r.stderr and "frame 1" in r.stderr
    assert "--skip-damaged" in r.stderr
    assert not out.exists()  # no partial output blocks -o

    # from map, the kept tracker's later outputs may name a keyframe of the skipped frame: a clean error
    r = cli("replay", bad, "--skip-damaged", "-o", out)
    assert r.exit_code == 0 or ("skipped frames 1" in r.stderr and "--from track" in r.stderr), r.stderr
    assert "Traceback" not in r.stderr
    out.unlink(missing_ok=True)

    r = cli("replay", bad, "--from", "track", "--standalone", "--skip-damaged", "-o", out)
    assert r.exit_code == 0, r.stderr
    assert "skipped 1 frames (1)" in r.stdout
    lf = LogFile(out)
    (rec,) = lf.damage_records
    assert rec.by == "replay" and rec.frames == (1,)
    assert [c.offset for c in rec.chunks] == [offset] and "/source/frame" in rec.chunks[0].topics
    meta = next(m.metadata for m in lf.metadata if m.name == DAMAGE_METADATA)
    assert json.loads(meta["chunks"])[0]["offset"] == offset
    assert [t.frame for t in open_log(out).read_topic("/track/result")] == [0, 2]
    r = cli("info", out, "--json")
    assert r.exit_code == 0 and json.loads(r.stdout)["damage"][0]["frames"] == [1]
    r = cli("info", out)
    assert "DAMAGED INPUT" in r.stdout and f"byte {offset}" in r.stdout

    fixed = tmp_path / "fixed.mcap"
    r = cli("repair", bad, "-o", fixed)
    assert r.exit_code == 0, r.stderr
    assert f"chunk at byte {offset}" in r.stdout
    assert counts_by_topic(fixed) == counts_by_topic(tiny_log, skip_offsets=frozenset({offset}))
    assert LogFile(fixed).end["status"] == "repaired"
    # the repaired log remembers the lost frame: replay refuses it, or skips it on request
    r = cli("replay", fixed, "--from", "track", "-o", out.with_name("again.mcap"))
    assert r.exit_code == 1 and "fixed.mcap (repair) was written without it" in r.stderr
    r = cli("replay", fixed, "--from", "track", "--skip-damaged", "-o", out.with_name("again.mcap"))
    assert r.exit_code == 0, r.stderr
    assert sha256(bad) == before


@pytest.mark.parametrize("compression", [Compression.NONE, Compression.LZ4, Compression.ZSTD])
def test_crc_or_decompression_failure_is_a_damaged_chunk(tmp_path: Path, compression: Compression) -> None:
    """Uncompressed chunks fail their CRC; compressed ones fail decompression or the CRC."""
    from fslam.log import LogConfig

    path = write_log(
        tmp_path / "log.mcap",
        every_type(4),
        LogConfig(
            compression=compression, small_chunk_bytes=1024, bulk_chunk_bytes=1024, flush_every_frames=1
        ),
    )
    lf = LogFile(path)
    ci = max(lf.chunk_indexes, key=lambda c: c.compressed_size)
    bad = tmp_path / "bad.mcap"
    corrupt_chunk(path, bad, ci.chunk_start_offset, ci.chunk_length)
    log = open_log(bad)
    with pytest.raises(
        DamagedChunkError, match=rf"bad\.mcap: chunk at byte {ci.chunk_start_offset} is damaged"
    ) as e:
        list(log.iter_raw())
    if compression is Compression.NONE:
        assert "CRC mismatch" in str(e.value)
    assert e.value.chunk.topics and "log times" in str(e.value)  # no /source/frame: no frame numbers
    skipped: list[object] = []
    n = sum(1 for _ in open_log(bad).iter_raw(on_damaged=skipped.append))
    assert len(skipped) == 1 and n == sum(
        counts_by_topic(path, skip_offsets=frozenset({ci.chunk_start_offset})).values()
    )


def test_damaged_summary_falls_back_to_the_scan(tmp_path: Path, tiny_log: Path) -> None:
    """A flipped byte in the summary fails its CRC: the file is scanned like a truncated one."""
    lf = LogFile(tiny_log)
    data = bytearray(tiny_log.read_bytes())
    last = max(ci.chunk_start_offset + ci.chunk_length for ci in lf.chunk_indexes)
    data[len(data) - 200] ^= 0x01
    assert len(data) - 200 > last
    bad = tmp_path / "summary.mcap"
    bad.write_bytes(bytes(data))
    scanned = LogFile(bad)
    assert scanned.truncated and "summary CRC mismatch" in scanned.truncation_note
    assert sum(1 for _ in scanned.iter_raw()) == sum(counts_by_topic(tiny_log).values())


def test_repair_of_a_truncated_file_steps_over_a_damaged_chunk(tmp_path: Path, tiny_log: Path) -> None:
    """The scan of a truncated file goes on past a damaged chunk; repair keeps every intact chunk before the cut."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    from fslam.log.repair import repair_log

    offset, length = _tick_chunk(tiny_log, 0)
    lf = LogFile(tiny_log)
    cut = max(ci.chunk_start_offset for ci in lf.chunk_indexes) + 5  # inside the last chunk
    bad = tmp_path / "cut.mcap"
    corrupt_chunk(tiny_log, bad, offset, length)
    bad.write_bytes(bad.read_bytes()[:cut])
    scanned = LogFile(bad)
    assert scanned.truncated and [c.offset for c in scanned.scan_damaged] == [offset]
    assert "/source/frame" in scanned.scan_damaged[0].topics

    r = repair_log(bad, tmp_path / "fixed.mcap")
    assert [c.offset for c in r.damaged] == [offset] and r.damaged[0].frames == (0, 0)
    ticks = [m.sequence for m in scanned.iter_raw(["/source/frame"], on_damaged=lambda _: None)]
    last = max(ticks)
    expected = 0
    with open(tiny_log, "rb") as f:
        for ci in lf.chunk_indexes:
            if ci.chunk_start_offset == offset or ci.chunk_start_offset + ci.chunk_length > cut:
                continue
            f.seek(ci.chunk_start_offset + 9)
            recs = breakup_chunk(Chunk.read(ReadDataStream(f)))
            expected += sum(isinstance(m, Message) and m.sequence <= last for m in recs)
    assert r.messages == expected
    fixed = open_log(r.output)
    assert [t.frame for t in fixed.read_topic("/source/frame")] == ticks
    assert fixed.files[0].damage_records[0].frames == (0,)
