"""Presets: every ground-truth relation's element is seen in some frame; sequences are reproducible."""

from __future__ import annotations

import numpy as np
import pytest

from fslam.sources.synthetic import PRESETS, SyntheticSequence, generate_scene, make_trajectory, preset
from fslam.sources.synthetic.render import Renderer

#: Frames checked per preset: every k-th frame (visible in a subset implies visible in some frame).
STRIDE = {
    "kitchen": 10,
    "repetitive": 10,
    "aliased": 8,
    "dense": 5,
    "bathroom": 8,
    "livingroom": 8,
    "bedroom": 8,
    "tiny": 1,
}


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_every_relation_element_is_visible_in_some_frame(name: str) -> None:
    cfg = preset(name)
    scene = generate_scene(cfg.scene, cfg.seed)
    traj = make_trajectory(scene, cfg.trajectory, cfg.seed)
    renderer = Renderer(scene, cfg.render)
    min_px = max(6, round(20 * (cfg.render.width / 640) ** 2))
    best = np.zeros(len(scene.nodes) + 1, dtype=np.int64)
    for i in range(0, len(traj), STRIDE[name]):
        _, inst = renderer.geometry(traj[i][1])
        best = np.maximum(best, np.bincount(inst.ravel(), minlength=len(best)))
    missing = [
        f"{scene.node(r.element_id).label} {r.element_id} ({best[r.element_id]} px)"
        for r in scene.relations
        if best[r.element_id] < min_px
    ]
    assert not missing, f"{name}: elements never seen with >= {min_px} px: {missing}"
    assert len(scene.relations) >= 8


def test_tiny_sequence_frames() -> None:
    seq = SyntheticSequence(preset("tiny"))
    assert len(seq) == 24
    cam = seq.camera
    assert (cam.width, cam.height) == (160, 120)
    f = seq.frame(5)
    assert f.image.rgb.shape == (120, 160, 3) and f.image.rgb.dtype == np.uint8
    assert f.image.depth_m.shape == (120, 160) and f.image.depth_m.dtype == np.float32
    assert f.T_world_cam.shape == (4, 4) and f.stamp_ns == seq.trajectory[5][0]
    assert (f.image.depth_m > 0).mean() > 0.5
    # random access: frame 5 is the same bytes whatever was rendered before
    g = SyntheticSequence(preset("tiny"))
    g.frame(3)
    again = g.frame(5)
    assert again.image.rgb.tobytes() == f.image.rgb.tobytes()
    assert again.image.depth_m.tobytes() == f.image.depth_m.tobytes()
    assert seq.frame(6).image.depth_m.tobytes() != f.image.depth_m.tobytes()


def test_sequence_reuses_a_scene_from_its_dict() -> None:
    from fslam.sources.synthetic import Scene

    cfg = preset("tiny")
    seq = SyntheticSequence(cfg)
    replayed = SyntheticSequence(cfg, scene=Scene.from_dict(seq.scene.to_dict()))
    assert replayed.frame(2).image.rgb.tobytes() == seq.frame(2).image.rgb.tobytes()


def test_frame_index_out_of_range_is_a_clear_error() -> None:
    from fslam.sources.synthetic import SyntheticError

    seq = SyntheticSequence(preset("tiny"))
    with pytest.raises(SyntheticError, match="frame 24 is out of range"):
        seq.frame(24)


def test_dense_preset_has_hundreds_of_nodes_and_long_drawer_banks() -> None:
    """≥ 300 GT nodes; drawer banks of bank_drawers drawers, wide drawers with two handles; the west run."""
    cfg = preset("dense")
    scene = generate_scene(cfg.scene, cfg.seed)
    assert len(scene.nodes) >= 300
    by_parent: dict[int, list[int]] = {}
    for n in scene.nodes:
        if n.parent_id is not None:
            by_parent.setdefault(n.parent_id, []).append(n.node_id)
    banks = [
        c
        for c in scene.nodes
        if c.label == "cabinet"
        and sum(scene.node(k).label == "drawer" for k in by_parent.get(c.node_id, ()))
        == cfg.scene.bank_drawers
    ]
    assert len(banks) >= 12
    drawers = [k for c in banks for k in by_parent[c.node_id]]
    assert sum(len(by_parent.get(k, ())) == 2 for k in drawers) >= len(drawers) // 2
    west = [c for c in scene.nodes if c.label == "cabinet" and c.box_max_m[0] <= 0.7]
    assert len(west) >= 4 and not any(n.label == "window" for n in scene.nodes)
