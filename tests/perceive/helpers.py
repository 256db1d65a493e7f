"""Shared helpers: a sleep recorder, configs for the local server, in-process clients, tag sequences.

Also the test-only routes and oracles that used to live in the library: :func:`cassette_caller` (the
reasoner over a bare :class:`~fslam.pipeline.Cassette`) and :func:`prompts_from_scene` (the prompt
structure an oracle LLM would give for a synthetic scene).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from fslam.msgs import Role
from fslam.perceive import (
    LlmCaller,
    LlmClient,
    LlmConfig,
    LlmReasoner,
    SceneConfig,
    SimulatedLlm,
    SimulatedLlmServer,
    context_caller,
    live_caller,
)
from fslam.perceive.relations2d import PromptSet
from fslam.perceive.sim_segmenter import SimSegmenter
from fslam.perceive.sim_tagger import SimTagger
from fslam.pipeline import Cassette, StageContext
from fslam.sources.synthetic.scene import Scene
from fslam.sources.synthetic.vocab import RelationKind

#: The API key used in the tests (a made-up value that must never be recorded).
KEY = "sk-fslam-test-7f3a9c1e5b2d4f60aa"

KITCHEN = ("stove", "oven", "kettle", "cupboard", "wall")
KITCHEN_2 = ("refrigerator", "stove", "light switch", "handle", "floor")
KITCHEN_3 = ("kettle", "electric outlet", "jar", "cap", "kitchen sink", "light-switch")
BATHROOM = ("toilet", "shower", "bathtub", "towel")
MIXED = ("stove", "oven", "toilet", "bathtub")


class Sleeps(list[float]):
    """Records the sleeps a client asks for instead of sleeping."""

    def __call__(self, seconds: float) -> None:
        self.append(seconds)


def http_config(server: SimulatedLlmServer, **changes: Any) -> LlmConfig:
    """A config pointing at the local server (short timeout; other fields as given)."""
    return replace(LlmConfig(base_url=server.url, timeout_s=5.0), **changes)


def sim_config(**changes: Any) -> LlmConfig:
    """A config for the in-process simulated LLM (no socket, no key)."""
    return replace(LlmConfig(base_url="sim://local", require_api_key=False), **changes)


def sim_client(cfg: LlmConfig | None = None, llm: SimulatedLlm | None = None) -> LlmClient:
    """A client whose transport is the in-process simulated LLM."""
    sim = llm or SimulatedLlm()
    return LlmClient(cfg or sim_config(), transport=sim.transport, sleep=Sleeps(), environ={})


def scene_cfg(**changes: Any) -> SceneConfig:
    """A scene config with changes."""
    return replace(SceneConfig(), **changes)


def a_request(kind: str = "atlas", scene: str = "kitchen", tags: Sequence[str] = KITCHEN) -> dict[str, Any]:
    """A cassette request of one kind, built by the reasoner."""
    r = LlmReasoner(LlmConfig())
    if kind == "atlas":
        return r.atlas_request(scene)
    if kind == "scene":
        return r.scene_request(tags)
    return r.incremental_request(tags, ("ceiling light",), scene)


def perceive_frames(
    seq: Any,
    poses: Sequence[tuple[int, Any]],
    *,
    seed: int = 0,
    fixed_scene: str = "",
    llm: SimulatedLlm | None = None,
) -> list[tuple[int, Any, Any, Any]]:
    """Run the simulated front end (tagger → reasoner with the in-process LLM → segmenter) on poses.

    Args:
        seq: A :class:`~fslam.sources.synthetic.SyntheticSequence` (its scene, camera and renderer).
        poses: ``(frame index, T_world_cam)`` in order; the index seeds the frame's draws.
        seed: Seed of the tagger and segmenter draws.
        fixed_scene: Lock this scene type from the start (empty: lock by votes, as a run does).
        llm: The simulated LLM (default: error-free).

    Returns:
        Per pose ``(frame, instance mask, FrameResult, SimDetections)``.
    """
    cfg = sim_config(scene=scene_cfg(fixed_scene=fixed_scene))
    reasoner = LlmReasoner(cfg)
    caller = live_caller(sim_client(cfg, llm))
    scene = seq.scene
    tagger, segmenter = SimTagger(), SimSegmenter()
    out = []
    for frame, T in poses:
        _, inst = seq.renderer.geometry(T)
        tags, _ = tagger.tag(
            inst, scene.nodes, np.random.default_rng([seed, frame, 1]), scene.scene_type.value
        )
        fr = reasoner.step(tags, caller, frame=frame).frame_result
        js = fr.to_json()
        prompts = PromptSet.from_present(
            js["present"], js["remote_relation_candidates"], scene_type=fr.scene_type
        )
        sim = segmenter.segment(
            inst, scene.nodes, seq.camera, T, prompts, np.random.default_rng([seed, frame, 2]), frame=frame
        )
        out.append((frame, inst, fr, sim))
    return out


def cassette_caller(
    cassette: Cassette, client: LlmClient | None, *, stage: str = "perceive", frame: int = 0
) -> LlmCaller:
    """Calls through a bare cassette for one frame, as the stage does: a :class:`StageContext` over it."""
    ctx = StageContext(
        frame=frame,
        stamp_ns=0,
        inputs={},
        feedback={},
        rng=np.random.default_rng(0),
        stage=stage,
        _cassette=cassette,
    )
    return context_caller(ctx, client)


def prompts_from_scene(
    scene: Scene,
    *,
    hint_only: Iterable[str] = (),
    suppressed: Iterable[str] = (),
) -> PromptSet:
    """The prompt structure an oracle LLM would give for a synthetic scene (its functional objects).

    Objects with local relations become object entries (merged per label, as the reference merges
    per object name) with their carriers and units; remote-relation controllers without a local
    parent (light switches, outlets, remotes: interaction units in the ground truth) become
    standalone-unit entries (role U), as the knowledge table lists them; remote relations become
    candidates. Non-functional objects (countertop, chair, clutter) are not prompted.
    """
    by_id = {n.node_id: n for n in scene.nodes}
    entries: dict[str, dict[str, Any]] = {}

    def entry(label: str, role: Role = Role.O) -> dict[str, Any]:
        return entries.setdefault(
            label,
            {
                "object": label,
                "roles": [role.value],
                "functional_carriers": [],
                "direct_interactive_units": [],
            },
        )

    remote: list[dict[str, str]] = []
    for rel in scene.relations:
        el, obj = by_id[rel.element_id], by_id[rel.object_id]
        if rel.kind is RelationKind.REMOTE:
            entry(el.label, Role.U if el.role is Role.U else Role.O)
            entry(obj.label)
            remote.append({"from_object": el.label, "to_object": obj.label, "relation": rel.description})
            continue
        e = entry(obj.label)
        if rel.carrier_id is None:
            units = e["direct_interactive_units"]
            if all(u["unit"] != el.label for u in units):
                units.append({"unit": el.label, "ou_relation": rel.description})
            continue
        car = by_id[rel.carrier_id]
        carriers = e["functional_carriers"]
        c = next((c for c in carriers if c["carrier"] == car.label), None)
        if c is None:
            c = {"carrier": car.label, "oc_relation": "", "interactive_units": []}
            carriers.append(c)
        if all(u["unit"] != el.label for u in c["interactive_units"]):
            c["interactive_units"].append(
                {"unit": el.label, "cu_relation": rel.description, "ou_relation": rel.description}
            )
    return PromptSet.from_present(
        list(entries.values()),
        remote,
        hint_only=hint_only,
        suppressed=suppressed,
        scene_type=scene.scene_type.value,
    )


def random_rgb(seed: int = 0) -> np.ndarray:
    """A 48×64 RGB frame of uniform noise, for the model back ends' tests."""
    return np.random.default_rng(seed).integers(0, 256, (48, 64, 3), dtype=np.uint8)


def cassette_ctx(cassette: Cassette, frame: int = 0) -> StageContext:
    """A perceive-stage context whose external calls go through ``cassette``."""
    return StageContext(
        frame=frame,
        stamp_ns=0,
        inputs={},
        feedback={},
        rng=np.random.default_rng(0),
        stage="perceive",
        _cassette=cassette,
    )
