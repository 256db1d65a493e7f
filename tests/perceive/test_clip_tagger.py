"""The CLIP tagger on a tiny randomly initialised transformers CLIP saved to a temporary folder."""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from fslam.errors import ConfigError
from fslam.perceive.clip_tagger import ClipModel, ClipTaggerConfig, scene_vocabulary, select_tags, tag_frame
from fslam.pipeline import Cassette, CassetteMode
from tests.perceive.helpers import cassette_ctx, random_rgb

torch = pytest.importorskip("torch", reason="the CLIP tagger needs torch")
transformers = pytest.importorskip("transformers", reason="the CLIP tagger needs transformers")

TEMPLATE = "a photo of a {label}."


@pytest.fixture(autouse=True, scope="module")
def _one_thread() -> Iterator[None]:
    """Tiny models run ~15x faster on one torch thread than on a busy shared CPU; restored after."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


_BUILT: dict[Path, Path] = {}


def tiny_clip(factory: pytest.TempPathFactory) -> Path:
    """The tiny CLIP checkpoint of this test session, built once (other test modules share it)."""
    base = factory.getbasetemp()
    if base not in _BUILT:
        _BUILT[base] = _tiny_clip(factory.mktemp("clip"))
    return _BUILT[base]


def _tiny_clip(folder: Path) -> Path:
    from tokenizers import Tokenizer, models, pre_tokenizers, processors

    words = {"[PAD]", "[UNK]", "[EOS]", "a", "photo", "of", "."}
    for label in scene_vocabulary():
        words.update(label.split())
    vocab = {w: i for i, w in enumerate(sorted(words))}
    tok = Tokenizer(models.WordLevel(vocab, unk_token="[UNK]"))
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    # CLIP pools the text at its end token: without one every prompt would pool its first word
    tok.post_processor = processors.TemplateProcessing(
        single="$A [EOS]", special_tokens=[("[EOS]", vocab["[EOS]"])]
    )
    fast = transformers.PreTrainedTokenizerFast(
        tokenizer_object=tok, pad_token="[PAD]", unk_token="[UNK]", eos_token="[EOS]"
    )
    small = {"hidden_size": 32, "intermediate_size": 64, "num_attention_heads": 2, "num_hidden_layers": 1}
    eos = vocab["[EOS]"]
    cfg = transformers.CLIPConfig(
        text_config={
            **small,
            "vocab_size": len(vocab),
            "max_position_embeddings": 16,
            "bos_token_id": eos,
            "eos_token_id": eos,
            "pad_token_id": vocab["[PAD]"],
        },
        vision_config={**small, "image_size": 32, "patch_size": 8},
        projection_dim=16,
    )
    torch.manual_seed(0)
    transformers.CLIPModel(cfg).save_pretrained(folder)
    fast.save_pretrained(folder)
    transformers.CLIPImageProcessorPil(
        size={"shortest_edge": 32}, crop_size={"height": 32, "width": 32}
    ).save_pretrained(folder)
    return folder


@pytest.fixture(scope="module")
def weights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny CLIP checkpoint folder (config, safetensors, tokenizer, image processor)."""
    return tiny_clip(tmp_path_factory)


def test_scene_vocabulary_holds_the_knowledge_labels_and_cues() -> None:
    """Objects, carriers, units and scene cues, normalised, sorted, once each."""
    vocab = scene_vocabulary()
    for label in ("refrigerator", "drawer", "handle", "light switch", "kitchen"):
        assert label in vocab
    assert list(vocab) == sorted(set(vocab))
    assert "kitchen" not in scene_vocabulary(include_cues=False)


def test_scores_are_clips_zero_shot_probabilities(weights: Path) -> None:
    """The tagger's scores equal softmax(logits_per_image) of the checkpoint's own forward pass."""
    labels = ("drawer", "handle", "refrigerator", "sink")
    model = ClipModel(ClipTaggerConfig(model_path=str(weights), labels=labels))
    rgb = random_rgb()
    scores = model.scores(rgb)
    hf = transformers.CLIPModel.from_pretrained(str(weights), local_files_only=True).eval()
    tok = transformers.AutoTokenizer.from_pretrained(str(weights), local_files_only=True)
    proc = transformers.CLIPImageProcessorPil.from_pretrained(str(weights), local_files_only=True)
    text = tok([TEMPLATE.format(label=x) for x in labels], padding=True, return_tensors="pt")
    with torch.no_grad():
        out = hf(**text, pixel_values=proc(images=[rgb], return_tensors="pt")["pixel_values"])
    np.testing.assert_allclose(scores, out.logits_per_image.softmax(-1)[0].numpy(), rtol=1e-5, atol=1e-7)
    assert scores.shape == (4,) and scores.sum() == pytest.approx(1.0, abs=1e-5)
    assert len(set(scores.tolist())) == 4  # the labels are told apart, so the check above can fail


def test_select_tags_takes_top_k_above_the_floor() -> None:
    """Best first, ties by label, at most top_k, none below min_score."""
    vocab = ("a", "b", "c", "d")
    scores = np.array([0.1, 0.4, 0.4, 0.05])
    assert select_tags(vocab, scores, 2, 0.0) == (("b", "c"), (0.4, 0.4))
    assert select_tags(vocab, scores, 10, 0.1) == (("b", "c", "a"), (0.4, 0.4, 0.1))


def test_record_then_replay_without_weights_is_identical(weights: Path, tmp_path: Path) -> None:
    """The frame's tags come back from the cassette with the weights folder removed."""
    folder = shutil.copytree(weights, tmp_path / "w")
    cfg = ClipTaggerConfig(model_path=str(folder), top_k=5, min_score=0.0)
    rec = Cassette(CassetteMode.RECORD)
    tags, scores = tag_frame(cassette_ctx(rec), ClipModel(cfg), random_rgb(), frame=2)
    assert len(tags) == 5 and list(scores) == sorted(scores, reverse=True)
    assert set(tags) <= set(scene_vocabulary())
    entries = rec.take("perceive")
    shutil.rmtree(folder)
    again = tag_frame(
        cassette_ctx(Cassette(CassetteMode.REPLAY, entries)), ClipModel(cfg), random_rgb(), frame=2
    )
    assert again == (tags, scores)


@pytest.mark.parametrize("path", ["", "/nonexistent/clip-weights"])
def test_without_weights_the_error_names_the_key(path: str) -> None:
    """Recording without weights: one line naming perceive.clip.model_path."""
    with pytest.raises(ConfigError, match=r"perceive\.clip\.model_path") as err:
        tag_frame(
            cassette_ctx(Cassette(CassetteMode.RECORD)),
            ClipModel(ClipTaggerConfig(model_path=path)),
            random_rgb(),
        )
    assert "\n" not in str(err.value)


def test_config_checks_name_their_keys() -> None:
    """A template without {label}, a zero top_k or an unknown device name their key."""
    with pytest.raises(ConfigError, match=r"perceive\.clip\.prompt_template"):
        ClipTaggerConfig(prompt_template="a photo")
    with pytest.raises(ConfigError, match=r"perceive\.clip\.top_k"):
        ClipTaggerConfig(top_k=0)
    with pytest.raises(ConfigError, match=r"perceive\.clip\.device"):
        ClipTaggerConfig(device="gpu")
