"""What ``fslam info`` reports about a log."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from fslam.log.reader import Log
from fslam.log.runinfo import END_FINISH_FRAME

__all__ = ["ChannelSummary", "LogInfo", "log_info"]


@dataclass(frozen=True)
class ChannelSummary:
    """One channel in the info table.

    ``first_ns`` / ``last_ns`` are the channel's first and last log times (from the chunk and message
    indexes, no message is read; None without messages); ``duration_s`` is their difference and
    ``rate_hz`` is ``(count - 1) / duration_s`` (None with fewer than 2 messages or no duration).
    """

    topic: str
    schema: str
    version: int
    count: int
    stage: str
    role: str
    file: str
    first_ns: int | None = None
    last_ns: int | None = None
    duration_s: float | None = None
    rate_hz: float | None = None


@dataclass(frozen=True)
class LogInfo:
    """Summary of a log.

    Attributes:
        path: The log.
        size_bytes: File size.
        truncated: The recorder did not finish (no summary); ``fslam repair`` fixes it.
        truncation_note: Where the recoverable data ends.
        created_by: record / replay / repair.
        pipeline: Pipeline name.
        fslam_version: fslam that wrote it.
        source: Source description.
        stages: (stage, mode) in order.
        simulated: The simulated back ends of each stage that recorded them (logs before fslam kept
            them have none).
        backends: Each stage's back ends and their kind (``real``, ``files``, ``oracle``,
            ``simulated``), in the stage's order; logs before fslam kept the kinds list only the
            simulated ones.
        chain: The overlay chain, newest first: (path, created_by, overlay, from_stage).
        channels: Per-channel summary.
        message_count: Messages over all channels.
        frames: Frames (``/source/frame`` ticks).
        duration_s: Last minus first log time.
        attachments: Attachment names.
        end_status: Status in the end record (``complete``, ``stopped``, ``error: ...``), or empty.
        finish_frame: The end-of-run pseudo-frame (= ``frames``) when the stages' ``finish`` step
            completed (``fslam.end`` ``finish_frame``); None for logs without one (older, interrupted,
            or truncated ones, whose repair drops a partial end-of-run step).
        damage: The file's ``fslam.damage`` records (it was written from damaged input: chunks a
            repair dropped, or chunks and frames a ``--skip-damaged`` replay skipped), each
            ``{by, frames, finish_skipped, chunks: [{file, offset, topics, start_ns, end_ns, frames, reason}]}``.
    """

    path: str
    size_bytes: int
    truncated: bool
    truncation_note: str
    created_by: str
    pipeline: str
    fslam_version: str
    source: dict[str, Any]
    stages: list[tuple[str, str]]
    simulated: dict[str, list[str]]
    chain: list[tuple[str, str, bool, str]]
    channels: list[ChannelSummary]
    message_count: int
    frames: int
    duration_s: float
    attachments: list[str]
    end_status: str
    finish_frame: int | None = None
    damage: list[dict[str, Any]] = field(default_factory=list)
    backends: dict[str, dict[str, str]] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """A JSON-serialisable form."""
        return asdict(self)


def log_info(log: Log) -> LogInfo:
    """Summarise an opened log (reads summaries and, for a truncated file, the recovered records)."""
    top = log.files[0]
    chans = log.channels()
    ranges = [lf.time_range for lf in log.files if lf.time_range is not None]
    start = min((r[0] for r in ranges), default=None)
    end = max((r[1] for r in ranges), default=None)
    frames = next((c.count for c in chans if c.topic == "/source/frame"), 0)
    times = {
        (str(lf.path), lf.channels_by_id[cid].topic): r
        for lf in log.files
        for cid, r in lf.channel_time_ranges().items()
        if cid in lf.channels_by_id
    }
    chain = []
    for lf in log.files:
        ri = lf.run_info
        chain.append(
            (str(lf.path), ri.created_by, ri.overlay, ri.replay_of.from_stage if ri.replay_of else "")
        )
    return LogInfo(
        path=str(top.path),
        size_bytes=top.size,
        truncated=top.truncated,
        truncation_note=top.truncation_note,
        created_by=top.run_info.created_by,
        pipeline=top.run_info.pipeline,
        fslam_version=top.run_info.fslam_version,
        source=dict(top.run_info.source),
        stages=[(s.name, s.mode.value) for s in top.run_info.stages],
        simulated={s.name: list(s.simulated) for s in top.run_info.stages if s.simulated},
        backends={s.name: {n: k.value for n, k in s.backends} for s in top.run_info.stages if s.backends},
        chain=chain,
        channels=[
            ChannelSummary(
                c.topic,
                c.schema_name,
                c.schema_version,
                c.count,
                c.metadata.get("fslam.stage", ""),
                c.role,
                str(c.path),
                *_timing(c.count, times.get((str(c.path), c.topic))),
            )
            for c in chans
        ],
        message_count=sum(c.count for c in chans),
        frames=frames,
        duration_s=0.0 if start is None or end is None else (end - start) / 1e9,
        attachments=sorted(log.attachments()),
        end_status=top.end.get("status", ""),
        finish_frame=_finish_frame(top.end),
        damage=[
            {
                "by": r.by,
                "frames": list(r.frames),
                "finish_skipped": r.finish_skipped,
                "chunks": [c.to_json() for c in r.chunks],
            }
            for r in top.damage_records
        ],
    )


def _timing(
    count: int, span: tuple[int, int] | None
) -> tuple[int | None, int | None, float | None, float | None]:
    """(first_ns, last_ns, duration_s, rate_hz) of a channel."""
    if span is None:
        return None, None, None, None
    duration = (span[1] - span[0]) / 1e9
    rate = (count - 1) / duration if count >= 2 and duration > 0 else None
    return span[0], span[1], duration, rate


def _finish_frame(end: dict[str, str]) -> int | None:
    value = end.get(END_FINISH_FRAME, "")
    return int(value) if value.isdigit() else None
