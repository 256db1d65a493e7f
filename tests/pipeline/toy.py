"""A three-stage test pipeline with state, seeded randomness, a cassette call, feedback and ``finish``.

* ``alpha`` (a tracker stand-in): ground-truth pose plus seeded noise plus the latest correction fed
  back by ``gamma``; state: the correction and a frame counter. Its ``finish`` applies a correction
  still pending at the end and writes the final offset and correction count on ``/alpha/final``.
* ``beta``: accumulates alpha's travelled distance; asks an external "oracle" through the cassette
  every frame (the live oracle is a deterministic function, as a recorded service would be). Its
  ``finish`` asks the oracle once more and writes ``/beta/final`` from its total and ``/alpha/final``.
* ``gamma``: decides "high"/"low" against a threshold on beta's sum, and every ``every`` frames
  sends a seeded correction back to alpha, applied ``delay`` frames later. Its ``finish`` writes a
  ``final`` decision on its normal ``/gamma/decision`` topic from ``/beta/final``.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from fslam import msgs
from fslam.config import setting
from fslam.pipeline import PipelineSpec, Stage, StageContext, StageEnv, StageSpec

PIPELINE_PATH = "tests.pipeline.toy:PIPELINE"
_NO_LOOPS = np.zeros((0, 2), dtype=np.int64)


@dataclass(frozen=True)
class AlphaConfig:
    """alpha."""

    noise_m: float = setting(0.01, "Translation noise per frame (m).")


@dataclass(frozen=True)
class BetaConfig:
    """beta."""

    prompt: str = setting("describe", "Prompt sent to the oracle.")
    gain: float = setting(1.0, "Gain on the travelled distance.")


@dataclass(frozen=True)
class GammaConfig:
    """gamma."""

    threshold: float = setting(1.0, "Decision threshold on beta's sum.")
    every: int = setting(7, "Send a correction every N frames.")
    delay: int = setting(2, "Frames until a correction applies.")
    correction_m: float = setting(0.05, "Correction size σ (m).")


def oracle(request: Mapping[str, Any]) -> bytes:
    """The live external service: a deterministic function of the request."""
    return hashlib.sha256(json.dumps(request, sort_keys=True).encode()).hexdigest()[:8].encode()


class Alpha(Stage):
    def __init__(self, cfg: AlphaConfig, env: StageEnv) -> None:
        self.cfg = cfg
        self.offset = np.zeros(3)
        self.count = 0
        self.corrections = 0

    def _apply(self, ctx: StageContext) -> None:
        corr = ctx.feedback.get("/gamma/correction")
        if corr is not None:
            self.offset = self.offset + corr.T_world_kf[0, :3, 3]
            self.corrections += 1

    def step(self, ctx: StageContext) -> Mapping[str, Any]:
        self._apply(ctx)
        frame: msgs.Frame = ctx.inputs["/sensor"]
        assert frame.T_world_cam_gt is not None
        T = frame.T_world_cam_gt.copy()
        T[:3, 3] += self.offset + ctx.rng.normal(0.0, self.cfg.noise_m, 3)
        self.count += 1
        res = msgs.TrackingResult(
            ctx.frame,
            ctx.stamp_ns,
            self.count // 5,
            self.count // 5 if self.count % 5 == 1 else -1,
            self.count % 5 == 1,
            np.eye(4),
            T,
            msgs.TrackStatus.OK,
            0,
            0,
            1.0,
            -1,
            "",
        )
        return {"/alpha/result": res}

    def finish(self, ctx: StageContext) -> Mapping[str, Any]:
        self._apply(ctx)
        scores = (*(float(v) for v in self.offset), float(self.corrections), float(self.count))
        tags = msgs.Tags(ctx.frame, ctx.stamp_ns, ("x", "y", "z", "corrections", "frames"), scores, "alpha")
        return {"/alpha/final": tags}


class Beta(Stage):
    def __init__(self, cfg: BetaConfig, env: StageEnv) -> None:
        self.cfg = cfg
        self.prev: np.ndarray | None = None
        self.total = 0.0

    def step(self, ctx: StageContext) -> Mapping[str, Any]:
        p = ctx.inputs["/alpha/result"].T_world_cam[:3, 3]
        if self.prev is not None:
            self.total += self.cfg.gain * float(np.linalg.norm(p - self.prev))
        self.prev = p
        request = {"prompt": self.cfg.prompt, "total": round(self.total, 6)}
        resp = ctx.call("oracle", request, lambda: (oracle(request), "text/plain"))
        tags = msgs.Tags(ctx.frame, ctx.stamp_ns, (resp.text(),), (self.total,), "oracle")
        return {"/beta/tags": tags}

    def finish(self, ctx: StageContext) -> Mapping[str, Any]:
        alpha: msgs.Tags | None = ctx.inputs.get("/alpha/final")  # absent when the log lacks the step
        offset = sum(alpha.scores[:3]) if alpha is not None else 0.0
        request = {"prompt": self.cfg.prompt, "final": round(self.total, 6), "offset": round(offset, 9)}
        resp = ctx.call("oracle", request, lambda: (oracle(request), "text/plain"))
        tags = msgs.Tags(ctx.frame, ctx.stamp_ns, (resp.text(),), (self.total, offset), "oracle")
        return {"/beta/final": tags}


class Gamma(Stage):
    def __init__(self, cfg: GammaConfig, env: StageEnv) -> None:
        self.cfg = cfg
        self.decisions = 0

    def step(self, ctx: StageContext) -> Mapping[str, Any]:
        total = ctx.inputs["/beta/tags"].scores[0]
        label = "high" if total > self.cfg.threshold else "low"
        self.decisions += label == "high"
        out: dict[str, Any] = {
            "/gamma/decision": msgs.Tags(ctx.frame, ctx.stamp_ns, (label,), (float(self.decisions),), "gamma")
        }
        if ctx.frame % self.cfg.every == self.cfg.every - 1:
            T = np.eye(4)[None].copy()
            T[0, :3, 3] = ctx.rng.normal(0.0, self.cfg.correction_m, 3)
            out["/gamma/correction"] = msgs.PoseUpdate(
                ctx.frame,
                ctx.stamp_ns,
                ctx.frame + self.cfg.delay,
                (0,),
                T,
                np.ones(1),
                0,
                _NO_LOOPS,
                np.zeros(0),
                1,
                0.0,
                0.0,
            )
        return out

    def finish(self, ctx: StageContext) -> Mapping[str, Any]:
        beta: msgs.Tags | None = ctx.inputs.get("/beta/final")
        total = beta.scores[0] if beta is not None else float("nan")
        decision = msgs.Tags(ctx.frame, ctx.stamp_ns, ("final",), (float(self.decisions), total), "gamma")
        return {"/gamma/decision": decision}


PIPELINE = PipelineSpec(
    name=PIPELINE_PATH,
    stages=(
        StageSpec(
            "alpha",
            AlphaConfig,
            {"/alpha/result": msgs.TrackingResult, "/alpha/final": msgs.Tags},
            Alpha,
            inputs=("/sensor",),
            feedback=("/gamma/correction",),
        ),
        StageSpec(
            "beta",
            BetaConfig,
            {"/beta/tags": msgs.Tags, "/beta/final": msgs.Tags},
            Beta,
            inputs=("/alpha/result", "/alpha/final"),
        ),
        StageSpec(
            "gamma",
            GammaConfig,
            {"/gamma/decision": msgs.Tags, "/gamma/correction": msgs.PoseUpdate},
            Gamma,
            inputs=("/beta/tags", "/beta/final"),
        ),
    ),
    doc="test pipeline",
)

#: Small, fast source settings for the toy runs.
SOURCE_SETTINGS = ("source.frames=40", "source.width=32", "source.height=24")
