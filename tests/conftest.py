"""Shared fixtures: the toy pipeline's recorded log, the CLI runner, the shared data folder."""

from __future__ import annotations

import hashlib
import os
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fslam.cli import app
from fslam.pipeline import record
from tests.pipeline.toy import PIPELINE_PATH, SOURCE_SETTINGS

REPO = Path(__file__).resolve().parents[1]
#: Environment variable naming the shared data folder (checked before ``../shared/data``).
SHARED_DATA_ENV = "FSLAM_SHARED_DATA"
SHARED_DATA = REPO.parent / "shared" / "data"


def shared_data_dirs() -> list[Path]:
    """Where shared datasets are looked for: ``$FSLAM_SHARED_DATA`` (when set), then ``../shared/data``."""
    env = os.environ.get(SHARED_DATA_ENV, "")
    return [Path(env), SHARED_DATA] if env else [SHARED_DATA]


def shared_data(name: str) -> Path:
    """A shared dataset folder, or skip the test with the reason."""
    dirs = shared_data_dirs()
    for d in dirs:
        if (d / name).is_dir():
            return d / name
    where = " or ".join(str(d / name) for d in dirs)
    pytest.skip(
        f"shared dataset {name} not found at {where}; set {SHARED_DATA_ENV} to the folder that holds it"
    )


def rerun_cli() -> str:
    """Path of the ``rerun`` CLI that ships with rerun-sdk."""
    exe = shutil.which("rerun")
    if exe is None:
        pytest.skip("the rerun CLI (from rerun-sdk) is not on PATH")
    return exe


def sha256(path: Path) -> str:
    """Content hash of a file."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


@dataclass(frozen=True)
class CliResult:
    """Exit code and captured streams of one in-process CLI call."""

    exit_code: int
    stdout: str
    stderr: str


@pytest.fixture()
def cli() -> Callable[..., CliResult]:
    """Run ``fslam`` in-process: ``cli("info", "run.mcap")``."""
    runner = CliRunner()

    def run(*args: str | os.PathLike[str]) -> CliResult:
        r = runner.invoke(app, [str(a) for a in args], catch_exceptions=False)
        return CliResult(r.exit_code, r.stdout, r.stderr)

    return run


def record_toy(out: Path, sets: Sequence[str] = ()) -> Path:
    """Record the toy pipeline (40 small frames) to ``out``."""
    record(pipeline_name=PIPELINE_PATH, source_name="builtin", sets=[*SOURCE_SETTINGS, *sets], out=out)
    return out


@pytest.fixture(scope="session")
def toy_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A recorded toy run shared by the session (read only)."""
    return record_toy(tmp_path_factory.mktemp("toy") / "toy.mcap")
