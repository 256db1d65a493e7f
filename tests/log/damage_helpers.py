"""A small recorded log with many chunks, and byte-level mutations of it, for the damage tests."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk

from fslam.log.reader import LogFile
from fslam.pipeline import record

#: synthetic-tiny with 3 frames, no FunGraph3D attachments and small chunks (about 20 chunks, 0.4 MB).
TINY_SETTINGS = (
    "run.max_frames=3",
    "source.attach_fungraph=false",
    "log.small_chunk_bytes=2048",
    "log.mid_chunk_bytes=2048",
    "log.bulk_chunk_bytes=65536",
    "log.flush_every_frames=1",
)


def record_tiny(out: Path) -> Path:
    """Record the small synthetic log."""
    from tests.conftest import REPO

    preset = REPO / "recorders" / "synthetic-tiny.toml"
    from fslam.pipeline import load_recipe

    record(
        pipeline_name="functional-slam",
        source_name="synthetic",
        recipes=[load_recipe(preset)],
        sets=list(TINY_SETTINGS),
        out=out,
    )
    return out


def counts_by_topic(path: Path, *, skip_offsets: frozenset[int] = frozenset()) -> Counter[str]:
    """Messages per physical channel of a complete log (decoded with the mcap library), leaving out
    the chunks at ``skip_offsets``."""
    lf = LogFile(path)
    out: Counter[str] = Counter()
    with open(path, "rb") as f:
        for ci in lf.chunk_indexes:
            if ci.chunk_start_offset in skip_offsets:
                continue
            f.seek(ci.chunk_start_offset + 9)
            for rec in breakup_chunk(Chunk.read(ReadDataStream(f)), validate_crc=True):
                if isinstance(rec, Message):
                    out[lf.channels_by_id[rec.channel_id].topic] += 1
    return out


def corrupt_chunk(src: Path, dst: Path, offset: int, length: int) -> None:
    """Copy ``src`` to ``dst`` with one byte flipped in the data of the chunk at ``offset``."""
    data = bytearray(src.read_bytes())
    data[offset + length - 20] ^= 0xFF
    dst.write_bytes(bytes(data))
