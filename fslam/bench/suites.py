"""Suite registry and result writing (Markdown table + JSON, with the machine they ran on)."""

from __future__ import annotations

import importlib
import inspect
import json
import os
import platform
import subprocess
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fslam import __version__
from fslam.errors import FslamError

if TYPE_CHECKING:
    from fslam.bench.executor import ExecutorSpec

__all__ = ["SUITES", "BenchError", "environment", "git_state", "run_suite", "suite_dir", "write_results"]

#: Suite name → "module:function"; the function takes (out_dir, quick, say) and returns the result dir.
SUITES: dict[str, str] = {
    "log": "fslam.bench.log_suite:run",
    "geometry": "fslam.bench.geometry_suite:run_geometry",
    "world": "fslam.bench.geometry_suite:run_world",
    "synthetic": "fslam.bench.eval_suite:synthetic",
    "quick": "fslam.bench.eval_suite:quick",
    "eval": "fslam.bench.eval_suite:evaluator",
    "mapper": "fslam.bench.mapper_suite:run",
}


class BenchError(FslamError):
    """A benchmark suite cannot run."""


def _git(args: list[str], cwd: Path) -> str | None:
    try:
        r = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=20, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return r.stdout if r.returncode == 0 else None


def git_state(path: Path | None = None) -> dict[str, Any] | None:
    """``{"commit": HEAD, "dirty": bool}`` of the git checkout holding ``path`` (default: fslam's code).

    ``dirty`` is true when tracked files differ from ``HEAD`` (untracked files do not count). None
    outside a git checkout or without git.
    """
    where = Path(path) if path is not None else Path(__file__).resolve().parent
    head = _git(["rev-parse", "HEAD"], where)
    if head is None:
        return None
    status = _git(["status", "--porcelain", "--untracked-files=no"], where)
    return {"commit": head.strip(), "dirty": bool(status and status.strip())}


def environment() -> dict[str, Any]:
    """The machine, library versions and git commit (when in a checkout) a result was measured with."""
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    import mcap
    import numpy
    import zstandard

    env: dict[str, Any] = {
        "fslam": __version__,
        "python": platform.python_version(),
        "cpu": cpu,
        "cores": os.cpu_count(),
        "numpy": numpy.__version__,
        "mcap": getattr(mcap, "__version__", "?"),
        "zstandard": zstandard.__version__,
    }
    git = git_state()
    if git is not None:
        env["git"] = git
    return env


def write_results(
    directory: Path,
    name: str,
    results: dict[str, Any],
    markdown: str,
    *,
    config: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``results.json`` and ``README.md`` of a suite into ``directory``.

    ``results.json`` holds ``suite``, ``environment`` (machine, versions, git commit and dirty flag),
    ``config`` (the settings the suite resolved and ran with, when given) and ``results``.
    """
    directory.mkdir(parents=True, exist_ok=True)
    payload: dict[str, Any] = {"suite": name, "environment": environment(), "results": results}
    if config is not None:
        payload["config"] = dict(config)
    (directory / "results.json").write_text(json.dumps(payload, indent=2, sort_keys=True) + "\n")
    env = payload["environment"]
    header = (
        f"# `fslam bench {name}`\n\n"
        f"Measured with fslam {env['fslam']}, Python {env['python']}, on {env['cpu']} ({env['cores']} cores). "
        "Absolute times on shared machines are noisy; compare ratios within one run.\n\n"
    )
    (directory / "README.md").write_text(header + markdown)
    return directory


def suite_dir(name: str, out_dir: Path) -> Path:
    """The directory a suite writes into: ``out_dir/<suite>`` (a suite TOML: its file stem)."""
    return Path(out_dir) / (name if name in SUITES else Path(name).stem)


def _check_overwrite(target: Path, *, force: bool, part: str) -> None:
    """Refuse to write into an existing non-empty results directory unless ``force``."""
    if force or not target.is_dir() or not any(target.iterdir()):
        return
    tracked = _git(["ls-files", "--", "."], target)
    what = (
        "committed results (tracked by git)" if tracked and tracked.strip() else "results of an earlier run"
    )
    if part == "speed":
        msg = (
            f"{target} holds {what}; --part speed rewrites its results.json in place (keeping part 1 and "
            "replacing the speed section), so it needs --force"
        )
    else:
        msg = (
            f"{target} holds {what} and would be overwritten; pass --force to replace them, or choose "
            "another --out (e.g. --out /tmp/bench)"
        )
    raise BenchError(msg)


def run_suite(
    name: str,
    out_dir: Path,
    *,
    quick: bool = False,
    say: Callable[[str], None] = lambda _s: None,
    progress: Callable[[int, int | None, str], None] | None = None,
    part: str = "all",
    force: bool = False,
    executor: ExecutorSpec | None = None,
) -> Path:
    """Run a suite (registered, or a suite TOML by name or path) and write its results under ``out_dir``.

    ``part`` selects a part of a suite that has parts (``mapper``: all, quality, speed; ``log``: all,
    bytes); other suites take only ``all``. ``executor`` (an :class:`~fslam.bench.executor.ExecutorSpec`) says where the jobs
    of the suites built on the harness run (TOML suites, ``synthetic``, ``quick``, ``mapper``).

    Raises:
        BenchError: ``out_dir/<suite>`` exists and is not empty (its results would be overwritten;
            ``--part speed`` always rewrites one) and ``force`` is not set, or the suite cannot run.
    """
    target = SUITES.get(name)
    fn: Callable[..., Any] | None = None
    params: Mapping[str, Any] = {}
    if target is not None:
        module, _, func = target.partition(":")
        fn = getattr(importlib.import_module(module), func)
        params = inspect.signature(fn).parameters
    if part != "all" and "part" not in params:
        raise BenchError(
            f"bench {Path(name).stem}: --part {part}: this suite has no parts (the mapper and log suites do)"
        )
    if fn is not None and executor is not None and "executor" not in params:
        from fslam.bench.executor import ExecutorSpec

        if executor != ExecutorSpec():
            raise BenchError(
                f"bench {name}: --executor / --address / --max-parallel are for the suites that run jobs "
                "(synthetic, quick, mapper and suite TOMLs), not for this one"
            )
    _check_overwrite(suite_dir(name, out_dir), force=force, part=part)
    if fn is None:
        from fslam.bench.harness import find_suite, run_toml_suite

        path = find_suite(name)
        return Path(
            run_toml_suite(
                path, out_dir / Path(name).stem, quick=quick, say=say, progress=progress, executor=executor
            )
        )
    kwargs: dict[str, Any] = {"quick": quick, "say": say}
    if progress is not None and "progress" in params:
        kwargs["progress"] = progress
    if "part" in params:
        kwargs["part"] = part
    if executor is not None and "executor" in params:
        kwargs["executor"] = executor
    return Path(fn(out_dir / name, **kwargs))
