"""A vision-capable chat model as the tagger (``perceive.tagger = "vision_llm"``), over the OpenAI-compatible client.

One chat-completions request per frame: the system message, then a user message with two parts, the
instruction text (the vocabulary inlined, :data:`VISION_TAGS_TEMPLATE`) and the frame as a base64 PNG
``image_url`` data URL (the OpenAI vision format that llama.cpp's server, vLLM and ollama's ``/v1``
route accept; docs/perceive-models.md). The answer must be a JSON object
``{"tags": [{"label": <vocabulary label>, "score": <0..1>}, ...]}``; it is checked strictly
(:func:`parse_tags_reply`): any other shape is a recorded failure of the call. Labels outside the
vocabulary are not tags (a chat model may add words); they are dropped and the answer says which.
Tags with a score below ``min_score`` are dropped; at most ``max_tags`` are kept, best first.

The client (:class:`~fslam.perceive.llm_client.LlmClient`) brings its retries, ``/v1`` fallback and key
handling; the endpoint is ``perceive.llm``'s unless ``perceive.vision_tagger.base_url`` / ``model`` say
otherwise. The cassette request (service ``tagger``) holds the chat body with the image replaced by its
SHA-256, so the key follows the image while the log does not store a copy of every frame inside its
requests; the HTTP request carries the real data URL.
"""

from __future__ import annotations

import base64
import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from fslam.config import check_range, setting
from fslam.errors import ConfigError
from fslam.external import CallServer, ExternalCallError, canonical_json
from fslam.perceive.clip_tagger import scene_vocabulary
from fslam.perceive.config import LlmConfig
from fslam.perceive.errors import PerceiveError
from fslam.perceive.labels import normalize_label
from fslam.perceive.llm_client import LlmClient
from fslam.perceive.prompts import SYSTEM_MESSAGE

__all__ = [
    "CONFIG_PREFIX",
    "SERVICE",
    "VISION_TAGS_TEMPLATE",
    "VisionTaggerConfig",
    "VisionTags",
    "encode_png",
    "keyed_request",
    "parse_tags_reply",
    "tag_live",
    "vision_client",
    "vision_tag_frame",
    "vision_tags_request",
]

#: Where the stage mounts :class:`VisionTaggerConfig`; used in error messages.
CONFIG_PREFIX = "perceive.vision_tagger"
#: Cassette service of every tagger call.
SERVICE = "tagger"

#: The instruction; ``{vocabulary}`` is a JSON list of the labels, ``{max_tags}`` the cap.
VISION_TAGS_TEMPLATE = (
    "Look at the image and list the things from the vocabulary below that are visible in it.\n"
    "Vocabulary (use these labels exactly): {vocabulary}\n"
    "Answer with one JSON object and nothing else, of the form "
    '{{"tags": [{{"label": "<label from the vocabulary>", "score": <confidence between 0 and 1>}}]}}, '
    "at most {max_tags} tags, most confident first. If nothing from the vocabulary is visible, answer "
    '{{"tags": []}}.'
)


@dataclass(frozen=True)
class VisionTaggerConfig:
    """The vision-chat tagger (``perceive.vision_tagger``); the endpoint defaults to ``perceive.llm``'s."""

    base_url: str = setting(
        "", "OpenAI-compatible base URL of the vision model (empty: perceive.llm.base_url)."
    )
    model: str = setting("", "Vision model name sent in the request (empty: perceive.llm.model).")
    labels: tuple[str, ...] = setting(
        (), "The vocabulary (empty: the knowledge table's labels and scene cues)."
    )
    max_tags: int = setting(20, "At most this many tags per frame (asked for, and enforced).")
    min_score: float = setting(0.0, "Drop a tag whose stated score is below this.")
    max_tokens: int = setting(600, "Token budget of one reply.")

    def __post_init__(self) -> None:
        p = CONFIG_PREFIX
        check_range(f"{p}.max_tags", self.max_tags, lo=1)
        check_range(f"{p}.min_score", self.min_score, lo=0.0, hi=1.0)
        check_range(f"{p}.max_tokens", self.max_tokens, lo=1)
        url = self.base_url.strip()
        if url and "://" not in url:
            raise ConfigError(
                f"'{p}.base_url' = {self.base_url!r} is not a URL (expected http:// or https://)"
            )
        if any(not normalize_label(x) for x in self.labels):
            raise ConfigError(f"'{p}.labels' holds an empty label")

    def vocabulary(self) -> tuple[str, ...]:
        """The labels offered, normalised, in a fixed order."""
        if self.labels:
            return tuple(dict.fromkeys(normalize_label(x) for x in self.labels))
        return scene_vocabulary()


@dataclass(frozen=True)
class VisionTags:
    """A parsed, checked answer: tags best first, their scores, and the labels dropped as out of vocabulary."""

    tags: tuple[str, ...]
    scores: tuple[float, ...]
    rejected: tuple[str, ...]


def vision_client(cfg: VisionTaggerConfig, llm: LlmConfig, **kwargs: Any) -> LlmClient:
    """The client for the vision endpoint: ``perceive.llm`` with this section's overrides."""
    changes: dict[str, Any] = {"max_tokens": cfg.max_tokens}
    if cfg.base_url.strip():
        changes["base_url"] = cfg.base_url
    if cfg.model.strip():
        changes["model"] = cfg.model
    return LlmClient(replace(llm, **changes), **kwargs)


def encode_png(rgb: np.ndarray) -> bytes:
    """The H×W×3 uint8 image as PNG bytes (OpenCV, deterministic)."""
    import cv2

    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise PerceiveError(f"vision tagger: expected an H×W×3 uint8 image, got {rgb.dtype} {rgb.shape}")
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[:, :, ::-1]))
    if not ok:
        raise PerceiveError("vision tagger: PNG encoding failed")
    return buf.tobytes()


def vision_tags_request(
    cfg: VisionTaggerConfig, client: LlmClient, image_url: str, vocabulary: tuple[str, ...]
) -> dict[str, Any]:
    """The request for one frame: the chat body (image as ``image_url``) and the prompt identity."""
    text = VISION_TAGS_TEMPLATE.format(vocabulary=json.dumps(list(vocabulary)), max_tags=cfg.max_tags)
    body: dict[str, Any] = {
        "model": client.cfg.model,
        "messages": [
            {"role": "system", "content": SYSTEM_MESSAGE},
            {
                "role": "user",
                "content": [
                    {"type": "text", "text": text},
                    {"type": "image_url", "image_url": {"url": image_url}},
                ],
            },
        ],
        "temperature": client.cfg.temperature,
        "max_tokens": cfg.max_tokens,
    }
    if client.cfg.json_mode:
        body["response_format"] = {"type": "json_object"}
    digest = hashlib.sha256(VISION_TAGS_TEMPLATE.encode()).hexdigest()[:16]
    return {"body": body, "prompt": {"kind": "image_tags", "template": "vision_tags", "digest": digest}}


def parse_tags_reply(
    parsed: Mapping[str, Any], vocabulary: tuple[str, ...], *, max_tags: int, min_score: float
) -> VisionTags:
    """Check the reply object strictly and keep the vocabulary's tags.

    Raises:
        ValueError: Not ``{"tags": [{"label": str, "score": number in [0, 1]}, ...]}`` (names what is wrong).
    """
    if set(parsed) != {"tags"}:
        raise ValueError(f"reply keys must be exactly ['tags'], got {sorted(parsed)}")
    items = parsed["tags"]
    if not isinstance(items, list):
        raise ValueError(f"'tags' must be a list, got {type(items).__name__}")
    known = set(vocabulary)
    best: dict[str, float] = {}
    rejected: list[str] = []
    for i, item in enumerate(items):
        if not isinstance(item, dict) or set(item) != {"label", "score"}:
            raise ValueError(f"tags[{i}] must be an object with exactly 'label' and 'score', got {item!r}")
        label, score = item["label"], item["score"]
        if not isinstance(label, str):
            raise ValueError(f"tags[{i}].label must be a string, got {label!r}")
        if isinstance(score, bool) or not isinstance(score, (int, float)) or not math.isfinite(score):
            raise ValueError(f"tags[{i}].score must be a number, got {score!r}")
        if not 0.0 <= float(score) <= 1.0:
            raise ValueError(f"tags[{i}].score must lie in [0, 1], got {score!r}")
        norm = normalize_label(label)
        if norm not in known:
            rejected.append(label)
            continue
        best[norm] = max(best.get(norm, 0.0), float(score))
    order = sorted((lab for lab, s in best.items() if s >= min_score), key=lambda lab: (-best[lab], lab))
    order = order[:max_tags]
    return VisionTags(tuple(order), tuple(best[lab] for lab in order), tuple(rejected))


def keyed_request(cfg: VisionTaggerConfig, client: LlmClient, rgb: np.ndarray) -> dict[str, Any]:
    """The cassette request of one frame: the chat body with the image as ``sha256:<hex>``."""
    image_sha = hashlib.sha256(np.ascontiguousarray(rgb).tobytes()).hexdigest()
    return vision_tags_request(cfg, client, f"sha256:{image_sha}", cfg.vocabulary())


def tag_live(cfg: VisionTaggerConfig, client: LlmClient, rgb: np.ndarray) -> VisionTags:
    """Ask the endpoint (the PNG data URL in the request) and check the reply strictly.

    Raises:
        ExternalCallError: The call failed or the reply is not the tags object (to be recorded).
        ConfigError: No endpoint is configured.
    """
    vocabulary = cfg.vocabulary()
    url = "data:image/png;base64," + base64.b64encode(encode_png(rgb)).decode("ascii")
    reply = client.complete(vision_tags_request(cfg, client, url, vocabulary))
    try:
        return parse_tags_reply(reply.parsed, vocabulary, max_tags=cfg.max_tags, min_score=cfg.min_score)
    except ValueError as exc:
        raise ExternalCallError(f"vision tagger: the reply is not the tags object: {exc}") from None


def vision_tag_frame(
    server: CallServer,
    client: LlmClient,
    cfg: VisionTaggerConfig,
    rgb: np.ndarray,
    *,
    frame: int = 0,
) -> VisionTags:
    """Tag one frame with the vision model, through ``server``'s cassette.

    Raises:
        PerceiveError: The call failed (HTTP, or a reply that is not the tags object; names the frame).
        ConfigError: A live call is needed and no endpoint is configured.
    """
    server.add_secret(client.secret())

    def live() -> tuple[bytes, str]:
        tags = tag_live(cfg, client, rgb)
        body = {"rejected": list(tags.rejected), "scores": list(tags.scores), "tags": list(tags.tags)}
        return canonical_json(body).encode(), "application/json"

    resp = server.call(SERVICE, keyed_request(cfg, client, rgb), live)
    if not resp.ok:
        raise PerceiveError(f"frame {frame}: the vision tagger failed: {resp.error}")
    try:
        data = json.loads(resp.text())
        return VisionTags(
            tuple(str(t) for t in data["tags"]),
            tuple(float(s) for s in data["scores"]),
            tuple(str(r) for r in data["rejected"]),
        )
    except (ValueError, KeyError, TypeError) as exc:
        raise PerceiveError(f"frame {frame}: the vision tagger's answer is malformed: {exc}") from None
