"""``fslam bench log``'s workload: valid stage messages on the new types, and the map-replay chunk selection."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fslam import msgs
from fslam.bench.log_suite import MAP_REPLAY_TOPICS, _read_map_inputs, _write, chunk_selection, stage_messages
from fslam.log import LogConfig, open_log
from fslam.sources.builtin import BuiltinConfig, BuiltinSource
from tests.log.helpers import write_log


def test_stage_messages_round_trip_on_the_current_types() -> None:
    """Every message of a keyframe and a non-keyframe encodes and decodes exactly; the tick comes last."""
    rng = np.random.default_rng(0)
    for i in (0, 1):
        items = stage_messages(i, 1_000 + i, rng, h=120, w=160)
        assert items[-1] == ("/source/frame", items[-1][1]) and isinstance(items[-1][1], msgs.FrameTick)
        topics = [t for t, _ in items]
        assert len(topics) == len(set(topics))
        for topic, m in items:
            assert type(m) in msgs.MESSAGE_TYPES.values(), topic
            assert (m.frame, m.stamp_ns) == (i, 1_000 + i), topic
            codec = msgs.codec_for(type(m))
            assert msgs.messages_equal(codec.decode(codec.encode(m)), m), topic
        kinds = {t: type(m) for t, m in items}
        assert kinds["/lift/observations"] is msgs.ObservationSet
        assert kinds["/map/association"] is msgs.AssociationSet
        assert kinds["/map/events"] is msgs.MapEvents
        assert ("/map/graph" in kinds) == (i == 0) and (i > 0 or kinds["/map/graph"] is msgs.GraphSnapshot)


def test_map_replay_inputs_skip_every_image_chunk(tmp_path: Path) -> None:
    """On a workload log with images, the map-replay topics select only small- and mid-lane chunks."""
    frames = list(BuiltinSource(BuiltinConfig(frames=6, width=64, height=48, fps=30.0), 0).frames())
    path = tmp_path / "w.mcap"
    _write(path, frames, LogConfig(small_chunk_bytes=4096, mid_chunk_bytes=8192, bulk_chunk_bytes=16384))
    sel = chunk_selection(path, MAP_REPLAY_TOPICS)
    assert 0 < sel["chunks_read"] < sel["chunks_total"]
    log = open_log(path)
    lane = {c.topic: c.metadata["fslam.lane"] for c in log.channels()}
    assert lane["/lift/observations"] == "mid" and lane["/sensor/rgb"] == "bulk"
    lf = log.files[0]
    topic_of = {c.id: c.topic for c in lf.channels_by_id.values()}
    ids = {cid for cid, t in topic_of.items() if t in MAP_REPLAY_TOPICS}
    for ci in lf.chunk_indexes:
        if ids & ci.message_index_offsets.keys():
            assert {lane[topic_of[c]] for c in ci.message_index_offsets} <= {"small", "mid"}
    _, n = _read_map_inputs(path)
    assert n == 6 * len(MAP_REPLAY_TOPICS)


def test_log_bytes_counts_frames_and_splits_payload_by_channel_group(tmp_path: Path) -> None:
    """Per-frame payload of each group is the encoded size of its messages; frames come from the ticks."""
    from fslam.bench.log_suite import log_bytes

    n = 5
    items = []
    for i in range(n):
        inst = np.zeros((48, 64), dtype=np.int32)
        inst[5 : 5 + i + 3, 10:40] = i + 1
        items += [
            ("/gt/masks", msgs.GroundTruthMasks(i, 10 * i, inst, (inst > 0).astype(np.uint8))),
            ("/perceive/tags", msgs.Tags(i, 10 * i, ("cup",) * (i + 1), (0.5,) * (i + 1), "t")),
            ("/source/frame", msgs.FrameTick(i, 10 * i)),
        ]
    path = write_log(tmp_path / "b.mcap", items)
    want: dict[str, int] = {"gt_masks": 0, "small": 0}
    for topic, m in items:
        want["gt_masks" if topic == "/gt/masks" else "small"] += len(msgs.codec_for(type(m)).encode(m))
    out = log_bytes(path)
    assert out["frames"] == n
    assert out["file_mb_per_frame"] == pytest.approx(path.stat().st_size / n / 1e6)
    assert out["attachments_mb"] == 0.0
    groups = out["groups"]
    assert groups["gt_masks"]["payload_kb_per_frame"] == pytest.approx(want["gt_masks"] / n / 1e3)
    assert groups["small"]["payload_kb_per_frame"] == pytest.approx(want["small"] / n / 1e3)
    assert groups["images"] == {"payload_kb_per_frame": 0.0, "zstd_kb_per_frame": 0.0}
    assert 0 < groups["small"]["zstd_kb_per_frame"] < groups["small"]["payload_kb_per_frame"]
