"""``fslam bench`` refuses to overwrite results without --force; results.json records git and config."""

from __future__ import annotations

import json
import shutil
import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from fslam.bench.suites import SUITES, BenchError, git_state, run_suite, write_results
from tests.conftest import CliResult


def _fake_suite(out_dir: Path, *, quick: bool = False, say: Callable[[str], None] = print) -> Path:
    """A suite that writes at once (registered by the tests as ``fake``)."""
    return write_results(Path(out_dir), "fake", {"value": 1}, "table\n", config={"quick": quick})


@pytest.fixture()
def fake_suite(monkeypatch: pytest.MonkeyPatch) -> str:
    """Register :func:`_fake_suite` as ``fake``."""
    monkeypatch.setitem(SUITES, "fake", f"{__name__}:_fake_suite")
    return "fake"


def _git(cwd: Path, *args: str) -> None:
    subprocess.run(["git", *args], cwd=cwd, check=True, capture_output=True)


def test_existing_results_need_force(tmp_path: Path, fake_suite: str) -> None:
    """A fresh directory is written; a second run is refused until --force, and then overwrites."""
    path = run_suite(fake_suite, tmp_path)
    assert path == tmp_path / "fake" and (path / "results.json").is_file()
    (path / "results.json").write_text("{}")
    with pytest.raises(BenchError, match="--force") as exc:
        run_suite(fake_suite, tmp_path)
    assert "results of an earlier run" in str(exc.value)
    assert (path / "results.json").read_text() == "{}"  # untouched
    run_suite(fake_suite, tmp_path, force=True)
    payload = json.loads((path / "results.json").read_text())
    assert payload["results"] == {"value": 1} and payload["config"] == {"quick": False}
    (tmp_path / "empty" / "fake").mkdir(parents=True)
    run_suite(fake_suite, tmp_path / "empty")  # an empty directory is not a result


@pytest.mark.skipif(shutil.which("git") is None, reason="git is not installed")
def test_committed_results_are_named_and_commit_recorded(tmp_path: Path, fake_suite: str) -> None:
    """Results tracked by git are called committed; results.json records HEAD and the dirty flag."""
    repo = tmp_path / "repo"
    (repo / "results" / "fake").mkdir(parents=True)
    (repo / "results" / "fake" / "results.json").write_text("{}\n")
    _git(repo, "init", "-q")
    _git(repo, "add", ".")
    _git(repo, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "results")
    with pytest.raises(BenchError, match=r"committed results \(tracked by git\)"):
        run_suite(fake_suite, repo / "results")
    state = git_state(repo)
    assert state is not None and len(state["commit"]) == 40 and state["dirty"] is False
    (repo / "results" / "fake" / "results.json").write_text("changed\n")
    assert git_state(repo) == {"commit": state["commit"], "dirty": True}
    here: Any = git_state()
    run_suite(fake_suite, tmp_path / "out")
    env = json.loads((tmp_path / "out" / "fake" / "results.json").read_text())["environment"]
    if here is None:
        assert "git" not in env
    else:
        assert env["git"]["commit"] == here["commit"] and isinstance(env["git"]["dirty"], bool)


def test_part_speed_needs_force(tmp_path: Path) -> None:
    """--part speed rewrites the mapper's results.json in place, so an existing one needs --force."""
    (tmp_path / "mapper").mkdir()
    (tmp_path / "mapper" / "results.json").write_text("{}")
    with pytest.raises(BenchError, match=r"--part speed rewrites its results\.json in place"):
        run_suite("mapper", tmp_path, part="speed")


def test_cli_refuses_without_force(tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    """The CLI turns the refusal into exit 1 with the reason and the way out."""
    (tmp_path / "log").mkdir()
    (tmp_path / "log" / "README.md").write_text("old\n")
    r = cli("bench", "log", "--out", tmp_path)
    assert r.exit_code == 1 and "--force" in r.stderr and str(tmp_path / "log") in r.stderr
    assert (tmp_path / "log" / "README.md").read_text() == "old\n"


def test_gitignore_covers_user_outputs() -> None:
    """Logs, rerun recordings and run folders are ignored, and no committed file is."""
    repo = Path(__file__).resolve().parents[2]
    if shutil.which("git") is None or not (repo / ".git").exists():
        pytest.skip("not a git checkout")
    r = subprocess.run(
        ["git", "check-ignore", "--no-index", "run.mcap", "sub/x.rrd", "runs/a", "logs/b"],
        cwd=repo,
        capture_output=True,
        text=True,
        check=False,
    )
    assert r.stdout.split() == ["run.mcap", "sub/x.rrd", "runs/a", "logs/b"]
    tracked = subprocess.run(
        ["git", "ls-files", "-i", "-c", "--exclude-standard"],
        cwd=repo,
        capture_output=True,
        text=True,
        check=False,
    )
    assert tracked.stdout == ""
