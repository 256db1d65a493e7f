"""The SAM3 back end on a tiny randomly initialised transformers SAM3 saved to a temporary folder.

The model is real (``transformers.Sam3Model``, 64×48 frames, a 28-pixel input); its weights are random,
so the tests check the plumbing: the processor formulas, the two-stage prompt flow, masks into the
DetectionSet, the cassette round trip without the weights, and the missing-weights error.
"""

from __future__ import annotations

import hashlib
import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from fslam.errors import ConfigError
from fslam.external import canonical_json
from fslam.msgs import DetectionSet, Role, codec_for
from fslam.perceive.relations2d import PromptSet, Rules2DConfig
from fslam.perceive.sam3_segmenter import (
    PromptAnswer,
    Sam3Model,
    Sam3SegmenterConfig,
    model_identity,
    segment_image,
)
from fslam.pipeline import Cassette, CassetteMode, StageContext
from tests.perceive.helpers import cassette_ctx, random_rgb

torch = pytest.importorskip("torch", reason="the SAM3 back end needs torch")
transformers = pytest.importorskip("transformers", reason="the SAM3 back end needs transformers")

WORDS = ("[PAD]", "[UNK]", "[EOS]", "cabinet", "drawer", "handle", "door", "knob", "sink")


@pytest.fixture(autouse=True, scope="module")
def _one_thread() -> Iterator[None]:
    """Tiny models run ~15x faster on one torch thread than on a busy shared CPU; restored after."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


_BUILT: dict[Path, Path] = {}


def tiny_sam3(factory: pytest.TempPathFactory) -> Path:
    """The tiny SAM3 checkpoint of this test session, built once (other test modules share it)."""
    base = factory.getbasetemp()
    if base not in _BUILT:
        _BUILT[base] = _tiny_sam3(factory.mktemp("sam3"))
    return _BUILT[base]


def _tiny_sam3(folder: Path) -> Path:
    from tokenizers import Tokenizer, models, pre_tokenizers, processors

    tok = Tokenizer(models.WordLevel({w: i for i, w in enumerate(WORDS)}, unk_token="[UNK]"))
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    tok.post_processor = processors.TemplateProcessing(single="$A [EOS]", special_tokens=[("[EOS]", 2)])
    fast = transformers.PreTrainedTokenizerFast(
        tokenizer_object=tok, pad_token="[PAD]", unk_token="[UNK]", eos_token="[EOS]"
    )
    small = {"hidden_size": 32, "num_attention_heads": 2, "intermediate_size": 64}
    cfg = transformers.Sam3Config(
        vision_config={
            "backbone_config": {
                "model_type": "sam3_vit_model",
                **small,
                "num_hidden_layers": 1,
                "image_size": 28,
                "patch_size": 14,
                "window_size": 2,
                "global_attn_indexes": [0],
                "pretrain_image_size": 28,
            },
            "fpn_hidden_size": 32,
            "backbone_feature_sizes": [[8, 8], [4, 4], [2, 2]],
        },
        text_config={
            **small,
            "vocab_size": len(WORDS),
            "projection_dim": 32,
            "num_hidden_layers": 1,
            "max_position_embeddings": 32,
            "bos_token_id": 2,
            "eos_token_id": 2,
            "pad_token_id": 0,
        },
        geometry_encoder_config={**small, "num_layers": 1},
        detr_encoder_config={**small, "num_layers": 1},
        detr_decoder_config={**small, "num_layers": 1, "num_queries": 8},
        mask_decoder_config={"hidden_size": 32, "num_attention_heads": 2},
    )
    torch.manual_seed(0)
    transformers.Sam3Model(cfg).save_pretrained(folder)
    fast.save_pretrained(folder)
    return folder


@pytest.fixture(scope="module")
def weights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny SAM3 checkpoint folder (config, safetensors, tokenizer)."""
    return tiny_sam3(tmp_path_factory)


def segment_frame(
    ctx: StageContext, model: Sam3Model, rgb: np.ndarray, prompts: PromptSet, rules: Rules2DConfig, **kw: int
) -> DetectionSet:
    """As the perceive stage does it: the identity, then one segmenter call per frame."""
    codec = codec_for(DetectionSet)
    request = {
        "backend": "sam3",
        "image_sha256": hashlib.sha256(rgb.tobytes()).hexdigest(),
        "prompts": [[label, role.value] for label, role in prompts.prompts],
        "model": model_identity(ctx, model),
        "settings": model.cfg.settings(),
    }

    def live() -> tuple[bytes, str]:
        return codec.encode(segment_image(model, rgb, prompts, rules, **kw).detections), "x"

    resp = ctx.call("segmenter", request, live)
    assert resp.ok, resp.error
    return codec.decode(resp.response)


#: Thresholds that keep every query of a random model, so that the prompt flow can be seen.
OPEN = Rules2DConfig(confidence_thr=0.0, score_thr_o=0.0, score_thr_c=0.0, score_thr_u=0.0)
#: Thresholds that no detection passes.
SHUT = Rules2DConfig(score_thr_o=1.0, score_thr_c=1.0, score_thr_u=1.0)

PROMPTS = PromptSet(
    prompts=(("cabinet", Role.O), ("drawer", Role.C), ("handle", Role.U)),
    u_to_allowed_parents={"handle": frozenset({"drawer", "cabinet"})},
    c_to_allowed_parents={"drawer": frozenset({"cabinet"})},
    scene_type="kitchen",
)
#: No prompts: a frame's call without any model pass (for the tests of keys alone).
NONE = PromptSet(prompts=())


def test_answer_follows_the_processor_formulas(weights: Path) -> None:
    """score = sigmoid(logit)·sigmoid(presence) over the confidence, boxes in pixels, masks at image size."""
    cfg = Sam3SegmenterConfig(model_path=str(weights), confidence=0.0)
    model = Sam3Model(cfg)
    rgb = random_rgb()
    ans = model.answer(rgb, "drawer")
    hf = transformers.Sam3Model.from_pretrained(str(weights), local_files_only=True).eval()
    tok = transformers.AutoTokenizer.from_pretrained(str(weights), local_files_only=True)
    text = tok(["drawer"], padding="max_length", max_length=32, return_tensors="pt")
    with torch.no_grad():
        out = hf(pixel_values=model.pixels(rgb), **text)
    expected = (out.pred_logits[0].sigmoid() * out.presence_logits[0].sigmoid()).numpy()
    assert ans.scores.shape == (8,) and ans.masks.shape == (8, 48, 64) and ans.masks.dtype == bool
    np.testing.assert_allclose(ans.scores, expected, rtol=1e-5)
    np.testing.assert_allclose(ans.boxes_xyxy, out.pred_boxes[0].numpy() * [64, 48, 64, 48], rtol=1e-5)
    probs = torch.nn.functional.interpolate(out.pred_masks.sigmoid(), size=(48, 64), mode="bilinear")[0]
    assert ans.masks.tolist() == (probs > 0.5).numpy().tolist()
    # the confidence threshold keeps exactly the queries above it
    thr = float(np.median(expected))
    kept = Sam3Model(Sam3SegmenterConfig(model_path=str(weights), confidence=thr)).answer(rgb, "drawer")
    np.testing.assert_allclose(kept.scores, expected[expected > thr], rtol=1e-5)


class _Asked(Sam3Model):
    """The model, recording the prompts it is asked."""

    def __init__(self, cfg: Sam3SegmenterConfig) -> None:
        super().__init__(cfg)
        self.asked: list[str] = []

    def answer(self, rgb: np.ndarray, prompt: str) -> PromptAnswer:
        self.asked.append(prompt)
        return super().answer(rgb, prompt)


def test_pixels_are_the_processors_input(weights: Path) -> None:
    """A 28×28 square input, (v/255 - 0.5)/0.5 per channel; a left/right split image stays split."""
    model = Sam3Model(Sam3SegmenterConfig(model_path=str(weights)))
    flat = np.zeros((48, 64, 3), np.uint8)
    flat[...] = (0, 51, 255)
    x = model.pixels(flat)
    assert tuple(x.shape) == (1, 3, 28, 28)
    for c, v in enumerate((0, 51, 255)):
        np.testing.assert_allclose(x[0, c].numpy(), (v / 255 - 0.5) / 0.5, atol=1e-6)
    split = np.zeros((48, 64, 3), np.uint8)
    split[:, 32:] = 255
    y = model.pixels(split)[0, 0].numpy()
    assert (y[:, :13] == -1.0).all() and (y[:, 15:] == 1.0).all()  # only the columns at the seam blend


def test_two_stage_prompt_flow_and_masks_into_the_detection_set(weights: Path) -> None:
    """Stage 2 asks the unit only when a trigger survived stage 1; kept masks are the model's masks."""
    rgb = random_rgb()
    model = _Asked(Sam3SegmenterConfig(model_path=str(weights), confidence=0.0))
    res = segment_image(model, rgb, PROMPTS, OPEN, frame=3, stamp_ns=7)
    assert model.asked == ["cabinet", "drawer", "handle"]
    assert res.prompts_run == ("cabinet", "drawer", "handle")
    ds = res.detections
    assert (ds.frame, ds.stamp_ns, ds.image_width, ds.image_height) == (3, 7, 64, 48)
    assert len(ds.detections) > 0
    answers = {lab: model.answer(rgb, lab) for lab in ("cabinet", "drawer", "handle")}
    for d in ds.detections:
        ans = answers[d.label]
        i = int(np.argmin(np.abs(ans.scores - d.score)))
        assert ans.scores[i] == pytest.approx(d.score)
        assert d.mask.to_bool().tolist() == ans.masks[i].tolist()
        assert d.prompt_stage == (2 if d.label == "handle" else 1)
        assert d.role is {"cabinet": Role.O, "drawer": Role.C, "handle": Role.U}[d.label]

    model.asked.clear()
    res2 = segment_image(model, rgb, PROMPTS, SHUT)
    assert model.asked == ["cabinet", "drawer"] and res2.detections.detections == ()


def test_record_then_replay_without_weights_is_identical(weights: Path, tmp_path: Path) -> None:
    """A replay from the cassette gives the same DetectionSet bytes with the weights folder removed."""
    folder = shutil.copytree(weights, tmp_path / "w")
    cfg = Sam3SegmenterConfig(model_path=str(folder), confidence=0.0)
    codec = codec_for(DetectionSet)
    rgb = random_rgb(1)
    rec = Cassette(CassetteMode.RECORD)
    live = segment_frame(cassette_ctx(rec), Sam3Model(cfg), rgb, PROMPTS, OPEN)
    entries = rec.take("perceive")
    requests = [e.request_json for e in entries]
    assert sum('"request":"identity"' in r for r in requests) == 1
    shutil.rmtree(folder)
    rep = Cassette(CassetteMode.REPLAY, entries)
    again = segment_frame(cassette_ctx(rep), Sam3Model(cfg), rgb, PROMPTS, OPEN)
    assert codec.encode(again) == codec.encode(live) and len(live.detections) > 0


def test_model_identity_is_in_every_request_and_follows_the_weights(weights: Path, tmp_path: Path) -> None:
    """Changing a file of the weights folder (same path) changes the segmenter request's key."""
    folder = shutil.copytree(weights, tmp_path / "w")
    keys = []
    for _ in range(2):
        c = Cassette(CassetteMode.RECORD)
        segment_frame(
            cassette_ctx(c), Sam3Model(Sam3SegmenterConfig(model_path=str(folder))), random_rgb(), NONE, SHUT
        )
        keys.append({e.key for e in c.take("perceive") if '"request":"identity"' not in e.request_json})
        (folder / "extra.bin").write_bytes(b"x")
    assert len(keys[0]) == 1 and not keys[0] & keys[1]


@pytest.mark.parametrize("path", ["", "/nonexistent/sam3-weights"])
def test_without_weights_the_error_names_the_key(path: str) -> None:
    """Recording without weights: one line naming perceive.sam3.model_path."""
    model = Sam3Model(Sam3SegmenterConfig(model_path=path))
    with pytest.raises(ConfigError, match=r"perceive\.sam3\.model_path") as err:
        segment_frame(cassette_ctx(Cassette(CassetteMode.RECORD)), model, random_rgb(), PROMPTS, OPEN)
    assert "\n" not in str(err.value)


def test_a_replay_miss_names_the_prompt_service(weights: Path) -> None:
    """Replaying a frame never recorded is a cassette miss, not a model call."""
    from fslam.pipeline import CassetteMissError

    rec = Cassette(CassetteMode.RECORD)
    model = Sam3Model(Sam3SegmenterConfig(model_path=str(weights)))
    segment_frame(cassette_ctx(rec), model, random_rgb(0), NONE, SHUT)
    rep = Cassette(CassetteMode.REPLAY, rec.take("perceive"))
    with pytest.raises(CassetteMissError, match="segmenter"):
        segment_frame(cassette_ctx(rep), model, random_rgb(5), NONE, SHUT)


def test_config_checks_name_their_keys() -> None:
    """Bad device, precision or thresholds are one-line errors naming the key."""
    with pytest.raises(ConfigError, match=r"perceive\.sam3\.device"):
        Sam3SegmenterConfig(device="tpu")
    with pytest.raises(ConfigError, match=r"perceive\.sam3\.dtype"):
        Sam3SegmenterConfig(dtype="int8")
    with pytest.raises(ConfigError, match=r"perceive\.sam3\.confidence"):
        Sam3SegmenterConfig(confidence=1.5)
    assert canonical_json(Sam3SegmenterConfig().settings())


def test_cuda_runs_where_there_is_one_else_names_the_key(weights: Path) -> None:
    """device = cuda: on a machine without CUDA a one-line error naming perceive.sam3.device; with CUDA
    the answer matches the CPU's."""
    cfg = Sam3SegmenterConfig(model_path=str(weights), device="cuda", confidence=0.0)
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match=r"perceive\.sam3\.device"):
            Sam3Model(cfg).answer(random_rgb(), "drawer")
        return
    on_gpu = Sam3Model(cfg).answer(random_rgb(), "drawer")
    on_cpu = Sam3Model(Sam3SegmenterConfig(model_path=str(weights), confidence=0.0)).answer(
        random_rgb(), "drawer"
    )
    np.testing.assert_allclose(on_gpu.scores, on_cpu.scores, atol=1e-3)


def test_a_missing_package_names_what_to_install() -> None:
    """An optional dependency that does not import: one line naming the package, the key and the extra."""
    from fslam.perceive.local_model import import_optional

    with pytest.raises(
        ConfigError, match=r"'perceive\.segmenter' needs the Python package 'no_such_mod'.*fslam\[models\]"
    ):
        import_optional("no_such_mod", "pip install 'fslam[models]'", "perceive.segmenter")
