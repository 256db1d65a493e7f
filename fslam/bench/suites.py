"""Suite registry and result writing (Markdown table + JSON, with the machine they ran on)."""

from __future__ import annotations

import importlib
import inspect
import json
import os
import platform
from collections.abc import Callable
from pathlib import Path
from typing import Any

from fslam import __version__
from fslam.errors import FslamError

__all__ = ["SUITES", "BenchError", "environment", "run_suite", "write_results"]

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


def environment() -> dict[str, Any]:
    """The machine and library versions a result was measured with."""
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

    return {
        "fslam": __version__,
        "python": platform.python_version(),
        "cpu": cpu,
        "cores": os.cpu_count(),
        "numpy": numpy.__version__,
        "mcap": getattr(mcap, "__version__", "?"),
        "zstandard": zstandard.__version__,
    }


def write_results(directory: Path, name: str, results: dict[str, Any], markdown: str) -> Path:
    """Write ``results.json`` and ``README.md`` of a suite into ``directory``."""
    directory.mkdir(parents=True, exist_ok=True)
    payload = {"suite": name, "environment": environment(), "results": results}
    (directory / "results.json").write_text(json.dumps(payload, indent=2, sort_keys=True) + "\n")
    env = payload["environment"]
    header = (
        f"# `fslam bench {name}`\n\n"
        f"Measured with fslam {env['fslam']}, Python {env['python']}, on {env['cpu']} ({env['cores']} cores). "
        "Absolute times on shared machines are noisy; compare ratios within one run.\n\n"
    )
    (directory / "README.md").write_text(header + markdown)
    return directory


def run_suite(
    name: str,
    out_dir: Path,
    *,
    quick: bool = False,
    say: Callable[[str], None] = lambda _s: None,
    progress: Callable[[int, int | None, str], None] | None = None,
    part: str = "all",
) -> Path:
    """Run a suite (registered, or a suite TOML by name or path) and write its results under ``out_dir``.

    ``part`` selects a part of a suite that has parts (``mapper``: all, quality, speed); other suites
    take only ``all``.
    """
    target = SUITES.get(name)
    fn_takes_part = False
    if target is not None:
        module, _, func = target.partition(":")
        fn_takes_part = "part" in inspect.signature(getattr(importlib.import_module(module), func)).parameters
    if part != "all" and not fn_takes_part:
        raise BenchError(f"bench {Path(name).stem}: --part {part} is for the mapper suite only")
    if target is None:
        from fslam.bench.harness import find_suite, run_toml_suite

        path = find_suite(name)
        return Path(run_toml_suite(path, out_dir / Path(name).stem, quick=quick, say=say, progress=progress))
    module, _, func = target.partition(":")
    fn = getattr(importlib.import_module(module), func)
    kwargs: dict[str, Any] = {"quick": quick, "say": say}
    if progress is not None and "progress" in inspect.signature(fn).parameters:
        kwargs["progress"] = progress
    if fn_takes_part:
        kwargs["part"] = part
    return Path(fn(out_dir / name, **kwargs))
