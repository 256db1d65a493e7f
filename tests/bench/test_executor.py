"""The executor seam: the local executor's results and counts, its settings, and Ray missing.

The module imports little at the top: the pool's spawned workers import it to run :func:`_job`.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

from fslam.bench.executor import (
    CLUSTER_INSTALL,
    ExecutorError,
    ExecutorKind,
    ExecutorSpec,
    ExecutorUnavailableError,
    JobCounts,
    LocalExecutor,
    ensure_available,
    open_executor,
)

if TYPE_CHECKING:
    from tests.conftest import CliResult


def _job(task: dict[str, Any]) -> dict[str, Any]:
    if task["what"] == "raise":
        raise RuntimeError(f"job {task['i']} raised")
    return {"status": task["what"], "square": task["i"] * task["i"]}


@pytest.mark.parametrize("workers", [1, 2])
def test_local_executor_returns_results_and_counts_failures(workers: int) -> None:
    """Results come back per future; a raised job and a ``status = failed`` job both count as failed."""
    seen: list[JobCounts] = []
    ex = LocalExecutor(workers, on_counts=seen.append)
    whats = ["ok", "failed", "raise", "ok", "ok"]
    try:
        futs = [ex.submit(_job, {"i": i, "what": w}) for i, w in enumerate(whats)]
        outcomes = []
        for f in futs:
            exc = f.exception(timeout=120)
            outcomes.append(str(exc) if exc else f.result()["square"])
    finally:
        ex.shutdown(wait=True)
    assert outcomes == [0, 1, "job 2 raised", 9, 16]
    final = ex.counts()
    assert final == JobCounts(submitted=5, running=0, completed=5, failed=2)
    assert seen[-1] == final
    assert all(c.running <= workers for c in seen)
    assert max(c.running for c in seen) >= 1


def test_open_executor_default_is_local_with_the_callers_workers() -> None:
    """No spec: the local pool with the caller's worker count; ``max_parallel`` replaces it."""
    a = open_executor(None, 1)
    b = open_executor(ExecutorSpec(max_parallel=3), 1)
    try:
        assert isinstance(a, LocalExecutor) and a.parallel == 1
        assert isinstance(b, LocalExecutor) and b.parallel == 3
    finally:
        a.shutdown()
        b.shutdown()


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"address": "auto"}, "--address is for --executor ray"),
        ({"dashboard": True}, "--dashboard is for --executor ray"),
        ({"max_parallel": -1}, "--max-parallel must be"),
        ({"kind": ExecutorKind.RAY, "address": "auto", "dashboard": True}, "head node"),
    ],
)
def test_spec_rejects_settings_it_cannot_use(kwargs: dict[str, Any], needle: str) -> None:
    """Each bad combination is an error naming the option."""
    with pytest.raises(ExecutorError, match=needle):
        ExecutorSpec(**kwargs)


def test_without_ray_the_error_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    """``import ray`` failing (as without the extra): one clear error naming ``.[cluster]``."""
    monkeypatch.setitem(sys.modules, "ray", None)
    ensure_available(ExecutorSpec())  # the local executor needs nothing
    with pytest.raises(ExecutorUnavailableError) as info:
        ensure_available(ExecutorSpec(kind=ExecutorKind.RAY))
    assert CLUSTER_INSTALL in str(info.value)
    with pytest.raises(ExecutorUnavailableError):
        open_executor(ExecutorSpec(kind=ExecutorKind.RAY), 2)


@pytest.mark.parametrize("command", ["sweep", "bench"])
def test_cli_without_ray_exits_2_with_one_line(
    command: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, cli: Callable[..., CliResult]
) -> None:
    """``--executor ray`` without Ray: exit 2, one line on stderr naming the extra, nothing written."""
    monkeypatch.setitem(sys.modules, "ray", None)
    out = tmp_path / "out"
    if command == "sweep":
        args = ["sweep", tmp_path / "a.mcap", "--recipes", "r1.toml", "r2.toml", "--out", out]
    else:
        args = ["bench", "quick", "--out", out]
    r = cli(*args, "--executor", "ray")
    assert r.exit_code == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1
    assert 'pip install -e ".[cluster]"' in lines[0]
    assert not out.exists() or not any(out.rglob("*.json"))


def test_cli_unknown_executor_is_a_usage_error(tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    """``--executor spark``: exit 2 naming the choices."""
    r = cli(
        "sweep", tmp_path / "a.mcap", "--recipes", "r.toml", "--out", tmp_path / "o", "--executor", "spark"
    )
    assert r.exit_code == 2
    assert "local or ray" in r.stderr


def test_bench_suites_without_jobs_refuse_executor_options(
    tmp_path: Path, cli: Callable[..., CliResult]
) -> None:
    """``fslam bench log --max-parallel 3``: the log suite runs no jobs, so the option is an error naming it."""
    r = cli("bench", "log", "--out", tmp_path, "--max-parallel", "3")
    assert r.exit_code == 1
    assert "--max-parallel" in r.stderr and "not for this one" in r.stderr
    assert not (tmp_path / "log").exists()


def test_recipes_take_several_values() -> None:
    """``--recipes A B`` spreads to one option per value, up to the next option or a ``.mcap`` log."""
    from fslam.cli import _spread_greedy

    assert _spread_greedy(["a.mcap", "--recipes", "r1.toml", "r2", "--out", "o"], ("--recipes", "-r")) == [
        "a.mcap",
        "--recipes",
        "r1.toml",
        "--recipes",
        "r2",
        "--out",
        "o",
    ]
    assert _spread_greedy(["-r", "r1", "r2", "b.mcap", "--set", "k=v"], ("--recipes", "-r")) == [
        "--recipes",
        "r1",
        "--recipes",
        "r2",
        "b.mcap",
        "--set",
        "k=v",
    ]
    assert _spread_greedy(["--recipes=r1", "r2", "--", "-odd.mcap"], ("--recipes", "-r")) == [
        "--recipes=r1",
        "--recipes",
        "r2",
        "--",
        "-odd.mcap",
    ]
