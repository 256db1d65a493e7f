"""Shared recordings of the graph and decision diff tests: a small kitchen run, a second seed of it and
its replays, made once per session (read only)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from fslam.pipeline import find_preset, load_recipe, record, replay
from tests.conftest import REPO

#: A 40-frame kitchen at 160×120 with the ground-truth backbone (its drift model closes a loop).
KITCHEN_SETTINGS = (
    "source.trajectory.num_frames=40",
    "source.render.width=160",
    "source.render.height=120",
    'track.backbone="ground_truth"',
)
RECIPES = ("wo-node-stabilization", "wo-temporal-edge-posterior", "rt-variant", "paper-exact")


def _record(out: Path, extra: tuple[str, ...] = ()) -> Path:
    preset = find_preset("synthetic-kitchen")
    assert preset is not None
    record(
        pipeline_name="functional-slam",
        source_name="synthetic",
        recipes=[load_recipe(preset)],
        sets=[*KITCHEN_SETTINGS, *extra],
        out=out,
    )
    return out


@pytest.fixture(scope="session")
def kitchen(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The recorded kitchen run (seed 0)."""
    return _record(tmp_path_factory.mktemp("diff-kitchen") / "run.mcap")


@pytest.fixture(scope="session")
def kitchen_seed1(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same world and config recorded with run.seed = 1 (other perception noise: other lineage ids)."""
    return _record(tmp_path_factory.mktemp("diff-kitchen-seed1") / "seed1.mcap", ("run.seed=1",))


@pytest.fixture(scope="session")
def replay_of(kitchen: Path) -> Callable[[str], Path]:
    """``replay_of(name)``: the kitchen replayed with ``replays/<name>.toml`` ("same": unchanged), cached."""
    made: dict[str, Path] = {}

    def get(name: str) -> Path:
        if name not in made:
            out = kitchen.parent / f"{name}.mcap"
            recipes = [] if name == "same" else [load_recipe(REPO / "replays" / f"{name}.toml")]
            replay(kitchen, out=out, recipes=recipes)
            made[name] = out
        return made[name]

    return get
