"""The aliased preset: identical cabinets on three walls, and revisits that see the true place from the side."""

from __future__ import annotations

import numpy as np

from fslam.sources.synthetic import generate_scene, make_trajectory, preset
from fslam.sources.synthetic.render import Renderer
from fslam.sources.synthetic.trajectory import RevisitView


def test_aliased_preset_is_a_u_shaped_kitchen_of_one_cabinet_design() -> None:
    cfg = preset("aliased")
    s = cfg.scene
    assert s.identical_cabinets and s.opposite_run and s.west_run and s.texture_poor_walls
    assert s.pictures == 0 and s.clutter == 0.0
    assert cfg.trajectory.revisit_view is RevisitView.DIFFERENT and cfg.trajectory.revisits == 5
    scene = generate_scene(s, cfg.seed)
    cabinets = [n for n in scene.nodes if n.label == "cabinet"]
    assert len(cabinets) >= 20
    # one design: every cabinet's solids use the same few materials
    mats = {tuple(sorted({(p.material, p.front_material) for p in n.primitives})) for n in cabinets}
    assert len(mats) == 1, mats


def test_the_end_revisits_see_the_first_viewpoints_nodes() -> None:
    """The last part of the run looks again at nodes of the first viewpoints (the true loops exist)."""
    cfg = preset("aliased")
    scene = generate_scene(cfg.scene, cfg.seed)
    traj = make_trajectory(scene, cfg.trajectory, cfg.seed)
    renderer = Renderer(scene, cfg.render)
    n = len(traj)

    def seen(i: int) -> set[int]:
        _, inst = renderer.geometry(traj[i][1])
        ids, counts = np.unique(inst, return_counts=True)
        return {int(k) for k, c in zip(ids, counts, strict=True) if k and c >= 200}

    start = set().union(*(seen(i) for i in range(0, n // 5, 10)))
    end = set().union(*(seen(i) for i in range(n - n // 6, n, 10)))
    middle = set().union(*(seen(i) for i in range(2 * n // 5, 3 * n // 5, 10)))
    assert len(start & end) >= 5
    # ... nodes the middle of the run (other walls) does not show
    assert len((start & end) - middle) >= 3
