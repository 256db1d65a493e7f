"""Builders of small logs for the log tests."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from fslam import __version__, msgs
from fslam.log import LogConfig, LogWriter, RunInfo, StageMode, StageRun
from fslam.msgs.samples import sample_message


def run_info(**kw: Any) -> RunInfo:
    """A minimal run metadata record."""
    base = dict(
        fslam_version=__version__,
        created_by="test",
        pipeline="test",
        config={},
        seed=0,
        source={"kind": "test"},
        stages=(StageRun("source", StageMode.LIVE),),
        schema_versions={},
    )
    base.update(kw)
    return RunInfo(**base)


def topic_of(cls: type) -> str:
    """A logical topic for a message type in the tests."""
    return f"/test/{cls.__name__.lower()}"


def frame(
    i: int, rng: np.random.Generator, *, h: int = 24, w: int = 32, depth: bool = True, gt: bool = True
) -> msgs.Frame:
    """A random sensor frame."""
    cam = msgs.CameraIntrinsics(w, h, 30.0 + i, 31.5, w / 2, h / 2)
    d = rng.integers(0, 65535, (h, w)).astype(np.uint16) if depth else None
    T = rng.standard_normal((4, 4)) if gt else None
    return msgs.Frame(
        i, 1_000 + i * 1_000_000, rng.integers(0, 256, (h, w, 3)).astype(np.uint8), d, 5000.0, cam, T
    )


def write_log(path: Path, items: Iterable[tuple[str, Any]], config: LogConfig | None = None) -> Path:
    """Write (topic, message) pairs in order, ending a frame whenever the frame index changes."""
    w = LogWriter(path, run_info(), config)
    last = None
    for topic, m in items:
        if last is not None and m.frame != last:
            w.end_frame(last)
        last = m.frame
        w.write(topic, m, stage=topic.split("/")[1])
    w.close()
    return path


def every_type(n_frames: int, seed: int = 0) -> list[tuple[str, Any]]:
    """One random message of every registered type per frame (frames on /sensor)."""
    rng = np.random.default_rng(seed)
    out: list[tuple[str, Any]] = []
    for i in range(n_frames):
        stamp = 1_000 + i * 1_000_000
        out.append(("/sensor", frame(i, rng)))
        for _, cls in sorted(msgs.MESSAGE_TYPES.items()):
            if cls is msgs.Frame:
                continue
            out.append((topic_of(cls), sample_message(cls, rng, frame=i, stamp_ns=stamp)))
    return out
