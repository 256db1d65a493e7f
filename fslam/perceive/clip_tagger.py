"""An open-vocabulary CLIP tagger over the scene vocabulary (``perceive.tagger = "clip"``).

RAM++ (the reference's tagger) is not installable from the package registries, so fslam offers a CLIP
tagger in its place (docs/perceive-models.md). It scores the whole image against one text prompt per
label of the vocabulary, :func:`scene_vocabulary` by default (every object, carrier and unit label of the
knowledge table, plus the scene-cue tags such as ``kitchen`` that the scene classifier reads):

* text embeddings of ``prompt_template.format(label=...)``, image embedding of the frame, both
  L2-normalised; logits = ``logit_scale · cos``;
* score of a label = softmax of the logits over the vocabulary (CLIP's zero-shot probability);
* the tags are the ``top_k`` labels by score whose score is at least ``min_score``, in score order
  (ties by label).

The model is ``transformers``' ``CLIPModel`` from a local folder (``perceive.clip.model_path``; an OpenAI
CLIP or a LAION OpenCLIP checkpoint in transformers format), with the checkpoint's PIL image processor
(``CLIPImageProcessorPil``: resize, centre crop, CLIP mean / std). ``open_clip`` itself needs
``torchvision``, which does not import beside this project's CPU build of torch. The text embeddings are
computed once per model. ``transformers`` and ``torch`` are imported only when the model loads.

Each frame's tagging is one cassette call (service ``tagger``) whose request holds the image hash, the
model identity, the vocabulary, the template and the selection settings; its answer is
``{"tags": [...], "scores": [...]}`` like every tagger's.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from typing import Any

import numpy as np

from fslam.config import check_range, setting
from fslam.errors import ConfigError
from fslam.external import CallServer, ExternalCallError, canonical_json
from fslam.perceive.errors import PerceiveError
from fslam.perceive.knowledge import KNOWLEDGE
from fslam.perceive.labels import normalize_label
from fslam.perceive.local_model import (
    LocalWeights,
    check_device,
    import_optional,
    resolve_identity,
    torch_device,
)

__all__ = [
    "CONFIG_PREFIX",
    "SERVICE",
    "TAGS_MEDIA_TYPE",
    "ClipModel",
    "ClipTaggerConfig",
    "clip_request",
    "scene_vocabulary",
    "select_tags",
    "tag_frame",
    "tag_image",
]

#: Where the stage mounts :class:`ClipTaggerConfig`; used in error messages.
CONFIG_PREFIX = "perceive.clip"
#: Cassette service of every tagger call.
SERVICE = "tagger"
#: Media type of a tagger answer in the cassette.
TAGS_MEDIA_TYPE = "application/json"


def scene_vocabulary(*, include_cues: bool = True) -> tuple[str, ...]:
    """Every label of the knowledge table (objects, carriers, units; optionally scene cues), sorted, unique."""
    labels: set[str] = set()
    for k in KNOWLEDGE.values():
        for o in k.objects:
            labels.add(o.label)
            for c in o.carriers:
                labels.add(c.label)
                labels.update(u.label for u in c.units)
            labels.update(u.label for u in o.direct_units)
        if include_cues:
            labels.update(tag for tag, _ in k.cues)
    return tuple(sorted(normalize_label(x) for x in labels))


@dataclass(frozen=True)
class ClipTaggerConfig:
    """The CLIP tagger (``perceive.clip``)."""

    model_path: str = setting(
        "", "Local folder of a transformers CLIP checkpoint (config.json, weights, tokenizer, preprocessor)."
    )
    device: str = setting("cpu", "Torch device: cpu, cuda or cuda:N (not part of the cassette key).")
    labels: tuple[str, ...] = setting(
        (), "The vocabulary (empty: the knowledge table's labels and scene cues)."
    )
    include_scene_cues: bool = setting(
        True, "With the default vocabulary: add the scene-cue tags (kitchen, bathtub …) the scene lock reads."
    )
    prompt_template: str = setting("a photo of a {label}.", "Text prompt of a label ({label} is replaced).")
    top_k: int = setting(10, "At most this many tags per frame.")
    min_score: float = setting(0.02, "Keep a tag whose softmax score over the vocabulary is at least this.")

    def __post_init__(self) -> None:
        p = CONFIG_PREFIX
        check_device(self.device, f"{p}.device")
        check_range(f"{p}.top_k", self.top_k, lo=1)
        check_range(f"{p}.min_score", self.min_score, lo=0.0, hi=1.0)
        if "{label}" not in self.prompt_template:
            raise ConfigError(
                f"'{p}.prompt_template' = {self.prompt_template!r} has no {{label}} placeholder"
            )
        if any(not normalize_label(x) for x in self.labels):
            raise ConfigError(f"'{p}.labels' holds an empty label")

    def vocabulary(self) -> tuple[str, ...]:
        """The labels scored, normalised, in a fixed order."""
        if self.labels:
            return tuple(dict.fromkeys(normalize_label(x) for x in self.labels))
        return scene_vocabulary(include_cues=self.include_scene_cues)


def select_tags(
    vocabulary: tuple[str, ...], scores: np.ndarray, top_k: int, min_score: float
) -> tuple[tuple[str, ...], tuple[float, ...]]:
    """The ``top_k`` labels with score ≥ ``min_score``, best first (ties by label)."""
    order = sorted(range(len(vocabulary)), key=lambda i: (-float(scores[i]), vocabulary[i]))
    kept = [i for i in order if float(scores[i]) >= min_score][:top_k]
    return tuple(vocabulary[i] for i in kept), tuple(float(scores[i]) for i in kept)


class ClipModel(LocalWeights):
    """A CLIP checkpoint scoring images against a fixed vocabulary.

    The weights load on the first :meth:`scores` (``local_files_only``, nothing downloaded).

    Args:
        cfg: Path, device, vocabulary and template.
    """

    def __init__(self, cfg: ClipTaggerConfig) -> None:
        super().__init__(cfg.model_path, f"{CONFIG_PREFIX}.model_path")
        self.cfg = cfg
        self.vocabulary = cfg.vocabulary()
        self._model: Any = None
        self._processor: Any = None
        self._text: Any = None
        self._device: Any = None

    def _load(self) -> None:
        folder = self.weights_folder()
        transformers = import_optional("transformers", "pip install 'fslam[models]'", "perceive.tagger")
        import torch

        self._device = torch_device(self.cfg.device, f"{CONFIG_PREFIX}.device")
        try:
            model = transformers.CLIPModel.from_pretrained(str(folder), local_files_only=True)
            tokenizer = transformers.AutoTokenizer.from_pretrained(str(folder), local_files_only=True)
            if (folder / "preprocessor_config.json").is_file():
                processor = transformers.CLIPImageProcessorPil.from_pretrained(
                    str(folder), local_files_only=True
                )
            else:
                size = int(model.config.vision_config.image_size)
                processor = transformers.CLIPImageProcessorPil(
                    size={"shortest_edge": size}, crop_size={"height": size, "width": size}
                )
        except (OSError, ValueError) as exc:
            raise PerceiveError(
                f"{CONFIG_PREFIX}.model_path = {str(folder)!r}: cannot load CLIP: {exc}"
            ) from None
        self._model = model.to(self._device).eval()
        self._processor = processor
        prompts = [self.cfg.prompt_template.format(label=label) for label in self.vocabulary]
        with torch.inference_mode():
            text = tokenizer(prompts, padding=True, truncation=True, return_tensors="pt")
            emb = self._model.get_text_features(
                input_ids=text["input_ids"].to(self._device),
                attention_mask=text["attention_mask"].to(self._device),
            )
            emb = getattr(emb, "pooler_output", emb)
            self._text = emb / emb.norm(dim=-1, keepdim=True)

    def scores(self, rgb: np.ndarray) -> np.ndarray:
        """Softmax scores over the vocabulary for the H×W×3 uint8 image ``rgb`` (float32, vocabulary order)."""
        import torch

        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise PerceiveError(f"CLIP tagger: expected an H×W×3 uint8 image, got {rgb.dtype} {rgb.shape}")
        if self._model is None:
            self._load()
        with torch.inference_mode():
            pixels = self._processor(images=[rgb], return_tensors="pt")["pixel_values"].to(self._device)
            img = self._model.get_image_features(pixel_values=pixels)
            img = getattr(img, "pooler_output", img)
            img = img / img.norm(dim=-1, keepdim=True)
            logits = self._model.logit_scale.exp() * img @ self._text.T
            return logits.softmax(dim=-1)[0].float().cpu().numpy()


def clip_request(server: CallServer, model: ClipModel, rgb: np.ndarray) -> dict[str, Any]:
    """The cassette request of one frame's tags (the identity comes through ``server``)."""
    cfg = model.cfg
    identity = resolve_identity(server, SERVICE, "clip", {"model_path": cfg.model_path}, model.fingerprint)
    return {
        "backend": "clip",
        "image_sha256": hashlib.sha256(np.ascontiguousarray(rgb).tobytes()).hexdigest(),
        "model": identity,
        "vocabulary": list(model.vocabulary),
        "prompt_template": cfg.prompt_template,
        "top_k": cfg.top_k,
        "min_score": cfg.min_score,
    }


def tag_image(model: ClipModel, rgb: np.ndarray) -> tuple[tuple[str, ...], tuple[float, ...]]:
    """Tags and scores of one image, best first (runs the model).

    Raises:
        ExternalCallError: A torch failure, to be recorded.
        ConfigError: The weights folder is missing (names ``perceive.clip.model_path``).
    """
    try:
        scores = model.scores(rgb)
    except RuntimeError as exc:
        raise ExternalCallError(f"clip tagger: {exc}") from exc
    return select_tags(model.vocabulary, scores, model.cfg.top_k, model.cfg.min_score)


def tag_frame(
    server: CallServer, model: ClipModel, rgb: np.ndarray, *, frame: int = 0
) -> tuple[tuple[str, ...], tuple[float, ...]]:
    """Tag one frame through ``server``'s cassette: ``(tags, scores)``, best first.

    Raises:
        PerceiveError: The call failed (names the frame) or its answer is malformed.
        ConfigError: The call must run live and the weights folder is missing (names
            ``perceive.clip.model_path``).
    """

    def live() -> tuple[bytes, str]:
        tags, kept = tag_image(model, rgb)
        return canonical_json({"scores": list(kept), "tags": list(tags)}).encode(), TAGS_MEDIA_TYPE

    resp = server.call(SERVICE, clip_request(server, model, rgb), live)
    if not resp.ok:
        raise PerceiveError(f"frame {frame}: the CLIP tagger failed: {resp.error}")
    try:
        data = json.loads(resp.text())
        return tuple(str(t) for t in data["tags"]), tuple(float(s) for s in data["scores"])
    except (ValueError, KeyError, TypeError) as exc:
        raise PerceiveError(f"frame {frame}: the CLIP tagger's answer is malformed: {exc}") from None
