"""``fslam bench mapper`` on the tiny preset: result structure, and numbers that come from the logs."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from fslam.bench import harness, mapper_suite
from fslam.bench.harness import load_suite
from fslam.bench.mapper_suite import SpeedConfig
from fslam.bench.suites import SUITES, BenchError
from fslam.config import apply_set
from fslam.eval import log_eval
from fslam.log import open_log

EVAL_SETS = ["graph.openfungraph.node_ks=[1,3,10]", "graph.openfungraph.triplet_ks=[1,5,10]"]

SUITE = """
[suite]
description = "mapper test suite"
seeds = [0]
sets = ["source.trajectory.num_frames=20"]
evaluations = ["ate", "graph", "runtime", "correction", "mapper"]
eval_sets = EVAL_SETS
graph_per_preset = true
workers = 1

[[presets]]
name = "tiny"
recorder = "synthetic-tiny"

[[variants]]
name = "gt/full"
group = "GT pose"
from = "track"
sets = ['track.backbone="ground_truth"']
pose_setting = "gt"

[[variants]]
name = "gt/paper-exact"
group = "GT pose"
from = "track"
recipes = ["paper-exact"]
sets = ['track.backbone="ground_truth"']
pose_setting = "gt"
"""

SPEED = SpeedConfig(
    recorder="synthetic-tiny",
    record_sets=("run.seed=0", "source.seed=0", "source.trajectory.num_frames=20"),
    scaling_nodes=(20, 120),
    scaling_local_nodes=10,
    scaling_frames=3,
    scaling_budget_s=30.0,
    scaling_frame_timeout_s=60.0,
    lift_repeats=1,
    replay_repeats=1,
)


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """The suite above and the tiny speed settings, once."""
    tmp = tmp_path_factory.mktemp("mapper")
    suite = tmp / "suites" / "mapper-test.toml"
    suite.parent.mkdir()
    suite.write_text(SUITE.replace("EVAL_SETS", json.dumps(EVAL_SETS)))
    out = mapper_suite.run(tmp / "results", suite=suite, speed=SPEED, cache_dir=tmp / "cache")
    return tmp, json.loads((out / "results.json").read_text())


def _run(results: dict[str, Any], variant: str) -> dict[str, Any]:
    return next(r for r in results["runs"] if r["variant"] == variant)


def _replay_log(tmp: Path, variant: str) -> Path:
    for p in (tmp / "cache").rglob("replay-*.json"):
        if json.loads(p.read_text())["variant"]["name"] == variant:
            return p.with_suffix(".mcap")
    raise AssertionError(f"no cached replay of {variant}")


def test_result_structure(run: tuple[Path, dict[str, Any]]) -> None:
    """results.json and README.md hold part 1 (graph tables with K = 1) and part 2 (speed)."""
    tmp, data = run
    assert data["suite"] == "mapper"
    r = data["results"]
    assert [x["status"] for x in r["runs"]] == ["ok", "ok"]
    assert set(r["summary"]) >= {
        "ate",
        "graph",
        "runtime",
        "correction",
        "correction_by_preset",
        "mapper",
        "graph_by_preset",
    }
    assert set(r["summary"]["graph_by_preset"]["tiny"]) == {"gt/full", "gt/paper-exact"}
    agg = r["summary"]["graph"]["gt/full"]["profiles"]["openfungraph"]
    assert sorted(agg["nodes"], key=int) == ["1", "3", "10"] and sorted(agg["triplets"], key=int) == [
        "1",
        "5",
        "10",
    ]
    assert [x["variant"] for x in r["perceive_lift_map"]] == ["gt/full", "gt/paper-exact"]
    assert r["perceive_lift_map"][0]["speedup"] == pytest.approx(1.0)
    sp = r["speed"]
    assert sp["threads"]["OMP_NUM_THREADS"] == "1" and len(sp["cpus"]) == 1
    assert sp["stages"]["map"]["all"]["n"] == sp["stages"]["lift"]["all"]["n"] == sp["frames"] == 20
    assert sp["map_replay"]["best"]["frames"] == 20 and sp["map_replay"]["best"]["fps"] > 0
    sizes = sp["scaling"]["sizes"]
    assert [s["target_nodes"] for s in sizes] == [20, 120]
    assert sizes[1]["nodes"] >= 120 and sizes[1]["copies"] >= 1 and sizes[1]["update_commit"]["n"] >= 1
    readme = (tmp / "results" / "README.md").read_text()
    for text in (
        "| GT pose | gt/full |",
        "Overall Nodes R@1",
        "Overall Triplets R@1",
        "### Per preset",
        "## Keyframe correction by loop closure",
        "## Final graph size",
        "## Perceive + lift + map time per frame",
        "## Speed (one core)",
        "### Map time against the size of the map",
        "### Mapper-only replay",
    ):
        assert text in readme, text
    assert (tmp / "results" / "runtime.png").is_file()


def test_numbers_come_from_the_logs(run: tuple[Path, dict[str, Any]]) -> None:
    """Graph metrics equal fslam eval of the cached replays; the mapper variant changes the map channels."""
    tmp, data = run
    r = data["results"]
    for variant in ("gt/full", "gt/paper-exact"):
        path = _replay_log(tmp, variant)
        log = open_log(path)
        assert log.run_info.replay_of is not None and log.run_info.replay_of.from_stage == "track"
        cfg = apply_set(log_eval.LogEvalConfig(pose_setting=log_eval.PoseSetting.GT), EVAL_SETS)
        ref = log_eval.evaluate_log(log, cfg)
        mine = _run(r, variant)
        for res in ref.graph:
            got = mine["graph"]["profiles"][res.profile]
            assert [n["categories"] for n in got["nodes"]] == [n.to_dict()["categories"] for n in res.nodes]
        assert mine["correction"] == harness.keyframe_correction(log)
        assert mine["mapper"]["digests"] == harness.channel_digests(log)
        assert mine["mapper"]["nodes"] == len(log_eval.final_snapshot(log.read_topic("/map/graph")).nodes)
    full, exact = _run(r, "gt/full"), _run(r, "gt/paper-exact")
    assert full["mapper"]["digests"]["/map/graph"] != exact["mapper"]["digests"]["/map/graph"]
    assert full["mapper"]["digests"]["/map/association"] != exact["mapper"]["digests"]["/map/association"]
    # the recipe's own `from = "map"` is only a default: track was recomputed (the sets need it)
    assert full["timing"]["track"]["mode"] == exact["timing"]["track"]["mode"] == "replayed"


def test_suite_file_and_registry() -> None:
    """The committed suite loads (also --quick), is registered, and its evaluator settings are checked."""
    assert SUITES["mapper"] == "fslam.bench.mapper_suite:run"
    full, quick = load_suite("mapper"), load_suite("mapper", quick=True)
    assert [p.name for p in full.presets] == ["kitchen", "bathroom", "livingroom", "bedroom", "dense"]
    assert full.seeds == (0, 1, 2) and len(full.variants) == 18
    names = {v.name for v in full.variants}
    assert {"gt/functional-loop", "mild/functional-loop", "strong/functional-loop"} <= names
    assert {v.from_stage for v in full.variants} == {"track"}
    assert len(quick.presets) < len(full.presets) and len(quick.variants) < len(full.variants)
    assert full.graph_per_preset and "graph.openfungraph.node_ks=[1,3,10]" in full.eval_sets


def test_bad_eval_sets_name_the_key(tmp_path: Path) -> None:
    """An eval_sets entry the evaluator does not know is an error naming the suite key."""
    p = tmp_path / "bad.toml"
    p.write_text(SUITE.replace("EVAL_SETS", '["graph.openfungraph.nope=1"]'))
    with pytest.raises(BenchError, match=r"eval_sets.*nope"):
        load_suite(p)


def test_part_speed_keeps_part_one(run: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    """``part="speed"`` reruns part 2 only: part 1's runs come back unchanged from results.json."""
    tmp, data = run
    out = tmp_path / "results"
    out.mkdir()
    (out / "results.json").write_text((tmp / "results" / "results.json").read_text())
    suite = tmp / "suites" / "mapper-test.toml"
    speed = SpeedConfig(**{**SPEED.to_dict(), "record_sets": SPEED.record_sets, "scaling_nodes": (20,)})
    mapper_suite.run(out, suite=suite, speed=speed, cache_dir=tmp / "cache", part="speed")
    again = json.loads((out / "results.json").read_text())["results"]
    assert again["runs"] == data["results"]["runs"] and again["summary"] == data["results"]["summary"]
    assert again["code_part1"] == data["results"]["code_part1"] == again["code_part2"]
    assert [s["target_nodes"] for s in again["speed"]["scaling"]["sizes"]] == [20]
    assert "### Mapper-only replay" in (out / "README.md").read_text()


def test_part_speed_needs_part_one(tmp_path: Path) -> None:
    """``part="speed"`` without an earlier results.json, or an unknown part, is a BenchError naming it."""
    with pytest.raises(BenchError, match=r"results\.json: not found"):
        mapper_suite.run(tmp_path, speed=SPEED, cache_dir=tmp_path / "cache", part="speed")
    with pytest.raises(BenchError, match="part 'fast'"):
        mapper_suite.run(tmp_path, part="fast")
    from fslam.bench.suites import run_suite

    with pytest.raises(BenchError, match="--part speed: this suite has no parts"):
        run_suite("geometry", tmp_path, part="speed")
    with pytest.raises(BenchError, match="part 'speed' is not one of all, bytes"):
        run_suite("log", tmp_path, part="speed")
