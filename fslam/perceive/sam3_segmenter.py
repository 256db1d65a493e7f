"""The SAM3 segmenter back end (``perceive.segmenter = "sam3"``), on ``transformers``' ``Sam3Model``.

It answers text prompts as the reference's two-stage runtime asks them (pipeline.md §2.4): the image
backbone runs once per frame, then one grounding pass per prompt, each label its own prompt. What one
pass returns follows the public ``Sam3Processor``:

* the image is resized (bilinear, antialiased) to the model's square input and normalised with mean and
  std 0.5;
* the prompt is tokenised and padded to 32 tokens;
* score = sigmoid(logit) · sigmoid(presence logit); a query is kept when its score is above
  ``perceive.sam3.confidence`` (0.3);
* boxes (normalised xyxy) are scaled to image pixels; masks go through a sigmoid, are resized
  bilinearly to the image size and thresholded at ``perceive.sam3.mask_threshold`` (0.5).

The processor's own image half needs ``torchvision``, which does not import beside the CPU build of
torch this project installs, so those steps are written out here in torch (docs/perceive-models.md).
Kept queries become raw detections; :func:`~fslam.perceive.two_stage.run_two_stage` applies the role
thresholds, NMS, post-filters and 2D relation rules, as for every segmenter. Two fslam choices: a box is
turned into the inclusive pixel box the rules use (``x1 - 1``, ``y1 - 1``, clipped to the image), and a
query whose mask is empty at image size is dropped (there is nothing to lift).

Every pass is one cassette call (service ``segmenter``) whose request holds the image hash, the prompt,
the model identity (:mod:`~fslam.perceive.local_model`) and the settings; the rules are not part of it,
so a replay with other ``perceive.rules`` reuses the recorded answers and needs no model, until it asks
a prompt that was never asked live. ``transformers`` and ``torch`` are imported only when a model loads.
"""

from __future__ import annotations

import base64
import hashlib
import json
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fslam.config import check_range, setting
from fslam.errors import ConfigError
from fslam.external import CallServer, ExternalCallError, canonical_json
from fslam.msgs.base import Role
from fslam.perceive.errors import PerceiveError
from fslam.perceive.local_model import (
    check_device,
    import_optional,
    resolve_identity,
    torch_device,
    weights_fingerprint,
    weights_folder,
)
from fslam.perceive.relations2d import Det2D, PromptSet, Rules2DConfig
from fslam.perceive.two_stage import RawDetection, TwoStageResult, run_two_stage

__all__ = [
    "ANSWER_MEDIA_TYPE",
    "CONFIG_PREFIX",
    "SERVICE",
    "PromptAnswer",
    "Sam3Model",
    "Sam3SegmenterConfig",
    "decode_answer",
    "encode_answer",
    "segment_frame",
]

#: Where the stage mounts :class:`Sam3SegmenterConfig`; used in error messages.
CONFIG_PREFIX = "perceive.sam3"
#: Cassette service of every SAM3 call.
SERVICE = "segmenter"
#: Media type of one prompt's answer in the cassette.
ANSWER_MEDIA_TYPE = "application/vnd.fslam.sam3-answer+json"
_DTYPES = ("float32", "bfloat16", "float16")


@dataclass(frozen=True)
class Sam3SegmenterConfig:
    """The SAM3 back end (``perceive.sam3``)."""

    model_path: str = setting(
        "",
        "Local folder of a transformers SAM3 checkpoint (config.json, weights, tokenizer files); never "
        "downloaded.",
    )
    device: str = setting("cpu", "Torch device: cpu, cuda or cuda:N (not part of the cassette key).")
    dtype: str = setting("float32", "Model precision: float32, bfloat16 or float16 (float32 on a CPU).")
    confidence: float = setting(
        0.3, "Keep a query whose sigmoid(logit)·presence score is above this (--sam3-confidence)."
    )
    mask_threshold: float = setting(0.5, "Binarise the resized mask probabilities at this value.")
    text_tokens: int = setting(32, "Text prompts are padded / cut to this many tokens (the processor's 32).")

    def __post_init__(self) -> None:
        p = CONFIG_PREFIX
        check_device(self.device, f"{p}.device")
        if self.dtype not in _DTYPES:
            raise ConfigError(f"'{p}.dtype' = {self.dtype!r} is not one of {list(_DTYPES)}")
        check_range(f"{p}.confidence", self.confidence, lo=0.0, hi=1.0)
        check_range(f"{p}.mask_threshold", self.mask_threshold, lo=0.0, hi=1.0)
        check_range(f"{p}.text_tokens", self.text_tokens, lo=2)

    def settings(self) -> dict[str, Any]:
        """What changes an answer besides image, prompt and weights: part of every request."""
        return {
            "confidence": self.confidence,
            "dtype": self.dtype,
            "mask_threshold": self.mask_threshold,
            "text_tokens": self.text_tokens,
        }


@dataclass(frozen=True, eq=False)
class PromptAnswer:
    """What one grounding pass kept for one prompt.

    Attributes:
        scores: N scores, sigmoid(logit)·presence.
        boxes_xyxy: N×4 boxes in image pixels (continuous corners, as the processor gives them).
        masks: N×H×W boolean masks at image size.
    """

    scores: np.ndarray
    boxes_xyxy: np.ndarray
    masks: np.ndarray


def encode_answer(answer: PromptAnswer) -> bytes:
    """Canonical JSON of an answer; the masks bit-packed, zlib-compressed and base64-encoded."""
    n, h, w = answer.masks.shape
    packed = np.packbits(answer.masks.astype(bool), axis=None).tobytes()
    return canonical_json(
        {
            "boxes_xyxy": [[float(v) for v in b] for b in answer.boxes_xyxy.astype(np.float32)],
            "count": int(n),
            "height": int(h),
            "masks_zlib_b64": base64.b64encode(zlib.compress(packed, 6)).decode("ascii"),
            "scores": [float(s) for s in answer.scores.astype(np.float32)],
            "width": int(w),
        }
    ).encode()


def decode_answer(data: bytes) -> PromptAnswer:
    """Inverse of :func:`encode_answer` (raises ``ValueError`` on anything else)."""
    try:
        d = json.loads(data.decode("utf-8"))
        n, h, w = int(d["count"]), int(d["height"]), int(d["width"])
        bits = np.frombuffer(zlib.decompress(base64.b64decode(d["masks_zlib_b64"])), dtype=np.uint8)
        masks = np.unpackbits(bits, count=n * h * w).reshape(n, h, w).astype(bool)
        scores = np.asarray(d["scores"], dtype=np.float32).reshape(n)
        boxes = np.asarray(d["boxes_xyxy"], dtype=np.float32).reshape(n, 4)
    except (ValueError, KeyError, TypeError, zlib.error) as exc:
        raise ValueError(f"not a SAM3 answer: {exc}") from None
    return PromptAnswer(scores, boxes, masks)


class Sam3Model:
    """A SAM3 checkpoint answering one text prompt at a time on one image.

    The weights load on the first :meth:`answer` (``local_files_only``, nothing downloaded); the image
    features of the last image are kept for the prompts that follow.

    Args:
        cfg: Path, device, precision and thresholds.
    """

    def __init__(self, cfg: Sam3SegmenterConfig) -> None:
        self.cfg = cfg
        self._model: Any = None
        self._tokenizer: Any = None
        self._device: Any = None
        self._image_key: str | None = None
        self._vision: Any = None

    def fingerprint(self) -> str:
        """The weights folder's fingerprint (raises the missing-weights ConfigError)."""
        return weights_fingerprint(weights_folder(self.cfg.model_path, f"{CONFIG_PREFIX}.model_path"))

    def _load(self) -> None:
        folder = weights_folder(self.cfg.model_path, f"{CONFIG_PREFIX}.model_path")
        transformers = import_optional("transformers", "pip install 'transformers>=5'", "perceive.segmenter")
        import torch

        self._device = torch_device(self.cfg.device, f"{CONFIG_PREFIX}.device")
        dtype = getattr(torch, self.cfg.dtype)
        try:
            model = transformers.Sam3Model.from_pretrained(str(folder), local_files_only=True, dtype=dtype)
            tokenizer = transformers.AutoTokenizer.from_pretrained(str(folder), local_files_only=True)
        except (OSError, ValueError) as exc:
            raise PerceiveError(
                f"{CONFIG_PREFIX}.model_path = {str(folder)!r}: cannot load SAM3: {exc}"
            ) from None
        self._model = model.to(self._device).eval()
        self._tokenizer = tokenizer

    @property
    def image_size(self) -> int:
        """The model's square input size in pixels (loads the model)."""
        if self._model is None:
            self._load()
        size = self._model.config.vision_config.image_size
        return int(size[0] if isinstance(size, (list, tuple)) else size)

    def _pixels(self, rgb: np.ndarray) -> Any:
        import torch
        from torch.nn import functional

        s = self.image_size
        x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None].float() / 255.0
        x = functional.interpolate(x, size=(s, s), mode="bilinear", align_corners=False, antialias=True)
        x = (x - 0.5) / 0.5
        return x.to(self._device, dtype=self._model.dtype)

    def answer(self, rgb: np.ndarray, prompt: str) -> PromptAnswer:
        """One grounding pass: the queries kept for ``prompt`` on the H×W×3 uint8 image ``rgb``."""
        import torch
        from torch.nn import functional

        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise PerceiveError(f"SAM3: expected an H×W×3 uint8 image, got {rgb.dtype} {rgb.shape}")
        if self._model is None:
            self._load()
        h, w = rgb.shape[:2]
        key = hashlib.sha256(np.ascontiguousarray(rgb).tobytes()).hexdigest()
        with torch.inference_mode():
            if self._image_key != key:
                self._vision = self._model.get_vision_features(pixel_values=self._pixels(rgb))
                self._image_key = key
            text = self._tokenizer(
                [prompt],
                padding="max_length",
                max_length=self.cfg.text_tokens,
                truncation=True,
                return_tensors="pt",
            )
            out = self._model(
                vision_embeds=self._vision,
                input_ids=text["input_ids"].to(self._device),
                attention_mask=text["attention_mask"].to(self._device),
            )
            scores = out.pred_logits[0].float().sigmoid()
            if out.presence_logits is not None:
                scores = scores * out.presence_logits[0].float().sigmoid()
            keep = scores > self.cfg.confidence
            boxes = out.pred_boxes[0].float()[keep] * torch.tensor([w, h, w, h], dtype=torch.float32).to(
                self._device
            )
            probs = out.pred_masks[0].float()[keep].sigmoid()
            if probs.shape[0]:
                probs = functional.interpolate(
                    probs[None], size=(h, w), mode="bilinear", align_corners=False
                )[0]
            masks = (probs > self.cfg.mask_threshold).reshape(-1, h, w)
            return PromptAnswer(
                scores=scores[keep].cpu().numpy().astype(np.float32),
                boxes_xyxy=boxes.cpu().numpy().astype(np.float32),
                masks=masks.cpu().numpy(),
            )


def _inclusive_box(box: np.ndarray, width: int, height: int) -> tuple[float, float, float, float]:
    x0 = float(np.clip(box[0], 0, width - 1))
    y0 = float(np.clip(box[1], 0, height - 1))
    x1 = float(np.clip(box[2] - 1.0, x0, width - 1))
    y1 = float(np.clip(box[3] - 1.0, y0, height - 1))
    return (x0, y0, x1, y1)


def _request(
    image_sha: str, shape: tuple[int, int], prompt: str, identity: str, cfg: Sam3SegmenterConfig
) -> dict:
    return {
        "backend": "sam3",
        "image_sha256": image_sha,
        "image_hw": [int(shape[0]), int(shape[1])],
        "model": identity,
        "prompt": prompt,
        "settings": cfg.settings(),
    }


def segment_frame(
    server: CallServer,
    model: Sam3Model,
    rgb: np.ndarray,
    prompts: PromptSet,
    rules: Rules2DConfig,
    *,
    frame: int = 0,
    stamp_ns: int = 0,
) -> TwoStageResult:
    """Segment one frame with SAM3 in the reference's two stages, every pass through ``server``'s cassette.

    Args:
        server: The stage's call server; answers each pass from the cassette or runs ``model``.
        model: The SAM3 model (loaded only if a pass runs live).
        rgb: H×W×3 uint8 image.
        prompts: The labels, roles and allowed parents the reasoning selected.
        rules: The 2D thresholds, NMS, relation rules and post-filters.
        frame: Frame index (errors, DetectionSet).
        stamp_ns: Source stamp (DetectionSet).

    Raises:
        PerceiveError: A pass failed (the message names the frame and prompt) or its answer is malformed.
        ConfigError: A pass must run live and the weights folder is missing (names
            ``perceive.sam3.model_path``).
    """
    height, width = int(rgb.shape[0]), int(rgb.shape[1])
    image_sha = hashlib.sha256(np.ascontiguousarray(rgb).tobytes()).hexdigest()
    settings = {"model_path": model.cfg.model_path, **model.cfg.settings()}
    identity = resolve_identity(server, SERVICE, "sam3", settings, model.fingerprint)

    def detect(stage: int, asked: Sequence[tuple[str, Role]]) -> list[RawDetection]:
        raws: list[RawDetection] = []
        for label, role in asked:

            def live(label: str = label) -> tuple[bytes, str]:
                try:
                    return encode_answer(model.answer(rgb, label)), ANSWER_MEDIA_TYPE
                except (
                    RuntimeError
                ) as exc:  # a torch failure (out of memory …) is the call's recorded failure
                    raise ExternalCallError(f"sam3: {exc}") from exc

            resp = server.call(
                SERVICE, _request(image_sha, (height, width), label, identity, model.cfg), live
            )
            if not resp.ok:
                raise PerceiveError(f"frame {frame}: SAM3 failed on prompt {label!r}: {resp.error}")
            try:
                ans = decode_answer(resp.response)
            except ValueError as exc:
                raise PerceiveError(f"frame {frame}: SAM3 answer to prompt {label!r}: {exc}") from None
            if ans.masks.shape[1:] != (height, width):
                raise PerceiveError(
                    f"frame {frame}: SAM3 answer to prompt {label!r} has {ans.masks.shape[1:]} masks, "
                    f"the image is {(height, width)}"
                )
            for score, box, mask in zip(ans.scores, ans.boxes_xyxy, ans.masks, strict=True):
                if not mask.any():
                    continue
                det = Det2D(label, role, float(score), _inclusive_box(box, width, height), mask)
                raws.append(RawDetection(det, label))
        return raws

    return run_two_stage(
        prompts, detect, width=width, height=height, rules=rules, frame=frame, stamp_ns=stamp_ns
    )
