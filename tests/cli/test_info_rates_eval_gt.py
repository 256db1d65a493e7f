"""``fslam info`` per-channel durations and rates, and ``fslam eval --gt`` against an outside ground truth."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import CliResult

FRAMES = 6


@pytest.fixture(scope="module")
def tiny_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``fslam record synthetic-tiny`` with a few frames (30 fps stamps)."""
    from typer.testing import CliRunner

    from fslam.cli import app

    path = tmp_path_factory.mktemp("tiny") / "tiny.mcap"
    r = CliRunner().invoke(app, ["record", "synthetic-tiny", "-o", str(path), "--frames", str(FRAMES)])
    assert r.exit_code == 0, r.stderr
    return path


def test_info_reports_channel_durations_and_rates(tiny_log: Path, cli: Callable[..., CliResult]) -> None:
    """Per-channel first/last times equal a full read's; 6 frames at 30 fps are 5/30 s and 30 Hz."""
    from fslam.log import open_log

    r = cli("info", tiny_log, "--json")
    assert r.exit_code == 0, r.stderr
    chans = {c["topic"]: c for c in json.loads(r.stdout)["channels"]}
    frame = chans["/source/frame"]
    assert frame["count"] == FRAMES
    assert frame["duration_s"] == pytest.approx((FRAMES - 1) / 30, abs=1e-6)
    assert frame["rate_hz"] == pytest.approx(30.0, rel=1e-6)
    assert chans["/gt/scene"]["count"] == 1 and chans["/gt/scene"]["rate_hz"] is None
    log = open_log(tiny_log)
    seen: dict[str, list[int]] = {}
    for m in log.iter_raw([c.topic for c in log.channels()]):
        seen.setdefault(m.topic, []).append(m.log_time)
    for topic, times in seen.items():
        assert (chans[topic]["first_ns"], chans[topic]["last_ns"]) == (min(times), max(times)), topic
    text = cli("info", tiny_log)
    assert text.exit_code == 0 and "Hz" in text.stdout and "30.0" in text.stdout


def test_info_rates_of_a_truncated_log(tiny_log: Path, tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    """A file cut before its summary reports the ranges of what the scan recovered."""
    cut = tmp_path / "cut.mcap"
    data = tiny_log.read_bytes()
    cut.write_bytes(data[: len(data) * 3 // 4])
    r = cli("info", cut, "--json")
    assert r.exit_code == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["truncated"]
    for c in info["channels"]:
        if c["count"]:
            assert c["first_ns"] is not None and c["last_ns"] >= c["first_ns"], c["topic"]


def test_eval_with_outside_ground_truth(
    tiny_log: Path, tmp_path: Path, cli: Callable[..., CliResult]
) -> None:
    """--gt replaces the log's /gt/pose: the log's own estimate as GT is ATE 0, an offset GT is known."""
    from fslam.eval.ate import Trajectory, read_tum_trajectory, write_tum_trajectory

    assert cli("eval", tiny_log, "--tum-out", tmp_path / "tum").exit_code == 0
    est_file = tmp_path / "tum" / "tiny.estimate.txt"
    own = json.loads(cli("eval", tiny_log, "--json").stdout)["ate"]["optimized"]
    r = cli("eval", tiny_log, "--gt", est_file, "--json")
    assert r.exit_code == 0, r.stderr
    ate = json.loads(r.stdout)["ate"]["optimized"]
    assert ate["n_pairs"] == own["n_pairs"] and ate["rmse_m"] < 1e-9 < own["rmse_m"]
    est = read_tum_trajectory(est_file)
    T = est.T_world_cam.copy()
    T[:, :3, 3] += np.array([0.0, 0.03, 0.04])
    shifted = tmp_path / "shifted.txt"
    write_tum_trajectory(shifted, Trajectory.from_poses(est.stamp_ns, T))
    r = cli("eval", tiny_log, "--gt", shifted, "--set", "ate.align=none", "--json")
    assert json.loads(r.stdout)["ate"]["optimized"]["rmse_m"] == pytest.approx(0.05, abs=1e-9)
    text = cli("eval", tiny_log, "--gt", shifted)
    assert text.exit_code == 0 and f"ground truth: {shifted}" in text.stdout
    missing = cli("eval", tiny_log, "--gt", tmp_path / "nope.txt")
    assert missing.exit_code == 1 and "nope.txt" in missing.stderr
