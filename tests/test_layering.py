"""One-way layering: algorithm packages never depend on the runner (fslam.pipeline) or the CLI (fslam.cli).

DESIGN.md: dependencies flow ``msgs ← log ← stage packages ← pipeline ← cli``. The packages below the
runner are the message and log layers, the geometry and graph models, the sources, the algorithm of every
stage, the evaluator, and the log tools that read logs only (diff, inspect, viz), together with the
shared top-level modules (errors, config, the external-call interface). The runner, the CLI, the demo
and the benchmark harness (``fslam.bench``, which runs pipelines) are above it.

Two checks: a fresh interpreter imports every module of those packages and must not load the runner or
the CLI (with the import chain in the failure message), and an AST scan finds no import of them anywhere
in those packages' source, ``TYPE_CHECKING`` blocks and function-level imports included. A third check
keeps OpenFunGraph's 15 element labels defined once.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

import fslam

ROOT = Path(fslam.__file__).resolve().parent

#: Packages below the runner (DESIGN.md "Layout" and the one-way dependency rule).
ALGORITHM_PACKAGES = (
    "fslam.msgs",
    "fslam.log",
    "fslam.geom",
    "fslam.graph",
    "fslam.sources",
    "fslam.track",
    "fslam.perceive",
    "fslam.lift",
    "fslam.map",
    "fslam.loop",
    "fslam.optimize",
    "fslam.eval",
    "fslam.diff",
    "fslam.inspect",
    "fslam.viz",
)
#: Shared top-level modules that every layer may import.
SHARED_MODULES = ("fslam.errors", "fslam.config", "fslam.external")
#: What those may never load.
FORBIDDEN = ("fslam.pipeline", "fslam.cli")

_PROBE = r"""
import importlib, importlib.abc, json, pkgutil, sys, traceback

packages, shared, forbidden = json.loads(sys.argv[1])
found = {}
errors = {}
current = [""]


class Watch(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        top = next((f for f in forbidden if name == f or name.startswith(f + ".")), None)
        if top is not None and top not in found:
            chain = [
                fr.f_globals.get("__name__", "?")
                for fr, _ in traceback.walk_stack(None)
                if fr.f_code.co_name == "<module>"
            ]
            found[top] = {"while_importing": current[0], "chain": [*reversed(chain), name]}
        return None


sys.meta_path.insert(0, Watch())
names = list(shared)
for pkg in packages:
    current[0] = pkg
    mod = importlib.import_module(pkg)
    names.append(pkg)
    names.extend(info.name for info in pkgutil.walk_packages(mod.__path__, pkg + "."))
for name in names:
    current[0] = name
    try:
        importlib.import_module(name)
    except Exception as exc:
        errors[name] = repr(exc)
loaded = sorted(m for m in sys.modules if any(m == f or m.startswith(f + ".") for f in forbidden))
print(json.dumps({"modules": len(names), "loaded": loaded, "found": found, "errors": errors}))
"""


def test_algorithm_packages_do_not_load_the_runner_or_the_cli() -> None:
    """A fresh interpreter that imports every module of the algorithm packages loads no runner, no CLI."""
    args = json.dumps([ALGORITHM_PACKAGES, SHARED_MODULES, FORBIDDEN])
    proc = subprocess.run(
        [sys.executable, "-c", _PROBE, args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT.parent,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["modules"] > len(ALGORITHM_PACKAGES)  # the walk found the submodules
    assert not report["errors"], f"modules that fail to import: {report['errors']}"
    chains = {
        top: f"{info['while_importing']}: " + " -> ".join(info["chain"])
        for top, info in report["found"].items()
    }
    assert report["loaded"] == [], f"loaded {report['loaded']}; import chains: {chains}"


def _bad(name: str) -> bool:
    return any(name == f or name.startswith(f + ".") for f in FORBIDDEN)


def _forbidden_imports(path: Path, root: Path = ROOT) -> list[tuple[int, str]]:
    """``(line, module)`` of every import of a forbidden module anywhere in a source file under ``root``."""
    package = ".".join(path.relative_to(root.parent).parts[:-1])  # the package holding the file
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                anchor = parts[: len(parts) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            names = [base, *(f"{base}.{a.name}" for a in node.names)]
        elif (
            isinstance(node, ast.Call)
            and (getattr(node.func, "attr", None) or getattr(node.func, "id", None))
            in {"import_module", "__import__"}
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            names = [node.args[0].value]
        hits = [n for n in names if _bad(n)]
        if hits:
            out.append((node.lineno, hits[0]))
    return sorted(out)


@pytest.mark.parametrize("package", ALGORITHM_PACKAGES + SHARED_MODULES)
def test_no_algorithm_module_imports_the_runner_or_the_cli(package: str) -> None:
    """No import of fslam.pipeline / fslam.cli in the source, TYPE_CHECKING and lazy imports included."""
    base = ROOT.joinpath(*package.split(".")[1:])
    files = sorted(base.rglob("*.py")) if base.is_dir() else [base.with_suffix(".py")]
    assert files and all(f.is_file() for f in files)
    offenders = [
        f"{f.relative_to(ROOT.parent)}:{line}: {name}" for f in files for line, name in _forbidden_imports(f)
    ]
    assert offenders == []


def test_the_scan_sees_every_import_form(tmp_path: Path) -> None:
    """The AST scan catches plain, from, relative, TYPE_CHECKING, lazy and import_module forms."""
    lines = [
        "from __future__ import annotations",  # 1
        "from typing import TYPE_CHECKING",  # 2
        "import fslam.pipeline",  # 3
        "from fslam import cli",  # 4
        "from ..pipeline.stage import StageContext",  # 5
        "if TYPE_CHECKING:",  # 6
        "    from fslam.pipeline.cassette import Cassette",  # 7
        "def f():",  # 8
        "    import importlib",  # 9
        "    importlib.import_module('fslam.cli')",  # 10
        "    from fslam.pipeline import runner",  # 11
        "import fslam.pipelines_elsewhere",  # 12: a different module
        "from . import pipeline",  # 13: fslam.perceive.pipeline, not the runner
        "from fslam.perceive import cli_like",  # 14
    ]
    probe = tmp_path / "fslam" / "perceive" / "probe.py"
    probe.parent.mkdir(parents=True)
    probe.write_text("\n".join(lines))
    assert [line for line, _ in _forbidden_imports(probe, tmp_path / "fslam")] == [3, 4, 5, 7, 10, 11]


# --------------------------------------------------------------------------------------------------
# OpenFunGraph's 15 element labels: one definition


def _element_label_literals(labels: frozenset[str]) -> list[str]:
    """``file:line`` of every tuple / list / set literal in fslam holding most of the element labels."""
    out = []
    for path in sorted(ROOT.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
                strings = {
                    e.value for e in node.elts if isinstance(e, ast.Constant) and isinstance(e.value, str)
                }
                if len(strings & labels) >= 10:
                    out.append(f"{path.relative_to(ROOT.parent)}:{node.lineno}")
    return out


def test_element_labels_are_defined_once() -> None:
    """One literal holds the labels (fslam.graph.annotations); the evaluator and the synthetic world use it."""
    from fslam.eval.profiles import ELEMENT_LABELS as EVAL_LABELS
    from fslam.eval.profiles import EvalConfig
    from fslam.graph.annotations import ELEMENT_LABELS
    from fslam.sources.synthetic.vocab import INTERACTION_ELEMENT_LABELS

    assert len(ELEMENT_LABELS) == len(set(ELEMENT_LABELS)) == 15
    assert {"foucet / handle", "switch panel / electric outlet", "remote"} <= set(ELEMENT_LABELS)
    sites = _element_label_literals(frozenset(ELEMENT_LABELS))
    assert [site.rsplit(":", 1)[0] for site in sites] == ["fslam/graph/annotations.py"]
    assert EVAL_LABELS is ELEMENT_LABELS and INTERACTION_ELEMENT_LABELS is ELEMENT_LABELS
    cfg = EvalConfig()
    assert cfg.openfungraph.element_labels == ELEMENT_LABELS == cfg.hhofg.element_labels
