"""Damaged chunks: what a reader found unreadable, and the ``fslam.damage`` record that remembers it.

A chunk is *damaged* when it cannot be decompressed, decompresses to the wrong size, fails its CRC
(the CRC of the uncompressed records that the MCAP chunk carries), or its records do not parse. The
reader describes it as a :class:`DamagedChunk`: the file, the byte offset, the channels its message
indexes list, its log-time range and the frames whose stamps fall in that range.

A log written from damaged input (``fslam repair`` of a file with corrupted chunks, ``fslam replay
--skip-damaged``) holds a ``fslam.damage`` metadata record (see docs/log-format.md) listing what was
dropped or skipped, so that ``fslam info`` shows it and later readers know those frames are not whole.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fslam.log.errors import LogError

__all__ = [
    "DAMAGE_METADATA",
    "DamageRecord",
    "DamagedChunk",
    "DamagedChunkError",
    "frames_in_range",
]

#: Name of the metadata record listing what a log lost to damaged input.
DAMAGE_METADATA = "fslam.damage"


@dataclass(frozen=True)
class DamagedChunk:
    """A chunk that could not be read.

    Attributes:
        path: The file holding it.
        offset: Byte offset of the chunk record in the file.
        topics: Physical channels its message indexes list (empty when they are unknown).
        start_ns: Log time of its first message (from the chunk index, or the chunk record).
        end_ns: Log time of its last message.
        frames: First and last frame whose stamp lies in ``start_ns``..``end_ns``, or None when the
            file has no frame clock to tell.
        reason: What is wrong with it (CRC mismatch, decompression error, ...).
    """

    path: Path
    offset: int
    topics: tuple[str, ...]
    start_ns: int
    end_ns: int
    frames: tuple[int, int] | None
    reason: str

    def covers(self, stamp_ns: int) -> bool:
        """Whether a frame with this stamp may have lost messages to the chunk."""
        return self.start_ns <= stamp_ns <= self.end_ns

    def describe(self) -> str:
        """One line: file, offset, channels, frames, reason."""
        chans = ", ".join(self.topics) if self.topics else "unknown channels"
        if self.frames is None:
            where = f"log times {self.start_ns}–{self.end_ns} ns"
        elif self.frames[0] == self.frames[1]:
            where = f"frame {self.frames[0]}"
        else:
            where = f"frames {self.frames[0]}–{self.frames[1]}"
        return f"{self.path}: chunk at byte {self.offset} is damaged ({self.reason}); it holds {chans} for {where}"

    def to_json(self) -> dict[str, Any]:
        """A JSON-serialisable form (``fslam.damage`` ``chunks`` entries)."""
        return {
            "file": str(self.path),
            "offset": self.offset,
            "topics": list(self.topics),
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "frames": None if self.frames is None else list(self.frames),
            "reason": self.reason,
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> DamagedChunk:
        """Inverse of :meth:`to_json`."""
        frames = d.get("frames")
        return cls(
            Path(str(d["file"])),
            int(d["offset"]),
            tuple(str(t) for t in d.get("topics", [])),
            int(d["start_ns"]),
            int(d["end_ns"]),
            None if frames is None else (int(frames[0]), int(frames[1])),
            str(d.get("reason", "")),
        )


class DamagedChunkError(LogError):
    """A chunk a read needs is damaged (names the file, the offset, the channels and the frames).

    Attributes:
        chunk: The damaged chunk.
    """

    def __init__(self, chunk: DamagedChunk, hint: str = "") -> None:
        self.chunk = chunk
        self.hint = hint
        super().__init__(chunk.describe() + (f"; {hint}" if hint else ""))

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.chunk, self.hint))


@dataclass(frozen=True)
class DamageRecord:
    """The ``fslam.damage`` record of a log written from damaged input.

    Attributes:
        by: ``repair`` (chunks dropped) or ``replay`` (frames skipped with ``--skip-damaged``).
        chunks: The damaged chunks of the input.
        frames: Frames of this log that are not whole: for ``repair`` the frames the dropped chunks
            covered, for ``replay`` the frames that were skipped (the recomputed stages did not run).
        finish_skipped: The end-of-run step was skipped (``replay`` only).
    """

    by: str
    chunks: tuple[DamagedChunk, ...]
    frames: tuple[int, ...]
    finish_skipped: bool = False

    def to_metadata(self) -> dict[str, str]:
        """The metadata record (all values strings, structured ones JSON)."""
        return {
            "by": self.by,
            "chunks": json.dumps([c.to_json() for c in self.chunks], sort_keys=True),
            "frames": json.dumps(list(self.frames)),
            "finish_skipped": "true" if self.finish_skipped else "false",
        }

    @classmethod
    def from_metadata(cls, meta: Mapping[str, str], *, path: str) -> DamageRecord:
        """Parse the record; a malformed one is an error naming the file."""
        try:
            chunks = tuple(DamagedChunk.from_json(c) for c in json.loads(meta.get("chunks", "[]")))
            frames = tuple(int(f) for f in json.loads(meta.get("frames", "[]")))
        except (ValueError, TypeError, KeyError, IndexError) as exc:
            raise LogError(f"{path}: the '{DAMAGE_METADATA}' metadata record is malformed ({exc})") from None
        return cls(meta.get("by", ""), chunks, frames, meta.get("finish_skipped") == "true")


def frames_in_range(
    ticks: Sequence[tuple[int, int]], n_frames: int, start_ns: int, end_ns: int
) -> tuple[int, int] | None:
    """Frames whose stamp lies in ``start_ns``..``end_ns``, from the (stamp, frame) ticks that survive.

    Stamps grow with the frame index, so frames whose tick is itself lost are found between the last
    surviving tick before the range and the first one after it.

    Args:
        ticks: (stamp, frame) of the readable ``/source/frame`` ticks, sorted.
        n_frames: Frame count of the file (its tick count in the summary statistics).
        start_ns: First log time of the range.
        end_ns: Last log time of the range.
    """
    if n_frames <= 0:
        return None
    before = [f for s, f in ticks if s < start_ns]
    after = [f for s, f in ticks if s > end_ns]
    first = max(before) + 1 if before else 0
    last = min(after) - 1 if after else n_frames - 1
    if last < first:
        return None
    return first, last


def merge_chunks(groups: Iterable[Iterable[DamagedChunk]]) -> tuple[DamagedChunk, ...]:
    """Damaged chunks without duplicates (one per file and offset), in file then offset order."""
    seen: dict[tuple[str, int], DamagedChunk] = {}
    for group in groups:
        for c in group:
            seen.setdefault((str(c.path), c.offset), c)
    return tuple(seen[k] for k in sorted(seen))
