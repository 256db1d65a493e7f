"""Session fixtures of the viewer tests: a small recorded synthetic run and its .rrd."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from fslam.cli import app

# synthetic-tiny at 100 frames: 160×120, loop candidates from frame ~20, gate-added loops and two
# pose updates (frames 96 and 98), associations, edge posteriors and graph snapshots.
TINY_FRAMES = 100


def _fslam(*args: str | Path) -> None:
    r = CliRunner().invoke(app, [str(a) for a in args], catch_exceptions=False)
    assert r.exit_code == 0, r.stdout + r.stderr


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A recorded synthetic-tiny run of 100 frames (read only)."""
    out = tmp_path_factory.mktemp("viz") / "tiny.mcap"
    _fslam("record", "synthetic-tiny", "-o", out, "--set", f"source.trajectory.num_frames={TINY_FRAMES}")
    return out


@pytest.fixture(scope="session")
def tiny_rrd(tiny_run: Path) -> Path:
    """``fslam view`` of :func:`tiny_run` (read only)."""
    out = tiny_run.with_suffix(".rrd")
    _fslam("view", tiny_run, "-o", out)
    return out


@pytest.fixture(scope="session")
def tiny_store(tiny_rrd: Path) -> Any:
    """The recording of :func:`tiny_rrd`, read back with rerun's RrdReader."""
    from rerun.chunk import RrdReader

    return RrdReader(tiny_rrd).stream().collect()
