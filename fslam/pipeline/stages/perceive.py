"""The perceive stage: open-vocabulary tags → LLM reasoning → text-prompted segmentation.

Every external call goes through the cassette: the tagger (RAM++, the labels of detection files, or
the simulated tagger), the LLM (any OpenAI-compatible endpoint, or the simulated knowledge-table responder
reached in-process through the same HTTP client, so recorded exchanges look exactly like live ones), and
the segmenter (SAM3, detection files, or the simulated segmenter), whose response already holds the 2D
relation rules' output, as the reference's SAM3 runtime does. A replay from ``perceive`` therefore needs
no models and no network.

Each back end is one row of :data:`TAGGERS` or :data:`SEGMENTERS` (its kind for the run info, whether it
reads ground truth, its factory). Only the simulated tagger and segmenter read the source's ground truth
(``/gt/masks``, ``/gt/scene``), as a real model reads pixels; the stage reads those topics only when one
of them is configured, and nothing after this stage ever sees ground truth.
"""

from __future__ import annotations

import enum
import hashlib
import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from fslam.config import check_range, config_to_dict, setting
from fslam.external import ExternalCallError, canonical_json
from fslam.log.runinfo import BackendKind
from fslam.msgs import (
    DetectionSet,
    Frame,
    FrameResult,
    GroundTruthMasks,
    GroundTruthScene,
    LlmExchangeSet,
    Tags,
    TrackingResult,
    codec_for,
)
from fslam.perceive import LlmClient, LlmConfig, LlmReasoner, SimLlmConfig, SimulatedLlm, context_caller
from fslam.perceive.clip_tagger import ClipModel, ClipTaggerConfig, clip_request, tag_image
from fslam.perceive.files_segmenter import DetectionFiles, FilesConfig, file_tags, segment_files
from fslam.perceive.relations2d import PromptSet, Rules2DConfig
from fslam.perceive.sam3_segmenter import Sam3Model, Sam3SegmenterConfig, segment_image
from fslam.perceive.sam3_segmenter import model_identity as sam3_identity
from fslam.perceive.sim_segmenter import SimSegmenter, SimSegmenterConfig
from fslam.perceive.sim_tagger import SimTagger, SimTaggerConfig
from fslam.perceive.vision_tagger import VisionTaggerConfig, keyed_request, tag_live, vision_client
from fslam.pipeline.errors import PipelineError
from fslam.pipeline.stage import Stage, StageContext, StageEnv, StageSpec

__all__ = [
    "LLM_KINDS",
    "PERCEIVE",
    "SEGMENTERS",
    "TAGGERS",
    "BackendEntry",
    "BackendEnv",
    "GroundTruthView",
    "LlmBackend",
    "PerceiveConfig",
    "PerceiveStage",
    "SegmenterAdapter",
    "SegmenterBackend",
    "TaggerAdapter",
    "TaggerBackend",
    "prompt_request",
]

DETECTIONS_MEDIA = "application/x-protobuf; schema=fslam.DetectionSet"
SIM_LLM_URL = "http://simulated-llm.invalid"  # never contacted: the simulated responder is in-process


class TaggerBackend(enum.StrEnum):
    """Open-vocabulary tagger."""

    SIMULATED = "simulated"
    ORACLE = "oracle"  # the simulated tagger on /gt from hand-made ground truth of real frames
    FILES = "files"
    CLIP = "clip"
    VISION_LLM = "vision_llm"
    RAM_PLUS = "ram++"


class LlmBackend(enum.StrEnum):
    """LLM back end."""

    SIMULATED = "simulated"
    HTTP = "http"


class SegmenterBackend(enum.StrEnum):
    """Text-prompted segmenter."""

    SIMULATED = "simulated"
    ORACLE = "oracle"  # the simulated segmenter's noise model on /gt from hand-made ground truth (source.functional_gt)
    FILES = "files"
    SAM3 = "sam3"


@dataclass(frozen=True)
class PerceiveConfig:
    """The 2D functional front end."""

    tagger: TaggerBackend = setting(
        TaggerBackend.SIMULATED,
        "Tagger: simulated (needs /gt), oracle (the same on source.functional_gt), files (the labels of "
        "perceive.files), clip (perceive.clip), vision_llm (perceive.vision_tagger); ram++ is not implemented "
        "in this build.",
    )
    llm_backend: LlmBackend = setting(
        LlmBackend.SIMULATED, "LLM: simulated (knowledge table, in-process) or http (perceive.llm.base_url)."
    )
    segmenter: SegmenterBackend = setting(
        SegmenterBackend.SIMULATED,
        "Segmenter: simulated (needs /gt), oracle (the same on source.functional_gt), files (perceive.files), "
        "sam3 (perceive.sam3).",
    )
    keyframes_only: bool = setting(
        False, "Perceive keyframes only, from the first frame; the paper perceives every frame."
    )
    keyframes_only_after_lock: bool = setting(
        False, "RT variant: once the scene is locked, perceive keyframes only (the paper's Ours w/ RT)."
    )
    hint_only: tuple[str, ...] = setting(
        (), "Labels prompted only as parents' hints, then dropped (ref: cabinet)."
    )
    suppressed: tuple[str, ...] = setting((), "Object labels never prompted (reference: stove).")
    sim_llm_model: str = setting("fslam-simulated-llm", "Model name of the simulated LLM back end.")
    sim_llm: SimLlmConfig = field(default_factory=SimLlmConfig)
    llm: LlmConfig = field(default_factory=LlmConfig)
    rules: Rules2DConfig = setting(
        Rules2DConfig(),
        "The reference's 2D thresholds, NMS, relation rules and post-filters, run on every segmenter's output.",
    )
    sim_tagger: SimTaggerConfig = field(default_factory=SimTaggerConfig)
    sim_segmenter: SimSegmenterConfig = field(default_factory=SimSegmenterConfig)
    files: FilesConfig = field(default_factory=FilesConfig)
    sam3: Sam3SegmenterConfig = field(default_factory=Sam3SegmenterConfig)
    clip: ClipTaggerConfig = field(default_factory=ClipTaggerConfig)
    vision_tagger: VisionTaggerConfig = field(default_factory=VisionTaggerConfig)

    def __post_init__(self) -> None:
        check_range("perceive.sim_llm_model (length)", len(self.sim_llm_model), lo=1)


def _sha(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def _not_implemented(key: str, value: str) -> PipelineError:
    return PipelineError(
        f"{key} = {value}: not implemented in this build (no adapter exists; installing the model would not "
        f"help); use {key} = simulated, or replay a log that recorded it (replays need no models)"
    )


# ---------------------------------------------------------------------------------------------------
# Back ends. A tagger or segmenter back end is an adapter with two methods: ``request`` gives the
# cassette request of this frame (a content hash of everything the answer depends on), and the answer
# (``tag`` / ``segment``) is computed only when the cassette has no recorded one. Each back-end enum
# member has one row in ``TAGGERS`` / ``SEGMENTERS``: its kind (run info), whether it reads the source's
# ground truth (``/gt/*``), and the factory that builds its adapter.


class TaggerAdapter(Protocol):
    """A tagger back end as the perceive stage calls it."""

    def request(self, ctx: StageContext, frame: Frame) -> dict[str, Any]:
        """The cassette request of this frame's tags (JSON-serialisable, no secrets)."""
        ...

    def tag(self, ctx: StageContext, frame: Frame) -> tuple[tuple[str, ...], tuple[float, ...]]:
        """Tags and scores of the frame (called only on a cassette miss)."""
        ...


class SegmenterAdapter(Protocol):
    """A text-prompted segmenter back end as the perceive stage calls it.

    ``segment`` runs the shared two-stage runtime (:func:`fslam.perceive.two_stage.run_two_stage`,
    ``perceive.rules``) over the back end's answers, so its output already holds the 2D relation rules'
    result, as the reference's SAM3 runtime does.
    """

    def request(self, ctx: StageContext, frame: Frame, prompts: PromptSet) -> dict[str, Any]:
        """The cassette request of this frame's detections (JSON-serialisable, no secrets)."""
        ...

    def segment(self, ctx: StageContext, frame: Frame, prompts: PromptSet) -> DetectionSet:
        """Detections of the prompts in the frame (called only on a cassette miss).

        Raises:
            ExternalCallError: A failure to record in the cassette (a crashed model server).
        """
        ...


@dataclass
class BackendEnv:
    """What a back-end factory receives: the stage's config and seed, and shared per-run helpers."""

    cfg: PerceiveConfig
    seed: int
    live: bool
    gt: GroundTruthView
    _files: DetectionFiles | None = None

    def detection_files(self) -> DetectionFiles:
        """The folder of ``perceive.files``, opened once for the files tagger and segmenter together."""
        if self._files is None:
            self._files = DetectionFiles(self.cfg.files)
        return self._files


@dataclass(frozen=True)
class BackendEntry:
    """One back end of the perceive stage.

    Attributes:
        kind: What answers it (recorded in the log's run info, shown by ``fslam info``).
        build: Builds its adapter; raises :class:`PipelineError` when it cannot (no adapter, no weights).
        reads_gt: It reads the source's ground truth (``/gt/masks``, ``/gt/scene``).
    """

    kind: BackendKind
    build: Callable[[BackendEnv], Any]
    reads_gt: bool = False


def _frame_rng(seed: int, ctx: StageContext, service: int) -> np.random.Generator:
    # One generator per call, seeded by (stage seed, frame, service): a simulated response is a
    # function of its request, as a recorded model's would be.
    return np.random.default_rng([seed, ctx.frame, service])


class GroundTruthView:
    """The source's ground truth, for the simulated back ends (read as a real model reads pixels).

    The scene (``/gt/scene``) is parsed once, from the first frame that has it.
    """

    def __init__(self) -> None:
        self.nodes: Any = None
        self.scene_type = "unknown"

    def observe(self, ctx: StageContext) -> None:
        """Take the scene from this frame's inputs if it is there and not yet known."""
        scene_msg: GroundTruthScene | None = ctx.inputs.get("/gt/scene")
        if scene_msg is not None and self.nodes is None:
            from fslam.sources.synthetic import Scene

            scene = Scene.from_dict(json.loads(scene_msg.scene_json))
            self.nodes = scene.nodes
            self.scene_type = str(scene.scene_type.value)

    def masks(self, ctx: StageContext, who: str, key: str) -> GroundTruthMasks:
        """This frame's ground-truth masks, or a :class:`PipelineError` naming ``who`` needs them."""
        masks: GroundTruthMasks | None = ctx.inputs.get("/gt/masks")
        if masks is None or self.nodes is None:
            raise PipelineError(
                f"perceive, frame {ctx.frame}: the {who} needs the source's ground truth (/gt/masks and "
                f"/gt/scene, e.g. the synthetic source), which this source does not have; set {key} to a "
                "back end that does not (files, or a real one)"
            )
        return masks


class _SimTagger:
    def __init__(self, env: BackendEnv) -> None:
        self.seed = env.seed
        self.gt = env.gt
        self.tagger = SimTagger(env.cfg.sim_tagger)
        self.cfg = config_to_dict(env.cfg.sim_tagger)

    def request(self, ctx: StageContext, frame: Frame) -> dict[str, Any]:
        masks = self.gt.masks(ctx, "simulated tagger", "perceive.tagger")
        return {
            "backend": "simulated-tagger",
            "image_sha256": _sha(frame.rgb),
            "gt_sha256": _sha(masks.instance),
            "scene_type": self.gt.scene_type,
            "seed": [self.seed, ctx.frame],
            "config": self.cfg,
        }

    def tag(self, ctx: StageContext, frame: Frame) -> tuple[tuple[str, ...], tuple[float, ...]]:
        masks = self.gt.masks(ctx, "simulated tagger", "perceive.tagger")
        return self.tagger.tag(
            masks.instance, self.gt.nodes, _frame_rng(self.seed, ctx, 1), self.gt.scene_type
        )


class _SimSegmenter:
    def __init__(self, env: BackendEnv) -> None:
        self.seed = env.seed
        self.gt = env.gt
        self.segmenter = SimSegmenter(env.cfg.sim_segmenter, rules=env.cfg.rules)
        # The simulated segmenter's response holds the rules' output, so the rules belong in its request.
        # They sit under "rules" of the segmenter config, where they were before they moved to
        # perceive.rules, so that the cassette keys of older logs still match.
        self.cfg = {**config_to_dict(env.cfg.sim_segmenter), "rules": config_to_dict(env.cfg.rules)}

    def _pose(self, ctx: StageContext, frame: Frame) -> np.ndarray:
        if frame.T_world_cam_gt is None:
            raise PipelineError(
                f"perceive, frame {ctx.frame}: the simulated segmenter needs the ground-truth pose"
            )
        return np.asarray(frame.T_world_cam_gt, dtype=np.float64)

    def request(self, ctx: StageContext, frame: Frame, prompts: PromptSet) -> dict[str, Any]:
        masks = self.gt.masks(ctx, "simulated segmenter", "perceive.segmenter")
        return {
            "backend": "simulated-segmenter",
            "image_sha256": _sha(frame.rgb),
            "gt_sha256": _sha(masks.instance),
            "pose_sha256": _sha(self._pose(ctx, frame)),
            **prompt_request(prompts),
            "seed": [self.seed, ctx.frame],
            "config": self.cfg,
        }

    def segment(self, ctx: StageContext, frame: Frame, prompts: PromptSet) -> DetectionSet:
        masks = self.gt.masks(ctx, "simulated segmenter", "perceive.segmenter")
        try:
            sim = self.segmenter.segment(
                masks.instance,
                self.gt.nodes,
                frame.camera,
                self._pose(ctx, frame),
                prompts,
                _frame_rng(self.seed, ctx, 2),
                frame=ctx.frame,
                stamp_ns=ctx.stamp_ns,
            )
        except Exception as exc:  # recorded as the call's failure, like a crashed model server
            raise ExternalCallError(f"simulated segmenter: {exc}") from exc
        return sim.detections


def prompt_request(prompts: PromptSet) -> dict[str, Any]:
    """The prompt part of a segmenter's cassette request (every field the two-stage runtime reads)."""
    return {
        "prompts": [[label, role.value] for label, role in prompts.prompts],
        "u_parents": {k: sorted(v) for k, v in sorted(prompts.u_to_allowed_parents.items())},
        "c_parents": {k: sorted(v) for k, v in sorted(prompts.c_to_allowed_parents.items())},
        "remote": [list(r) for r in prompts.remote],
        "relation_texts": sorted([*k, v] for k, v in prompts.relation_texts.items()),
        "unit_triggers": {k: sorted(v) for k, v in sorted(prompts.unit_triggers.items())},
        "hint_only": sorted(prompts.hint_only),
        "suppressed": sorted(prompts.suppressed),
        "scene_type": prompts.scene_type,
    }


class _FilesTagger:
    def __init__(self, env: BackendEnv) -> None:
        self.files = env.detection_files()

    def request(self, ctx: StageContext, frame: Frame) -> dict[str, Any]:
        ff = self.files.read(ctx.frame, ctx.stamp_ns)
        return {"backend": "files-tagger", **ff.digest(), "frame": ctx.frame}

    def tag(self, ctx: StageContext, frame: Frame) -> tuple[tuple[str, ...], tuple[float, ...]]:
        cam = frame.camera
        return file_tags(self.files.load(ctx.frame, ctx.stamp_ns, width=cam.width, height=cam.height))


class _FilesSegmenter:
    def __init__(self, env: BackendEnv) -> None:
        self.files = env.detection_files()
        self.rules = env.cfg.rules
        self.cfg = {"rules": config_to_dict(env.cfg.rules)}

    def request(self, ctx: StageContext, frame: Frame, prompts: PromptSet) -> dict[str, Any]:
        ff = self.files.read(ctx.frame, ctx.stamp_ns)
        return {
            "backend": "files-segmenter",
            **ff.digest(),
            "frame": ctx.frame,
            "stamp_ns": ctx.stamp_ns,
            "image_size": [frame.camera.height, frame.camera.width],
            **prompt_request(prompts),
            "config": self.cfg,
        }

    def segment(self, ctx: StageContext, frame: Frame, prompts: PromptSet) -> DetectionSet:
        w, h = frame.camera.width, frame.camera.height
        dets = self.files.load(ctx.frame, ctx.stamp_ns, width=w, height=h)
        return segment_files(
            dets, prompts, width=w, height=h, rules=self.rules, frame=ctx.frame, stamp_ns=ctx.stamp_ns
        )


def _ram_plus(env: BackendEnv) -> TaggerAdapter:
    raise _not_implemented("perceive.tagger", TaggerBackend.RAM_PLUS.value)


class _Sam3Segmenter:
    """SAM3 (docs/perceive-models.md): the identity, image, prompts, settings and rules are the request."""

    def __init__(self, env: BackendEnv) -> None:
        self.model = Sam3Model(env.cfg.sam3)
        self.rules = env.cfg.rules
        self.cfg = {"sam3": env.cfg.sam3.settings(), "rules": config_to_dict(env.cfg.rules)}
        if env.live:
            self.model.fingerprint()  # a recording without weights fails before its first frame

    def request(self, ctx: StageContext, frame: Frame, prompts: PromptSet) -> dict[str, Any]:
        return {
            "backend": "sam3",
            "image_sha256": _sha(frame.rgb),
            "model": sam3_identity(ctx, self.model),
            **prompt_request(prompts),
            "config": self.cfg,
        }

    def segment(self, ctx: StageContext, frame: Frame, prompts: PromptSet) -> DetectionSet:
        return segment_image(
            self.model, frame.rgb, prompts, self.rules, frame=ctx.frame, stamp_ns=ctx.stamp_ns
        ).detections


class _ClipTagger:
    """The CLIP tagger over the scene vocabulary (docs/perceive-models.md)."""

    def __init__(self, env: BackendEnv) -> None:
        self.model = ClipModel(env.cfg.clip)
        if env.live:
            self.model.fingerprint()

    def request(self, ctx: StageContext, frame: Frame) -> dict[str, Any]:
        return clip_request(ctx, self.model, frame.rgb)

    def tag(self, ctx: StageContext, frame: Frame) -> tuple[tuple[str, ...], tuple[float, ...]]:
        return tag_image(self.model, frame.rgb)


class _VisionTagger:
    """A vision chat model through the OpenAI-compatible client (docs/perceive-models.md)."""

    def __init__(self, env: BackendEnv) -> None:
        self.cfg = env.cfg.vision_tagger
        self.client = vision_client(self.cfg, env.cfg.llm)

    def request(self, ctx: StageContext, frame: Frame) -> dict[str, Any]:
        ctx.add_secret(self.client.secret())
        return keyed_request(self.cfg, self.client, frame.rgb)

    def tag(self, ctx: StageContext, frame: Frame) -> tuple[tuple[str, ...], tuple[float, ...]]:
        tags = tag_live(self.cfg, self.client, frame.rgb)
        return tags.tags, tags.scores


#: The tagger back ends (one row per :class:`TaggerBackend` member).
TAGGERS: dict[TaggerBackend, BackendEntry] = {
    TaggerBackend.SIMULATED: BackendEntry(BackendKind.SIMULATED, _SimTagger, reads_gt=True),
    TaggerBackend.ORACLE: BackendEntry(BackendKind.ORACLE, _SimTagger, reads_gt=True),
    TaggerBackend.FILES: BackendEntry(BackendKind.FILES, _FilesTagger),
    TaggerBackend.CLIP: BackendEntry(BackendKind.REAL, _ClipTagger),
    TaggerBackend.VISION_LLM: BackendEntry(BackendKind.REAL, _VisionTagger),
    TaggerBackend.RAM_PLUS: BackendEntry(BackendKind.REAL, _ram_plus),
}

#: The segmenter back ends (one row per :class:`SegmenterBackend` member).
SEGMENTERS: dict[SegmenterBackend, BackendEntry] = {
    SegmenterBackend.SIMULATED: BackendEntry(BackendKind.SIMULATED, _SimSegmenter, reads_gt=True),
    SegmenterBackend.ORACLE: BackendEntry(BackendKind.ORACLE, _SimSegmenter, reads_gt=True),
    SegmenterBackend.FILES: BackendEntry(BackendKind.FILES, _FilesSegmenter),
    SegmenterBackend.SAM3: BackendEntry(BackendKind.REAL, _Sam3Segmenter),
}

#: The kind of each LLM back end (the simulated one answers from the knowledge table).
LLM_KINDS: dict[LlmBackend, BackendKind] = {
    LlmBackend.SIMULATED: BackendKind.SIMULATED,
    LlmBackend.HTTP: BackendKind.REAL,
}


def _backends(cfg: PerceiveConfig) -> tuple[tuple[str, BackendKind], ...]:
    """The back ends of ``cfg`` and their kinds, for the log's run info."""
    return (
        ("tagger", TAGGERS[cfg.tagger].kind),
        ("LLM", LLM_KINDS[cfg.llm_backend]),
        ("segmenter", SEGMENTERS[cfg.segmenter].kind),
    )


def _reads(cfg: PerceiveConfig) -> tuple[str, ...]:
    """The inputs ``cfg`` reads: ground truth only for back ends that need it, tracking only to gate."""
    gt = TAGGERS[cfg.tagger].reads_gt or SEGMENTERS[cfg.segmenter].reads_gt
    gated = cfg.keyframes_only or cfg.keyframes_only_after_lock
    return ("/sensor", *(("/gt/masks", "/gt/scene") if gt else ()), *(("/track/result",) if gated else ()))


class PerceiveStage(Stage):
    """Tags, reasons and segments one frame."""

    def __init__(self, cfg: PerceiveConfig, env: StageEnv) -> None:
        self.cfg = cfg
        self.seed = env.seed
        benv = BackendEnv(cfg=cfg, seed=env.seed, live=env.live, gt=GroundTruthView())
        self._gt = benv.gt
        self.tagger: TaggerAdapter = TAGGERS[cfg.tagger].build(benv)
        self.segmenter: SegmenterAdapter = SEGMENTERS[cfg.segmenter].build(benv)
        if cfg.llm_backend is LlmBackend.SIMULATED:
            # the suffix keeps cassette entries of different simulated error settings apart (empty at 0)
            model = cfg.sim_llm_model + cfg.sim_llm.model_suffix()
            llm_cfg = replace(cfg.llm, base_url=SIM_LLM_URL, model=model, require_api_key=False)
            self.client = LlmClient(llm_cfg, transport=SimulatedLlm(model=model, cfg=cfg.sim_llm).transport)
        else:
            llm_cfg = cfg.llm
            self.client = LlmClient(llm_cfg)
        self.reasoner = LlmReasoner(llm_cfg)
        self._codec = codec_for(DetectionSet)
        self._locked = False

    def step(self, ctx: StageContext) -> Mapping[str, Any]:
        if self.cfg.keyframes_only or (self.cfg.keyframes_only_after_lock and self._locked):
            track: TrackingResult | None = ctx.inputs.get("/track/result")
            if track is None or not track.is_keyframe:
                return {}
        frame: Frame = ctx.inputs["/sensor"]
        self._gt.observe(ctx)
        tags, scores = self._tags(ctx, frame)
        step = self.reasoner.step(
            tags, context_caller(ctx, self.client), frame=ctx.frame, stamp_ns=ctx.stamp_ns
        )
        fr = step.frame_result
        self._locked = self._locked or fr.scene_locked
        fr_json = fr.to_json()
        out: dict[str, Any] = {
            "/perceive/tags": Tags(ctx.frame, ctx.stamp_ns, tags, scores, f"{self.cfg.tagger.value}"),
            "/perceive/frame_result": FrameResult(
                ctx.frame, ctx.stamp_ns, fr.scene_type, fr.scene_locked, canonical_json(fr_json)
            ),
        }
        if step.exchanges:
            out["/perceive/llm"] = LlmExchangeSet(ctx.frame, ctx.stamp_ns, tuple(step.exchanges))
        prompts = PromptSet.from_present(
            fr_json["present"],
            fr_json["remote_relation_candidates"],
            hint_only=self.cfg.hint_only,
            suppressed=self.cfg.suppressed,
            scene_type=fr.scene_type,
        )
        out["/perceive/detections"] = self._segment(ctx, frame, prompts)
        return out

    def _tags(self, ctx: StageContext, frame: Frame) -> tuple[tuple[str, ...], tuple[float, ...]]:
        def live() -> tuple[bytes, str]:
            tags, scores = self.tagger.tag(ctx, frame)
            return canonical_json({"tags": list(tags), "scores": list(scores)}).encode(), "application/json"

        resp = ctx.call("tagger", self.tagger.request(ctx, frame), live)
        if not resp.ok:
            raise PipelineError(f"perceive, frame {ctx.frame}: the tagger failed: {resp.error}")
        data = json.loads(resp.text())
        return tuple(data["tags"]), tuple(float(s) for s in data["scores"])

    def _segment(self, ctx: StageContext, frame: Frame, prompts: PromptSet) -> DetectionSet:
        def live() -> tuple[bytes, str]:
            return self._codec.encode(self.segmenter.segment(ctx, frame, prompts)), DETECTIONS_MEDIA

        resp = ctx.call("segmenter", self.segmenter.request(ctx, frame, prompts), live)
        if not resp.ok:
            raise PipelineError(f"perceive, frame {ctx.frame}: the segmenter failed: {resp.error}")
        return self._codec.decode(resp.response)


PERCEIVE = StageSpec(
    name="perceive",
    config_type=PerceiveConfig,
    outputs={
        "/perceive/tags": Tags,
        "/perceive/llm": LlmExchangeSet,
        "/perceive/frame_result": FrameResult,
        "/perceive/detections": DetectionSet,
    },
    factory=PerceiveStage,
    inputs=("/sensor", "/gt/masks", "/gt/scene", "/track/result"),
    reads=_reads,
    doc="Open-vocabulary tags → LLM O-C-U reasoning (scene lock, atlas, incremental) → text-prompted segmentation.",
    backends=_backends,
)
