"""The CLI says what really ran: simulated back ends, unimplemented ones, depth-less sources, full keys."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from fslam.log.runinfo import RunInfo, StageMode, StageRun
from tests.conftest import SHARED_DATA_ENV, CliResult, shared_data

SIMULATED = "perceive (live; simulated tagger, LLM, segmenter)"


def test_record_and_info_name_the_simulated_back_ends(tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    """record's summary and info list the simulated back ends per stage; a replay keeps them."""
    run = tmp_path / "run.mcap"
    r = cli("record", "synthetic-tiny", "-o", run, "--frames", "3")
    assert r.exit_code == 0 and SIMULATED in r.stdout, r.stdout
    info = cli("info", run)
    assert info.exit_code == 0 and SIMULATED in info.stdout and "track (live)," in info.stdout
    data = json.loads(cli("info", run, "--json").stdout)
    assert data["simulated"] == {"perceive": ["tagger", "LLM", "segmenter"]}
    rep = cli("replay", run, "--from", "perceive", "-o", tmp_path / "rep.mcap")
    assert rep.exit_code == 0
    out = cli("info", tmp_path / "rep.mcap").stdout
    assert "perceive (replayed; simulated tagger, LLM, segmenter)" in out


def test_logs_without_simulated_back_ends_display_as_before(
    toy_log: Path, cli: Callable[..., CliResult]
) -> None:
    """A stage record without the field (older logs) parses to no simulated back ends."""
    info = RunInfo("0", "record", "p", {}, 0, {}, (StageRun("perceive", StageMode.LIVE),), {})
    meta = info.to_metadata()
    assert json.loads(meta["stages"]) == [{"name": "perceive", "mode": "live"}]
    assert RunInfo.from_metadata(meta, path="x").stages[0].simulated == ()
    r = cli("info", toy_log)
    assert "stages: source (live), alpha (live), beta (live), gamma (live)" in r.stdout


@pytest.mark.parametrize(
    ("setting", "needle"),
    [
        ('perceive.tagger="ram++"', "perceive.tagger = ram++: not implemented in this build"),
        ('track.backbone="mast3r"', "track.backbone = mast3r: not implemented in this build"),
    ],
)
def test_unimplemented_back_ends_say_so(
    tmp_path: Path, cli: Callable[..., CliResult], setting: str, needle: str
) -> None:
    """RAM++ and MASt3R are refused as not implemented (not "install ..."), naming what works."""
    out = tmp_path / "x.mcap"
    r = cli("record", "synthetic-tiny", "-o", out, "--set", setting)
    assert r.exit_code == 1 and needle in r.stderr, r.stderr
    assert "= simulated" in r.stderr or "ground_truth" in r.stderr
    assert not out.exists()


def test_a_source_without_depth_fails_before_the_log_is_created(
    tmp_path: Path, cli: Callable[..., CliResult]
) -> None:
    """An RGB-only folder is refused with what would work, and leaves no log blocking ``-o``."""
    folder = tmp_path / "imgs"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for i in range(3):
        Image.fromarray(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)).save(folder / f"{i:03d}.png")
    out = tmp_path / "x.mcap"
    r = cli("record", f"images:{folder}", "-o", out)
    assert r.exit_code == 1 and "has no depth" in r.stderr and "tum:<folder>" in r.stderr, r.stderr
    assert "source.reader.depth_dir" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_range_error_names_the_full_dotted_key(tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    """An out-of-range nested key set with --set is named by its full dotted key."""
    out = tmp_path / "x.mcap"
    r = cli("record", "synthetic-tiny", "-o", out, "--set", "track.ground_truth.kf_trans_m=-1")
    assert r.exit_code == 1
    assert "'track.ground_truth.kf_trans_m' must be >= 0.0, got -1.0" in r.stderr, r.stderr
    assert not out.exists()


def test_replay_from_help_says_what_happens(
    toy_log: Path, cli: Callable[..., CliResult], tmp_path: Path
) -> None:
    """--from defaults to map when the pipeline has it, else to its first stage (as the help says)."""
    h = cli("replay", "--help").stdout
    h = " ".join("".join(" " if c in "│╭╮╰╯─" else c for c in h).split())  # unwrap the option table
    assert "else map when the pipeline has it, else its first stage" in h, h
    r = cli("replay", toy_log, "-o", tmp_path / "r.mcap")
    assert r.exit_code == 0 and "(alpha, beta, gamma recomputed)" in r.stdout, r.stdout


def test_shared_data_is_found_through_the_environment(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """FSLAM_SHARED_DATA names the shared data folder; a missing dataset skips with both places."""
    (tmp_path / "some_set").mkdir()
    monkeypatch.setenv(SHARED_DATA_ENV, str(tmp_path))
    assert shared_data("some_set") == tmp_path / "some_set"
    with pytest.raises(pytest.skip.Exception, match=rf"{SHARED_DATA_ENV}") as exc:
        shared_data("no_such_set")
    assert str(tmp_path / "no_such_set") in str(exc.value)
