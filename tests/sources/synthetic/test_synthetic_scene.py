"""Scene generation: determinism, serialisation, and the structure of the ground truth."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fslam.msgs.base import Role
from fslam.sources.synthetic import (
    INTERACTION_ELEMENT_LABELS,
    LABELS,
    RelationKind,
    Scene,
    SceneConfig,
    SceneType,
    SyntheticError,
    TextureKind,
    generate_scene,
)
from fslam.sources.synthetic.scene import box_of

ROOMS = {
    SceneType.KITCHEN: (4.8, 3.8, 2.6),
    SceneType.BATHROOM: (3.0, 2.6, 2.5),
    SceneType.LIVINGROOM: (5.0, 4.2, 2.6),
    SceneType.BEDROOM: (4.4, 4.0, 2.6),
}


def _scene(t: SceneType, seed: int = 0, **kw: object) -> Scene:
    return generate_scene(SceneConfig(scene_type=t, room_size_m=ROOMS[t], **kw), seed)  # type: ignore[arg-type]


def _bytes(scene: Scene) -> bytes:
    return json.dumps(scene.to_dict(), sort_keys=True).encode()


def test_same_seed_same_bytes_different_seed_different() -> None:
    cfg = SceneConfig()
    assert _bytes(generate_scene(cfg, 7)) == _bytes(generate_scene(cfg, 7))
    assert _bytes(generate_scene(cfg, 7)) != _bytes(generate_scene(cfg, 8))


@pytest.mark.parametrize("t", list(SceneType))
def test_dict_round_trip_is_exact(t: SceneType) -> None:
    scene = _scene(t, 3)
    again = Scene.from_dict(json.loads(json.dumps(scene.to_dict())))
    assert again == scene
    assert _bytes(again) == _bytes(scene)


def test_from_dict_names_the_bad_key() -> None:
    d = _scene(SceneType.BATHROOM).to_dict()
    with pytest.raises(SyntheticError, match="schema"):
        Scene.from_dict({**d, "schema": "other"})
    with pytest.raises(SyntheticError, match="version"):
        Scene.from_dict({**d, "version": 99})
    broken = json.loads(json.dumps(d))
    del broken["nodes"][2]["label"]
    with pytest.raises(SyntheticError, match=r"nodes\[2\]\.label"):
        Scene.from_dict(broken)
    broken = json.loads(json.dumps(d))
    broken["relations"][0]["object_id"] = 9999
    with pytest.raises(SyntheticError, match=r"relations\[0\]\.object_id"):
        Scene.from_dict(broken)
    broken = json.loads(json.dumps(d))
    broken["nodes"][0]["primitives"][0]["center_m"] = [1, 2]
    with pytest.raises(SyntheticError, match=r"nodes\[0\]\.primitives\[0\]\.center_m"):
        Scene.from_dict(broken)


def _box_gap(a: tuple, b: tuple) -> float:
    """Largest per-axis gap between two boxes (0 if they touch or overlap)."""
    gaps = [max(b[0][i] - a[1][i], a[0][i] - b[1][i], 0.0) for i in range(3)]
    return max(gaps)


@pytest.mark.parametrize("t", list(SceneType))
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ground_truth_structure(t: SceneType, seed: int) -> None:
    scene = _scene(t, seed)
    room = np.array(scene.room_size_m)
    assert [n.node_id for n in scene.nodes] == list(range(1, len(scene.nodes) + 1))
    by_element: dict[int, int] = {}
    for r in scene.relations:
        by_element[r.element_id] = by_element.get(r.element_id, 0) + 1
    for n in scene.nodes:
        assert n.label in LABELS
        lo, hi = box_of(n.primitives)
        assert np.allclose(lo, n.box_min_m) and np.allclose(hi, n.box_max_m)
        assert np.all(np.array(n.box_min_m) >= -0.01) and np.all(np.array(n.box_max_m) <= room + 0.01), n
        if n.role is Role.U:
            assert by_element.get(n.node_id) == 1, f"{n.label} {n.node_id} needs exactly one relation"
            assert n.label in INTERACTION_ELEMENT_LABELS or n.label == "lid"
        else:
            assert n.label not in INTERACTION_ELEMENT_LABELS
            assert n.node_id not in by_element
        if n.role is Role.C:
            assert n.parent_id is not None and scene.node(n.parent_id).role is Role.O
            assert (
                _box_gap(
                    (n.box_min_m, n.box_max_m),
                    (scene.node(n.parent_id).box_min_m, scene.node(n.parent_id).box_max_m),
                )
                < 0.01
            )
    remote = 0
    for r in scene.relations:
        el, obj = scene.node(r.element_id), scene.node(r.object_id)
        assert el.role is Role.U and obj.role is Role.O
        assert r.description
        if r.kind is RelationKind.REMOTE:
            remote += 1
            assert r.carrier_id is None and el.parent_id is None
            assert el.label in ("light switch", "electric outlet", "remote")
        else:
            parent = r.carrier_id if r.carrier_id is not None else r.object_id
            assert el.parent_id == parent
            if r.carrier_id is not None:
                car = scene.node(r.carrier_id)
                assert car.role is Role.C and car.parent_id == r.object_id
            # a local element is physically attached to its parent
            p = scene.node(parent)
            assert _box_gap((el.box_min_m, el.box_max_m), (p.box_min_m, p.box_max_m)) < 0.02, (el, p)
    assert remote >= 2  # a light switch and an outlet (or a remote) in every room
    assert len(scene.points_of_interest) >= 4
    seen = {i for p in scene.points_of_interest for i in p.node_ids}
    assert {r.element_id for r in scene.relations} <= seen


def test_kitchen_has_the_openfungraph_vocabulary() -> None:
    scene = _scene(SceneType.KITCHEN)
    pairs = {
        (scene.node(r.element_id).label, scene.node(r.object_id).label, r.description)
        for r in scene.relations
    }
    expected = {
        ("handle", "cabinet", "pull to open or close"),
        ("knob", "stove", "rotate to adjust heat"),
        ("handle", "refrigerator", "pull to open or close"),
        ("button", "microwave", "press to start heating"),
        ("foucet / handle", "sink", "rotate to control the water flow"),
        ("lid", "jar", "twist to open or close"),
        ("handle", "kettle", "lift to pour water"),
        ("light switch", "lamp", "toggle to turn on or off"),
        ("electric outlet", "kettle", "plug in to power on"),
    }
    assert expected <= pairs
    carriers = {scene.node(r.carrier_id).label for r in scene.relations if r.carrier_id is not None}
    assert carriers == {"drawer", "door"}


def test_livingroom_has_tv_with_remote() -> None:
    scene = _scene(SceneType.LIVINGROOM)
    pairs = {(scene.node(r.element_id).label, scene.node(r.object_id).label, r.kind) for r in scene.relations}
    assert ("remote", "tv", RelationKind.REMOTE) in pairs


def _front_materials(scene: Scene) -> list:
    mats = []
    for n in scene.nodes:
        if n.role is Role.C and scene.node(n.parent_id).label == "cabinet":  # type: ignore[arg-type]
            p = n.primitives[0]
            mats.append((scene.materials[p.front_material], round(p.size_m[0], 4), round(p.size_m[2], 4)))
    return mats


def test_identical_cabinets_share_one_design() -> None:
    cfg = dict(cabinet_modules=3)
    varied = _front_materials(_scene(SceneType.KITCHEN, 0, **cfg))
    same = _front_materials(_scene(SceneType.KITCHEN, 0, identical_cabinets=True, **cfg))
    assert len({m[0] for m in varied}) > 2
    by_size: dict[tuple, set] = {}
    for mat, w, h in same:
        by_size.setdefault((w, h), set()).add(mat)
    assert all(len(v) == 1 for v in by_size.values())
    assert len({m[0].rgb for m in same}) == 1


def test_density_clutter_and_texture_knobs_change_the_scene() -> None:
    sparse = _scene(SceneType.KITCHEN, 0, element_density=0.5)
    dense = _scene(SceneType.KITCHEN, 0, element_density=2.5)
    assert len(dense.nodes_by_role(Role.U)) > len(sparse.nodes_by_role(Role.U)) + 5
    bare = _scene(SceneType.KITCHEN, 0, clutter=0.0)
    busy = _scene(SceneType.KITCHEN, 0, clutter=1.0)
    clutter = {"mug", "bowl", "bottle", "book", "plant", "cutting board"}
    assert not [n for n in bare.nodes if n.label in clutter]
    assert len([n for n in busy.nodes if n.label in clutter]) >= 4
    poor = _scene(SceneType.KITCHEN, 0, texture_poor_walls=True, pictures=0)
    wall_mats = {poor.materials[p.material].kind for p in poor.background[2:6]}
    assert wall_mats == {TextureKind.PLAIN}
    assert TextureKind.TILES not in {
        poor.materials[p.front_material].kind for p in poor.background if p.front_material >= 0
    }
    assert not [n for n in poor.nodes if n.label == "picture"]
    rich = _scene(SceneType.KITCHEN, 0)
    assert len([n for n in rich.nodes if n.label == "picture"]) >= 1


def test_surface_points_span_each_node_box() -> None:
    scene = _scene(SceneType.BATHROOM)
    sp = scene.surface_points(0.02)
    assert sp.points_m.shape[1] == 3 and len(sp.points_m) == len(sp.node_ids) == len(sp.rgb)
    assert sp.rgb.dtype == np.uint8
    for n in scene.nodes:
        pts = sp.points_m[sp.node_ids == n.node_id]
        assert len(pts) >= 8
        assert np.allclose(pts.min(axis=0), n.box_min_m, atol=1e-9)
        assert np.allclose(pts.max(axis=0), n.box_max_m, atol=1e-9)
    assert (sp.node_ids == 0).sum() > 1000
