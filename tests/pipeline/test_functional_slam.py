"""The full pipeline on the synthetic world and on real TUM frames: replays, cassette, secrets, loops, ATE."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from fslam.diff import diff_logs
from fslam.eval.log_eval import _gt_poses, evaluate_log
from fslam.geom.se3 import inv_T
from fslam.log import open_log
from fslam.msgs import TrackStatus
from fslam.pipeline import CassetteMissError, find_preset, load_recipe, record, replay
from tests.conftest import CliResult, shared_data

STAGES = ["track", "perceive", "loop", "optimize"]


@pytest.fixture(scope="module")
def tiny_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The synthetic-tiny preset with the whole front end, recorded once."""
    out = tmp_path_factory.mktemp("tiny") / "tiny.mcap"
    preset = find_preset("synthetic-tiny")
    assert preset is not None
    recipe = load_recipe(preset)
    record(pipeline_name="functional-slam", source_name="synthetic", recipes=[recipe], out=out)
    return out


def test_tiny_run_writes_every_stage(tiny_log: Path) -> None:
    """Sensors, ground truth, tags, LLM exchanges, detections with relation hints, loops and poses are logged."""
    log = open_log(tiny_log)
    topics = set(log.logical_topics())
    for t in ("/sensor", "/gt/masks", "/gt/scene", "/track/result", "/track/features", "/perceive/tags",
              "/perceive/llm", "/perceive/frame_result", "/perceive/detections", "/perceive/cassette",
              "/loop/candidates", "/loop/verification"):  # fmt: skip
        assert t in topics, t
    exchanges = [e for s in log.read_topic("/perceive/llm") for e in s.exchanges]
    kinds = {e.kind.value for e in exchanges}
    assert {"scene_classify", "incremental"} <= kinds
    assert all(e.status == "ok" for e in exchanges)
    dets = log.read_topic("/perceive/detections")
    assert sum(len(d.detections) for d in dets) > 0
    services = {e.service for r in log.read_topic("/perceive/cassette") for e in r.entries}
    assert services == {"tagger", "llm", "segmenter"}
    names = set(log.attachments())
    assert "ground_truth/scene.json" in names and any(n.endswith(".annotations.json") for n in names)


@pytest.mark.parametrize("stage", STAGES)
def test_replay_from_each_stage_is_identical(tmp_path: Path, tiny_log: Path, stage: str) -> None:
    """Replaying from any stage (perceive from the cassette) reproduces every channel byte for byte."""
    out = tmp_path / f"{stage}.mcap"
    replay(tiny_log, out=out, from_stage=stage)
    res = diff_logs(open_log(tiny_log), open_log(out))
    assert res.identical, [(c.topic, c.first_frame, c.reason) for c in res.differing()]


def test_perceive_replay_needs_the_cassette(
    tmp_path: Path, tiny_log: Path, cli: Callable[..., CliResult]
) -> None:
    """A changed segmenter setting is a cassette miss in replay mode (one line, exit 1); fill recomputes."""
    out = tmp_path / "miss.mcap"
    r = cli(
        "replay", tiny_log, "--from", "perceive", "--set", "perceive.sim_segmenter.miss_base=0.5", "-o", out
    )
    assert r.exit_code == 1
    line = r.stderr.strip()
    assert "\n" not in line and "stage 'perceive'" in line and "segmenter" in line and "key " in line
    with pytest.raises(CassetteMissError):
        replay(
            tiny_log,
            out=tmp_path / "miss2.mcap",
            from_stage="perceive",
            sets=["perceive.sim_segmenter.miss_base=0.5"],
        )
    filled = tmp_path / "fill.mcap"
    replay(
        tiny_log,
        out=filled,
        from_stage="perceive",
        sets=["perceive.sim_segmenter.miss_base=0.5", 'cassette.mode="fill"'],
    )
    res = diff_logs(open_log(tiny_log), open_log(filled))
    assert "/perceive/detections" in {c.topic for c in res.differing()}
    assert "/perceive/llm" not in {c.topic for c in res.differing()}


def test_http_llm_key_never_reaches_the_log(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """With the real HTTP client against a local server, the API key is used but appears nowhere in the log."""
    from fslam.log.reader import LogFile
    from fslam.perceive import SimulatedLlmServer

    key = "sk-test-9f8e7d6c5b4a39281706"
    monkeypatch.setenv("FSLAM_TEST_LLM_KEY", key)
    out = tmp_path / "http.mcap"
    with SimulatedLlmServer() as server:
        record(
            pipeline_name="functional-slam",
            source_name="synthetic",
            sets=[
                'source.preset="tiny"',
                "source.trajectory.num_frames=6",
                'perceive.llm_backend="http"',
                f'perceive.llm.base_url="{server.url}"',
                'perceive.llm.api_key_env="FSLAM_TEST_LLM_KEY"',
                'log.compression="none"',
            ],
            out=out,
        )
        auth = {r.headers.get("authorization") for r in server.requests}
    assert auth == {f"Bearer {key}"}
    raw = out.read_bytes()
    assert key.encode() not in raw  # uncompressed: every message, metadata and attachment byte is here
    lf = LogFile(out)
    assert not any(key.encode() in m.data for m in lf.iter_raw())
    exchanges = [e for s in open_log(out).read_topic("/perceive/llm") for e in s.exchanges]
    assert exchanges and all(e.status == "ok" for e in exchanges)
    assert json.loads(exchanges[0].request_json)["body"]["model"] == "deepseek-chat"
    # a replay needs neither the server nor the key
    monkeypatch.delenv("FSLAM_TEST_LLM_KEY")
    again = tmp_path / "again.mcap"
    replay(out, out=again, from_stage="perceive")
    assert diff_logs(open_log(out), open_log(again)).identical


def test_tum_cabinet_tracks_closes_the_loop_and_lowers_ate(tmp_path: Path) -> None:
    """Real Kinect frames: tracking holds on all 58 frames, the end-of-orbit loop is verified and added,
    and loop-closed ATE is below odometry-only ATE."""
    data = shared_data("tum_fr3_cabinet")
    out = tmp_path / "cabinet.mcap"
    record(pipeline_name="slam", source_name="tum", sets=[f'source.path="{data}"'], out=out)
    log = open_log(out)
    tracks = log.read_topic("/track/result")
    assert len(tracks) == 58
    assert tracks[0].status is TrackStatus.INIT and all(t.status is TrackStatus.OK for t in tracks[1:])
    kf_frame = {t.new_kf_id: t.frame for t in tracks if t.is_keyframe}
    gt = _gt_poses(log)
    added = [
        (d.kf_query, d.kf_match) for s in log.read_topic("/optimize/loops") for d in s.decisions if d.added
    ]
    ver = {(r.kf_query, r.kf_match): r for v in log.read_topic("/loop/verification") for r in v.results}
    end_loops = [(a, b) for a, b in added if kf_frame[a] >= 52 and kf_frame[b] <= 4]
    assert end_loops, added
    for a, b in end_loops:  # the verified relative pose agrees with the motion capture
        rel = inv_T(gt[kf_frame[a]][1]) @ gt[kf_frame[b]][1]
        assert np.linalg.norm(rel[:3, 3] - ver[(a, b)].T_query_match[:3, 3]) < 0.05
    ev = evaluate_log(log)
    loop_mm, odo_mm = ev.ate["optimized"].rmse_mm, ev.ate["odometry"].rmse_mm
    assert loop_mm < odo_mm - 3.0, (loop_mm, odo_mm)
    assert odo_mm < 100.0


def test_repetitive_world_drifts_and_loop_closure_lowers_ate(tmp_path: Path) -> None:
    """The CPU tracker drifts on the repetitive preset; verified, gated loops lower the ATE (identical
    cabinets on opposite walls produce false loops that the consistency gate must refuse)."""
    preset = find_preset("synthetic-repetitive")
    assert preset is not None
    out = tmp_path / "rep.mcap"
    record(
        pipeline_name="slam",
        source_name="synthetic",
        recipes=[load_recipe(preset)],
        sets=["source.render.width=240", "source.render.height=180", "source.trajectory.num_frames=350"],
        out=out,
    )
    log = open_log(out)
    ev = evaluate_log(log)
    loop_mm, odo_mm = ev.ate["optimized"].rmse_mm, ev.ate["odometry"].rmse_mm
    assert odo_mm > 15.0, odo_mm  # measurable drift
    assert loop_mm < 0.7 * odo_mm, (loop_mm, odo_mm)
    refused = [d for s in log.read_topic("/optimize/loops") for d in s.decisions if not d.added]
    assert refused, "the repetitive world should propose loops the gate refuses"


@pytest.mark.parametrize(
    ("setting", "needle"),
    [
        ('track.backbone="mast3r"', "track.backbone = mast3r: not implemented in this build"),
        ('perceive.tagger="ram++"', "perceive.tagger = ram++: not implemented in this build"),
    ],
)
def test_unimplemented_model_backends_say_so(
    tmp_path: Path, cli: Callable[..., CliResult], setting: str, needle: str
) -> None:
    """Back ends without an adapter fail at once with one line saying so; no log is left."""
    out = tmp_path / "x.mcap"
    r = cli("record", "synthetic-tiny", "-o", out, "--set", setting)
    assert r.exit_code == 1 and needle in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert "would not help" in r.stderr
    assert not out.exists()


@pytest.mark.parametrize("backend", ['perceive.segmenter="sam3"', 'perceive.tagger="clip"'])
def test_model_backends_without_weights_name_the_key(
    tmp_path: Path, cli: Callable[..., CliResult], backend: str
) -> None:
    """SAM3 / CLIP without a weights folder: one line naming the path key, no log left."""
    out = tmp_path / "x.mcap"
    r = cli("record", "synthetic-tiny", "-o", out, "--set", backend)
    key = "perceive.sam3.model_path" if "sam3" in backend else "perceive.clip.model_path"
    assert r.exit_code == 1 and key in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not out.exists()
