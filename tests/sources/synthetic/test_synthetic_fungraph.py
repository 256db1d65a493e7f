"""Export to the OpenFunGraph / FunGraph3D annotation format and load it back."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fslam.msgs.base import Role
from fslam.sources.synthetic import (
    SceneConfig,
    SceneType,
    SyntheticError,
    export_fungraph,
    generate_scene,
    load_fungraph,
    read_ply_xyz,
)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("fg")
    scenes = [
        generate_scene(SceneConfig(scene_type=SceneType.BATHROOM, room_size_m=(3.0, 2.6, 2.5)), 0),
        generate_scene(SceneConfig(scene_type=SceneType.BEDROOM, room_size_m=(4.4, 4.0, 2.6)), 1),
    ]
    return scenes, export_fungraph(scenes, root, dataset="Synthetic", point_spacing_m=0.02)


def test_files_follow_the_openfungraph_layout(exported) -> None:
    scenes, out = exported
    root = out.root
    for name in (
        "Synthetic.annotations.json",
        "Synthetic.relations.json",
        "all_labels.json",
        "all_edges.json",
    ):
        assert (root / name).exists()
    ann = json.loads((root / "Synthetic.annotations.json").read_text())
    assert isinstance(ann, list) and set(ann[0]) == {"scene_id", "annot_id", "label", "indices"}
    rel = json.loads((root / "Synthetic.relations.json").read_text())
    assert set(rel[0]) >= {"scene_id", "first_node_annot_id", "second_node_annot_id", "description"}
    assert len(ann) == sum(len(s.nodes) for s in scenes)
    assert len(rel) == sum(len(s.relations) for s in scenes)
    assert len({a["annot_id"] for a in ann}) == len(ann)
    labels = json.loads((root / "all_labels.json").read_text())
    assert {n.label for s in scenes for n in s.nodes} == set(labels)
    for s in scenes:
        assert (root / "scans" / f"{s.scene_id}.ply").exists()


def test_round_trip_boxes_and_relations(exported) -> None:
    scenes, out = exported
    gt = load_fungraph(out.root, dataset="Synthetic")
    for scene in scenes:
        for n in scene.nodes:
            rec = gt.node(n.annot_id(scene.scene_id))
            assert rec.label == n.label and rec.scene_id == scene.scene_id
            assert np.allclose(rec.box_min_m, n.box_min_m, atol=1e-5)
            assert np.allclose(rec.box_max_m, n.box_max_m, atol=1e-5)
            # the 15-label rule agrees with the roles, except "lid" (a unit the rule calls an object)
            assert rec.is_element == (n.role is Role.U and n.label != "lid")
        mine = {
            (
                scene.node(r.element_id).annot_id(scene.scene_id),
                scene.node(r.object_id).annot_id(scene.scene_id),
                r.description,
            )
            for r in scene.relations
        }
        loaded = {
            (r.first_node_annot_id, r.second_node_annot_id, r.description)
            for r in gt.relations
            if r.scene_id == scene.scene_id
        }
        assert loaded == mine
    one = load_fungraph(out.root, dataset="Synthetic", scene_id=scenes[1].scene_id)
    assert {n.scene_id for n in one.nodes} == {scenes[1].scene_id} and len(one.nodes) == len(scenes[1].nodes)
    assert set(one.points_m) == {scenes[1].scene_id}


def test_hierarchy_edges(tmp_path: Path) -> None:
    scene = generate_scene(SceneConfig(scene_type=SceneType.BATHROOM, room_size_m=(3.0, 2.6, 2.5)), 0)
    out = export_fungraph([scene], tmp_path, point_spacing_m=0.05, hierarchy=True)
    rel = json.loads(out.relations.read_text())
    carriers = [n for n in scene.nodes if n.role is Role.C]
    with_carrier = [r for r in scene.relations if r.carrier_id is not None]
    assert len(rel) == len(scene.relations) + len(with_carrier) + len(carriers)
    c_ids = {c.annot_id(scene.scene_id) for c in carriers}
    assert {r["first_node_annot_id"] for r in rel} & c_ids == c_ids


def test_loader_errors_name_the_file_and_record(tmp_path: Path, exported) -> None:
    with pytest.raises(SyntheticError, match=r"annotations\.json"):
        load_fungraph(tmp_path)
    scenes, out = exported
    ann = json.loads(out.annotations.read_text())
    ann[3]["indices"] = [10**9]
    bad = tmp_path / "bad"
    bad.mkdir()
    for f in ("Synthetic.relations.json", "all_labels.json", "all_edges.json"):
        (bad / f).write_text((out.root / f).read_text())
    (bad / "scans").mkdir()
    for s in scenes:
        (bad / "scans" / f"{s.scene_id}.ply").write_bytes(
            (out.root / "scans" / f"{s.scene_id}.ply").read_bytes()
        )
    (bad / "Synthetic.annotations.json").write_text(json.dumps(ann))
    with pytest.raises(SyntheticError, match=r"record 3 .*outside"):
        load_fungraph(bad)
    del ann[3]["indices"]
    (bad / "Synthetic.annotations.json").write_text(json.dumps(ann))
    with pytest.raises(SyntheticError, match=r"record 3 has no 'indices'"):
        load_fungraph(bad)


def test_ply_reader_handles_ascii_and_rejects_garbage(tmp_path: Path) -> None:
    p = tmp_path / "a.ply"
    p.write_text(
        "ply\nformat ascii 1.0\nelement vertex 2\nproperty double x\nproperty double y\nproperty double z\n"
        "property uchar red\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n"
        "1 2 3 255\n4 5 6 0\n"
    )
    assert np.array_equal(read_ply_xyz(p), [[1, 2, 3], [4, 5, 6]])
    q = tmp_path / "b.ply"
    q.write_bytes(b"not a ply")
    with pytest.raises(SyntheticError, match="not a PLY"):
        read_ply_xyz(q)
