"""Renderer: masks agree with the ground-truth boxes and surfaces, determinism, camera convention."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from fslam.msgs.base import Role
from fslam.sources.synthetic import (
    ROLE_CODES,
    Material,
    Node,
    Primitive,
    RenderConfig,
    Renderer,
    Scene,
    SceneConfig,
    SceneType,
    Shape,
    TextureKind,
    TrajectoryConfig,
    generate_scene,
    label_index,
    look_at,
    make_trajectory,
)


@pytest.fixture(scope="module")
def kitchen() -> tuple[Scene, Renderer, list[np.ndarray]]:
    scene = generate_scene(SceneConfig(), 0)
    renderer = Renderer(scene, RenderConfig(width=320, height=240))
    traj = make_trajectory(scene, TrajectoryConfig(num_frames=120), 0)
    poses = [traj[i][1] for i in (0, 20, 45, 70, 100)]
    return scene, renderer, poses


def _project(renderer: Renderer, T: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    c = renderer.camera
    pc = (pts - T[:3, 3]) @ T[:3, :3]
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = c.fx * pc[:, 0] / z + c.cx
        v = c.fy * pc[:, 1] / z + c.cy
    return u, v, z


def _corners(n: Node) -> np.ndarray:
    lo, hi = np.array(n.box_min_m), np.array(n.box_max_m)
    return np.array(
        [[(lo, hi)[i & 1][0], (lo, hi)[(i >> 1) & 1][1], (lo, hi)[(i >> 2) & 1][2]] for i in range(8)]
    )


def test_instance_masks_lie_inside_the_projected_boxes(kitchen) -> None:
    scene, renderer, poses = kitchen
    c = renderer.camera
    checked = 0
    for T in poses:
        _, inst = renderer.geometry(T)
        for nid in np.unique(inst):
            if nid == 0:
                continue
            node = scene.node(int(nid))
            u, v, z = _project(renderer, T, _corners(node))
            if np.any(z <= renderer.cfg.near_m):
                continue
            hull = cv2.convexHull(np.stack([u, v], axis=1).astype(np.float32))
            region = np.zeros((c.height, c.width), np.uint8)
            cv2.fillConvexPoly(
                region, np.round(hull[:, 0] * 16).astype(np.int32), 1, lineType=cv2.LINE_8, shift=4
            )
            region = cv2.dilate(region, np.ones((3, 3), np.uint8))
            outside = (inst == nid) & (region == 0)
            assert not outside.any(), f"{node.label} {nid}: {outside.sum()} mask pixels outside its box"
            checked += 1
    assert checked > 60


def test_depth_at_mask_pixels_lies_in_the_node_box(kitchen) -> None:
    scene, renderer, poses = kitchen
    for T in poses:
        frame = renderer.render(T, np.random.default_rng(0))
        rays = renderer._rays
        for nid in np.unique(frame.instance):
            if nid == 0:
                continue
            node = scene.node(int(nid))
            m = frame.instance == nid
            pts = (rays[m] * frame.depth_gt_m[m][:, None].astype(np.float64)) @ T[:3, :3].T + T[:3, 3]
            lo, hi = np.array(node.box_min_m) - 2e-3, np.array(node.box_max_m) + 2e-3
            inside = np.all((pts >= lo) & (pts <= hi), axis=1)
            assert inside.all(), f"{node.label} {nid}: {(~inside).sum()} depth points outside its box"
            # the sensor depth stays within the noise model where it is valid
            valid = frame.depth_m[m] > 0
            z = frame.depth_gt_m[m][valid]
            err = np.abs(frame.depth_m[m][valid] - z)
            assert np.all(err <= 6 * 1.5e-3 * z**2 + 1e-3)


def test_visible_surfaces_carry_their_node_id(kitchen) -> None:
    """Independent check: sample each node's surfaces, z-test them against the depth buffer."""
    scene, renderer, poses = kitchen
    sp = scene.surface_points(0.02, include_background=False)
    c = renderer.camera
    agree = total = 0
    for T in poses:
        depth, inst = renderer.geometry(T)
        u, v, z = _project(renderer, T, sp.points_m)
        ok = (z > 0.1) & (u >= 0) & (u < c.width - 1) & (v >= 0) & (v < c.height - 1)
        u, v, z, ids = u[ok], v[ok], z[ok], sp.node_ids[ok]
        u0, v0 = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
        fu, fv = u - u0, v - v0
        quad = [(v0, u0), (v0, u0 + 1), (v0 + 1, u0), (v0 + 1, u0 + 1)]
        ids4 = np.stack([inst[a, b] for a, b in quad])
        same = np.all(ids4 == ids4[0], axis=0)
        d = (
            depth[v0, u0] * (1 - fu) * (1 - fv)
            + depth[v0, u0 + 1] * fu * (1 - fv)
            + depth[v0 + 1, u0] * (1 - fu) * fv
            + depth[v0 + 1, u0 + 1] * fu * fv
        )
        # the sample is visible where the surface under it is at its depth (bilinear over one face)
        visible = same & (np.abs(d - z) < 0.002 + 0.001 * z)
        got = ids4[0][visible]
        agree += int((got == ids[visible]).sum())
        total += int(visible.sum())
        # every node with clearly visible surface samples has a non-empty mask
        counts = np.bincount(ids[visible], minlength=len(scene.nodes) + 1)
        mask_px = np.bincount(inst.ravel(), minlength=len(scene.nodes) + 1)
        for nid in np.flatnonzero(counts >= 5):
            assert mask_px[nid] > 0, f"{scene.node(int(nid)).label} {nid} is visible but has no mask"
        # and nodes with a sizeable mask (>= 8 px across both ways) have visible surface samples
        for nid in np.flatnonzero(mask_px[1:] >= 200) + 1:
            rows, cols = np.nonzero(inst == nid)
            if np.ptp(rows) >= 8 and np.ptp(cols) >= 8:
                assert counts[nid] > 0, (
                    f"{scene.node(int(nid)).label} {nid} has a mask but no visible surface"
                )
    assert total > 2000
    assert agree / total > 0.99


def test_role_and_semantic_masks_follow_the_instance_mask(kitchen) -> None:
    scene, renderer, poses = kitchen
    frame = renderer.render(poses[1], np.random.default_rng(0))
    assert frame.rgb.shape == (240, 320, 3) and frame.rgb.dtype == np.uint8
    assert frame.depth_m.dtype == np.float32 and frame.instance.dtype == np.int32
    for nid in np.unique(frame.instance):
        m = frame.instance == nid
        if nid == 0:
            assert np.all(frame.role[m] == 0) and np.all(frame.semantic[m] == 0)
            continue
        node = scene.node(int(nid))
        assert np.all(frame.role[m] == ROLE_CODES[node.role])
        assert np.all(frame.semantic[m] == label_index(node.label))
    assert {ROLE_CODES[Role.O], ROLE_CODES[Role.C], ROLE_CODES[Role.U]} <= set(np.unique(frame.role).tolist())


def test_same_seed_same_bytes(kitchen) -> None:
    _scene, renderer, poses = kitchen
    a = renderer.render(poses[2], np.random.default_rng(5))
    b = Renderer(generate_scene(SceneConfig(), 0), RenderConfig(width=320, height=240)).render(
        poses[2], np.random.default_rng(5)
    )
    assert a.rgb.tobytes() == b.rgb.tobytes()
    assert a.depth_m.tobytes() == b.depth_m.tobytes()
    assert a.instance.tobytes() == b.instance.tobytes()
    c = renderer.render(poses[2], np.random.default_rng(6))
    assert c.rgb.tobytes() != a.rgb.tobytes() and c.depth_m.tobytes() != a.depth_m.tobytes()
    assert c.depth_gt_m.tobytes() == a.depth_gt_m.tobytes()
    other = Renderer(generate_scene(SceneConfig(), 1), RenderConfig(width=320, height=240))
    d = other.render(poses[2], np.random.default_rng(5))
    assert d.rgb.tobytes() != a.rgb.tobytes()


def _box_scene(boxes: list[tuple[tuple, tuple]], room: tuple = (8.0, 8.0, 3.0)) -> Scene:
    """A bare room (walls at the room bounds) with one labelled cabinet per box."""
    lx, ly, h = room
    mats = (Material(TextureKind.PLAIN, (180, 180, 180), 1), Material(TextureKind.TILES, (200, 120, 80), 2))
    t = 0.05
    bg = (
        Primitive(Shape.BOX, (lx / 2, ly / 2, -t / 2), (lx, ly, t)),
        Primitive(Shape.BOX, (lx / 2, ly / 2, h + t / 2), (lx, ly, t)),
        Primitive(Shape.BOX, (lx / 2, -t / 2, h / 2), (lx, t, h)),
        Primitive(Shape.BOX, (lx / 2, ly + t / 2, h / 2), (lx, t, h)),
        Primitive(Shape.BOX, (-t / 2, ly / 2, h / 2), (t, ly, h)),
        Primitive(Shape.BOX, (lx + t / 2, ly / 2, h / 2), (t, ly, h)),
    )
    nodes = []
    for i, (lo, hi) in enumerate(boxes):
        c = tuple((a + b) / 2 for a, b in zip(lo, hi, strict=True))
        s = tuple(b - a for a, b in zip(lo, hi, strict=True))
        nodes.append(Node(i + 1, "cabinet", Role.O, (Primitive(Shape.BOX, c, s, material=1),), lo, hi))
    return Scene(
        "test", SceneType.KITCHEN, 0, room, mats, bg, tuple(nodes), (), (), (lx / 2, ly / 2, h - 0.3)
    )


def test_camera_convention_x_right_y_down_z_forward() -> None:
    # camera at (4, 4, 1.5) looking along +y; a box to the right (+x) and one above (+z)
    right = ((5.0, 6.0, 1.3), (5.4, 6.4, 1.7))
    up = ((3.8, 6.0, 2.2), (4.2, 6.4, 2.6))
    scene = _box_scene([right, up])
    r = Renderer(scene, RenderConfig(width=160, height=120, rgb_noise_std=0.0))
    T = look_at(np.array([4.0, 4.0, 1.5]), np.array([4.0, 6.0, 1.5]))
    assert (
        np.allclose(T[:3, 0], [1, 0, 0])
        and np.allclose(T[:3, 1], [0, 0, -1])
        and np.allclose(T[:3, 2], [0, 1, 0])
    )
    depth, inst = r.geometry(T)
    rows, cols = np.nonzero(inst == 1)
    assert cols.min() > 80 and abs(rows.mean() - 59.5) < 3  # right of centre, at the horizon
    rows, cols = np.nonzero(inst == 2)
    assert rows.max() < 60 and abs(cols.mean() - 79.5) < 3  # above centre
    # the front face of the right box is at y = 6.0, i.e. 2.0 m ahead of the camera
    assert np.allclose(np.median(depth[inst == 1]), 2.0, atol=1e-4)
    # a pixel straight ahead sees the far wall at y = 8 -> 4.0 m
    assert depth[60, 70] == pytest.approx(4.0, abs=1e-4)


def test_near_plane_clipping_keeps_walls_behind_the_camera_out() -> None:
    scene = _box_scene([])
    r = Renderer(scene, RenderConfig(width=80, height=60))
    # camera close to a corner looking diagonally: walls cross the near plane
    T = look_at(np.array([0.3, 0.3, 1.5]), np.array([2.0, 2.0, 1.0]))
    depth, inst = r.geometry(T)
    assert np.all(depth > 0) and np.all(inst == 0)
    pts = r._rays * depth[..., None]
    assert np.all(pts[..., 2] > 0)


def test_texture_poor_walls_give_fewer_orb_corners() -> None:
    orb = cv2.ORB_create(nfeatures=2000)
    counts = {}
    for poor in (False, True):
        cfg = SceneConfig(texture_poor_walls=poor, pictures=0)
        scene = generate_scene(cfg, 0)
        r = Renderer(scene, RenderConfig(width=320, height=240))
        # look at the bare part of the north wall above the table
        lx, ly, _ = scene.room_size_m
        T = look_at(np.array([lx / 2 + 0.8, 1.2, 1.7]), np.array([lx / 2 + 0.8, ly, 1.9]))
        frame = r.render(T, np.random.default_rng(0))
        gray = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY)
        kps = orb.detect(gray, (frame.instance == 0).astype(np.uint8) * 255)
        counts[poor] = len(kps)
    assert counts[True] < counts[False] / 3


def test_kitchen_frames_have_trackable_texture(kitchen) -> None:
    _scene, renderer, poses = kitchen
    orb = cv2.ORB_create(nfeatures=1000)
    for T in poses:
        gray = cv2.cvtColor(renderer.render(T, np.random.default_rng(0)).rgb, cv2.COLOR_RGB2GRAY)
        assert len(orb.detect(gray, None)) > 150


def test_motion_blur_smears_along_the_motion() -> None:
    scene = generate_scene(SceneConfig(), 0)
    T0 = look_at(np.array([2.4, 2.2, 1.3]), np.array([2.4, 0.0, 1.0]))
    T1 = T0.copy()
    T1[0, 3] += 0.05  # 5 cm sideways: the image moves horizontally
    sharp = Renderer(scene, RenderConfig(width=160, height=120, rgb_noise_std=0.0, blur_sigma_px=0.0))
    blurry = Renderer(
        scene,
        RenderConfig(width=160, height=120, rgb_noise_std=0.0, blur_sigma_px=0.0, motion_blur_exposure=1.0),
    )
    a = sharp.render(T1, np.random.default_rng(0), T0).rgb.astype(np.float32)
    b = blurry.render(T1, np.random.default_rng(0), T0).rgb.astype(np.float32)
    gx = lambda im: np.abs(np.diff(im, axis=1)).mean()  # noqa: E731
    gy = lambda im: np.abs(np.diff(im, axis=0)).mean()  # noqa: E731
    assert gx(b) < 0.8 * gx(a)
    assert gy(b) > 0.85 * gy(a)
    c = blurry.render(T1, np.random.default_rng(0)).rgb
    assert np.array_equal(c, a.astype(np.uint8))  # no previous pose, no blur
