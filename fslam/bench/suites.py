"""Suite registry and result writing (Markdown table + JSON, with the machine they ran on)."""

from __future__ import annotations

import importlib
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
    name: str, out_dir: Path, *, quick: bool = False, say: Callable[[str], None] = lambda _s: None
) -> Path:
    """Run a suite and write its results under ``out_dir/<name>/``."""
    target = SUITES.get(name)
    if target is None:
        raise BenchError(f"unknown benchmark suite {name!r}; known: {', '.join(sorted(SUITES))}")
    module, _, func = target.partition(":")
    fn = getattr(importlib.import_module(module), func)
    return Path(fn(out_dir / name, quick=quick, say=say))
