"""The reasoning state machine: scene lock and switch, atlas once per scene, incremental, merge."""

from __future__ import annotations

from collections.abc import Sequence

import pytest

from fslam.msgs import LlmCallKind, Role
from fslam.perceive import (
    Atlas,
    CarrierEntry,
    DirectUnitEntry,
    Fault,
    LlmClient,
    LlmReasoner,
    ObjectEntry,
    OcuStructure,
    PerceiveError,
    ReasoningStep,
    RemoteCandidate,
    SceneState,
    SimulatedLlm,
    SimulatedLlmServer,
    UnitEntry,
    exchanges_by_kind,
    live_caller,
    merge_frame_result,
)
from fslam.perceive.config import LlmConfig
from tests.perceive.helpers import (
    BATHROOM,
    KEY,
    KITCHEN,
    KITCHEN_2,
    KITCHEN_3,
    MIXED,
    Sleeps,
    http_config,
    scene_cfg,
    sim_client,
    sim_config,
)


def run(
    cfg: LlmConfig, frames: Sequence[Sequence[str]], llm: SimulatedLlm | None = None
) -> list[ReasoningStep]:
    """Run the reasoner over tag sets with the in-process simulated LLM."""
    reasoner = LlmReasoner(cfg)
    call = live_caller(sim_client(cfg, llm))
    return [reasoner.step(tags, call, frame=i) for i, tags in enumerate(frames)]


def kinds(step: ReasoningStep) -> list[LlmCallKind]:
    """The call kinds a step made."""
    return [e.kind for e in step.exchanges]


def test_scene_locks_after_k_consistent_votes() -> None:
    """Mixed tags vote unknown; the lock comes with the K-th consecutive confident kitchen vote."""
    steps = run(sim_config(scene=scene_cfg(lock_votes=3)), [MIXED, KITCHEN, KITCHEN_2, KITCHEN, KITCHEN_3])
    assert (
        steps[0].vote is not None
        and steps[0].vote.scene_type == "unknown"
        and steps[0].vote.confidence == 0.0
    )
    assert [s.scene.locked for s in steps] == [False, False, False, True, True]
    assert [s.scene.streak for s in steps[:3]] == [0, 1, 2]
    assert kinds(steps[3]) == [LlmCallKind.SCENE_CLASSIFY, LlmCallKind.ATLAS, LlmCallKind.INCREMENTAL]
    assert kinds(steps[4]) == [LlmCallKind.INCREMENTAL]
    assert steps[3].frame_result.scene_type == "kitchen" and steps[3].scene.source == "lock"


def test_a_weak_or_contrary_vote_resets_the_streak() -> None:
    """A vote below lock_confidence, or for another scene, restarts the count."""
    weak = ("stove", "kettle", "toilet")  # kitchen, but with a contrary cue: confidence < 0.8
    steps = run(sim_config(), [KITCHEN, weak, KITCHEN, BATHROOM, KITCHEN, KITCHEN])
    assert (
        steps[1].vote is not None and steps[1].vote.scene_type == "kitchen" and steps[1].vote.confidence < 0.8
    )
    assert [s.scene.locked for s in steps] == [False, False, False, False, False, True]


def test_after_the_lock_contradicting_tags_are_ignored() -> None:
    """Switching off: no classification after the lock, the scene stays, the atlas is fetched once."""
    steps = run(sim_config(), [KITCHEN, KITCHEN] + [BATHROOM] * 30)
    assert all(s.scene.scene_type == "kitchen" and s.scene.locked for s in steps[1:])
    counts = exchanges_by_kind(steps)
    assert counts[LlmCallKind.SCENE_CLASSIFY] == 2 and counts[LlmCallKind.ATLAS] == 1
    assert steps[-1].frame_result.unknown_tags == BATHROOM
    assert "toilet" not in {o.name for o in steps[-1].frame_result.present}  # not plausible in a kitchen


def test_scene_switch_when_enabled() -> None:
    """Switching on: re-checks every N frames, switches after M contrary votes, re-uses cached atlases."""
    scene = scene_cfg(switch_enabled=True, recheck_every=3, switch_votes=2, switch_cooldown=4)
    frames = [KITCHEN, KITCHEN] + [BATHROOM] * 6 + [KITCHEN] * 10
    steps = run(sim_config(scene=scene), frames)
    types = [s.scene.scene_type for s in steps]
    # lock at 1; re-check at 4 (contrary, pending), 5 (second vote) → switch at 5
    assert types[:6] == ["unknown"] + ["kitchen"] * 4 + ["bathroom"]
    checks = [i for i, s in enumerate(steps) if LlmCallKind.SCENE_CLASSIFY in kinds(s)]
    assert checks == [0, 1, 4, 5, 11, 12]  # after the switch at 5: cooldown 4, then every 3rd frame
    assert types[11] == "bathroom" and types[12] == "kitchen"
    assert steps[5].scene.source == "switch" and steps[5].scene.switches == 1
    assert LlmCallKind.ATLAS in kinds(steps[5])
    assert types[-1] == "kitchen" and steps[-1].scene.switches == 2  # back in the kitchen: no new atlas
    assert exchanges_by_kind(steps)[LlmCallKind.ATLAS] == 2


def test_fixed_scene_skips_classification() -> None:
    """scene.fixed_scene locks from frame 0: atlas at once, never a classification call."""
    steps = run(sim_config(scene=scene_cfg(fixed_scene="bathroom")), [KITCHEN, BATHROOM])
    assert steps[0].scene == SceneState("bathroom", True, source="fixed")
    assert kinds(steps[0]) == [LlmCallKind.ATLAS, LlmCallKind.INCREMENTAL]
    assert LlmCallKind.SCENE_CLASSIFY not in exchanges_by_kind(steps)


def test_pre_atlas_mode() -> None:
    """Before the lock, 'all' sends every tag to the incremental prompt with scene unknown; 'none' sends none."""
    (step,) = run(sim_config(), [KITCHEN])
    assert {o.name for o in step.frame_result.present} == {"stove", "oven", "kettle", "cupboard"}
    assert "SCENE: unknown" in step.exchanges[1].request_json
    (step,) = run(sim_config(pre_atlas_mode="none"), [KITCHEN])
    assert kinds(step) == [LlmCallKind.SCENE_CLASSIFY] and step.frame_result.present == ()


def test_frame_result_after_the_lock() -> None:
    """Atlas objects are all present; tags covered by atlas objects/carriers are known; the rest is asked."""
    steps = run(sim_config(), [KITCHEN, KITCHEN, KITCHEN_3])
    fr = steps[2].frame_result
    atlas = steps[2].atlas
    assert atlas is not None and fr.known_tags == atlas.object_names()
    # "kitchen sink" (room prefix) and "light-switch" (space-insensitive) are covered by the atlas
    assert fr.unknown_tags == ("cap",)
    assert fr.observed_tags == KITCHEN_3
    assert (
        fr.role_of("cabinet") is Role.O and fr.role_of("drawer") is Role.C and fr.role_of("handle") is Role.U
    )
    # switches and outlets are interaction units without a local parent (standalone units)
    assert fr.role_of("light switch") is Role.U and fr.role_of("electric outlet") is Role.U
    assert ("light switch", "ceiling light") in {(r.source, r.target) for r in fr.remote}
    # the incremental prompt carried the atlas remote endpoints as its whitelist
    assert "REMOTE_ENDPOINTS: ceiling light, electric outlet, kettle, lamp, light switch, microwave" in (
        steps[2].exchanges[0].request_json
    )
    # a cupboard (a synonym the atlas does not use) is its own object with the cabinet's structure
    fr1 = steps[1].frame_result
    cupboard = next(o for o in fr1.present if o.name == "cupboard")
    assert [c.name for c in cupboard.carriers] == ["drawer", "door"]


def test_incremental_remote_edges_need_both_endpoints_present() -> None:
    """An edge to an object absent from present is dropped; a standalone unit (U) is a valid end."""
    inc = OcuStructure(
        (ObjectEntry("lamp"), ObjectEntry("light switch", role=Role.U)),
        (RemoteCandidate("light switch", "lamp", "toggle"), RemoteCandidate("light switch", "fan", "toggle")),
    )
    fr = merge_frame_result(
        atlas=None, incremental=inc, observed_tags=(), unknown_tags=(), scene=SceneState()
    )
    assert fr.remote == (RemoteCandidate("light switch", "lamp", "toggle"),)


def test_standalone_units_stay_entries_of_present_with_role_u() -> None:
    """A U entry is kept (with no carriers) and wins a merge with an O entry of the same name."""
    atlas = Atlas(
        "livingroom",
        (
            ObjectEntry("tv", direct_units=(DirectUnitEntry("button", "press"),)),
            ObjectEntry("remote control"),
        ),
        (RemoteCandidate("remote control", "tv", "operates"),),
    )
    inc = OcuStructure(
        (ObjectEntry("remote control", role=Role.U), ObjectEntry("light switch", role=Role.U)),
        (RemoteCandidate("light switch", "tv", "powers"),),
    )
    fr = merge_frame_result(
        atlas=atlas, incremental=inc, observed_tags=(), unknown_tags=(), scene=SceneState()
    )
    assert [(o.name, o.role) for o in fr.present] == [
        ("tv", Role.O),
        ("remote control", Role.U),
        ("light switch", Role.U),
    ]
    assert fr.role_of("remote control") is Role.U and fr.role_of("button") is Role.U
    assert {(r.source, r.target) for r in fr.remote} == {("light switch", "tv"), ("remote control", "tv")}
    js = fr.to_json()
    assert js["present"][1] == {
        "object": "remote control",
        "roles": ["U"],
        "functional_carriers": [],
        "direct_interactive_units": [],
    }


def test_a_label_in_several_roles_keeps_its_lowest_role() -> None:
    """U < C < O: an object that is also a carrier, and a carrier that is also a unit, are demoted."""
    atlas = Atlas(
        "kitchen",
        (
            ObjectEntry(
                "cabinet",
                (
                    CarrierEntry(
                        "door",
                        "opens",
                        (UnitEntry("handle", "pull", "pull"),),
                    ),
                ),
            ),
            ObjectEntry("stove", (CarrierEntry("knob", "on the front"),)),
        ),
    )
    inc = OcuStructure(
        (
            ObjectEntry("door", direct_units=(DirectUnitEntry("knob", "turn"),)),
            ObjectEntry("handle"),
            ObjectEntry("cabinet", (CarrierEntry("drawer", "slides"),)),
        )
    )
    fr = merge_frame_result(
        atlas=atlas, incremental=inc, observed_tags=(), unknown_tags=(), scene=SceneState()
    )
    names = [o.name for o in fr.present]
    assert names == ["cabinet", "stove"]
    cabinet, stove = fr.present
    assert [c.name for c in cabinet.carriers] == ["door", "drawer"]  # merged per object name
    assert [u.name for u in cabinet.carriers[0].units] == ["handle", "knob"]  # door's direct unit moved over
    assert stove.carriers == () and stove.direct_units == (DirectUnitEntry("knob", "on the front"),)
    assert dict(fr.roles) == {
        "cabinet": Role.O,
        "stove": Role.O,
        "door": Role.C,
        "drawer": Role.C,
        "handle": Role.U,
        "knob": Role.U,
    }


def test_careless_llm_output_is_sanitised_end_to_end() -> None:
    """A hallucinating LLM's structural label, non-input object and non-controller edges never reach the result."""
    steps = run(sim_config(), [("kettle", "light switch", "lamp")], SimulatedLlm(hallucinate=True))
    raw = steps[0].exchanges[1].response_text
    assert '"wall"' in raw and "robot arm" in raw and "sofa" in raw
    fr = steps[0].frame_result
    assert {o.name for o in fr.present} == {"kettle", "light switch", "lamp"}
    assert {(r.source, r.target) for r in fr.remote} == {("light switch", "lamp")}


def test_a_failed_call_is_recorded_and_the_run_goes_on(sleeps: Sleeps) -> None:
    """500 on every attempt: the exchange says http_500 after 3 attempts; the frame has an empty result."""
    with SimulatedLlmServer(default=Fault(status=500)) as server:
        cfg = http_config(server)
        call = live_caller(LlmClient(cfg, sleep=sleeps, environ={"DEEPSEEK_API_KEY": KEY}))
        step = LlmReasoner(cfg).step(KITCHEN, call, frame=7)
        with pytest.raises(PerceiveError, match=r"frame 7: LLM scene_classify call .* http_500"):
            LlmReasoner(http_config(server, strict=True)).step(KITCHEN, call, frame=7)
    assert [(e.status, e.attempts, e.parsed_json) for e in step.exchanges] == [("http_500", 3, "")] * 2
    assert step.vote is None and step.frame_result.present == ()


def test_an_auth_failure_stops_the_run(sleeps: Sleeps) -> None:
    """401 is not something to go on with: the reasoner raises, naming the key variable."""
    with SimulatedLlmServer(api_key="another-key") as server:
        cfg = http_config(server)
        call = live_caller(LlmClient(cfg, sleep=sleeps, environ={"DEEPSEEK_API_KEY": KEY}))
        with pytest.raises(PerceiveError, match="DEEPSEEK_API_KEY"):
            LlmReasoner(cfg).step(KITCHEN, call, frame=0)


def test_empty_tags_make_no_call() -> None:
    """A frame without tags asks nothing before the lock."""
    (step,) = run(sim_config(), [()])
    assert step.exchanges == () and step.frame_result.observed_tags == ()
