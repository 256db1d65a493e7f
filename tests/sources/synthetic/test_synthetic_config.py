"""Bad configs raise ConfigError naming the key; configs round-trip through fslam.config."""

from __future__ import annotations

import pytest

from fslam.config import apply_overrides, config_from_dict, config_to_dict
from fslam.errors import ConfigError
from fslam.sources.synthetic import (
    PRESETS,
    RenderConfig,
    RevisitView,
    SceneConfig,
    SceneType,
    SyntheticConfig,
    SyntheticError,
    TrajectoryConfig,
    preset,
)


def test_unknown_scene_type_names_the_key() -> None:
    with pytest.raises(ConfigError, match="scene_type"):
        SceneConfig(scene_type="garage")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"x\.toml.*scene_type.*garage"):
        apply_overrides(SceneConfig(), {"scene_type": "garage"}, source="x.toml")


def test_string_scene_type_is_coerced() -> None:
    assert SceneConfig(scene_type="bedroom", room_size_m=(4, 4, 2.6)).scene_type is SceneType.BEDROOM  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"room_size_m": (2.0, 2.0, 2.5)}, "room_size_m"),
        ({"room_size_m": (4.0, 3.1, 2.6), "opposite_run": True}, "room_size_m"),
        ({"room_size_m": (4.0, 3.0)}, "room_size_m"),
        ({"room_size_m": (40.0, 3.8, 2.6)}, r"room_size_m\[0\]"),
        ({"cabinet_modules": 30}, "cabinet_modules"),
        ({"cabinet_modules": -1}, "cabinet_modules"),
        ({"element_density": -1.0}, "element_density"),
        ({"knob_fraction": 1.5}, "knob_fraction"),
        ({"clutter": 2.0}, "clutter"),
        ({"pictures": -2}, "pictures"),
        ({"bank_drawers": 1}, "bank_drawers"),
        ({"bank_drawers": 9}, "bank_drawers"),
    ],
)
def test_impossible_scene_configs(kwargs: dict, key: str) -> None:
    with pytest.raises(ConfigError, match=key):
        SceneConfig(**kwargs)


def test_too_small_room_says_what_it_needs() -> None:
    with pytest.raises(ConfigError, match=r"too small for a kitchen.*3\.4 x 3\.0 x 2\.4"):
        SceneConfig(room_size_m=(3.0, 3.0, 2.6))


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"depth_noise_coeff": -1e-3}, "depth_noise_coeff"),
        ({"depth_quantization_m": -0.001}, "depth_quantization_m"),
        ({"rgb_noise_std": -1.0}, "rgb_noise_std"),
        ({"width": 0}, "width"),
        ({"height": 8}, "height"),
        ({"fx": -5.0}, "fx"),
        ({"texture_size": 100}, "texture_size"),
        ({"depth_min_m": 2.0, "depth_max_m": 1.0}, "depth_max_m"),
        ({"depth_edge_dropout": 1.5}, "depth_edge_dropout"),
        ({"depth_max_incidence_deg": 120.0}, "depth_max_incidence_deg"),
        ({"motion_blur_exposure": -0.1}, "motion_blur_exposure"),
    ],
)
def test_bad_render_configs(kwargs: dict, key: str) -> None:
    with pytest.raises(ConfigError, match=key):
        RenderConfig(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"num_frames": 0}, "num_frames"),
        ({"fps": 0.0}, "fps"),
        ({"revisit_view": "sideways"}, "revisit_view"),
        ({"revisits": -1}, "revisits"),
        ({"view_distance_m": 1.0, "min_view_distance_m": 2.0}, "min_view_distance_m"),
        ({"jitter_m": -0.1}, "jitter_m"),
    ],
)
def test_bad_trajectory_configs(kwargs: dict, key: str) -> None:
    with pytest.raises(ConfigError, match=key):
        TrajectoryConfig(**kwargs)


def test_nested_override_names_the_dotted_key() -> None:
    with pytest.raises(ConfigError, match=r"render\.depth_noise_coeff"):
        apply_overrides(SyntheticConfig(), {"render": {"depth_noise_coeff": "loud"}}, source="--set")
    with pytest.raises(ConfigError, match=r"depth_noise_coeff"):
        apply_overrides(SyntheticConfig(), {"render": {"depth_noise_coeff": -1.0}}, source="--set")


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_presets_round_trip_through_plain_dicts(name: str) -> None:
    cfg = preset(name)
    again = config_from_dict(SyntheticConfig, config_to_dict(cfg), source="log")
    assert again == cfg


def test_repetitive_preset_is_repetitive() -> None:
    cfg = preset("repetitive")
    assert cfg.scene.identical_cabinets and cfg.scene.opposite_run and cfg.scene.texture_poor_walls
    assert cfg.trajectory.revisit_view is RevisitView.DIFFERENT
    assert cfg.trajectory.revisits >= 1


def test_dense_preset_is_a_dense_kitchen() -> None:
    """Drawer banks on three walls, a small image and a short run (a recording takes seconds, not minutes)."""
    cfg = preset("dense")
    assert cfg.scene.scene_type is SceneType.KITCHEN
    assert cfg.scene.opposite_run and cfg.scene.west_run and cfg.scene.bank_drawers >= 6
    assert (cfg.render.width, cfg.render.height, cfg.trajectory.num_frames) == (320, 240, 300)


def test_unknown_preset_lists_the_known_ones() -> None:
    with pytest.raises(SyntheticError, match=r"'nope'.*kitchen"):
        preset("nope")
