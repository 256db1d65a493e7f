"""The end-of-run step: ``finish`` outputs at frame = frame count, pending feedback, replay, repair."""

from __future__ import annotations

import json
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import SeekingReader

from fslam import msgs
from fslam.config import setting
from fslam.diff import diff_logs
from fslam.log import LogWriter, open_log
from fslam.log.repair import repair_log
from fslam.pipeline import (
    PipelineError,
    PipelineSpec,
    Stage,
    StageContext,
    StageEnv,
    StageError,
    StageSpec,
    record,
    replay,
)
from tests.conftest import CliResult, record_toy
from tests.pipeline.toy import PIPELINE

STAGES = [s.name for s in PIPELINE.stages]
FINISH_TOPICS = ("/alpha/final", "/beta/final", "/gamma/decision")


def _raw(log: Any, topic: str) -> list[tuple[int, int, bytes]]:
    return [(m.sequence, m.log_time, m.data) for m in log.iter_raw([topic])]


def test_finish_outputs_are_in_the_log_at_the_frame_count(
    toy_log: Path, cli: Callable[..., CliResult]
) -> None:
    """Every stage's finish output carries frame 40 (= 40 frames) and the last stamp; no tick for it."""
    log = open_log(toy_log)
    ticks = log.read_topic("/source/frame")
    assert [t.frame for t in ticks] == list(range(40))
    last_stamp = ticks[-1].stamp_ns
    (alpha,) = log.read_topic("/alpha/final")
    assert (alpha.frame, alpha.stamp_ns) == (40, last_stamp)
    assert alpha.scores[3:] == (5.0, 40.0)  # the 5 corrections of the run (every 7 frames), 40 frames
    # its raw message too: sequence = frame count, log time = last stamp
    assert [(seq, t) for seq, t, _ in _raw(log, "/alpha/final")] == [(40, last_stamp)]
    # a later stage's finish sees the earlier one's output through ctx.inputs
    (beta,) = log.read_topic("/beta/final")
    assert beta.frame == 40 and beta.scores[1] == sum(alpha.scores[:3])
    # a stage's normal topic gets the finish output as one more message
    decisions = log.read_topic("/gamma/decision")
    assert len(decisions) == 41 and decisions[-1].frame == 40 and decisions[-1].tags == ("final",)
    assert decisions[-1].scores[1] == beta.scores[0]
    # grouped by frame, the pseudo-frame is one last bundle without a tick
    bundles = list(log.iter_frames(["/source/frame", "/alpha/result", *FINISH_TOPICS]))
    assert [b.frame for b in bundles] == list(range(41))
    assert set(bundles[-1].messages) == set(FINISH_TOPICS)
    assert log.files[0].end["finish_frame"] == "40"
    info = json.loads(cli("info", toy_log, "--json").stdout)
    assert info["frames"] == 40 and info["finish_frame"] == 40
    counts = {c["topic"]: c["count"] for c in info["channels"]}
    assert counts["/alpha/result"] == 40 and counts["/alpha/final"] == 1 and counts["/gamma/decision"] == 41


def _corrections(log: Any) -> list[msgs.PoseUpdate]:
    return log.read_topic("/gamma/correction")


@pytest.mark.parametrize(
    ("sets", "pending_frames"),
    [
        # the last correction comes on the last frame (39) and applies at 40 = the end
        (["gamma.every=8", "gamma.delay=1"], [39]),
        # three are pending at the end (frames 35, 37, 39 → apply at 40, 42, 44): the latest applies
        (["gamma.every=2", "gamma.delay=5"], [35, 37, 39]),
    ],
)
def test_feedback_pending_at_the_end_reaches_finish(
    tmp_path: Path, sets: list[str], pending_frames: list[int]
) -> None:
    """A correction that applies at or after the end is delivered to alpha's finish, not dropped."""
    log = open_log(record_toy(tmp_path / "run.mcap", sets))
    corr = _corrections(log)
    assert [c.frame for c in corr if c.apply_at_frame >= 40] == pending_frames
    applied = [c for c in corr if c.apply_at_frame < 40]
    offset = np.zeros(3)
    for c in [*applied, max(corr, key=lambda c: c.apply_at_frame)]:
        offset = offset + c.T_world_kf[0, :3, 3]
    (alpha,) = log.read_topic("/alpha/final")
    assert alpha.scores[3] == len(applied) + 1
    assert alpha.scores[:3] == tuple(float(v) for v in offset)


@pytest.mark.parametrize("stage", STAGES)
def test_replay_reproduces_the_end_of_run_step(
    tmp_path: Path, stage: str, cli: Callable[..., CliResult]
) -> None:
    """With feedback pending at the end, a replay from every stage rewrites the finish outputs byte for byte."""
    run = record_toy(tmp_path / "run.mcap", ["gamma.every=8", "gamma.delay=1"])
    out = tmp_path / f"from-{stage}.mcap"
    res = replay(run, out=out, from_stage=stage)
    assert res.frames == 40
    rec, rep = open_log(run), open_log(out)
    assert rep.files[0].end["finish_frame"] == "40"
    recomputed = STAGES[STAGES.index(stage) :]
    own = {c.topic for c in rep.files[0].channel_infos()}
    finish_own = [t for t in FINISH_TOPICS if t.split("/")[1] in recomputed]
    assert finish_own and set(finish_own) <= own
    for topic in own - {f"/{s}/timing" for s in recomputed}:
        a, b = _raw(rec, topic), _raw(rep.files[0], topic)
        assert a == b and a, topic
    for topic in finish_own:
        assert _raw(rep.files[0], topic)[-1][0] == 40, topic
    # the overlay reads back with the pseudo-frame as one bundle (parent and overlay merged)
    frames = [b.frame for b in rep.iter_frames(["/source/frame", *FINISH_TOPICS, "/beta/tags"])]
    assert frames == list(range(41))
    d = cli("diff", run, out)
    assert d.exit_code == 0 and d.stdout.startswith("identical"), d.stdout


def _copy(
    src: Path, dst: Path, *, drop_tick: int | None = None, end: Mapping[str, str] | None = None
) -> Path:
    """A byte-for-byte copy of every channel of ``src`` (optionally without one tick) with a chosen end record."""
    lf = open_log(src).files[0]
    w = LogWriter(dst, lf.run_info)
    defs = {c.topic: c.to_def() for c in lf.channel_infos()}
    for m in lf.iter_raw():
        if m.topic == "/source/frame" and m.sequence == drop_tick:
            continue
        w.write_raw(defs[m.topic], m.log_time, m.sequence, m.data)
    w.close(dict(end or {}))
    return dst


def test_a_tickless_frame_other_than_the_end_is_an_error(tmp_path: Path, toy_log: Path) -> None:
    """Replay refuses a tick-less bundle before the end, and one at the end the log does not vouch for."""
    mid = _copy(toy_log, tmp_path / "mid.mcap", drop_tick=10, end={"finish_frame": "40"})
    with pytest.raises(PipelineError, match=r"mid\.mcap: frame 10 has no /source/frame tick"):
        replay(mid, out=tmp_path / "a.mcap", from_stage="beta")
    unmarked = _copy(toy_log, tmp_path / "unmarked.mcap")  # e.g. a recording stopped mid-frame
    with pytest.raises(
        PipelineError, match=r"unmarked\.mcap: frame 40 has no /source/frame tick.*end-of-run"
    ):
        replay(unmarked, out=tmp_path / "b.mcap", from_stage="beta")
    marked = _copy(toy_log, tmp_path / "marked.mcap", end={"finish_frame": "40"})
    replay(marked, out=tmp_path / "c.mcap", from_stage="beta")
    assert diff_logs(open_log(marked), open_log(tmp_path / "c.mcap")).identical


def _offsets(path: Path) -> tuple[int, int]:
    """(offset of the fslam.end metadata record, start of the summary) of a complete log."""
    with open(path, "rb") as f:
        reader = SeekingReader(f)
        summary = reader.get_summary()
        assert summary is not None
        (end,) = [m for m in summary.metadata_indexes if m.name == "fslam.end"]
    data = path.read_bytes()
    # the footer record is the last 29 bytes before the closing magic: opcode, length, summary_start, ...
    (summary_start,) = struct.unpack_from("<Q", data, len(data) - 8 - 20)
    return end.offset, summary_start


def test_truncated_logs_and_repair(tmp_path: Path, toy_log: Path, cli: Callable[..., CliResult]) -> None:
    """Cut before the end record, a log lacks the end-of-run step; cut after it, repair keeps the step."""
    data = toy_log.read_bytes()
    end_at, summary_at = _offsets(toy_log)
    assert end_at < summary_at

    before = tmp_path / "before-end.mcap"
    before.write_bytes(data[:end_at])
    fixed = repair_log(before, tmp_path / "before-fixed.mcap")
    log = open_log(fixed.output)
    assert [t.frame for t in log.read_topic("/source/frame")] == list(range(40))
    assert not log.read_topic("/alpha/final") and len(log.read_topic("/gamma/decision")) == 40
    assert "finish_frame" not in log.files[0].end
    assert json.loads(cli("info", fixed.output, "--json").stdout)["finish_frame"] is None
    # a replay of it runs its own end-of-run step on what is there (a new oracle request: fill)
    out = tmp_path / "before-replay.mcap"
    replay(fixed.output, out=out, from_stage="beta", sets=['cassette.mode="fill"'])
    assert open_log(out).read_topic("/beta/final")[0].scores[1] == 0.0

    after = tmp_path / "after-end.mcap"
    after.write_bytes(data[:summary_at])
    fixed = repair_log(after, tmp_path / "after-fixed.mcap")
    assert fixed.was_truncated and fixed.dropped == 0
    log = open_log(fixed.output)
    assert log.files[0].end["finish_frame"] == "40"
    for topic in FINISH_TOPICS:
        assert _raw(log, topic) == _raw(open_log(toy_log), topic), topic
    out = tmp_path / "after-replay.mcap"
    replay(fixed.output, out=out, from_stage="beta")
    assert cli("diff", fixed.output, out).exit_code == 0


# -- which pending message wins: a two-stage pipeline with chosen apply frames -------------------------


@dataclass(frozen=True)
class EarlyConfig:
    """early."""

    bad_frame: bool = setting(False, "finish returns a message with the last frame's index (refused).")


@dataclass(frozen=True)
class LateConfig:
    """late."""

    schedule: str = setting("5:9,6:9,7:8", "frame:apply_at pairs of the updates it sends.")


def _update(ctx: StageContext, at: int) -> msgs.PoseUpdate:
    z = np.zeros((0, 2), dtype=np.int64)
    return msgs.PoseUpdate(
        ctx.frame, ctx.stamp_ns, at, (0,), np.eye(4)[None], np.ones(1), 0, z, np.zeros(0), 0, 0, 0
    )


class Early(Stage):
    def __init__(self, cfg: EarlyConfig, env: StageEnv) -> None:
        self.cfg = cfg
        self.got: list[int] = []

    def step(self, ctx: StageContext) -> Mapping[str, Any]:
        upd = ctx.feedback.get("/late/update")
        if upd is not None:
            self.got.append(upd.frame)
        return {}

    def finish(self, ctx: StageContext) -> Mapping[str, Any]:
        upd = ctx.feedback.get("/late/update")
        labels = tuple(str(f) for f in self.got)
        frame = ctx.frame - 1 if self.cfg.bad_frame else ctx.frame
        return {"/early/got": msgs.Tags(frame, ctx.stamp_ns, labels, (float(upd.frame),), "early")}


class Late(Stage):
    def __init__(self, cfg: LateConfig, env: StageEnv) -> None:
        self.schedule = dict(tuple(int(v) for v in p.split(":")) for p in cfg.schedule.split(","))

    def step(self, ctx: StageContext) -> Mapping[str, Any]:
        at = self.schedule.get(ctx.frame)
        return {} if at is None else {"/late/update": _update(ctx, at)}


WINNER_PIPELINE = PipelineSpec(
    name="tests.pipeline.test_finish:WINNER_PIPELINE",
    stages=(
        StageSpec(
            "early",
            EarlyConfig,
            {"/early/got": msgs.Tags},
            Early,
            inputs=("/sensor",),
            feedback=("/late/update",),
        ),
        StageSpec("late", LateConfig, {"/late/update": msgs.PoseUpdate}, Late, inputs=("/sensor",)),
    ),
)


def _record_winner(out: Path, *sets: str) -> Path:
    record(
        pipeline_name=WINNER_PIPELINE.name,
        source_name="builtin",
        sets=["source.frames=8", "source.width=32", "source.height=24", *sets],
        out=out,
    )
    return out


def test_finish_outputs_are_checked_like_frame_outputs(tmp_path: Path) -> None:
    """A finish output with the wrong frame is refused, naming the stage and the end of run."""
    out = tmp_path / "bad.mcap"
    with pytest.raises(
        StageError, match=r"stage 'early', frame 8 \(end of run\): /early/got carries frame 7"
    ):
        _record_winner(out, "early.bad_frame=true")
    assert open_log(out).files[0].end["status"].startswith("error")
    assert "finish_frame" not in open_log(out).files[0].end


@pytest.mark.parametrize(
    ("schedule", "winner"),
    [
        ("5:9,6:9,7:8", 6),  # greatest apply frame (9); among the two for 9 the last produced (frame 6)
        ("5:8,6:9,7:8", 6),  # greatest apply frame wins although produced earlier
        ("5:8,6:8,7:8", 7),  # all equal: the last produced
        ("2:4,7:8", 7),  # the one for frame 4 was delivered on time; only frame 7's is pending
    ],
)
def test_which_pending_update_reaches_finish(tmp_path: Path, schedule: str, winner: int) -> None:
    """Per topic, finish gets the pending message with the greatest apply frame, then the last produced."""
    out = _record_winner(tmp_path / "w.mcap", f'late.schedule="{schedule}"')
    (got,) = open_log(out).read_topic("/early/got")
    assert got.frame == 8 and got.scores == (float(winner),)
    assert got.tags == (("2",) if schedule.startswith("2:") else ())
