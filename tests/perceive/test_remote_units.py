"""Light switches, outlets and remote controls: interaction units (U) everywhere, and still remote ends.

OpenFunGraph counts them as interactive elements; the synthetic ground truth makes them U nodes with no
local parent; the knowledge table lists them as standalone units. These tests check that the three
agree and that the simulated chain (tagger → LLM reasoning → segmenter) still detects them and links
them to their targets with remote hints.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fslam.msgs.base import Role
from fslam.perceive import KNOWLEDGE, LlmReasoner, canonical_label, label_role, live_caller
from fslam.perceive.sim_tagger import SYNONYMS, canonical_tag
from fslam.sources.synthetic import PRESETS, SyntheticSequence, generate_scene, preset
from fslam.sources.synthetic.trajectory import look_at
from fslam.sources.synthetic.vocab import RelationKind
from tests.perceive.helpers import perceive_frames, prompts_from_scene, scene_cfg, sim_client, sim_config

#: Ground-truth labels of the remote controllers.
CONTROLLERS = ("light switch", "electric outlet", "remote")


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_controller_roles_agree_in_ground_truth_table_and_frame_result(name: str) -> None:
    """Every switch / outlet / remote of a preset is U in the GT, in the table and in the FrameResult."""
    cfg = preset(name)
    scene = generate_scene(cfg.scene, cfg.seed)
    st = scene.scene_type.value
    controllers = [n for n in scene.nodes if n.label in CONTROLLERS]
    assert controllers, f"{name} has no remote controller"
    remote_elements = {r.element_id for r in scene.relations if r.kind is RelationKind.REMOTE}
    reasoner = LlmReasoner(sim_config(scene=scene_cfg(fixed_scene=st)))
    caller = live_caller(sim_client())
    for node in controllers:
        assert node.role is Role.U and node.parent_id is None and node.node_id in remote_elements
        # every name the tagger may use for it
        tags = (canonical_tag(node.label), *SYNONYMS.get(canonical_tag(node.label), ()))
        for tag in tags:
            assert label_role(tag, st) is Role.U, (tag, st)
            fr = reasoner.step((tag,), caller, frame=0).frame_result
            assert fr.role_of(tag) is Role.U, (tag, fr.roles)
            assert fr.role_of(canonical_label(tag)) in (Role.U, None)
    # the atlas of the scene type lists them as standalone units, and they are remote sources
    k = KNOWLEDGE[st]
    for spec in k.objects:
        if canonical_label(spec.label) in {canonical_label(c) for c in CONTROLLERS}:
            assert spec.role is Role.U and spec.entry().to_json()["roles"] == ["U"]
    assert {r.source for r in k.remote} <= {o.label for o in k.objects if o.role is Role.U}


def test_oracle_prompts_make_controllers_standalone_units() -> None:
    """prompts_from_scene: controllers are U, prompted in stage 1, remote sources, without parents."""
    cfg = preset("livingroom")
    prompts = prompts_from_scene(generate_scene(cfg.scene, cfg.seed))
    for label in CONTROLLERS:
        assert prompts.role(label) is Role.U
        assert prompts.stage(label) == 1 and not prompts.allowed_parents(label, Role.U)
        assert label in {a for a, _, _ in prompts.remote}
    assert prompts.stage("handle") == 2 and prompts.role("tv") is Role.O


def _views_of_both(seq: SyntheticSequence, a: int, b: int, n: int) -> list[tuple[int, np.ndarray]]:
    """``n`` poses near the one (from a small search) that sees both nodes best."""
    scene = seq.scene
    centre = [(np.asarray(scene.node(k).box_min_m) + np.asarray(scene.node(k).box_max_m)) / 2 for k in (a, b)]
    mid = (centre[0] + centre[1]) / 2
    room = np.asarray(scene.room_size_m)
    best: tuple[int, float, float] = (0, 0.0, 0.0)
    for ang in np.linspace(0.0, 2 * math.pi, 16, endpoint=False):
        for d in (1.5, 2.0, 2.5, 3.0):
            p = mid + d * np.array([math.cos(ang), math.sin(ang), 0.0])
            p[2] = 1.4
            if np.any(p[:2] < 0.3) or np.any(p[:2] > room[:2] - 0.3):
                continue
            _, inst = seq.renderer.geometry(look_at(p, mid))
            inner = inst[8:-8, 8:-8]  # both ends well inside the image, not cut by its border
            if np.isin(
                [a, b],
                np.concatenate(
                    [inst[:8].ravel(), inst[-8:].ravel(), inst[:, :8].ravel(), inst[:, -8:].ravel()]
                ),
            ).any():
                continue
            counts = np.bincount(inner.ravel(), minlength=len(scene.nodes) + 1)
            seen = int(min(counts[a], counts[b]))
            if seen > best[0]:
                best = (seen, float(ang), d)
    assert best[0] > 20, "no view sees both ends"
    _, ang, d = best
    poses = []
    for i in range(n):
        jit = 0.04 * (i - n / 2)
        p = mid + (d + jit) * np.array([math.cos(ang + jit / 2), math.sin(ang + jit / 2), 0.0])
        p[2] = 1.4 + jit
        poses.append((i, look_at(p, mid)))
    return poses


@pytest.mark.parametrize("name", ["kitchen", "bathroom", "livingroom"])
def test_switch_to_light_remote_hints_when_both_are_visible(name: str) -> None:
    """On frames that show a light switch and the lamp it controls, the detections carry the remote hint."""
    seq = SyntheticSequence(preset(name))
    scene = seq.scene
    rel = next(
        r
        for r in scene.relations
        if r.kind is RelationKind.REMOTE and scene.node(r.element_id).label == "light switch"
    )
    poses = _views_of_both(seq, rel.element_id, rel.object_id, 16)
    both = detected = hinted = 0
    for _, inst, fr, sim in perceive_frames(seq, poses, fixed_scene=scene.scene_type.value):
        counts = np.bincount(inst.ravel(), minlength=len(scene.nodes) + 1)
        if min(counts[rel.element_id], counts[rel.object_id]) < 20:
            continue
        both += 1
        ds = sim.detections
        assert fr.role_of("light switch") is Role.U
        ends: dict[int, list[int]] = {rel.element_id: [], rel.object_id: []}
        for d, node in zip(ds.detections, sim.source_node, strict=True):
            if node == rel.element_id:  # named by the atlas, or by the tagger's synonym ("wall switch")
                assert d.role is Role.U and canonical_label(d.label) == "light switch"
            if node in ends:
                ends[node].append(d.det_id)
        hints = [
            h
            for h in ds.remote
            if sim.source_node[h.from_det] == rel.element_id and sim.source_node[h.to_det] == rel.object_id
        ]
        for h in hints:
            assert ds.detections[h.from_det].role is Role.U and ds.detections[h.to_det].role is Role.O
            assert h.relation_text == "toggle to turn on or off"
        if ends[rel.element_id] and ends[rel.object_id]:
            detected += 1
            # both ends detected: the frame has a hint between their labels (the best detection per label)
            pairs = {(ds.detections[h.from_det].label, ds.detections[h.to_det].label) for h in ds.remote}
            assert any(
                (ds.detections[i].label, ds.detections[j].label) in pairs
                for i in ends[rel.element_id]
                for j in ends[rel.object_id]
            )
        hinted += bool(hints)
    assert both >= 12 and detected >= 0.4 * both, (detected, both)
    assert hinted >= 0.8 * detected, (hinted, detected)
