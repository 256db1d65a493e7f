"""The perceive stage end to end with real model back ends: the CLIP tagger and SAM3 on tiny random models."""

from __future__ import annotations

import shutil
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from fslam.errors import ConfigError
from fslam.log.runinfo import BackendKind
from fslam.msgs import CameraIntrinsics, Frame, codec_for
from fslam.perceive.clip_tagger import ClipTaggerConfig
from fslam.perceive.config import LlmConfig, SceneConfig
from fslam.perceive.relations2d import Rules2DConfig
from fslam.perceive.sam3_segmenter import Sam3SegmenterConfig
from fslam.pipeline import Cassette, CassetteMode, StageContext
from fslam.pipeline.stage import StageEnv
from fslam.pipeline.stages.perceive import PERCEIVE, PerceiveConfig, SegmenterBackend, TaggerBackend
from tests.perceive.test_clip_tagger import tiny_clip
from tests.perceive.test_sam3_segmenter import tiny_sam3

H, W = 48, 64


@pytest.fixture(autouse=True, scope="module")
def _one_thread() -> Iterator[None]:
    """Tiny models run ~15x faster on one torch thread than on a busy shared CPU; restored after."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


CAM = CameraIntrinsics(W, H, 60.0, 60.0, W / 2, H / 2)


@pytest.fixture(scope="module")
def weights(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Tiny SAM3 and CLIP checkpoint folders."""
    return tiny_sam3(tmp_path_factory), tiny_clip(tmp_path_factory)


def _cfg(sam3: Path, clip: Path) -> PerceiveConfig:
    return PerceiveConfig(
        tagger=TaggerBackend.CLIP,
        segmenter=SegmenterBackend.SAM3,
        llm=LlmConfig(scene=SceneConfig(fixed_scene="kitchen")),
        # a random model's scores sit near 0.25: open thresholds let its answers reach the DetectionSet
        rules=Rules2DConfig(confidence_thr=0.0, score_thr_o=0.0, score_thr_c=0.0, score_thr_u=0.0),
        sam3=Sam3SegmenterConfig(model_path=str(sam3), confidence=0.0),
        clip=ClipTaggerConfig(model_path=str(clip), top_k=6, min_score=0.0),
    )


def _frame(i: int) -> Frame:
    rgb = np.random.default_rng(i).integers(0, 256, (H, W, 3), dtype=np.uint8)
    return Frame(i, 1_000 + i, rgb, None, 1000.0, CAM, None)


def _run(
    cfg: PerceiveConfig,
    mode: CassetteMode,
    frames: Sequence[int],
    entries: Sequence[Any] = (),
    live: bool = True,
) -> tuple[list[Mapping[str, Any]], tuple[Any, ...]]:
    stage = PERCEIVE.factory(cfg, StageEnv(seed=3, live=live))
    cassette = Cassette(mode, entries)
    outs = []
    for i in frames:
        f = _frame(i)
        ctx = StageContext(i, f.stamp_ns, {"/sensor": f}, {}, np.random.default_rng(0), "perceive", cassette)
        outs.append(stage.step(ctx))
    return outs, cassette.take("perceive")


def _bytes(outs: Sequence[Mapping[str, Any]]) -> list[dict[str, bytes]]:
    return [{t: codec_for(PERCEIVE.outputs[t]).encode(m) for t, m in sorted(o.items())} for o in outs]


def test_real_back_ends_record_then_replay_without_weights(
    weights: tuple[Path, Path], tmp_path: Path
) -> None:
    """Tags from CLIP, detections from SAM3, no /gt; the replay with both folders removed is byte-identical."""
    sam3 = shutil.copytree(weights[0], tmp_path / "sam3")
    clip = shutil.copytree(weights[1], tmp_path / "clip")
    cfg = _cfg(sam3, clip)
    assert PERCEIVE.reads(cfg) == ("/sensor",)
    assert PERCEIVE.backends(cfg) == (
        ("tagger", BackendKind.REAL),
        ("LLM", BackendKind.SIMULATED),
        ("segmenter", BackendKind.REAL),
    )
    outs, entries = _run(cfg, CassetteMode.RECORD, range(1))
    for out in outs:
        tags = out["/perceive/tags"]
        assert tags.tagger == "clip" and len(tags.tags) == 6
        ds = out["/perceive/detections"]
        assert (ds.image_width, ds.image_height) == (W, H) and len(ds.detections) > 0
        assert all(d.mask.to_bool().shape == (H, W) and d.mask.area() > 0 for d in ds.detections)
    assert {e.service for e in entries} == {"tagger", "segmenter", "llm"}
    shutil.rmtree(sam3)
    shutil.rmtree(clip)
    replayed, _ = _run(cfg, CassetteMode.REPLAY, range(1), entries, live=False)
    assert _bytes(replayed) == _bytes(outs)


def test_recording_without_sam3_weights_names_the_key(weights: tuple[Path, Path], tmp_path: Path) -> None:
    """A live stage with a missing weights folder fails at once, naming perceive.sam3.model_path."""
    cfg = _cfg(tmp_path / "gone", weights[1])
    with pytest.raises(ConfigError, match=r"perceive\.sam3\.model_path"):
        PERCEIVE.factory(cfg, StageEnv(seed=0, live=True))
    cfg = replace(_cfg(weights[0], weights[1]), clip=ClipTaggerConfig(model_path=""))
    with pytest.raises(ConfigError, match=r"perceive\.clip\.model_path"):
        PERCEIVE.factory(cfg, StageEnv(seed=0, live=True))
