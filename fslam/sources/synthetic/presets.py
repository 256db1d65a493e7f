"""Ready-made synthetic worlds: the kitchen demo, a repetitive kitchen, a dense kitchen, one per scene type,
and a tiny one."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

from fslam.config import setting
from fslam.sources.synthetic.errors import SyntheticError
from fslam.sources.synthetic.generator import SceneConfig
from fslam.sources.synthetic.render import RenderConfig
from fslam.sources.synthetic.trajectory import RevisitView, TrajectoryConfig
from fslam.sources.synthetic.vocab import SceneType

__all__ = [
    "PRESETS",
    "SyntheticConfig",
    "aliased",
    "bathroom",
    "bedroom",
    "dense",
    "kitchen",
    "livingroom",
    "preset",
    "repetitive",
    "tiny",
]


@dataclass(frozen=True)
class SyntheticConfig:
    """Everything that defines a synthetic sequence: the room, the camera path, the sensor and the seed."""

    scene: SceneConfig = setting(SceneConfig(), "The room.")
    trajectory: TrajectoryConfig = setting(TrajectoryConfig(), "The camera path.")
    render: RenderConfig = setting(RenderConfig(), "Image size, intrinsics and sensor model.")
    seed: int = setting(0, "Seed of the scene, the trajectory and the per-frame sensor noise.")


def kitchen() -> SyntheticConfig:
    """The demo: a 4.8 × 3.8 m kitchen, 640×480, 600 frames (20 s) with two revisits."""
    return SyntheticConfig(
        scene=SceneConfig(scene_type=SceneType.KITCHEN, room_size_m=(4.8, 3.8, 2.6)),
        trajectory=TrajectoryConfig(num_frames=600, revisits=2),
        render=RenderConfig(),
        seed=0,
    )


def repetitive() -> SyntheticConfig:
    """Identical cabinets on two opposite walls, plain walls, and a revisit from another viewpoint.

    The start of the run is revisited from a different side and height, and the opposite run of
    identical cabinets looks like it, so appearance-based retrieval is likely to miss the true loop
    (and may propose false ones) while the functional topology of the place still matches.
    """
    return SyntheticConfig(
        scene=SceneConfig(
            scene_type=SceneType.KITCHEN,
            room_size_m=(5.4, 4.2, 2.6),
            identical_cabinets=True,
            opposite_run=True,
            texture_poor_walls=True,
            pictures=0,
            clutter=0.0,
            knob_fraction=0.0,
        ),
        trajectory=TrajectoryConfig(num_frames=700, revisits=3, revisit_view=RevisitView.DIFFERENT),
        render=RenderConfig(),
        seed=1,
    )


def aliased() -> SyntheticConfig:
    """A U-shaped kitchen of identical cabinets on three walls, revisited five times from another side.

    The repetitive kitchen with a third run of the same cabinets along the west wall, 320×240, 450
    frames: every place has look-alikes on the other walls, and each of the first five viewpoints is
    seen again at the end from 40° around and 0.3 m higher. Appearance-based retrieval ranks the
    look-alikes seen head-on above the true place seen from the side (docs/loop.md measures by how much),
    while the mapper's persistent nodes, and so the functional topology, belong to the true place.
    """
    base = repetitive()
    return replace(
        base,
        scene=replace(base.scene, west_run=True),
        trajectory=replace(base.trajectory, num_frames=450, revisits=5),
        render=RenderConfig(width=320, height=240),
    )


def dense() -> SyntheticConfig:
    """A 7.2 × 4.6 m U-shaped kitchen lined with drawer banks, 320×240, 300 frames: many nodes per view.

    The south, north and west walls carry base cabinets under wall cabinets; most base modules are
    banks of eight drawers, each with two bar handles (some modules use knobs); the appliances carry
    their full button and knob panels. From 1.8 m, held a little higher than usual so that the lowest
    drawers stay in view, the camera sees three to four base modules and the wall cabinets above them
    at a time. About 700 ground-truth nodes; docs/synthetic-world.md has the
    measured detections per frame.
    """
    return SyntheticConfig(
        scene=SceneConfig(
            scene_type=SceneType.KITCHEN,
            room_size_m=(7.2, 4.6, 2.6),
            opposite_run=True,
            west_run=True,
            element_density=3.0,
            bank_drawers=8,
            knob_fraction=0.15,
        ),
        trajectory=TrajectoryConfig(
            num_frames=300, revisits=2, view_distance_m=1.8, camera_height_offset_m=0.5
        ),
        render=RenderConfig(width=320, height=240),
        seed=0,
    )


def bathroom() -> SyntheticConfig:
    """A 3.0 × 2.6 m bathroom: vanity with sink, mirror cabinet, toilet, bathtub."""
    return SyntheticConfig(
        scene=SceneConfig(scene_type=SceneType.BATHROOM, room_size_m=(3.0, 2.6, 2.5), pictures=1),
        trajectory=TrajectoryConfig(
            num_frames=400, view_distance_m=1.2, min_view_distance_m=0.6, wall_margin_m=0.3
        ),
        render=RenderConfig(),
        seed=0,
    )


def livingroom() -> SyntheticConfig:
    """A 5.0 × 4.2 m living room: TV with remote, sofa, sideboard, window, floor lamp."""
    return SyntheticConfig(
        scene=SceneConfig(scene_type=SceneType.LIVINGROOM, room_size_m=(5.0, 4.2, 2.6)),
        trajectory=TrajectoryConfig(num_frames=500),
        render=RenderConfig(),
        seed=0,
    )


def bedroom() -> SyntheticConfig:
    """A 4.4 × 4.0 m bedroom: bed, nightstands with lamps, wardrobe, dresser, window."""
    return SyntheticConfig(
        scene=SceneConfig(scene_type=SceneType.BEDROOM, room_size_m=(4.4, 4.0, 2.6)),
        trajectory=TrajectoryConfig(num_frames=500),
        render=RenderConfig(),
        seed=0,
    )


def tiny() -> SyntheticConfig:
    """A fast world for tests: the smallest bathroom, 160×120, 24 frames."""
    return SyntheticConfig(
        scene=SceneConfig(
            scene_type=SceneType.BATHROOM, room_size_m=(2.6, 2.4, 2.3), pictures=0, clutter=0.0
        ),
        trajectory=TrajectoryConfig(
            num_frames=24, revisits=1, view_distance_m=0.9, min_view_distance_m=0.5, wall_margin_m=0.3
        ),
        render=RenderConfig(width=160, height=120, texture_size=64, texture_levels=3),
        seed=0,
    )


#: Preset name → function returning its config.
PRESETS: dict[str, Callable[[], SyntheticConfig]] = {
    "kitchen": kitchen,
    "repetitive": repetitive,
    "aliased": aliased,
    "dense": dense,
    "bathroom": bathroom,
    "livingroom": livingroom,
    "bedroom": bedroom,
    "tiny": tiny,
}


def preset(name: str) -> SyntheticConfig:
    """The config of a named preset.

    Raises:
        SyntheticError: Unknown name (the message lists the known ones).
    """
    try:
        return PRESETS[name]()
    except KeyError:
        raise SyntheticError(f"unknown synthetic preset {name!r}; known: {sorted(PRESETS)}") from None
