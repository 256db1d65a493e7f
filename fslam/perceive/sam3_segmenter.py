"""The SAM3 segmenter back end (``perceive.segmenter = "sam3"``), on ``transformers``' ``Sam3Model``.

It answers text prompts as the reference's two-stage runtime asks them (pipeline.md §2.4): the image
backbone runs once per frame, then one grounding pass per prompt, each label its own prompt. What one
pass returns follows the public ``Sam3Processor``:

* the image is resized (bilinear, antialiased, back to 8-bit values) to the model's square input and
  normalised with mean and std 0.5;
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

A frame's segmentation is one cassette call (service ``segmenter``, made by the stage) whose request holds
the image hash, the prompt structure, the model identity (:func:`model_identity`, itself obtained through
the cassette so that a replay needs no weights), the settings and the rules; its answer is the
DetectionSet. ``transformers`` and ``torch`` are imported only when a model loads.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fslam.config import check_range, setting
from fslam.errors import ConfigError
from fslam.external import CallServer, ExternalCallError
from fslam.msgs.base import Role
from fslam.perceive.errors import PerceiveError
from fslam.perceive.local_model import (
    LocalWeights,
    check_device,
    import_optional,
    resolve_identity,
    torch_device,
)
from fslam.perceive.relations2d import Det2D, PromptSet, Rules2DConfig
from fslam.perceive.two_stage import RawDetection, TwoStageResult, run_two_stage

__all__ = [
    "CONFIG_PREFIX",
    "SERVICE",
    "PromptAnswer",
    "Sam3Model",
    "Sam3SegmenterConfig",
    "model_identity",
    "segment_image",
]

#: Where the stage mounts :class:`Sam3SegmenterConfig`; used in error messages.
CONFIG_PREFIX = "perceive.sam3"
#: Cassette service of every SAM3 call.
SERVICE = "segmenter"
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


class Sam3Model(LocalWeights):
    """A SAM3 checkpoint answering one text prompt at a time on one image.

    The weights load on the first :meth:`answer` (``local_files_only``, nothing downloaded); the image
    features of the last image are kept for the prompts that follow.

    Args:
        cfg: Path, device, precision and thresholds.
    """

    def __init__(self, cfg: Sam3SegmenterConfig) -> None:
        super().__init__(cfg.model_path, f"{CONFIG_PREFIX}.model_path")
        self.cfg = cfg
        self._model: Any = None
        self._tokenizer: Any = None
        self._device: Any = None
        self._image_key: str | None = None
        self._vision: Any = None

    def _load(self) -> None:
        folder = self.weights_folder()
        transformers = import_optional("transformers", "pip install 'fslam[models]'", "perceive.segmenter")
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

    def pixels(self, rgb: np.ndarray) -> Any:
        """The model input of an H×W×3 uint8 image: 1×3×S×S, resized and normalised as the processor does.

        The processor resizes the uint8 image (bilinear, antialiased) to 8-bit values, then scales by
        1/255 and normalises with mean and std 0.5; so does this, in float32 with the rounding back to 8 bits.
        """
        import torch
        from torch.nn import functional

        s = self.image_size
        x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None].float()
        x = functional.interpolate(x, size=(s, s), mode="bilinear", align_corners=False, antialias=True)
        x = x.round().clamp(0.0, 255.0) / 255.0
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
                self._vision = self._model.get_vision_features(pixel_values=self.pixels(rgb))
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


def segment_image(
    model: Sam3Model,
    rgb: np.ndarray,
    prompts: PromptSet,
    rules: Rules2DConfig,
    *,
    frame: int = 0,
    stamp_ns: int = 0,
) -> TwoStageResult:
    """Segment one image with SAM3 in the reference's two stages (one grounding pass per prompt).

    Args:
        model: The SAM3 model (loads on the first pass).
        rgb: H×W×3 uint8 image.
        prompts: The labels, roles and allowed parents the reasoning selected.
        rules: The 2D thresholds, NMS, relation rules and post-filters.
        frame: Frame index (errors, DetectionSet).
        stamp_ns: Source stamp (DetectionSet).

    Raises:
        ConfigError: The weights folder is missing (names ``perceive.sam3.model_path``).
        ExternalCallError: The model failed (a torch error such as out of memory), to be recorded.
    """
    height, width = int(rgb.shape[0]), int(rgb.shape[1])

    def detect(stage: int, asked: Sequence[tuple[str, Role]]) -> list[RawDetection]:
        raws: list[RawDetection] = []
        for label, role in asked:
            try:
                ans = model.answer(rgb, label)
            except RuntimeError as exc:  # a torch failure (out of memory …) is the call's recorded failure
                raise ExternalCallError(f"sam3, prompt {label!r}: {exc}") from exc
            for score, box, mask in zip(ans.scores, ans.boxes_xyxy, ans.masks, strict=True):
                if not mask.any():
                    continue
                det = Det2D(label, role, float(score), _inclusive_box(box, width, height), mask)
                raws.append(RawDetection(det, label))
        return raws

    return run_two_stage(
        prompts, detect, width=width, height=height, rules=rules, frame=frame, stamp_ns=stamp_ns
    )


def model_identity(server: CallServer, model: Sam3Model) -> str:
    """The model's identity for cassette requests, through ``server`` (a replay needs no weights)."""
    settings = {"model_path": model.cfg.model_path, **model.cfg.settings()}
    return resolve_identity(server, SERVICE, "sam3", settings, model.fingerprint)
