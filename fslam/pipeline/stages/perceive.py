"""The perceive stage: open-vocabulary tags → LLM reasoning → text-prompted segmentation.

Every external call goes through the cassette: the tagger (RAM++ or the simulated tagger), the LLM
(any OpenAI-compatible endpoint, or the simulated knowledge-table responder reached in-process through
the same HTTP client, so recorded exchanges look exactly like live ones), and the segmenter (SAM3 or
the simulated segmenter, whose response already holds the 2D relation rules' output, as the reference's
SAM3 runtime does). A replay from ``perceive`` therefore needs no models and no network.

The simulated back ends read the source's ground truth (``/gt/masks``, ``/gt/scene``) as a real model
reads pixels; nothing after this stage ever sees ground truth.
"""

from __future__ import annotations

import enum
import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from fslam.config import check_range, config_to_dict, setting
from fslam.external import ExternalCallError, canonical_json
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
from fslam.perceive.relations2d import PromptSet, Rules2DConfig
from fslam.perceive.sim_segmenter import SimSegmenter, SimSegmenterConfig
from fslam.perceive.sim_tagger import SimTagger, SimTaggerConfig
from fslam.pipeline.errors import PipelineError
from fslam.pipeline.stage import Stage, StageContext, StageEnv, StageSpec

__all__ = ["PERCEIVE", "LlmBackend", "PerceiveConfig", "PerceiveStage", "SegmenterBackend", "TaggerBackend"]

DETECTIONS_MEDIA = "application/x-protobuf; schema=fslam.DetectionSet"
SIM_LLM_URL = "http://simulated-llm.invalid"  # never contacted: the simulated responder is in-process


class TaggerBackend(enum.StrEnum):
    """Open-vocabulary tagger."""

    SIMULATED = "simulated"
    RAM_PLUS = "ram++"


class LlmBackend(enum.StrEnum):
    """LLM back end."""

    SIMULATED = "simulated"
    HTTP = "http"


class SegmenterBackend(enum.StrEnum):
    """Text-prompted segmenter."""

    SIMULATED = "simulated"
    SAM3 = "sam3"


@dataclass(frozen=True)
class PerceiveConfig:
    """The 2D functional front end."""

    tagger: TaggerBackend = setting(
        TaggerBackend.SIMULATED, "Tagger: simulated; ram++ is not implemented in this build."
    )
    llm_backend: LlmBackend = setting(
        LlmBackend.SIMULATED, "LLM: simulated (knowledge table, in-process) or http (perceive.llm.base_url)."
    )
    segmenter: SegmenterBackend = setting(
        SegmenterBackend.SIMULATED, "Segmenter: simulated; sam3 is not implemented in this build."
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

    def __post_init__(self) -> None:
        check_range("perceive.sim_llm_model (length)", len(self.sim_llm_model), lo=1)


def _sha(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def _not_implemented(key: str, value: str) -> PipelineError:
    return PipelineError(
        f"{key} = {value}: not implemented in this build (no adapter exists; installing the model would not "
        f"help); use {key} = simulated, or replay a log that recorded it (replays need no models)"
    )


def _simulated_backends(cfg: PerceiveConfig) -> tuple[str, ...]:
    """The back ends of ``cfg`` that are simulated, for the log's run info."""
    picks = (
        ("tagger", cfg.tagger is TaggerBackend.SIMULATED),
        ("LLM", cfg.llm_backend is LlmBackend.SIMULATED),
        ("segmenter", cfg.segmenter is SegmenterBackend.SIMULATED),
    )
    return tuple(name for name, simulated in picks if simulated)


class PerceiveStage(Stage):
    """Tags, reasons and segments one frame."""

    def __init__(self, cfg: PerceiveConfig, env: StageEnv) -> None:
        self.cfg = cfg
        self.seed = env.seed
        if cfg.tagger is TaggerBackend.RAM_PLUS:
            raise _not_implemented("perceive.tagger", cfg.tagger.value)
        if cfg.segmenter is SegmenterBackend.SAM3:
            raise _not_implemented("perceive.segmenter", cfg.segmenter.value)
        if cfg.llm_backend is LlmBackend.SIMULATED:
            # the suffix keeps cassette entries of different simulated error settings apart (empty at 0)
            model = cfg.sim_llm_model + cfg.sim_llm.model_suffix()
            llm_cfg = replace(cfg.llm, base_url=SIM_LLM_URL, model=model, require_api_key=False)
            self.client = LlmClient(llm_cfg, transport=SimulatedLlm(model=model, cfg=cfg.sim_llm).transport)
        else:
            llm_cfg = cfg.llm
            self.client = LlmClient(llm_cfg)
        self.reasoner = LlmReasoner(llm_cfg)
        self.tagger = SimTagger(cfg.sim_tagger)
        self.segmenter = SimSegmenter(cfg.sim_segmenter, rules=cfg.rules)
        self._tagger_cfg = config_to_dict(cfg.sim_tagger)
        # The simulated segmenter's response holds the rules' output, so the rules belong in its request.
        # They sit under "rules" of the segmenter config, where they were before they moved to
        # perceive.rules, so that the cassette keys of older logs still match.
        self._segmenter_cfg = {**config_to_dict(cfg.sim_segmenter), "rules": config_to_dict(cfg.rules)}
        self._nodes: Any = None
        self._scene_type = "unknown"
        self._codec = codec_for(DetectionSet)
        self._locked = False

    def _frame_rng(self, ctx: StageContext, service: int) -> np.random.Generator:
        # One generator per call, seeded by (stage seed, frame, service): a simulated response is a
        # function of its request, as a recorded model's would be.
        return np.random.default_rng([self.seed, ctx.frame, service])

    def _scene(self, ctx: StageContext) -> None:
        scene_msg: GroundTruthScene | None = ctx.inputs.get("/gt/scene")
        if scene_msg is not None and self._nodes is None:
            from fslam.sources.synthetic import Scene

            scene = Scene.from_dict(json.loads(scene_msg.scene_json))
            self._nodes = scene.nodes
            self._scene_type = str(scene.scene_type.value)

    def step(self, ctx: StageContext) -> Mapping[str, Any]:
        if self.cfg.keyframes_only or (self.cfg.keyframes_only_after_lock and self._locked):
            track: TrackingResult | None = ctx.inputs.get("/track/result")
            if track is None or not track.is_keyframe:
                return {}
        frame: Frame = ctx.inputs["/sensor"]
        self._scene(ctx)
        masks: GroundTruthMasks | None = ctx.inputs.get("/gt/masks")
        if masks is None or self._nodes is None:
            raise PipelineError(
                f"perceive, frame {ctx.frame}: the simulated back ends need the source's ground truth "
                "(/gt/masks and /gt/scene, e.g. the synthetic source)"
            )
        image_sha = _sha(frame.rgb)
        gt_sha = _sha(masks.instance)
        tags, scores = self._tags(ctx, image_sha, gt_sha, masks)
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
        out["/perceive/detections"] = self._segment(ctx, frame, masks, prompts, image_sha, gt_sha)
        return out

    def _tags(
        self, ctx: StageContext, image_sha: str, gt_sha: str, masks: GroundTruthMasks
    ) -> tuple[tuple[str, ...], tuple[float, ...]]:
        request = {
            "backend": "simulated-tagger",
            "image_sha256": image_sha,
            "gt_sha256": gt_sha,
            "scene_type": self._scene_type,
            "seed": [self.seed, ctx.frame],
            "config": self._tagger_cfg,
        }

        def live() -> tuple[bytes, str]:
            tags, scores = self.tagger.tag(
                masks.instance, self._nodes, self._frame_rng(ctx, 1), self._scene_type
            )
            return canonical_json({"tags": list(tags), "scores": list(scores)}).encode(), "application/json"

        resp = ctx.call("tagger", request, live)
        if not resp.ok:
            raise PipelineError(f"perceive, frame {ctx.frame}: the tagger failed: {resp.error}")
        data = json.loads(resp.text())
        return tuple(data["tags"]), tuple(float(s) for s in data["scores"])

    def _segment(
        self,
        ctx: StageContext,
        frame: Frame,
        masks: GroundTruthMasks,
        prompts: PromptSet,
        image_sha: str,
        gt_sha: str,
    ) -> DetectionSet:
        if frame.T_world_cam_gt is None:
            raise PipelineError(
                f"perceive, frame {ctx.frame}: the simulated segmenter needs the ground-truth pose"
            )
        pose = np.asarray(frame.T_world_cam_gt, dtype=np.float64)
        request = {
            "backend": "simulated-segmenter",
            "image_sha256": image_sha,
            "gt_sha256": gt_sha,
            "pose_sha256": _sha(pose),
            "prompts": [[label, role.value] for label, role in prompts.prompts],
            "u_parents": {k: sorted(v) for k, v in sorted(prompts.u_to_allowed_parents.items())},
            "c_parents": {k: sorted(v) for k, v in sorted(prompts.c_to_allowed_parents.items())},
            "remote": [list(r) for r in prompts.remote],
            "relation_texts": sorted([*k, v] for k, v in prompts.relation_texts.items()),
            "unit_triggers": {k: sorted(v) for k, v in sorted(prompts.unit_triggers.items())},
            "hint_only": sorted(prompts.hint_only),
            "suppressed": sorted(prompts.suppressed),
            "scene_type": prompts.scene_type,
            "seed": [self.seed, ctx.frame],
            "config": self._segmenter_cfg,
        }

        def live() -> tuple[bytes, str]:
            try:
                sim = self.segmenter.segment(
                    masks.instance,
                    self._nodes,
                    frame.camera,
                    pose,
                    prompts,
                    self._frame_rng(ctx, 2),
                    frame=ctx.frame,
                    stamp_ns=ctx.stamp_ns,
                )
            except Exception as exc:  # recorded as the call's failure, like a crashed model server
                raise ExternalCallError(f"simulated segmenter: {exc}") from exc
            return self._codec.encode(sim.detections), DETECTIONS_MEDIA

        resp = ctx.call("segmenter", request, live)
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
    doc="Open-vocabulary tags → LLM O-C-U reasoning (scene lock, atlas, incremental) → text-prompted segmentation.",
    simulated=_simulated_backends,
)
