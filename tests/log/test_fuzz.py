"""Seeded fuzzing of damaged logs: info and replay end cleanly (project error or success), never hang,
and never change their input."""

from __future__ import annotations

import signal
import time
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType

import numpy as np
import pytest

from fslam.errors import FslamError
from fslam.log import open_log
from fslam.log.info import log_info
from fslam.log.reader import LogFile
from fslam.pipeline import replay
from tests.conftest import sha256
from tests.log.damage_helpers import record_tiny

N_INPUTS = 300
PER_INPUT_S = 20


class _HangError(Exception):
    """An input took longer than the per-input bound."""


@contextmanager
def _deadline(seconds: int) -> Iterator[None]:
    def fire(signum: int, frame: FrameType | None) -> None:
        raise _HangError(f"no result after {seconds} s")

    old = signal.signal(signal.SIGALRM, fire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def _mutate(data: bytes, chunks: list[tuple[int, int]], rng: np.random.Generator) -> tuple[str, bytes]:
    """One seeded mutation: byte flips in a chunk's data, a truncation, a zeroed or a duplicated range."""
    b = bytearray(data)
    kind = ("flip_chunk", "flip_any", "truncate", "zero", "duplicate")[int(rng.integers(5))]
    if kind == "flip_chunk":
        start, length = chunks[int(rng.integers(len(chunks)))]
        for _ in range(int(rng.integers(1, 4))):
            b[start + int(rng.integers(9, length))] ^= int(rng.integers(1, 256))
    elif kind == "flip_any":
        b[int(rng.integers(len(b)))] ^= int(rng.integers(1, 256))
    elif kind == "truncate":
        del b[int(rng.integers(8, len(b))) :]
    elif kind == "zero":
        at = int(rng.integers(len(b)))
        n = min(int(rng.integers(1, 4096)), len(b) - at)
        b[at : at + n] = bytes(n)
    else:
        at, n = int(rng.integers(len(b))), int(rng.integers(1, 8192))
        src = int(rng.integers(len(b)))
        b[at:at] = b[src : src + n]
    return kind, bytes(b)


def _reason(msg: str) -> str:
    for key in ("is damaged", "truncated", "skipped frames", "not an MCAP", "no such file"):
        if key in msg:
            return key
    return msg.split(": ", 1)[-1][:70]


def test_fuzzed_logs_fail_cleanly(tmp_path: Path) -> None:
    """300 seeded mutations: info and replay raise only FslamError, finish in bounded time, keep the input."""
    good = record_tiny(tmp_path / "good.mcap")
    data = good.read_bytes()
    chunks = [(ci.chunk_start_offset, ci.chunk_length) for ci in LogFile(good).chunk_indexes]
    rng = np.random.default_rng(20261217)
    outcomes: Counter[str] = Counter()
    reasons: Counter[str] = Counter()
    t0 = time.monotonic()
    for i in range(N_INPUTS):
        kind, mutated = _mutate(data, chunks, rng)
        p = tmp_path / f"m{i}.mcap"
        p.write_bytes(mutated)
        digest = sha256(p)
        out = tmp_path / f"o{i}.mcap"
        with _deadline(PER_INPUT_S):
            try:
                log_info(open_log(p))
                outcomes["info ok"] += 1
            except FslamError:
                outcomes["info error"] += 1
            # even inputs: a standalone replay from track (reads and copies every lane); odd: an overlay from map
            start, standalone = ("track", True) if i % 2 == 0 else ("map", False)
            for skip in (False, True):
                name = f"replay{' --skip-damaged' if skip else ''}"
                try:
                    replay(p, out=out, from_stage=start, standalone=standalone, skip_damaged=skip)
                    outcomes[f"{name} ok"] += 1
                except FslamError as exc:
                    outcomes[f"{name} error"] += 1
                    reasons[_reason(str(exc))] += 1
                    assert not out.exists() or "damaged" not in str(exc), f"input {i}: output left behind"
                except Exception as exc:
                    pytest.fail(f"input {i} ({kind}): {type(exc).__name__}: {exc}")
                out.unlink(missing_ok=True)
        assert sha256(p) == digest, f"input {i} ({kind}) was modified"
        p.unlink()
    elapsed = time.monotonic() - t0
    print(f"fuzz: {N_INPUTS} inputs in {elapsed:.1f} s: {dict(sorted(outcomes.items()))}")
    print(f"fuzz: replay errors by kind: {dict(reasons.most_common())}")
    assert outcomes["replay ok"] + outcomes["replay error"] == N_INPUTS
    assert outcomes["replay error"] > 0 and outcomes["replay ok"] > 0
