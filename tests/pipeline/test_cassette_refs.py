"""Masks stored once: a cassette response the stage outputs as is becomes a reference to that output."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from fslam import msgs
from fslam.diff import diff_logs
from fslam.log import open_log
from fslam.pipeline import Cassette, CassetteMode, PipelineError, find_preset, load_recipe, record, replay
from fslam.pipeline.cassette import PROTOBUF_MEDIA

MEDIA = PROTOBUF_MEDIA + "fslam.DetectionSet"


def _detections(frame: int) -> msgs.DetectionSet:
    m = np.zeros((12, 16), dtype=bool)
    m[2:7, 3:9] = True
    det = msgs.Detection(
        det_id=0,
        label="handle",
        raw_label="handle",
        role=msgs.Role.U,
        score=0.9,
        box_xyxy=(3.0, 2.0, 8.0, 6.0),
        mask=msgs.Mask.from_bool(m),
        touches_border=False,
        prompt_stage=2,
    )
    return msgs.DetectionSet(frame, 100 + frame, 16, 12, "kitchen", (det,), (), ())


def _recorded(frame: int) -> tuple[Cassette, msgs.DetectionSet, bytes]:
    dets = _detections(frame)
    data = msgs.codec_for(msgs.DetectionSet).encode(dets)
    cas = Cassette(CassetteMode.RECORD)
    resp = cas.call(
        stage="perceive", frame=frame, service="segmenter", request={"f": frame}, live=lambda: (data, MEDIA)
    )
    assert resp.response == data
    cas.call(
        stage="perceive",
        frame=frame,
        service="llm",
        request={"q": 1},
        live=lambda: (b"{}", "application/json"),
    )
    return cas, dets, data


def test_response_equal_to_an_output_is_stored_as_a_reference() -> None:
    """The segmenter entry keeps no bytes, names the output and its hash; other entries are unchanged."""
    cas, dets, data = _recorded(3)
    seg, llm = cas.take(
        "perceive", {"/perceive/tags": msgs.Tags(3, 103, ("a",), (1.0,), "sim"), "/perceive/detections": dets}
    )
    assert (
        seg.response == b"" and seg.response_ref == "/perceive/detections" and len(seg.response_sha256) == 64
    )
    assert llm.response == b"{}" and llm.response_ref == ""
    # the record that goes to /perceive/cassette is much smaller than one holding the masks
    codec = msgs.codec_for(msgs.CassetteRecord)
    with_ref = codec.encode(msgs.CassetteRecord(3, 103, "perceive", (seg, llm)))
    full = codec.encode(
        msgs.CassetteRecord(3, 103, "perceive", (dataclasses.replace(seg, response=data), llm))
    )
    assert len(full) - len(with_ref) >= len(data) - 100


def test_no_reference_when_the_output_differs() -> None:
    """An output that is not byte-equal to the response (e.g. post-processed) is not referenced."""
    cas, dets, data = _recorded(3)
    other = dataclasses.replace(dets, scene_type="bathroom")
    (seg, _) = cas.take("perceive", {"/perceive/detections": other})
    assert seg.response == data and seg.response_ref == ""


def test_replay_resolves_the_reference_from_the_frames_messages() -> None:
    """Loading the entry with its frame's messages gives the original response back to the replay."""
    cas, dets, data = _recorded(5)
    entries = cas.take("perceive", {"/perceive/detections": dets})
    rep = Cassette(CassetteMode.REPLAY)
    rep.load(5, entries, {"/perceive/detections": dets})
    got = rep.call(stage="perceive", frame=5, service="segmenter", request={"f": 5}, live=None)
    assert got.response == data and got.media_type == MEDIA


def test_missing_or_changed_referent_names_channel_and_frame() -> None:
    """A reference whose output is absent or altered fails loudly, naming the cassette channel and frame."""
    cas, dets, _ = _recorded(7)
    entries = cas.take("perceive", {"/perceive/detections": dets})
    with pytest.raises(
        PipelineError, match=r"/perceive/cassette, frame 7: .*refers to /perceive/detections.*not hold"
    ):
        Cassette(CassetteMode.REPLAY).load(7, entries, {})
    changed = dataclasses.replace(dets, detections=(dataclasses.replace(dets.detections[0], score=0.5),))
    with pytest.raises(PipelineError, match=r"/perceive/cassette, frame 7: .*SHA-256"):
        Cassette(CassetteMode.REPLAY).load(7, entries, {"/perceive/detections": changed})
    # in a damaged frame a --skip-damaged replay skips, the entry stays unresolved instead
    skipping = Cassette(CassetteMode.REPLAY)
    skipping.load(7, entries, {}, damaged=True)
    with pytest.raises(PipelineError, match=r"frame 7: .*refers to /perceive/detections.*not resolved"):
        skipping.call(stage="perceive", frame=7, service="segmenter", request={"f": 7}, live=None)
    # an unresolved reference given up front is never served as an empty response
    rep = Cassette(CassetteMode.REPLAY, entries)
    with pytest.raises(PipelineError, match=r"frame 7: .*refers to /perceive/detections.*not resolved"):
        rep.call(stage="perceive", frame=7, service="segmenter", request={"f": 7}, live=None)


def test_entry_without_reference_encodes_as_before() -> None:
    """The appended fields are empty on other entries, so their bytes are those of a v1 record."""
    e = msgs.CassetteEntry("llm", "k" * 64, 0, "{}", b"abc", "application/json", "")
    data = msgs.codec_for(msgs.CassetteRecord).encode(msgs.CassetteRecord(0, 1, "perceive", (e,)))
    back = msgs.codec_for(msgs.CassetteRecord).decode(data)
    assert back.entries[0].response == b"abc" and back.entries[0].response_ref == ""
    # proto3 leaves empty strings out: no bytes of fields 8 and 9 (tags 0x42 / 0x4a) follow the entry
    inner = msgs.codec_for(msgs.CassetteRecord).encode(
        msgs.CassetteRecord(0, 1, "perceive", (dataclasses.replace(e, response_ref="x"),))
    )
    assert len(inner) == len(data) + 3


@pytest.fixture(scope="module")
def tiny_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("refs") / "tiny.mcap"
    preset = find_preset("synthetic-tiny")
    assert preset is not None
    record(
        pipeline_name="functional-slam",
        source_name="synthetic",
        recipes=[load_recipe(preset)],
        sets=["run.max_frames=9"],  # detections from frame 7 on,
        out=out,
    )
    return out


def test_recorded_log_holds_the_masks_once(tiny_log: Path) -> None:
    """Every segmenter entry of a recording references /perceive/detections; a replay from perceive is identical."""
    log = open_log(tiny_log)
    seg = [e for r in log.read_topic("/perceive/cassette") for e in r.entries if e.service == "segmenter"]
    assert seg and all(e.response == b"" and e.response_ref == "/perceive/detections" for e in seg)
    assert sum(len(d.detections) for d in log.read_topic("/perceive/detections")) > 0


def test_replay_from_perceive_uses_the_referenced_masks(tmp_path: Path, tiny_log: Path) -> None:
    """Replaying perception from the cassette gives the same bytes on every channel (masks from the references)."""
    out = tmp_path / "perceive.mcap"
    replay(tiny_log, out=out, from_stage="perceive")
    res = diff_logs(open_log(tiny_log), open_log(out))
    assert res.identical, [(c.topic, c.first_frame, c.reason) for c in res.differing()]
