"""CLI smoke tests: version, help with examples, info on a log, demo end to end."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from tests.conftest import CliResult


def test_version_and_help(cli: Callable[..., CliResult]) -> None:
    """--version prints the version; every command's help has an example."""
    from fslam import __version__

    r = cli("--version")
    assert r.exit_code == 0 and r.stdout.strip() == f"fslam {__version__}"
    for cmd in ("record", "replay", "info", "repair", "diff", "view", "demo", "bench", "config"):
        h = cli(cmd, "--help")
        assert h.exit_code == 0 and "Example" in h.stdout and "fslam " in h.stdout, cmd


def test_info_json(toy_log: Path, cli: Callable[..., CliResult]) -> None:
    """info --json lists channels with counts, stages with modes and the frame count."""
    r = cli("info", toy_log, "--json")
    assert r.exit_code == 0
    info = json.loads(r.stdout)
    assert info["frames"] == 40 and not info["truncated"] and info["end_status"] == "complete"
    assert dict(map(tuple, info["stages"])) == {
        "source": "live",
        "alpha": "live",
        "beta": "live",
        "gamma": "live",
    }
    counts = {c["topic"]: c["count"] for c in info["channels"]}
    assert counts["/alpha/result"] == 40 and counts["/gamma/correction"] == 5
    assert "config.toml" in info["attachments"]


def test_unknown_source_is_a_clear_error(cli: Callable[..., CliResult], tmp_path: Path) -> None:
    """record with something that is neither preset nor source kind lists what is known."""
    r = cli("record", "nonsense", "-o", tmp_path / "x.mcap")
    assert r.exit_code == 1 and "nonsense" in r.stderr and "builtin" in r.stderr
    assert not (tmp_path / "x.mcap").exists()


def test_demo_records_replays_diffs_and_views(tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    """The demo's unchanged replay is identical; its changed replay differs only downstream of the change."""
    from fslam.demo import TINY_SETTINGS, run_demo

    report = run_demo(tmp_path / "demo", settings=TINY_SETTINGS)
    assert report.same.identical
    assert not report.changed.identical and report.changed.first_frame is not None
    assert {c.topic.split("/")[1] for c in report.changed.differing()} <= {"loop", "optimize"}
    assert report.rrd.exists() and "optimized" in report.evaluation.ate
    second = cli("demo", "--out", tmp_path / "demo", "--tiny")
    assert second.exit_code == 0 and "run-002" in second.stdout


def test_config_prints_documented_toml(toy_log: Path, cli: Callable[..., CliResult]) -> None:
    """fslam config shows every key with its doc; values parse back as TOML equal to the log's config."""
    import tomllib

    from fslam.log import open_log

    r = cli("config", toy_log)
    assert r.exit_code == 0, r.stderr
    assert "# Decision threshold on beta's sum." in r.stdout
    parsed = tomllib.loads(r.stdout)
    assert parsed["gamma"]["threshold"] == 1.0
    assert parsed["source"] == open_log(toy_log).run_info.config["source"]


def test_replay_recipe_by_name_from_replays(tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    """`fslam replay LOG demo-exact-poses` finds replays/demo-exact-poses.toml; its [replay] from applies."""
    import numpy as np

    from fslam.log import open_log

    run = tmp_path / "run.mcap"
    assert cli("record", "demo", "-o", run, "--frames", "12").exit_code == 0
    out = tmp_path / "exact.mcap"
    r = cli("replay", run, "demo-exact-poses", "-o", out)
    assert r.exit_code == 0, r.stderr
    log = open_log(out)
    assert [(s.name, s.mode.value) for s in log.run_info.stages] == [
        ("source", "from_log"),
        ("track", "replayed"),
    ]
    assert set(log.run_info.seeds) == {"source", "track"}
    for frame, track in zip(log.read_topic("/sensor"), log.read_topic("/track/result"), strict=True):
        np.testing.assert_array_equal(track.T_world_cam, frame.T_world_cam_gt)
    drifted = open_log(run).read_topic("/track/result")[-1].T_world_cam
    assert not np.array_equal(drifted, log.read_topic("/sensor")[-1].T_world_cam_gt)


def test_eval_prints_ate_and_writes_tum_files(tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    """fslam eval reports loop-closed and odometry ATE; --tum-out writes three TUM files once, never twice."""
    from fslam.eval.ate import read_tum_trajectory

    run = tmp_path / "run.mcap"
    assert cli("record", "demo", "-o", run, "--frames", "20").exit_code == 0
    r = cli("eval", run, "--json", "--tum-out", tmp_path / "tum")
    assert r.exit_code == 0, r.stderr
    res = json.loads(r.stdout)
    assert set(res["ate"]) == {"optimized", "odometry"} and res["ate"]["odometry"]["n_pairs"] > 2
    est = read_tum_trajectory(tmp_path / "tum" / "run.estimate.txt")
    gt = read_tum_trajectory(tmp_path / "tum" / "run.groundtruth.txt")
    assert len(est) == len(gt) == res["ate"]["odometry"]["n_pairs"]
    again = cli("eval", run, "--tum-out", tmp_path / "tum")
    assert again.exit_code == 1 and "exists" in again.stderr
    out = tmp_path / "traj.txt"
    assert cli("export", "trajectory", run, "-o", out).exit_code == 0
    assert len(read_tum_trajectory(out)) == len(est)
    g = cli("export", "graph", run, "-o", tmp_path / "g.json")
    assert g.exit_code == 1 and "no /map/graph" in g.stderr
