"""A replay re-runs only the later stages whose config, read inputs or feedback change.

After a mapper change (``--from map``) with the functional-topology loop stream off, the loop stage
reads nothing the mapper writes and the optimizer reads only the loop stage's and the tracker's
outputs, so both keep their recorded outputs and the map stage gets the recorded pose updates as
feedback. Every check compares against ``recompute_all`` (every later stage re-run), which must give the
same bytes.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from fslam.diff import diff_logs
from fslam.log import open_log
from fslam.pipeline import load_recipe, replay
from fslam.pipeline.config import find_recipe
from tests.viz.conftest import TINY_FRAMES, _fslam


@pytest.fixture(scope="module")
def tiny_with_updates(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """synthetic-tiny at 100 frames: loops added by the gate and pose updates at frames 96 and 98."""
    out = tmp_path_factory.mktemp("prune") / "tiny.mcap"
    _fslam("record", "synthetic-tiny", "-o", out, "--set", f"source.trajectory.num_frames={TINY_FRAMES}")
    updates = open_log(out).read_topic("/optimize/poses")
    assert updates, "the fixture needs pose updates to exercise the recorded feedback"
    return out


def _modes(path: Path) -> dict[str, str]:
    return {s.name: s.mode.value for s in open_log(path).run_info.stages}


def _own_stages(path: Path) -> set[str]:
    return {c.topic.split("/")[1] for c in open_log(path).files[0].channel_infos()}


def _same(a: Path, b: Path) -> None:
    d = diff_logs(open_log(a), open_log(b))
    assert d.identical, [
        (c.topic, c.reason, c.first_frame) for c in d.channels if c.status.value != "identical"
    ]


def test_mapper_change_reruns_only_the_map(tiny_with_updates: Path, tmp_path: Path) -> None:
    """An ablation from map: loop and optimize stay recorded; the result equals re-running all three."""
    recipe = [load_recipe(find_recipe("wo-temporal-edge-posterior"))]
    pruned = replay(tiny_with_updates, out=tmp_path / "pruned.mcap", recipes=recipe)
    full = replay(tiny_with_updates, out=tmp_path / "full.mcap", recipes=recipe, recompute_all=True)
    assert _modes(pruned.path) == {
        "source": "from_log",
        "track": "from_log",
        "perceive": "from_log",
        "lift": "from_log",
        "map": "replayed",
        "loop": "from_log",
        "optimize": "from_log",
    }
    assert _modes(full.path)["loop"] == _modes(full.path)["optimize"] == "replayed"
    assert _own_stages(pruned.path) == {"map"}  # the overlay holds the map's channels only
    assert not diff_logs(open_log(tiny_with_updates), open_log(pruned.path)).identical  # the map changed
    _same(pruned.path, full.path)


def test_unchanged_replay_from_map_is_identical(tiny_with_updates: Path, tmp_path: Path) -> None:
    """With no change, the map stage (fed the recorded pose updates) reproduces its recorded bytes."""
    r = replay(tiny_with_updates, out=tmp_path / "same.mcap", from_stage="map")
    assert _modes(r.path)["loop"] == "from_log"
    _same(tiny_with_updates, r.path)


def test_functional_loop_reruns_the_loop(tiny_with_updates: Path, tmp_path: Path) -> None:
    """With the functional-topology stream on, the loop stage reads the map's signatures: it re-runs, and so
    does the optimizer that reads its verification."""
    r = replay(
        tiny_with_updates, out=tmp_path / "ft.mcap", from_stage="map", sets=["loop.functional.enabled=true"]
    )
    assert _modes(r.path)["loop"] == _modes(r.path)["optimize"] == "replayed"


def test_optimizer_change_keeps_the_loop(tiny_with_updates: Path, tmp_path: Path) -> None:
    """An optimizer setting changes the optimizer only: the loop stage stays recorded, the map is fed the new
    pose updates, and the result equals re-running every stage from map."""
    sets = ["optimize.loop_gate=false"]
    pruned = replay(tiny_with_updates, out=tmp_path / "gate.mcap", from_stage="map", sets=sets)
    full = replay(
        tiny_with_updates, out=tmp_path / "gate-full.mcap", from_stage="map", sets=sets, recompute_all=True
    )
    modes = _modes(pruned.path)
    assert (modes["map"], modes["loop"], modes["optimize"]) == ("replayed", "from_log", "replayed")
    _same(pruned.path, full.path)
