"""Oracle perception: the functional ground-truth file, its scene, and the depth-tested box projection."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fslam.msgs.base import CameraIntrinsics, Role
from fslam.sources.errors import SourceError
from fslam.sources.oracle import (
    OracleConfig,
    OracleProjector,
    load_functional_gt,
    node_point_counts,
    parse_functional_gt,
)
from fslam.sources.synthetic.scene import Scene

CAM = CameraIntrinsics(160, 120, 100.0, 100.0, 79.5, 59.5)

#: A camera looking along world +y from the origin (OpenCV axes: x right, y down, z forward).
T_LOOK_Y = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def _doc() -> dict[str, Any]:
    """A cabinet front 2 m ahead of the camera (front face at y = 2), one drawer, one handle."""
    return {
        "format": "fslam.functional_gt",
        "version": 1,
        "scene_id": "toy_cabinet",
        "scene_type": "livingroom",
        "frame": "test world",
        "nodes": [
            {"id": "cab", "label": "cabinet", "role": "O", "parent": None, "center_m": [0.0, 2.3, 0.0],
             "size_m": [0.8, 0.6, 0.8], "yaw_rad": 0.0},
            {"id": "dr", "label": "drawer", "role": "C", "parent": "cab", "center_m": [0.0, 1.99, 0.0],
             "size_m": [0.6, 0.02, 0.3], "yaw_rad": 0.0},
            {"id": "h", "label": "handle", "role": "U", "parent": "dr", "center_m": [0.0, 1.965, 0.0],
             "size_m": [0.2, 0.03, 0.04], "yaw_rad": 0.0},
        ],
        "relations": [{"element": "h", "object": "cab", "carrier": "dr", "description": "pull to open or close"}],
    }  # fmt: skip


def test_file_becomes_a_scene_with_parents_relations_and_yawed_boxes() -> None:
    doc = _doc()
    doc["nodes"][0]["yaw_rad"] = math.pi / 2  # the cabinet turned by 90 degrees: its x and y swap
    gt = parse_functional_gt(doc, "toy.json")
    scene = gt.to_scene()
    assert [(n.node_id, n.label, n.role, n.parent_id) for n in scene.nodes] == [
        (1, "cabinet", Role.O, None),
        (2, "drawer", Role.C, 1),
        (3, "handle", Role.U, 2),
    ]
    (rel,) = scene.relations
    assert (rel.element_id, rel.object_id, rel.carrier_id, rel.description) == (
        3,
        1,
        2,
        "pull to open or close",
    )
    np.testing.assert_allclose(scene.nodes[0].box_min_m, (-0.3, 1.9, -0.4), atol=1e-12)
    np.testing.assert_allclose(scene.nodes[0].box_max_m, (0.3, 2.7, 0.4), atol=1e-12)
    assert Scene.from_dict(json.loads(json.dumps(scene.to_dict()))) == scene


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (lambda d: d["nodes"][1].pop("size_m"), "nodes[1].size_m"),
        (lambda d: d["nodes"][1].update(size_m=[0.6, 0.0, 0.3]), "nodes[1].size_m"),
        (lambda d: d["nodes"][2].update(label="teapot"), "nodes[2].label: 'teapot'"),
        (lambda d: d["nodes"][2].update(role="X"), "nodes[2].role"),
        (lambda d: d["nodes"][2].update(parent="nope"), "nodes[2].parent 'nope'"),
        (lambda d: d["nodes"][2].update(id="dr"), "nodes[1].id 'dr' is used twice"),
        (lambda d: d["relations"][0].update(carrier="ghost"), "relations[0].carrier: 'ghost'"),
        (lambda d: d.update(scene_type="office"), "scene_type 'office'"),
        (lambda d: d.update(version=2), "version 2"),
    ],
)
def test_bad_file_names_the_culprit(edit: Any, needle: str) -> None:
    doc = copy.deepcopy(_doc())
    edit(doc)
    with pytest.raises(SourceError, match=r"toy\.json") as err:
        parse_functional_gt(doc, "toy.json")
    assert needle in str(err.value)


def test_missing_and_broken_files(tmp_path: Path) -> None:
    with pytest.raises(SourceError, match=r"not found.*source\.functional_gt"):
        load_functional_gt(tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{\n  nope")
    with pytest.raises(SourceError, match=r"bad\.json: invalid JSON at line 2"):
        load_functional_gt(bad)


def _pixel(x: float, z: float, y: float) -> tuple[int, int]:
    """Image pixel (row, column) of world point (x, y, z) seen by ``T_LOOK_Y`` (camera y = -world z)."""
    return round(CAM.cy + CAM.fy * -z / y), round(CAM.cx + CAM.fx * x / y)


def test_projection_keeps_only_pixels_whose_measured_depth_agrees() -> None:
    gt = parse_functional_gt(_doc(), "toy.json")
    proj = OracleProjector(gt.to_scene(), CAM, OracleConfig(depth_tol_m=0.05, depth_tol_frac=0.0))
    # measured depth: the cabinet front plane at 1.98 m (the drawer's face), the handle 3 cm nearer
    depth = np.full((CAM.height, CAM.width), 1.98, np.float32)
    hr, hc = _pixel(0.0, 0.0, 1.95)
    depth[hr - 1 : hr + 2, hc - 8 : hc + 9] = 1.95
    # the cabinet spans columns 60-99 and rows 40-79: a person at 1 m covers columns 60-69 of it, a
    # band of rows 45-49 has no depth reading
    depth[:, 60:70] = 1.0
    depth[45:50, :] = 0.0
    instance, role = proj.project(T_LOOK_Y, depth)
    r, c = _pixel(0.2, 0.0, 1.98)  # on the drawer, right of the handle
    assert instance[r, c] == 2 and role[r, c] == 2
    assert instance[hr, hc] == 3 and role[hr, hc] == 3
    r, c = _pixel(0.0, 0.3, 2.0)  # cabinet front above the drawer
    assert instance[r, c] == 1 and role[r, c] == 1
    assert not instance[:, 60:70].any(), "pixels occluded by something nearer are not the box"
    assert not instance[45:50].any(), "pixels without a depth reading are dropped"
    assert (instance[50:79, 71:99] > 0).all(), "the rest of the front is kept"
    # every kept pixel lies inside the boxes' footprint: the cabinet spans x in [-0.4, 0.4] at 2 m
    _, c_right = _pixel(0.4, 0.0, 2.0)
    assert not instance[:, c_right + 2 :].any()
    # with the wall 3 m behind where the box is (a box placed 1 m too near), nothing is kept
    far, _ = proj.project(T_LOOK_Y, np.full((CAM.height, CAM.width), 3.0, np.float32))
    assert not far.any()
    # a tolerance of 1 m keeps the person's pixels as the box (the test is what removes them)
    loose = OracleProjector(gt.to_scene(), CAM, OracleConfig(depth_tol_m=1.0, depth_tol_frac=0.0))
    kept, _ = loose.project(T_LOOK_Y, depth)
    assert kept[60, 68] == 2


def test_projection_refuses_a_depth_of_another_size() -> None:
    proj = OracleProjector(parse_functional_gt(_doc(), "toy.json").to_scene(), CAM)
    with pytest.raises(SourceError, match="does not match the camera's 120x160"):
        proj.project(T_LOOK_Y, np.zeros((10, 10), np.float32))


def test_points_inside_boxes_follow_the_yaw() -> None:
    doc = _doc()
    doc["nodes"][1]["yaw_rad"] = math.pi / 2  # the drawer front turned: 0.6 m along world y now
    gt = parse_functional_gt(doc, "toy.json")
    pts = np.array([[0.0, 2.25, 0.0], [0.05, 1.97, 0.0], [0.0, 1.99, 0.0]])
    counts = node_point_counts(gt, pts)
    assert counts == {"cab": 1, "dr": 2, "h": 1}
    assert node_point_counts(gt, np.array([[0.02, 2.25, 0.0]]))["dr"] == 0
    assert node_point_counts(gt, np.array([[0.02, 2.25, 0.0]]), margin_m=0.02)["dr"] == 1


def _tum_folder(root: Path, gt_doc: dict[str, Any], with_gt_poses: bool = True) -> Path:
    """A two-frame TUM folder (frames.txt layout) whose depth is the toy cabinet seen from ``T_LOOK_Y``."""
    import cv2

    from fslam.geom import quat_xyzw_from_R

    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    proj = OracleProjector(parse_functional_gt(gt_doc, "toy.json").to_scene(), CAM)
    box_z, _ = proj.box_depth(T_LOOK_Y)
    depth = np.round(np.where(box_z > 0, box_z, 3.0) * 5000).astype(np.uint16)
    depth[:, :70] = 5000  # something 1 m away hides the left part of the cabinet
    rows, poses = [], []
    for i in range(2):
        stamp = f"100.{i}000"
        cv2.imwrite(str(root / f"rgb/{i}.png"), np.full((CAM.height, CAM.width, 3), 90 + i, np.uint8))
        cv2.imwrite(str(root / f"depth/{i}.png"), depth)
        rows.append(f"{i} {stamp} rgb/{i}.png depth/{i}.png")
        q = quat_xyzw_from_R(T_LOOK_Y[:3, :3])
        poses.append(f"{stamp} 0 0 0 {q[0]} {q[1]} {q[2]} {q[3]}")
    (root / "frames.txt").write_text("\n".join(rows) + "\n")
    if with_gt_poses:
        (root / "groundtruth.txt").write_text("\n".join(poses) + "\n")
    return root


def test_tum_source_emits_oracle_masks_scene_and_graph_ground_truth(tmp_path: Path) -> None:
    from fslam.msgs import GroundTruthMasks, GroundTruthScene
    from fslam.sources.dataset_source import TumSource, TumSourceConfig
    from fslam.sources.tum import TumConfig

    gt_file = tmp_path / "gt.json"
    gt_file.write_text(json.dumps(_doc()))
    folder = _tum_folder(tmp_path / "seq", _doc())
    tum = TumConfig(intrinsics=(CAM.fx, CAM.fy, CAM.cx, CAM.cy), width=CAM.width, height=CAM.height)
    src = TumSource(TumSourceConfig(path=str(folder), tum=tum, functional_gt=str(gt_file)))
    items = list(src.frames())
    assert len(items) == 2 and all(isinstance(it, tuple) for it in items)
    (_, x0), (f1, x1) = items
    assert set(x0) == {"/gt/masks", "/gt/scene"} and set(x1) == {"/gt/masks"}
    scene_msg = x0["/gt/scene"]
    assert isinstance(scene_msg, GroundTruthScene) and scene_msg.schema == "fslam.synthetic.Scene/1"
    assert Scene.from_dict(json.loads(scene_msg.scene_json)) == parse_functional_gt(_doc()).to_scene()
    masks = x1["/gt/masks"]
    assert isinstance(masks, GroundTruthMasks) and masks.frame == 1 and masks.stamp_ns == f1.stamp_ns
    assert not masks.instance[:, :70].any(), "the occluded part is not the cabinet"
    assert set(np.unique(masks.instance[:, 70:]).tolist()) == {0, 1, 2, 3}
    np.testing.assert_array_equal(masks.role, np.array([0, 1, 2, 3], np.uint8)[masks.instance])
    names = [name for name, _, _ in src.attachments()]
    assert names == [
        "ground_truth/groundtruth.txt",
        "ground_truth/functional_gt.json",
        "ground_truth/scene.json",
        "ground_truth/fungraph/TUM.annotations.json",
        "ground_truth/fungraph/TUM.relations.json",
        "ground_truth/fungraph/all_edges.json",
        "ground_truth/fungraph/all_labels.json",
        "ground_truth/fungraph/scans/toy_cabinet.ply",
    ]
    assert src.describe()["functional_gt"]["roles"] == {"C": 1, "O": 1, "U": 1}
    no_poses = _tum_folder(tmp_path / "nogt", _doc(), with_gt_poses=False)
    src = TumSource(TumSourceConfig(path=str(no_poses), tum=tum, functional_gt=str(gt_file)))
    with pytest.raises(SourceError, match=r"frame 0 has no ground-truth pose; source\.functional_gt"):
        list(src.frames())
