"""The perceive stage without ground truth: files back ends, their cassette keys, and the back-end table."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pycocotools import mask as coco_mask

from fslam.log.runinfo import BackendKind, RunInfo, StageMode, StageRun
from fslam.msgs import CameraIntrinsics, Frame, codec_for
from fslam.msgs.perceive import DetectionSet, Tags
from fslam.perceive.files_segmenter import FilesConfig
from fslam.pipeline.cassette import Cassette, CassetteMode
from fslam.pipeline.errors import CassetteMissError, PipelineError
from fslam.pipeline.stage import StageContext, StageEnv
from fslam.pipeline.stages.perceive import (
    PERCEIVE,
    SEGMENTERS,
    TAGGERS,
    LlmBackend,
    PerceiveConfig,
    SegmenterBackend,
    TaggerBackend,
)

H, W = 96, 128
CAM = CameraIntrinsics(W, H, 110.0, 110.0, W / 2, H / 2)


def _rect(x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    m = np.zeros((H, W), bool)
    m[y0 : y1 + 1, x0 : x1 + 1] = True
    return m


def _write_frame(
    folder: Path, frame: int, shift: int, handle_score: float = 0.74
) -> list[tuple[str, float, np.ndarray]]:
    """A cabinet, a drawer and its handle (shifted per frame), as a detections file with COCO RLE masks."""
    scene = [
        ("cabinet", 0.9, _rect(20 + shift, 10, 100 + shift, 85)),
        ("drawer", 0.8, _rect(26 + shift, 16, 94 + shift, 44)),
        ("handle", handle_score, _rect(52 + shift, 26, 68 + shift, 31)),
    ]
    dets = []
    for label, score, mask in scene:
        enc = coco_mask.encode(np.asfortranarray(mask.astype(np.uint8)))
        dets.append(
            {"label": label, "score": score, "rle": {"size": [H, W], "counts": enc["counts"].decode()}}
        )
    (folder / f"{frame:06d}.json").write_text(json.dumps({"detections": dets}))
    return scene


def _frame(i: int) -> Frame:
    rgb = np.full((H, W, 3), 40 + i, np.uint8)
    return Frame(i, 1_000 + i, rgb, None, 1000.0, CAM, None)


def _run(
    cfg: PerceiveConfig, mode: CassetteMode, frames: Sequence[int], entries: Sequence[Any] = ()
) -> tuple[list[Mapping[str, Any]], tuple[Any, ...]]:
    stage = PERCEIVE.factory(cfg, StageEnv(seed=3, live=True))
    cassette = Cassette(mode, entries)
    outs = []
    for i in frames:
        f = _frame(i)
        ctx = StageContext(i, f.stamp_ns, {"/sensor": f}, {}, np.random.default_rng(0), "perceive", cassette)
        outs.append(stage.step(ctx))
    return outs, cassette.take("perceive")


def _bytes(outs: Sequence[Mapping[str, Any]]) -> list[dict[str, bytes]]:
    return [{t: codec_for(PERCEIVE.outputs[t]).encode(m) for t, m in sorted(o.items())} for o in outs]


def _files_cfg(folder: Path) -> PerceiveConfig:
    return PerceiveConfig(
        tagger=TaggerBackend.FILES, segmenter=SegmenterBackend.FILES, files=FilesConfig(path=str(folder))
    )


def test_files_back_ends_perceive_without_ground_truth(tmp_path: Path) -> None:
    """No /gt input at all: tags and detections come from the files, and a cassette replay is byte-identical."""
    scenes = [_write_frame(tmp_path, i, shift=3 * i) for i in range(3)]
    cfg = _files_cfg(tmp_path)
    outs, entries = _run(cfg, CassetteMode.RECORD, range(3))
    for out, scene in zip(outs, scenes, strict=True):
        tags: Tags = out["/perceive/tags"]
        assert tags.tags == ("cabinet", "drawer", "handle") and tags.tagger == "files"
        assert tags.scores == tuple(s for _, s, _ in scene)
        ds: DetectionSet = out["/perceive/detections"]
        assert [(d.label, d.score) for d in ds.detections] == [(lab, s) for lab, s, _ in scene]
        for d, (_, _, mask) in zip(ds.detections, scene, strict=True):
            assert np.array_equal(d.mask.to_bool(), mask)
        assert {(r.child_det, r.parent_det) for r in ds.relations if r.selected} >= {(1, 0), (2, 1)}
    assert {e.service for e in entries} >= {"tagger", "segmenter", "llm"}
    replayed, _ = _run(cfg, CassetteMode.REPLAY, range(3), entries)
    assert _bytes(replayed) == _bytes(outs)


def test_a_changed_file_changes_the_cassette_key(tmp_path: Path) -> None:
    """Editing a frame's file (one score) misses the recorded cassette; the unchanged frames still hit."""
    for i in range(2):
        _write_frame(tmp_path, i, shift=2 * i)
    cfg = _files_cfg(tmp_path)
    _, entries = _run(cfg, CassetteMode.RECORD, range(2))
    _write_frame(tmp_path, 1, shift=2, handle_score=0.73)
    with pytest.raises(CassetteMissError, match=r"frame 1: cassette miss for tagger"):
        _run(cfg, CassetteMode.REPLAY, range(2), entries)
    outs, _ = _run(cfg, CassetteMode.REPLAY, range(1), entries)
    assert outs[0]["/perceive/detections"].detections


@pytest.mark.parametrize(
    ("tagger", "segmenter", "needle"),
    [
        (
            TaggerBackend.SIMULATED,
            SegmenterBackend.FILES,
            "the simulated tagger needs the source's ground truth",
        ),
        (
            TaggerBackend.FILES,
            SegmenterBackend.SIMULATED,
            "the simulated segmenter needs the source's ground truth",
        ),
    ],
)
def test_only_the_simulated_back_ends_need_ground_truth(
    tmp_path: Path, tagger: TaggerBackend, segmenter: SegmenterBackend, needle: str
) -> None:
    """Without /gt, a simulated back end says it needs it and which key to change; nothing else asks for it."""
    _write_frame(tmp_path, 0, shift=0)
    cfg = PerceiveConfig(tagger=tagger, segmenter=segmenter, files=FilesConfig(path=str(tmp_path)))
    with pytest.raises(PipelineError) as exc:
        _run(cfg, CassetteMode.RECORD, [0])
    msg = str(exc.value)
    key = "perceive.tagger" if tagger is TaggerBackend.SIMULATED else "perceive.segmenter"
    assert needle in msg and "/gt/masks" in msg and key in msg and "frame 0" in msg, msg


def test_declared_reads_and_back_end_kinds() -> None:
    """The stage reads /gt only for simulated back ends, /track/result only to gate; kinds name each back end."""
    sim = PerceiveConfig()
    files = PerceiveConfig(tagger=TaggerBackend.FILES, segmenter=SegmenterBackend.FILES)
    gated = PerceiveConfig(
        tagger=TaggerBackend.FILES, segmenter=SegmenterBackend.FILES, keyframes_only_after_lock=True
    )
    assert PERCEIVE.read_topics(sim) == ("/sensor", "/gt/masks", "/gt/scene")
    assert PERCEIVE.read_topics(files) == ("/sensor",)
    assert PERCEIVE.read_topics(gated) == ("/sensor", "/track/result")
    mixed = PerceiveConfig(segmenter=SegmenterBackend.FILES, llm_backend=LlmBackend.HTTP)
    assert PERCEIVE.read_topics(mixed) == ("/sensor", "/gt/masks", "/gt/scene")
    assert PERCEIVE.backends(sim) == (
        ("tagger", BackendKind.SIMULATED),
        ("LLM", BackendKind.SIMULATED),
        ("segmenter", BackendKind.SIMULATED),
    )
    assert PERCEIVE.backends(mixed) == (
        ("tagger", BackendKind.SIMULATED),
        ("LLM", BackendKind.REAL),
        ("segmenter", BackendKind.FILES),
    )
    assert set(TAGGERS) == set(TaggerBackend) and set(SEGMENTERS) == set(SegmenterBackend)


def test_run_info_keeps_the_kinds_and_reads_older_logs() -> None:
    """The stage record holds every back end's kind; one written before the kinds lists only simulated ones."""
    backends = (("tagger", BackendKind.FILES), ("LLM", BackendKind.REAL), ("segmenter", BackendKind.ORACLE))
    info = RunInfo("0", "record", "p", {}, 0, {}, (StageRun("perceive", StageMode.LIVE, backends),), {})
    meta = info.to_metadata()
    assert json.loads(meta["stages"]) == [
        {
            "name": "perceive",
            "mode": "live",
            "backends": [["tagger", "files"], ["LLM", "real"], ["segmenter", "oracle"]],
        }
    ]
    back = RunInfo.from_metadata(meta, path="x").stages[0]
    assert back.backends == backends and back.simulated == ()
    old = {
        **meta,
        "stages": json.dumps([{"name": "perceive", "mode": "live", "simulated": ["tagger", "LLM"]}]),
    }
    legacy = RunInfo.from_metadata(old, path="x").stages[0]
    assert legacy.backends == (("tagger", BackendKind.SIMULATED), ("LLM", BackendKind.SIMULATED))
    assert legacy.simulated == ("tagger", "LLM")
