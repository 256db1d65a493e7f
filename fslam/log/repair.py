"""Rewrite a truncated log (its recorder was killed) or one with damaged chunks as a complete file."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from fslam.log.damage import DAMAGE_METADATA, DamagedChunk, DamageRecord, merge_chunks
from fslam.log.errors import LogError
from fslam.log.reader import LogFile
from fslam.log.runinfo import END_FINISH_FRAME, END_METADATA, RUN_METADATA
from fslam.log.writer import LogConfig, LogWriter

__all__ = ["RepairResult", "repair_log"]


@dataclass(frozen=True)
class RepairResult:
    """What ``repair`` recovered (``damaged``: the chunks it dropped, with their channels and frames)."""

    source: Path
    output: Path
    messages: int
    dropped: int
    last_frame: int | None
    channels: int
    attachments: int
    was_truncated: bool
    note: str
    damaged: tuple[DamagedChunk, ...] = ()


TICK_TOPIC = "/source/frame"


def repair_log(path: str | Path, out: str | Path, config: LogConfig | None = None) -> RepairResult:
    """Copy everything recoverable from ``path`` into a new complete log at ``out``.

    Frames after the last ``/source/frame`` tick were cut short by the crash (the tick is written
    last in each frame) and are dropped, so every frame of the repaired log is whole and it can be
    replayed. The end-of-run pseudo-frame (frame = tick count, no tick) is kept only when the file
    still has its ``fslam.end`` record naming it (``finish_frame``): the writer puts that record
    after every chunk, so the whole step is on disk. Otherwise (killed before or during the step)
    the repaired log simply lacks it. A complete input is copied whole. The input is only read;
    ``out`` must not exist.

    Damaged chunks (CRC mismatch, undecodable, in a complete or a truncated file) are dropped and
    every intact chunk is kept; the dropped chunks (offset, channels, frames) go to ``damaged`` and
    to a ``fslam.damage`` metadata record of the output, so that a replay of it knows which frames are
    not whole (it refuses them, or skips them with ``--skip-damaged``).
    """
    src = LogFile(path)
    out_path = Path(out)
    if out_path.resolve() == src.path.resolve():
        raise LogError(f"{out_path}: repair never writes over its input; choose another output")
    found: list[DamagedChunk] = []
    ticks = [m.sequence for m in src.iter_raw([TICK_TOPIC], on_damaged=found.append)]
    last = max(ticks) if ticks else None
    keep_finish = (
        src.truncated and last is not None and src.end.get(END_FINISH_FRAME) == str(last + 1)
    )  # the end record is written after every chunk: the end-of-run step is all there
    keep_until = None if last is None else last + 1 if keep_finish else last
    writer = LogWriter(out_path, src.run_info, config)
    n = dropped = 0
    try:
        defs = {c.topic: c.to_def() for c in src.channel_infos()}
        for m in src.iter_raw(on_damaged=found.append):
            if src.truncated and keep_until is not None and m.sequence > keep_until:
                dropped += 1  # a frame the crash cut short: no tick, so not all of it was written
                continue
            writer.write_raw(defs[m.topic], m.log_time, m.sequence, m.data)
            n += 1
        for md in src.metadata:
            if md.name not in (RUN_METADATA, END_METADATA):
                writer.add_metadata(md.name, md.metadata)
        damaged = merge_chunks([found])
        if damaged:
            frames = sorted({f for c in damaged if c.frames for f in range(c.frames[0], c.frames[1] + 1)})
            writer.add_metadata(DAMAGE_METADATA, DamageRecord("repair", damaged, tuple(frames)).to_metadata())
        attachments = src.attachments()
        for a in attachments:
            writer.add_attachment(a.name, a.media_type, a.data, log_time=a.log_time)
    except BaseException as exc:
        writer.close({"status": f"error: {exc}"})
        raise
    end = dict(src.end)
    if src.truncated and not keep_finish:
        end.pop(END_FINISH_FRAME, None)
    end.update(
        {
            "status": "repaired" if src.truncated or damaged else end.get("status", "truncated"),
            "repaired_from": str(src.path),
            "truncation": src.truncation_note,
            "recovered_messages": str(n),
            "dropped_messages": str(dropped),
            "frames": str(0 if last is None else last + 1),
        }
    )
    if damaged:
        end["dropped_chunks"] = str(len(damaged))
    writer.close(end)
    return RepairResult(
        src.path,
        out_path,
        n,
        dropped,
        last,
        len(defs),
        len(attachments),
        src.truncated,
        src.truncation_note,
        damaged,
    )
