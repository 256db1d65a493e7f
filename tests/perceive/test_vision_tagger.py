"""The vision-chat tagger through the real client against a real HTTP server on 127.0.0.1."""

from __future__ import annotations

import base64
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from fslam.errors import ConfigError
from fslam.perceive import Fault, LlmClient, LlmConfig, SimulatedLlmServer
from fslam.perceive.errors import PerceiveError
from fslam.perceive.files_segmenter import FilesConfig
from fslam.perceive.vision_tagger import (
    VisionTaggerConfig,
    parse_tags_reply,
    vision_client,
    vision_tag_frame,
)
from fslam.pipeline import Cassette, CassetteMode, StageContext
from tests.perceive.helpers import KEY, Sleeps, cassette_ctx, random_rgb

VOCAB = ("drawer", "handle", "refrigerator", "kitchen")


def _completion(content: str) -> bytes:
    return json.dumps(
        {
            "model": "llava-test",
            "choices": [
                {"index": 0, "message": {"role": "assistant", "content": content}, "finish_reason": "stop"}
            ],
            "usage": {"prompt_tokens": 10, "completion_tokens": 5},
        }
    ).encode()


def _client(server: SimulatedLlmServer, cfg: VisionTaggerConfig) -> LlmClient:
    llm = LlmConfig(base_url=server.url, timeout_s=5.0, model="deepseek-chat")
    return vision_client(cfg, llm, sleep=Sleeps(), environ={"DEEPSEEK_API_KEY": KEY})


def test_image_in_the_request_vocabulary_in_the_prompt_tags_from_the_reply(
    server: SimulatedLlmServer,
) -> None:
    """The PNG data URL decodes to the frame; the reply's vocabulary labels become the tags."""
    reply = {
        "tags": [
            {"label": "Handle", "score": 0.7},
            {"label": "drawer", "score": 0.9},
            {"label": "spaceship", "score": 0.99},
            {"label": "kitchen", "score": 0.2},
        ]
    }
    server.push_faults(Fault(body=_completion("```json\n" + json.dumps(reply) + "\n```")))
    cfg = VisionTaggerConfig(model="llava-test", labels=VOCAB, min_score=0.3)
    rgb = random_rgb(3)
    cassette = Cassette(CassetteMode.RECORD)
    tags = vision_tag_frame(cassette_ctx(cassette, 4), _client(server, cfg), cfg, rgb, frame=4)
    assert (tags.tags, tags.scores, tags.rejected) == (("drawer", "handle"), (0.9, 0.7), ("spaceship",))

    (got,) = server.requests
    assert got.body["model"] == "llava-test" and got.headers["authorization"] == f"Bearer {KEY}"
    text, image = got.body["messages"][1]["content"]
    assert json.dumps(list(VOCAB)) in text["text"]
    url = image["image_url"]["url"]
    assert url.startswith("data:image/png;base64,")
    png = np.frombuffer(base64.b64decode(url.split(",", 1)[1]), dtype=np.uint8)
    assert cv2.imdecode(png, cv2.IMREAD_COLOR)[:, :, ::-1].tolist() == rgb.tolist()

    (entry,) = cassette.take("perceive")
    assert (
        entry.service == "tagger" and "base64" not in entry.request_json and "sha256:" in entry.request_json
    )
    assert KEY not in entry.request_json


def test_replay_needs_no_server(server: SimulatedLlmServer) -> None:
    """Record once, then replay the same frame from the cassette with no endpoint configured."""
    server.push_faults(Fault(body=_completion(json.dumps({"tags": [{"label": "refrigerator", "score": 1}]}))))
    cfg = VisionTaggerConfig(labels=VOCAB)
    rec = Cassette(CassetteMode.RECORD)
    live = vision_tag_frame(cassette_ctx(rec, 4), _client(server, cfg), cfg, random_rgb(3))
    offline = vision_client(cfg, LlmConfig())  # no base_url: a live call would be a ConfigError
    again = vision_tag_frame(
        cassette_ctx(Cassette(CassetteMode.REPLAY, rec.take("perceive")), 4), offline, cfg, random_rgb(3)
    )
    assert again == live and live.tags == ("refrigerator",)
    with pytest.raises(ConfigError, match=r"perceive\.llm\.base_url"):
        vision_tag_frame(cassette_ctx(Cassette(CassetteMode.RECORD), 4), offline, cfg, random_rgb(3))


def test_a_reply_of_the_wrong_shape_is_a_recorded_failure(server: SimulatedLlmServer) -> None:
    """A JSON object that is not the tags object fails the call; the replay fails the same way."""
    server.push_faults(Fault(body=_completion(json.dumps({"tags": [{"label": "drawer"}]}))))
    cfg = VisionTaggerConfig(labels=VOCAB)
    rec = Cassette(CassetteMode.RECORD)
    with pytest.raises(PerceiveError, match=r"frame 4: the vision tagger failed: .*tags\[0\]") as live:
        vision_tag_frame(cassette_ctx(rec, 4), _client(server, cfg), cfg, random_rgb(3), frame=4)
    rep = Cassette(CassetteMode.REPLAY, rec.take("perceive"))
    with pytest.raises(PerceiveError) as replayed:
        vision_tag_frame(cassette_ctx(rep, 4), vision_client(cfg, LlmConfig()), cfg, random_rgb(3), frame=4)
    assert str(replayed.value) == str(live.value)


@pytest.mark.parametrize(
    ("reply", "why"),
    [
        ({"labels": []}, "exactly \\['tags'\\]"),
        ({"tags": "drawer"}, "must be a list"),
        ({"tags": ["drawer"]}, "exactly 'label' and 'score'"),
        ({"tags": [{"label": 3, "score": 0.5}]}, "label must be a string"),
        ({"tags": [{"label": "drawer", "score": "high"}]}, "score must be a number"),
        ({"tags": [{"label": "drawer", "score": 1.5}]}, "in \\[0, 1\\]"),
    ],
)
def test_parse_is_strict(reply: dict, why: str) -> None:
    """Every departure from the tags object is an error that says what is wrong."""
    with pytest.raises(ValueError, match=why):
        parse_tags_reply(reply, VOCAB, max_tags=5, min_score=0.0)


def test_parse_keeps_the_best_score_per_label_and_the_cap() -> None:
    """A repeated label keeps its best score; at most max_tags, best first."""
    reply = {
        "tags": [
            {"label": "drawer", "score": 0.2},
            {"label": "kitchen", "score": 0.5},
            {"label": "drawer", "score": 0.8},
            {"label": "handle", "score": 0.5},
        ]
    }
    got = parse_tags_reply(reply, VOCAB, max_tags=2, min_score=0.0)
    assert (got.tags, got.scores) == (("drawer", "handle"), (0.8, 0.5))


def test_the_stage_tags_through_the_vision_endpoint(server: SimulatedLlmServer, tmp_path: Path) -> None:
    """perceive.tagger = vision_llm: the frame goes to the endpoint, its tags are /perceive/tags (kind real)."""
    from fslam.log.runinfo import BackendKind
    from fslam.msgs import CameraIntrinsics, Frame
    from fslam.pipeline.stage import StageEnv
    from fslam.pipeline.stages.perceive import PERCEIVE, PerceiveConfig, SegmenterBackend, TaggerBackend

    server.push_faults(
        Fault(body=_completion(json.dumps({"tags": [{"label": "refrigerator", "score": 0.8}]})))
    )
    (tmp_path / "000000.json").write_text(json.dumps({"detections": []}))
    cfg = PerceiveConfig(
        tagger=TaggerBackend.VISION_LLM,
        segmenter=SegmenterBackend.FILES,
        files=FilesConfig(path=str(tmp_path)),
        llm=LlmConfig(require_api_key=False),
        vision_tagger=VisionTaggerConfig(base_url=server.url, model="llava-test", labels=VOCAB),
    )
    assert PERCEIVE.backends(cfg)[0] == ("tagger", BackendKind.REAL)
    rgb = random_rgb(3)
    frame = Frame(0, 5, rgb, None, 1000.0, CameraIntrinsics(64, 48, 50.0, 50.0, 32.0, 24.0), None)
    stage = PERCEIVE.factory(cfg, StageEnv(seed=0, live=True))
    cassette = Cassette(CassetteMode.RECORD)
    out = stage.step(
        StageContext(0, 5, {"/sensor": frame}, {}, np.random.default_rng(0), "perceive", cassette)
    )
    tags = out["/perceive/tags"]
    assert (tags.tags, tags.scores, tags.tagger) == (("refrigerator",), (0.8,), "vision_llm")
    (got,) = server.requests
    assert got.body["model"] == "llava-test" and got.body["messages"][1]["content"][1]["type"] == "image_url"
    assert any(e.service == "tagger" and "sha256:" in e.request_json for e in cassette.take("perceive"))
