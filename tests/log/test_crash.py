"""A recorder killed with SIGKILL: finished chunks are recovered, info says truncated, repair fixes it."""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk

from fslam.log import open_log
from fslam.log.reader import LogFile
from tests.conftest import REPO, CliResult, rerun_cli, sha256


def _messages_in_complete_chunks(path: Path) -> int:
    """Independent count with the mcap library: messages inside every chunk record that is whole."""
    n = 0
    data = path.read_bytes()
    reader = StreamReader(io.BytesIO(data), emit_chunks=True)
    try:
        for rec in reader.records:
            if isinstance(rec, Chunk):
                n += sum(isinstance(r, Message) for r in breakup_chunk(rec))
    except Exception:  # the torn record at the end
        pass
    return n


def _kill_recorder_midway(out: Path) -> None:
    cmd = [
        sys.executable,
        "-m",
        "fslam",
        "record",
        "builtin",
        "-o",
        str(out),
        "--set",
        "source.frames=100000",
        "--set",
        "source.width=64",
        "--set",
        "source.height=48",
        "--set",
        "log.flush_every_frames=5",
        "--set",
        "log.bulk_chunk_bytes=65536",
    ]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline:
            if out.exists() and out.stat().st_size > 3_000_000:
                break
            if proc.poll() is not None:
                raise AssertionError(
                    f"recorder exited early: {proc.stderr.read().decode() if proc.stderr else ''}"
                )
            time.sleep(0.05)
        else:
            raise AssertionError("the recorder did not write 3 MB in 120 s")
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL


def test_sigkill_then_info_and_repair(tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    """Everything in finished chunks is read back; repair writes a file fslam and rerun accept."""
    crashed = tmp_path / "crashed.mcap"
    _kill_recorder_midway(crashed)
    before = sha256(crashed)

    lf = LogFile(crashed)
    assert lf.truncated
    expected = _messages_in_complete_chunks(crashed)
    recovered = sum(1 for _ in lf.iter_raw())
    assert expected > 100
    assert recovered == expected

    log = open_log(crashed)
    ticks = [t.frame for t in log.read_topic("/source/frame")]
    assert ticks == list(range(len(ticks))) and len(ticks) > 10
    assert len(log.read_topic("/sensor")) > 0

    r = cli("info", crashed)
    assert r.exit_code == 0 and "TRUNCATED" in r.stdout, r.stdout

    fixed = tmp_path / "fixed.mcap"
    r = cli("repair", crashed, "-o", fixed)
    assert r.exit_code == 0, r.stderr
    assert sha256(crashed) == before  # the input is never changed
    repaired = open_log(fixed)
    assert not repaired.truncated
    cut = sum(1 for m in lf.iter_raw() if m.sequence > ticks[-1])
    assert sum(1 for _ in repaired.iter_raw()) == recovered - cut
    assert [t.frame for t in repaired.read_topic("/source/frame")] == ticks
    # every frame of the repaired log is whole: its sensor frame and tracking result decode
    assert [f.frame for f in repaired.read_topic("/sensor")] == ticks
    assert [t.frame for t in repaired.read_topic("/track/result")] == ticks
    replayed = tmp_path / "replayed.mcap"
    assert cli("replay", fixed, "--from", "track", "-o", replayed).exit_code == 0
    assert cli("diff", fixed, replayed).exit_code == 0
    assert repaired.files[0].end["status"] == "repaired"
    r = cli("info", fixed)
    assert r.exit_code == 0 and "TRUNCATED" not in r.stdout
    check = subprocess.run(
        [rerun_cli(), "mcap", "check", str(fixed)], capture_output=True, text=True, timeout=120
    )
    assert check.returncode == 0, check.stdout + check.stderr
    assert "ok" in check.stdout


def test_repair_refuses_to_write_over_its_input(
    tmp_path: Path, toy_log: Path, cli: Callable[..., CliResult]
) -> None:
    """repair never writes over the file it reads."""
    r = cli("repair", toy_log, "-o", toy_log)
    assert r.exit_code == 1 and "never" in r.stderr


def test_sigkill_at_ten_random_moments_is_always_recoverable(tmp_path: Path) -> None:
    """kill -9 at 10 seeded random moments of a recording: repair recovers every frame written so far."""
    import numpy as np

    from fslam.log.repair import repair_log

    rng = np.random.default_rng(9)
    delays = rng.uniform(0.0, 1.5, 10)
    cmd = [sys.executable, "-m", "fslam", "record", "builtin", "--set", "source.frames=100000"]
    cmd += ["--set", "source.width=32", "--set", "source.height=24", "--set", "log.flush_every_frames=3"]
    t0 = time.monotonic()
    recovered: list[int] = []
    for i, delay in enumerate(delays):
        out = tmp_path / f"killed{i}.mcap"
        proc = subprocess.Popen(
            [*cmd, "-o", str(out)], cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
        )
        try:
            deadline = time.monotonic() + 60
            while not out.exists() and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.01)
            assert out.exists(), proc.stderr.read().decode() if proc.stderr else "no log"
            time.sleep(float(delay))
        finally:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
        assert proc.returncode == -signal.SIGKILL
        before = sha256(out)
        crashed = LogFile(out)
        assert crashed.truncated
        ticks = sorted(m.sequence for m in crashed.iter_raw(["/source/frame"]))
        assert ticks == list(range(len(ticks)))
        fixed = repair_log(out, tmp_path / f"fixed{i}.mcap")
        assert sha256(out) == before
        repaired = open_log(fixed.output)
        assert not repaired.truncated
        assert [t.frame for t in repaired.read_topic("/source/frame")] == ticks
        assert [f.frame for f in repaired.read_topic("/sensor")] == ticks
        recovered.append(len(ticks))
    print(f"kill -9: frames recovered per kill {recovered} in {time.monotonic() - t0:.1f} s")
    assert time.monotonic() - t0 < 90
