"""Chunk lanes: a map-only replay's topics live in chunks without images, and only those are decompressed."""

from __future__ import annotations

import io
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk

import fslam.log.reader as reader_mod
from fslam import msgs
from fslam.log import Compression, LogConfig, open_log
from fslam.log.channels import Lane, lane_of
from fslam.msgs.samples import sample_message
from tests.log.helpers import frame, write_log

MAP_INPUTS = ("/lift/observations", "/track/result", "/perceive/frame_result")
#: Physical channels a map-only replay must never decompress.
HEAVY = ("/sensor/rgb", "/sensor/depth", "/perceive/detections", "/track/pointmap", "/track/features")


def _items(n: int) -> list[tuple[str, Any]]:
    """A run-like sequence: sensor frames, masks, pointmaps, features, observations and small channels."""
    rng = np.random.default_rng(0)
    out: list[tuple[str, Any]] = []
    for i in range(n):
        stamp = 1_000 + i * 1_000_000

        def sample(cls: type) -> Any:
            return sample_message(cls, rng, frame=i, stamp_ns=stamp)  # noqa: B023

        out.append(("/sensor", frame(i, rng, h=48, w=64)))
        out.append(("/track/result", sample(msgs.TrackingResult)))
        out.append(("/track/pointmap", sample(msgs.PointMap)))
        if i % 3 == 0:
            out.append(("/track/features", sample(msgs.KeyframeFeatures)))
        out.append(("/perceive/frame_result", sample(msgs.FrameResult)))
        out.append(("/perceive/detections", sample(msgs.DetectionSet)))
        out.append(("/lift/observations", sample(msgs.ObservationSet)))
        out.append(("/map/association", sample(msgs.AssociationSet)))
        out.append(("/source/frame", msgs.FrameTick(i, stamp)))
    return out


def _chunk_channels(path: Path) -> dict[int, set[str]]:
    """For every chunk, by its uncompressed CRC: the topics of the messages in it (mcap's own reader)."""
    data = path.read_bytes()
    channels: dict[int, str] = {}
    out: dict[int, set[str]] = {}
    for rec in StreamReader(io.BytesIO(data), emit_chunks=True).records:
        if isinstance(rec, Channel):
            channels[rec.id] = rec.topic
        elif isinstance(rec, Chunk):
            out[rec.uncompressed_crc] = {
                channels[r.channel_id] for r in breakup_chunk(rec) if isinstance(r, Message)
            }
    return out


def test_observations_have_their_own_lane() -> None:
    """ObservationSet is mid lane; images' neighbours are bulk; decisions are small."""
    assert lane_of(msgs.ObservationSet) is Lane.MID
    for cls in (msgs.DetectionSet, msgs.PointMap, msgs.KeyframeFeatures, msgs.GroundTruthMasks):
        assert lane_of(cls) is Lane.BULK
    for cls in (msgs.TrackingResult, msgs.FrameResult, msgs.AssociationSet, msgs.GraphSnapshot):
        assert lane_of(cls) is Lane.SMALL


@pytest.mark.parametrize("compression", list(Compression))
def test_map_only_read_decompresses_no_image_chunk(
    tmp_path: Path, compression: Compression, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Reading the map stage's inputs touches only chunks that hold no sensor or bulk channel."""
    cfg = LogConfig(
        compression=compression, small_chunk_bytes=1024, mid_chunk_bytes=4096, bulk_chunk_bytes=16384
    )
    path = write_log(tmp_path / "run.mcap", _items(30), cfg)
    contents = _chunk_channels(path)
    assert len(contents) > 10
    # the chunk indexes (read with the mcap library) agree: no chunk mixes lanes
    with open(path, "rb") as f:
        summary = SeekingReader(f).get_summary()
    assert summary is not None
    lanes = {c.id: c.metadata["fslam.lane"] for c in summary.channels.values()}
    topics = {c.id: c.topic for c in summary.channels.values()}
    assert topics.keys() == lanes.keys() and len(summary.chunk_indexes) == len(contents)
    for ci in summary.chunk_indexes:
        assert len({lanes[cid] for cid in ci.message_index_offsets}) == 1
    by_topic = {topics[cid]: lanes[cid] for cid in topics}
    assert by_topic["/lift/observations"] == "mid"
    assert all(by_topic[t] == "bulk" for t in HEAVY)

    decompressed: list[int] = []
    real = reader_mod._decompress

    def spy(chunk: Chunk, p: Path) -> bytes:
        out = real(chunk, p)
        decompressed.append(zlib.crc32(out))
        return out

    monkeypatch.setattr(reader_mod, "_decompress", spy)
    log = open_log(path)
    bundles = list(log.iter_frames(MAP_INPUTS))
    assert [b.frame for b in bundles] == list(range(30))
    assert all(set(b.messages) == set(MAP_INPUTS) for b in bundles)
    assert decompressed and len(set(decompressed)) == len(decompressed)
    read_topics = set().union(*(contents[crc] for crc in decompressed))
    assert read_topics.isdisjoint(HEAVY), read_topics & set(HEAVY)
    # every chunk that holds a requested channel was read, and no other
    wanted = {crc for crc, ts in contents.items() if ts & set(MAP_INPUTS)}
    assert set(decompressed) == wanted
    # and the spy sees the bulk chunks when images are asked for
    decompressed.clear()
    assert len(log.read_topic("/sensor")) == 30
    assert set().union(*(contents[crc] for crc in decompressed)) & {"/sensor/rgb"}


def test_lighter_chunks_follow_heavier_ones(tmp_path: Path) -> None:
    """Crash-safety order: before a small chunk, the pending mid and bulk chunks are written (in that order)."""
    cfg = LogConfig(small_chunk_bytes=1024, mid_chunk_bytes=1 << 20, bulk_chunk_bytes=1 << 22)
    path = write_log(tmp_path / "run.mcap", _items(12), cfg)
    with open(path, "rb") as f:
        summary = SeekingReader(f).get_summary()
    assert summary is not None
    lanes = {c.id: c.metadata["fslam.lane"] for c in summary.channels.values()}
    order = [
        lanes[next(iter(ci.message_index_offsets))]
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    ]
    weight = {"bulk": 2, "mid": 1, "small": 0}
    # large mid/bulk limits: every mid and bulk chunk was closed by the small chunk right after it
    for i, lane in enumerate(order):
        if lane != "small":
            nxt = order[i + 1]
            assert weight[nxt] < weight[lane], order
    assert order.count("small") >= 2 and "mid" in order and "bulk" in order
    # so no mid or bulk chunk written after a small chunk holds a message from before that chunk's end
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    for i, ci in enumerate(chunks):
        if lanes[next(iter(ci.message_index_offsets))] == "small":
            for later in chunks[i + 1 :]:
                if lanes[next(iter(later.message_index_offsets))] != "small":
                    assert later.message_start_time >= ci.message_end_time
