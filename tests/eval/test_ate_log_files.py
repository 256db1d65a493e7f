"""ICL-NUIM / Open3D ``.log`` ground truth in ``fslam ate`` and ``fslam eval --gt``: stamps by frame index."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from fslam.geom.trajectory import Trajectory, write_tum_trajectory
from tests.conftest import CliResult
from tests.geom.test_trajectory import POSES, write_log

FRAMES = 6


def _log_text(poses: list[np.ndarray]) -> str:
    """A .log file of ``poses`` (frame k = the k-th pose)."""
    blocks = []
    for k, T in enumerate(poses):
        rows = [" ".join(repr(float(v)) for v in row) for row in T]
        blocks.append("\n".join([f"{k} {k} {k + 1}", *rows]))
    return "\n".join(blocks) + "\n"


def test_ate_against_a_log_file(tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    """Frame k of a .log is at k / --gt-fps: an estimate on those stamps is ATE 0, a shifted one its shift."""
    gt = write_log(tmp_path / "gt.log")
    stamps = np.array([0, 33_333_333, 66_666_667], dtype=np.int64)
    est = tmp_path / "est.txt"
    write_tum_trajectory(est, Trajectory.from_poses(stamps, np.stack(POSES)))
    r = cli("ate", gt, est, "--align", "none", "--json")
    assert r.exit_code == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["n_pairs"] == 3 and out["rmse_m"] == 0.0
    shifted = np.stack(POSES)
    shifted[:, :3, 3] += [0.0, 0.3, 0.4]
    write_tum_trajectory(est, Trajectory.from_poses(stamps, shifted))
    out = json.loads(cli("ate", gt, est, "--align", "none", "--json").stdout)
    assert out["rmse_m"] == pytest.approx(0.5, abs=1e-12)
    # at 10 Hz, frames 1 and 2 are 0.1 s and 0.2 s: no estimated stamp is within 0.01 s of them
    slow = json.loads(cli("ate", gt, est, "--align", "none", "--gt-fps", "10", "--json").stdout)
    assert slow["n_pairs"] == 1
    as_txt = tmp_path / "gt.txt"
    as_txt.write_text(gt.read_text())
    bad = cli("ate", as_txt, est)
    assert bad.exit_code == 1 and "gt.txt:1: expected 8 values" in bad.stderr
    assert json.loads(cli("ate", as_txt, est, "--gt-format", "log", "--json").stdout)["n_pairs"] == 3
    wrong = cli("ate", gt, est, "--gt-format", "kitti")
    assert wrong.exit_code == 2 and "expected auto, tum or log" in wrong.stderr


@pytest.fixture(scope="module")
def tiny_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``fslam record synthetic-tiny`` with a few frames (30 fps stamps, ground truth on every frame)."""
    from typer.testing import CliRunner

    from fslam.cli import app

    path = tmp_path_factory.mktemp("tiny") / "tiny.mcap"
    r = CliRunner().invoke(app, ["record", "synthetic-tiny", "-o", str(path), "--frames", str(FRAMES)])
    assert r.exit_code == 0, r.stderr
    return path


def test_eval_with_a_log_file_pairs_by_frame(
    tiny_log: Path, tmp_path: Path, cli: Callable[..., CliResult]
) -> None:
    """``eval --gt X.log``: frame k takes the log's frame k stamp, so the log's own GT as .log gives the same ATE."""
    from fslam.log import open_log

    frames = open_log(tiny_log).read_topic("/sensor")
    assert [f.frame for f in frames] == list(range(FRAMES))
    own_gt = [f.T_world_cam_gt for f in frames]
    gt = tmp_path / "own.log"
    gt.write_text(_log_text(own_gt))
    own = json.loads(cli("eval", tiny_log, "--json").stdout)["ate"]["optimized"]
    r = cli("eval", tiny_log, "--gt", gt, "--json")
    assert r.exit_code == 0, r.stderr
    via_log = json.loads(r.stdout)["ate"]["optimized"]
    assert via_log["n_pairs"] == own["n_pairs"] > 0
    assert via_log["rmse_m"] == pytest.approx(own["rmse_m"], abs=1e-12)
    beyond = tmp_path / "beyond.log"
    beyond.write_text(_log_text([*own_gt, own_gt[-1]]))
    r = cli("eval", tiny_log, "--gt", beyond)
    assert r.exit_code == 1 and f"frame index {FRAMES} is beyond the {FRAMES} frames" in r.stderr
