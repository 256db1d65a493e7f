"""Record the toy pipeline, replay from every stage, diff; change a later stage and find the first frame."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from fslam.diff import diff_logs
from fslam.log import open_log
from fslam.pipeline import replay
from tests.conftest import CliResult, record_toy, sha256
from tests.pipeline.toy import PIPELINE

STAGES = [s.name for s in PIPELINE.stages]


@pytest.mark.parametrize("stage", STAGES)
def test_replay_from_each_stage_is_byte_identical(
    tmp_path: Path, toy_log: Path, stage: str, cli: Callable[..., CliResult]
) -> None:
    """Every recomputed channel equals the recorded one byte for byte; diff says identical (exit 0)."""
    before = sha256(toy_log)
    out = tmp_path / f"from-{stage}.mcap"
    r = cli("replay", toy_log, "--from", stage, "-o", out)
    assert r.exit_code == 0, r.stderr
    rec, rep = open_log(toy_log), open_log(out)
    recomputed = STAGES[STAGES.index(stage) :]
    # The overlay holds only the recomputed stages' channels, each byte-identical to the recording.
    own = {c.topic for c in rep.files[0].channel_infos()}
    assert {t.split("/")[1] for t in own} == set(recomputed)
    for topic in own - {f"/{s}/timing" for s in recomputed}:
        a = [(m.sequence, m.log_time, m.data) for m in rec.iter_raw([topic])]
        b = [(m.sequence, m.log_time, m.data) for m in rep.files[0].iter_raw([topic])]
        assert a == b and a, topic
    d = cli("diff", toy_log, out)
    assert d.exit_code == 0 and d.stdout.startswith("identical"), d.stdout
    assert sha256(toy_log) == before


def test_standalone_replay_is_a_full_copy(tmp_path: Path, toy_log: Path) -> None:
    """--standalone holds every channel itself and diffs identical."""
    out = tmp_path / "full.mcap"
    replay(toy_log, out=out, from_stage="beta", standalone=True)
    log = open_log(out)
    assert len(log.files) == 1 and not log.run_info.overlay
    assert diff_logs(open_log(toy_log), log).identical


def _first_flip(tags_totals: list[float], old: float, new: float) -> int:
    for i, t in enumerate(tags_totals):
        if (t > old) != (t > new):
            return i
    raise AssertionError("thresholds never disagree")


def test_changing_a_later_stage_reports_the_first_differing_frame(
    tmp_path: Path, toy_log: Path, cli: Callable[..., CliResult]
) -> None:
    """Raising gamma's threshold changes /gamma/decision first at the frame where beta's sum lies between."""
    totals = [t.scores[0] for t in open_log(toy_log).read_topic("/beta/tags")]
    new = float(np.median(totals))
    expected = _first_flip(totals, 1.0, new)
    out = tmp_path / "thr.mcap"
    assert (
        cli("replay", toy_log, "--from", "gamma", "--set", f"gamma.threshold={new}", "-o", out).exit_code == 0
    )
    r = cli("diff", toy_log, out, "--json")
    assert r.exit_code == 1
    res = json.loads(r.stdout)
    differing = {c["topic"]: c for c in res["channels"] if c["status"] != "identical"}
    assert set(differing) == {"/gamma/decision"}
    assert differing["/gamma/decision"]["first_frame"] == expected
    assert res["first_frame"] == expected


def test_feedback_change_reaches_earlier_stages_at_the_apply_frame(tmp_path: Path, toy_log: Path) -> None:
    """A changed correction delay (gamma → alpha feedback) first changes alpha at the new apply frame."""
    out = tmp_path / "delay.mcap"
    # beta asks the oracle about new totals from frame 8 on: fill serves them live.
    replay(toy_log, out=out, from_stage="alpha", sets=["gamma.delay=4", 'cassette.mode="fill"'])
    res = diff_logs(open_log(toy_log), open_log(out))
    first = {c.topic: c.first_frame for c in res.differing()}
    # The first correction is emitted at frame 6 (every=7); it applied at 6+2 and now at 6+4.
    assert first["/alpha/result"] == 8
    assert first["/gamma/correction"] == 6
    assert first["/beta/tags"] == 8
    assert first["/alpha/T_world_cam"] == 8
    assert "/sensor/rgb" not in first


def test_replay_is_deterministic_down_to_the_file_bytes(tmp_path: Path) -> None:
    """Same log and config, same output bytes (with wall-clock timing channels off)."""
    a = record_toy(tmp_path / "a.mcap", ["log.write_timing=false"])
    b = record_toy(tmp_path / "b.mcap", ["log.write_timing=false"])
    assert sha256(a) == sha256(b)
    ra, rb = tmp_path / "ra.mcap", tmp_path / "rb.mcap"
    replay(a, out=ra, from_stage="alpha")
    replay(a, out=rb, from_stage="alpha")
    assert sha256(ra) == sha256(rb)


def test_seed_changes_the_randomness(tmp_path: Path, toy_log: Path) -> None:
    """A different root seed gives different stage outputs (the generators are really used)."""
    other = record_toy(tmp_path / "seed1.mcap", ["run.seed=1"])
    res = diff_logs(open_log(toy_log), open_log(other))
    assert "/alpha/result" in {c.topic for c in res.differing()}
    assert res.first_frame == 0


def test_cassette_miss_names_stage_frame_and_key(
    tmp_path: Path, toy_log: Path, cli: Callable[..., CliResult]
) -> None:
    """A replay whose oracle request differs from the recorded one fails with one line, exit 1."""
    out = tmp_path / "miss.mcap"
    r = cli("replay", toy_log, "--from", "beta", "--set", 'beta.prompt="other"', "-o", out)
    assert r.exit_code == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr
    assert "stage 'beta'" in lines[0] and "frame 0" in lines[0] and "cassette miss" in lines[0]
    assert "key " in lines[0] and "the log has no such request" in lines[0]


def test_cassette_fill_calls_live_only_on_misses(tmp_path: Path, toy_log: Path) -> None:
    """--cassette fill replays what exists and records new requests; the result is itself replayable."""
    out = tmp_path / "fill.mcap"
    replay(toy_log, out=out, from_stage="beta", sets=['beta.prompt="other"', 'cassette.mode="fill"'])
    again = tmp_path / "again.mcap"
    replay(out, out=again, from_stage="beta")
    assert diff_logs(open_log(out), open_log(again)).identical


def test_recipe_with_misspelled_key(tmp_path: Path, toy_log: Path, cli: Callable[..., CliResult]) -> None:
    """A recipe key typo is one line naming the file and the closest key; nothing is written."""
    recipe = tmp_path / "typo.toml"
    recipe.write_text("[gamma]\ntreshold = 2.0\n")
    out = tmp_path / "never.mcap"
    r = cli("replay", toy_log, recipe, "-o", out)
    assert r.exit_code == 1
    assert (
        "typo.toml" in r.stderr
        and "gamma.treshold" in r.stderr
        and "did you mean 'gamma.threshold'" in r.stderr
    )
    assert len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()
    r = cli("replay", toy_log, "--set", "gamma.every=seven", "-o", out)
    assert r.exit_code == 1 and "gamma.every" in r.stderr and "integer" in r.stderr
    assert not out.exists()


def test_changing_a_stage_that_is_not_recomputed_is_refused(
    tmp_path: Path, toy_log: Path, cli: Callable[..., CliResult]
) -> None:
    """--set alpha.* while replaying from gamma would silently do nothing; it is an error instead."""
    r = cli("replay", toy_log, "--from", "gamma", "--set", "alpha.noise_m=0.5", "-o", tmp_path / "x.mcap")
    assert r.exit_code == 1 and "alpha.noise_m" in r.stderr and "not recomputed" in r.stderr


def test_overlay_parent_changed_or_missing(tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    """An overlay whose parent was modified or removed is refused with the parent named."""
    parent = record_toy(tmp_path / "p.mcap")
    ov = tmp_path / "ov.mcap"
    replay(parent, out=ov, from_stage="gamma")
    assert cli("info", ov).exit_code == 0
    moved = tmp_path / "elsewhere.mcap"
    parent.rename(moved)
    r = cli("info", ov)
    assert r.exit_code == 1 and "p.mcap" in r.stderr and "missing" in r.stderr
    moved.rename(parent)
    with open(parent, "ab") as f:
        f.write(b"x")
    r = cli("info", ov)
    assert r.exit_code == 1 and "has changed" in r.stderr


def test_overlay_chains_resolve(tmp_path: Path, toy_log: Path, cli: Callable[..., CliResult]) -> None:
    """A replay of a replay reads through two overlays; info shows the chain."""
    first = tmp_path / "1.mcap"
    second = tmp_path / "2.mcap"
    replay(toy_log, out=first, from_stage="beta")
    replay(first, out=second, from_stage="gamma", sets=["gamma.threshold=0.5"])
    log = open_log(second)
    assert [lf.path.name for lf in log.files] == ["2.mcap", "1.mcap", toy_log.name]
    r = cli("info", second)
    assert "overlay chain" in r.stdout and "1.mcap" in r.stdout
    res = diff_logs(open_log(first), log)
    assert {c.topic for c in res.differing()} == {"/gamma/decision"}
