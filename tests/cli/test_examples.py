"""Every example in the CLI help runs: collected from each command's help, run on small fixture logs.

The examples' file names (``run.mcap``, ``replay.mcap`` ...) are made to exist, as fixture logs of a
tiny synthetic run, in a fresh working directory per example; output names are left free. Placeholder
ids are replaced with ids of the fixture run, recordings stop after a few frames (``--frames``), and a
``| less -S`` pager or an ``&& rerun run.rrd`` viewer after the fslam command is not run. Examples that
need a viewer or minutes of work are skipped, with the reason, by command (:data:`SKIPPED_COMMANDS`)
or option (:data:`SKIPPED_OPTIONS`).
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import typer
from typer.testing import CliRunner

from fslam.cli import app
from tests.conftest import shared_data

#: Commands whose examples are not run, with the reason.
SKIPPED_COMMANDS = {
    "bench": "benchmark suites take minutes to hours",
    "demo": "records and replays the 600-frame synthetic kitchen (minutes); `demo --tiny` is tested in test_cli.py",
}
#: Options that make an example not run, with the reason.
SKIPPED_OPTIONS = {
    "--serve": "--serve runs the web viewer until Ctrl-C",
    "--spawn": "--spawn opens the native viewer",
    "--address": "--address needs a running Ray cluster",
}
#: Commands after the fslam command of an example that are not run: a pager and the rerun viewer.
NOT_RUN_TAILS = {"less", "rerun"}
#: Options whose value is a file or folder the example writes.
OUTPUT_OPTIONS = {"-o", "--output", "--out", "--tum-out", "--view"}
#: Fixture logs that are overlays on run.mcap (which must then lie beside them).
OVERLAYS = ("replay.mcap", "ablation.mcap", "b.mcap")
RECORD_FRAMES = "3"
FIXTURE_FRAMES = "12"
HEADING = re.compile(r"\[bold\]Examples?\[/\]")


@dataclass(frozen=True)
class Example:
    """One example line of a command's help."""

    command: str
    line: str


def _commands(group: Any, prefix: str) -> Iterator[tuple[str, Any]]:
    for name, cmd in sorted(group.commands.items()):
        if getattr(cmd, "commands", None) is not None:
            yield from _commands(cmd, f"{prefix}{name} ")
        else:
            yield f"{prefix}{name}", cmd


def collect_examples() -> list[Example]:
    """The example lines under each command's ``[bold]Examples[/]`` (or ``Example``) heading."""
    root = typer.main.get_command(app)
    found: list[Example] = []
    for name, cmd in _commands(root, ""):
        lines = (cmd.help or "").splitlines()
        for i, line in enumerate(lines):
            if HEADING.search(line):
                for after in lines[i + 1 :]:
                    text = after.strip()
                    if text.startswith("fslam "):
                        found.append(Example(name, text))
                    elif text and not text.startswith("fslam "):
                        break
    return found


EXAMPLES = collect_examples()


@dataclass(frozen=True)
class Fixtures:
    """Fixture files by the name the examples use, and the ids that replace placeholders."""

    files: dict[str, Path]
    ids: dict[str, str]


def _invoke(*args: str | os.PathLike[str]) -> None:
    r = CliRunner().invoke(app, [str(a) for a in args], catch_exceptions=False)
    assert r.exit_code == 0, f"fixture `fslam {' '.join(map(str, args))}` failed: {r.stdout}{r.stderr}"


@pytest.fixture(scope="session")
def fixtures(tmp_path_factory: pytest.TempPathFactory) -> Fixtures:
    """A tiny synthetic run, its replays, a second seed, a truncated copy and TUM trajectories."""
    d = tmp_path_factory.mktemp("examples")
    run, seed1 = d / "run.mcap", d / "seed1.mcap"
    _invoke("record", "synthetic-tiny", "-o", run, "--frames", FIXTURE_FRAMES)
    _invoke("record", "synthetic-tiny", "-o", seed1, "--frames", FIXTURE_FRAMES, "--set", "run.seed=1")
    _invoke("replay", run, "-o", d / "replay.mcap")
    _invoke("replay", run, "wo-temporal-edge-posterior", "-o", d / "ablation.mcap")
    crashed = d / "crashed.mcap"
    data = run.read_bytes()
    crashed.write_bytes(data[: len(data) * 2 // 3])
    _invoke("eval", run, "--tum-out", d / "tum")
    _invoke("export", "graph", run, "-o", d / "graph.json")
    node = json.loads((d / "graph.json").read_text())["objects"][0]["node_id"]
    files = {
        "run.mcap": run,
        "replay.mcap": d / "replay.mcap",
        "ablation.mcap": d / "ablation.mcap",
        "seed0.mcap": run,
        "seed1.mcap": seed1,
        "a.mcap": run,
        "b.mcap": d / "replay.mcap",
        "crashed.mcap": crashed,
        "groundtruth.txt": d / "tum" / "run.groundtruth.txt",
        "estimate.txt": d / "tum" / "run.estimate.txt",
    }
    return Fixtures(files, {"U-000123-04": node, "42": "0"})


def _argv(example: Example, fx: Fixtures, cwd: Path) -> list[str]:
    """The fslam arguments of an example, its inputs placed in ``cwd``."""
    words = shlex.split(example.line)
    for sep in ("|", "&&"):
        if sep in words:
            tail = words[words.index(sep) + 1 :]
            assert tail and tail[0] in NOT_RUN_TAILS, f"{example.line!r}: only fslam commands can run here"
            words = words[: words.index(sep)]
    argv = words[1:]
    outputs = {argv[i + 1] for i, w in enumerate(argv[:-1]) if w in OUTPUT_OPTIONS}
    out: list[str] = []
    for w in argv:
        if w.startswith("tum:path/to/"):
            w = f"tum:{shared_data(w.removeprefix('tum:path/to/'))}"
        elif w in fx.ids and out[:1] == ["why"]:
            w = fx.ids[w]
        elif w not in outputs and Path(w).suffix in (".mcap", ".txt") and "/" not in w:
            assert w in fx.files, f"{example.line!r}: no fixture for the input {w}"
            shutil.copyfile(fx.files[w], cwd / w)
        out.append(w)
    if out[0] == "record":
        out += ["--frames", RECORD_FRAMES]
    return out


def skip_reason(example: Example) -> str | None:
    """Why an example is not run, or None when it runs."""
    words = shlex.split(example.line)
    if example.command.split()[0] in SKIPPED_COMMANDS:
        return SKIPPED_COMMANDS[example.command.split()[0]]
    return next((why for opt, why in SKIPPED_OPTIONS.items() if opt in words), None)


def test_examples_are_collected() -> None:
    """The commands have examples, and most of them run."""
    assert {e.command for e in EXAMPLES} >= {"record", "replay", "info", "diff", "why", "eval", "config"}
    skipped = [e for e in EXAMPLES if skip_reason(e) is not None]
    assert len(skipped) <= len(EXAMPLES) // 4, [e.line for e in skipped]


@pytest.mark.parametrize("example", EXAMPLES, ids=[e.line for e in EXAMPLES])
def test_example_runs(
    example: Example, fixtures: Fixtures, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The example exits as it implies: 0, or for ``diff`` 0 (identical) or 1 (different)."""
    reason = skip_reason(example)
    if reason is not None:
        pytest.skip(reason)
    monkeypatch.chdir(tmp_path)
    argv = _argv(example, fixtures, tmp_path)
    if any((tmp_path / name).exists() for name in OVERLAYS) and not (tmp_path / "run.mcap").exists():
        shutil.copyfile(fixtures.files["run.mcap"], tmp_path / "run.mcap")  # the overlays' parent
    r = CliRunner().invoke(app, argv, catch_exceptions=False)
    allowed = {0, 1} if argv[0] == "diff" else {0}
    assert r.exit_code in allowed, f"`fslam {' '.join(argv)}` exited {r.exit_code}: {r.stdout}{r.stderr}"
