"""The Kinect-like depth model, measured on flat walls."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fslam.msgs.base import Role
from fslam.sources.synthetic import (
    Material,
    Node,
    Primitive,
    RenderConfig,
    Renderer,
    Scene,
    SceneType,
    Shape,
    TextureKind,
    look_at,
)


def _room(nodes: tuple[Node, ...] = (), room: tuple = (10.0, 10.0, 3.0)) -> Scene:
    lx, ly, h = room
    t = 0.05
    bg = (
        Primitive(Shape.BOX, (lx / 2, ly / 2, -t / 2), (lx, ly, t)),
        Primitive(Shape.BOX, (lx / 2, ly / 2, h + t / 2), (lx, ly, t)),
        Primitive(Shape.BOX, (lx / 2, -t / 2, h / 2), (lx, t, h)),
        Primitive(Shape.BOX, (lx / 2, ly + t / 2, h / 2), (lx, t, h)),
        Primitive(Shape.BOX, (-t / 2, ly / 2, h / 2), (t, ly, h)),
        Primitive(Shape.BOX, (lx + t / 2, ly / 2, h / 2), (t, ly, h)),
    )
    mats = (Material(TextureKind.PLAIN, (180, 180, 180), 1),)
    return Scene("flat", SceneType.KITCHEN, 0, room, mats, bg, nodes, (), (), (lx / 2, ly / 2, h - 0.3))


def _facing_south_wall(distance: float) -> np.ndarray:
    return look_at(np.array([5.0, distance, 1.5]), np.array([5.0, 0.0, 1.5]))


def _centre(a: np.ndarray) -> np.ndarray:
    h, w = a.shape
    return a[h // 4 : 3 * h // 4, w // 4 : 3 * w // 4]


@pytest.mark.parametrize("distance", [1.0, 2.0, 3.5])
def test_noise_sigma_grows_with_depth_squared(distance: float) -> None:
    cfg = RenderConfig(width=320, height=240, depth_edge_dropout=0.0)
    r = Renderer(_room(), cfg)
    frame = r.render(_facing_south_wall(distance), np.random.default_rng(1))
    gt = _centre(frame.depth_gt_m)
    assert np.allclose(gt, distance, atol=1e-5)  # a fronto-parallel wall has constant depth
    d = _centre(frame.depth_m)
    assert np.all(d > 0)
    resid = (d - gt).astype(np.float64)
    sigma = cfg.depth_noise_coeff * distance**2
    expected = math.sqrt(sigma**2 + cfg.depth_quantization_m**2 / 12)
    assert resid.std() == pytest.approx(expected, rel=0.06)
    assert abs(resid.mean()) < 0.05 * expected + 1e-4
    # quantised to millimetres
    assert np.allclose(d / cfg.depth_quantization_m, np.round(d / cfg.depth_quantization_m), atol=1e-3)


def test_noise_off_gives_exact_depth_and_quantisation_alone_rounds() -> None:
    T = _facing_south_wall(2.3456)
    exact = Renderer(
        _room(),
        RenderConfig(
            width=80, height=60, depth_noise_coeff=0.0, depth_quantization_m=0.0, depth_edge_dropout=0.0
        ),
    )
    f = exact.render(T, np.random.default_rng(0))
    assert np.array_equal(f.depth_m, f.depth_gt_m)
    q = Renderer(
        _room(),
        RenderConfig(
            width=80, height=60, depth_noise_coeff=0.0, depth_quantization_m=0.01, depth_edge_dropout=0.0
        ),
    )
    g = q.render(T, np.random.default_rng(0))
    assert np.allclose(_centre(g.depth_m), 2.35, atol=1e-5)


def test_out_of_range_depth_is_invalid() -> None:
    cfg = RenderConfig(width=80, height=60, depth_max_m=5.0, depth_min_m=0.3, depth_edge_dropout=0.0)
    r = Renderer(_room(), cfg)
    far = r.render(_facing_south_wall(6.0), np.random.default_rng(0))
    assert np.all(_centre(far.depth_m) == 0) and np.all(_centre(far.depth_gt_m) > 5.9)
    near = r.render(_facing_south_wall(0.25), np.random.default_rng(0))
    assert np.all(_centre(near.depth_m) == 0)
    ok = r.render(_facing_south_wall(4.5), np.random.default_rng(0))
    assert np.all(_centre(ok.depth_m) > 0)


def test_grazing_angles_are_invalid() -> None:
    cfg = RenderConfig(
        width=160, height=120, depth_edge_dropout=0.0, depth_max_m=20.0, depth_max_incidence_deg=70.0
    )
    r = Renderer(_room(), cfg)
    # look along the south wall at a shallow angle
    T = look_at(np.array([1.0, 0.6, 1.5]), np.array([9.0, 0.0, 1.5]))
    f = r.render(T, np.random.default_rng(0))
    n_wall = np.array([0.0, 1.0, 0.0])
    rays_w = r._rays @ T[:3, :3].T
    cos = np.abs(rays_w @ n_wall) / np.linalg.norm(rays_w, axis=-1)
    pts = r._rays * f.depth_gt_m[..., None].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    on_wall = np.abs(pts[..., 1]) < 1e-6
    on_wall &= (pts[..., 2] > 0.05) & (pts[..., 2] < 2.95)
    grazing = on_wall & (cos < math.cos(math.radians(70.0)) - 1e-3)
    facing = on_wall & (cos > math.cos(math.radians(70.0)) + 1e-3)
    assert grazing.sum() > 100 and facing.sum() > 100
    assert np.all(f.depth_m[grazing] == 0)
    assert np.all(f.depth_m[facing] > 0)


@pytest.mark.parametrize("p", [0.0, 0.5, 1.0])
def test_edge_dropout_probability(p: float) -> None:
    box = Node(
        1,
        "cabinet",
        Role.O,
        (Primitive(Shape.BOX, (5.0, 1.0, 1.5), (1.0, 0.4, 1.0)),),
        (4.5, 0.8, 1.0),
        (5.5, 1.2, 2.0),
    )
    cfg = RenderConfig(width=320, height=240, depth_edge_dropout=p, depth_noise_coeff=0.0)
    r = Renderer(_room((box,)), cfg)
    f = r.render(_facing_south_wall(3.0), np.random.default_rng(3))
    gt = f.depth_gt_m
    jump = np.zeros(gt.shape, bool)
    dx = np.abs(np.diff(gt, axis=1)) > cfg.depth_edge_jump_m
    jump[:, 1:] |= dx
    jump[:, :-1] |= dx
    dy = np.abs(np.diff(gt, axis=0)) > cfg.depth_edge_jump_m
    jump[1:] |= dy
    jump[:-1] |= dy
    assert jump.sum() > 500
    dropped = (f.depth_m[jump] == 0).mean()
    assert dropped == pytest.approx(p, abs=0.05)
    assert np.all(f.depth_m[~jump & (gt > 0)] > 0)  # nothing else is dropped (all in range, no grazing)
