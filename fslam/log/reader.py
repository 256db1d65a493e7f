"""The run reader: complete and truncated files, overlays resolved transparently.

:func:`open_log` returns a :class:`Log`. A complete file is read through its summary with the mcap
library's seeking reader; a file whose recorder died (no footer) is scanned record by record, and
everything in finished chunks is recovered. An overlay (a replay that wrote only its recomputed
channels) is merged with its parent chain: a topic comes from the newest log that owns it.
"""

from __future__ import annotations

import contextlib
import hashlib
import heapq
import io
import struct
import zlib
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import lz4.frame
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    ChunkIndex,
    Header,
    Message,
    MessageIndex,
    Metadata,
    Schema,
)
from mcap.stream_reader import breakup_chunk

from fslam import msgs
from fslam.log.attachments import unpack as unpack_attachment
from fslam.log.channels import (
    META_LANE,
    META_PART,
    META_ROLE,
    META_TOPIC,
    META_VERSION,
    ChannelDef,
    Codec,
    Lane,
    codec_for_topic,
)
from fslam.log.damage import (
    DAMAGE_METADATA,
    DamagedChunk,
    DamagedChunkError,
    DamageRecord,
    frames_in_range,
)
from fslam.log.errors import (
    ForeignLogError,
    IncompleteMessageError,
    LogError,
    NotMcapError,
    ParentLogError,
    SchemaVersionError,
)
from fslam.log.runinfo import END_METADATA, PROFILE, RUN_METADATA, RunInfo
from fslam.log.writer import MAGIC

__all__ = ["ChannelInfo", "FrameBundle", "Log", "LogFile", "RawMessage", "file_sha256", "open_log"]

_FOOTER_LEN = 1 + 8 + 20
FRAME_TOPIC = "/source/frame"

#: Called with each damaged chunk a read skips (instead of raising :class:`DamagedChunkError`).
OnDamaged = Callable[[DamagedChunk], None]


@dataclass(frozen=True)
class RawMessage:
    """An encoded message of a physical channel."""

    topic: str
    log_time: int
    sequence: int
    data: bytes


@dataclass(frozen=True)
class ChannelInfo:
    """A physical channel of a log.

    Attributes:
        topic: Physical MCAP topic.
        logical_topic: The stage topic it belongs to (``fslam.topic`` metadata).
        role: ``primary`` (decoded from) or ``view`` (Foxglove view for viewers).
        schema_name: Schema name.
        schema_encoding: Schema encoding.
        schema_data: Schema bytes.
        message_encoding: Message encoding.
        schema_version: fslam schema version (0 for channels without one).
        metadata: Channel metadata.
        count: Messages on the channel.
        path: File the channel is read from (after overlay resolution).
    """

    topic: str
    logical_topic: str
    role: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str
    schema_version: int
    metadata: Mapping[str, str]
    count: int
    path: Path

    def to_def(self) -> ChannelDef:
        """The channel definition to write an identical channel into another log."""
        meta = {k: v for k, v in self.metadata.items() if k != META_LANE}
        return ChannelDef(
            topic=self.topic,
            schema_name=self.schema_name,
            schema_data=self.schema_data,
            lane=Lane(self.metadata.get(META_LANE, Lane.SMALL.value)),
            metadata=meta,
            schema_encoding=self.schema_encoding,
            message_encoding=self.message_encoding,
        )


@dataclass(frozen=True)
class FrameBundle:
    """All decoded messages of one frame on the requested logical topics.

    ``damaged`` is set (only by reads that skip damaged chunks) when a damaged chunk, or a chunk an
    earlier repair or replay recorded as lost, covers the frame's stamp: some of its messages may be
    missing.
    """

    frame: int
    stamp_ns: int
    messages: dict[str, Any] = field(default_factory=dict)
    damaged: bool = False


def file_sha256(path: str | Path) -> str:
    """SHA-256 hex digest of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _known_version(schema_name: str, part: str | None) -> int | None:
    if part is not None:
        return msgs.schema_version(msgs.Frame)
    cls = msgs.MESSAGE_TYPES.get(schema_name)
    return None if cls is None else msgs.schema_version(cls)


class LogFile:
    """One physical MCAP file written by fslam (no overlay resolution)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise LogError(f"{self.path}: no such file")
        if self.path.is_dir():
            raise LogError(f"{self.path}: is a directory, not a log file")
        self.size = self.path.stat().st_size
        with open(self.path, "rb") as f:
            head = f.read(8)
            complete = False
            if self.size >= 8 + _FOOTER_LEN + 8:
                f.seek(self.size - 8 - _FOOTER_LEN)
                tail = f.read(_FOOTER_LEN + 8)
                complete = tail[-8:] == MAGIC and tail[0] == Opcode.FOOTER
        if head != MAGIC:
            raise NotMcapError(f"{self.path}: not an MCAP file (it does not start with the MCAP magic bytes)")
        self.truncated = not complete
        self.header: Header | None = None
        self.schemas: dict[int, Schema] = {}
        self.channels_by_id: dict[int, Channel] = {}
        self.metadata: list[Metadata] = []
        self._attachments: list[Attachment] | None = None
        self._messages: list[tuple[int, int, int, int, bytes]] | None = None  # truncated path only
        self.chunk_indexes: list[ChunkIndex] = []
        self.counts: Counter[int] = Counter()
        self.time_range: tuple[int, int] | None = None
        self.truncation_note = ""
        #: Damaged chunks the scan of a truncated file (or one with a damaged summary) stepped over.
        self.scan_damaged: list[DamagedChunk] = []
        self._scan_damaged_ids: list[tuple[DamagedChunk, set[int]]] = []
        self._ticks: list[tuple[int, int]] | None = None
        self._ranges: dict[int, tuple[int, int]] | None = None
        #: The file whose ``/source/frame`` ticks date this file's chunks (an overlay's parent).
        self.clock: LogFile = self
        if complete:
            try:
                self._read_summary()
            except Exception as exc:  # a damaged summary: fall back to the scan
                self.truncated = True
                self.truncation_note = f"summary unreadable ({exc})"
                self.schemas, self.channels_by_id, self.metadata = {}, {}, []
                self.chunk_indexes, self.counts, self.time_range = [], Counter(), None
        if self.truncated:
            self._scan()
        run = [m for m in self.metadata if m.name == RUN_METADATA]
        if not run and self.header is not None and self.header.profile == PROFILE:
            raise LogError(
                f"{self.path}: an fslam log (profile {PROFILE!r}) whose '{RUN_METADATA}' metadata record is "
                f"missing or damaged{f' ({self.truncation_note})' if self.truncation_note else ''}; without it "
                "the log can be neither read nor repaired"
            )
        if not run:
            profile = self.header.profile if self.header else "?"
            library = self.header.library if self.header else "?"
            encodings = sorted({c.message_encoding for c in self.channels_by_id.values()})
            what = "a ROS 2 bag" if profile == "ros2" else "an MCAP file"
            raise ForeignLogError(
                f"{self.path}: {what} written by {library!r} (profile {profile!r}, message encodings "
                f"{encodings}), not an fslam log: it has no '{RUN_METADATA}' metadata record"
            )
        self.run_info = RunInfo.from_metadata(run[0].metadata, path=str(self.path))
        end = [m for m in self.metadata if m.name == END_METADATA]
        self.end: dict[str, str] = dict(end[-1].metadata) if end else {}
        self.channels: dict[str, Channel] = {c.topic: c for c in self.channels_by_id.values()}
        #: ``fslam.damage`` records: what this file lost to damaged input when it was written.
        self.damage_records: list[DamageRecord] = [
            DamageRecord.from_metadata(m.metadata, path=str(self.path))
            for m in self.metadata
            if m.name == DAMAGE_METADATA
        ]

    # -- opening ----------------------------------------------------------------------------------
    def _read_summary(self) -> None:
        with open(self.path, "rb") as f:
            self._check_summary_crc(f)
            f.seek(0)
            reader = SeekingReader(f)
            self.header = reader.get_header()
            summary = reader.get_summary()
            if summary is None:
                raise LogError("no summary")
            self.schemas = dict(summary.schemas)
            self.channels_by_id = dict(summary.channels)
            self.chunk_indexes = list(summary.chunk_indexes)
            st = summary.statistics
            if st is not None:
                self.counts = Counter(st.channel_message_counts)
                if st.message_count:
                    self.time_range = (st.message_start_time, st.message_end_time)
            self.metadata = list(reader.iter_metadata())

    def _check_summary_crc(self, f: Any) -> None:
        """Compare the footer's summary CRC with the summary bytes (a mismatch means a damaged summary)."""
        footer_at = self.size - 8 - _FOOTER_LEN
        f.seek(footer_at + 9)
        summary_start, _offsets, crc = struct.unpack("<QQI", f.read(20))
        if summary_start == 0 or crc == 0:
            return
        if not 8 <= summary_start <= footer_at:
            raise LogError(f"the footer's summary offset {summary_start} is outside the file")
        f.seek(summary_start)
        actual = zlib.crc32(f.read(footer_at + 25 - summary_start))
        if actual != crc:
            raise LogError(f"summary CRC mismatch (footer says {crc:#010x}, summary has {actual:#010x})")

    def _scan(self) -> None:
        """Recover every intact record up to the first incomplete one.

        A chunk that is framed correctly (its length fits the file) but cannot be decompressed or
        fails its CRC is stepped over and listed in :attr:`scan_damaged`, with the channels of the
        message indexes that follow it; the scan goes on with the next record.
        """
        messages: list[tuple[int, int, int, int, bytes]] = []
        attachments: list[Attachment] = []
        pending: tuple[DamagedChunk, set[int]] | None = None
        n = 0
        with open(self.path, "rb") as f:
            f.seek(8)
            pos = 8
            while True:
                head = f.read(9)
                if len(head) < 9:
                    if not self.truncation_note:
                        self.truncation_note = f"ends inside a record header at byte {pos}"
                    break
                opcode, length = struct.unpack("<BQ", head)
                if pos + 9 + length > self.size:
                    self.truncation_note = f"record at byte {pos} runs past the end of the file"
                    break
                body = f.read(length)
                record_at = pos
                pos += 9 + length
                stream = ReadDataStream(io.BytesIO(body))
                if pending is not None and opcode != Opcode.MESSAGE_INDEX:
                    self._scan_damaged_ids.append(pending)
                    pending = None
                if pending is not None:
                    with contextlib.suppress(Exception):  # a damaged message index names no channel
                        pending[1].add(MessageIndex.read(stream).channel_id)
                    continue
                try:
                    if opcode == Opcode.HEADER:
                        self.header = Header.read(stream)
                    elif opcode == Opcode.SCHEMA:
                        s = Schema.read(stream)
                        self.schemas[s.id] = s
                    elif opcode == Opcode.CHANNEL:
                        c = Channel.read(stream)
                        self.channels_by_id[c.id] = c
                    elif opcode == Opcode.METADATA:
                        self.metadata.append(Metadata.read(stream))
                    elif opcode == Opcode.ATTACHMENT:
                        attachments.append(Attachment.read(stream))
                    elif opcode == Opcode.CHUNK:
                        chunk = Chunk.read(stream)
                        try:
                            records = _chunk_records(chunk, self.path)
                        except _ChunkDamageError as exc:
                            stub = DamagedChunk(
                                self.path,
                                record_at,
                                (),
                                chunk.message_start_time,
                                chunk.message_end_time,
                                None,
                                str(exc),
                            )
                            pending = (stub, set())
                            continue
                        for rec in records:
                            if isinstance(rec, Message):
                                messages.append((rec.log_time, n, rec.channel_id, rec.sequence, rec.data))
                                self.counts[rec.channel_id] += 1
                                n += 1
                            elif isinstance(rec, Schema):
                                self.schemas[rec.id] = rec
                            elif isinstance(rec, Channel):
                                self.channels_by_id[rec.id] = rec
                    elif opcode == Opcode.MESSAGE:
                        rec = Message.read(stream, length)
                        messages.append((rec.log_time, n, rec.channel_id, rec.sequence, rec.data))
                        self.counts[rec.channel_id] += 1
                        n += 1
                    elif opcode == Opcode.DATA_END:
                        break
                except Exception as exc:
                    self.truncation_note = f"record at byte {pos - 9 - length} is damaged ({exc})"
                    break
        if pending is not None:
            self._scan_damaged_ids.append(pending)
        messages.sort(key=lambda m: (m[0], m[3], m[1]))  # log time, frame (sequence), file order
        self._messages = messages
        done = []
        for stub, ids in self._scan_damaged_ids:
            topics = tuple(sorted(self.channels_by_id[c].topic for c in ids if c in self.channels_by_id))
            full = DamagedChunk(stub.path, stub.offset, topics, stub.start_ns, stub.end_ns, None, stub.reason)
            done.append((full, ids))
        self._scan_damaged_ids = done
        self.scan_damaged = [d for d, _ in done]
        if messages:
            self.time_range = (messages[0][0], messages[-1][0])
        self._attachments = attachments

    # -- access -----------------------------------------------------------------------------------
    def channel_infos(self) -> list[ChannelInfo]:
        """Channels of this file, in channel id order."""
        out = []
        for cid in sorted(self.channels_by_id):
            c = self.channels_by_id[cid]
            s = self.schemas.get(c.schema_id)
            out.append(
                ChannelInfo(
                    topic=c.topic,
                    logical_topic=c.metadata.get(META_TOPIC, c.topic),
                    role=c.metadata.get(META_ROLE, "primary"),
                    schema_name=s.name if s else "",
                    schema_encoding=s.encoding if s else "",
                    schema_data=s.data if s else b"",
                    message_encoding=c.message_encoding,
                    schema_version=int(c.metadata.get(META_VERSION, "0")),
                    metadata=dict(c.metadata),
                    count=self.counts.get(cid, 0),
                    path=self.path,
                )
            )
        return out

    def channel_time_ranges(self) -> dict[int, tuple[int, int]]:
        """First and last log time (ns) of every channel id with messages, without reading message data.

        A complete file answers from its chunk indexes and, per channel, the message indexes of only
        the chunks that can hold its first or last message; a truncated file from the messages its
        scan recovered. A message index that cannot be read falls back to its chunk's time range.
        """
        if self._ranges is not None:
            return dict(self._ranges)
        ranges: dict[int, tuple[int, int]] = {}
        if self._messages is not None:
            for log_time, _, cid, _, _ in self._messages:
                lo, hi = ranges.get(cid, (log_time, log_time))
                ranges[cid] = (min(lo, log_time), max(hi, log_time))
            self._ranges = ranges
            return dict(ranges)
        by_channel: dict[int, list[ChunkIndex]] = {}
        for ci in self.chunk_indexes:
            for cid in ci.message_index_offsets:
                by_channel.setdefault(cid, []).append(ci)
        with open(self.path, "rb") as f:
            for cid, cis in by_channel.items():
                first: int | None = None
                for ci in sorted(cis, key=lambda c: c.message_start_time):
                    if first is not None and ci.message_start_time >= first:
                        break
                    times = self._index_times(f, ci, cid)
                    if times:
                        first = min(times) if first is None else min(first, *times)
                last: int | None = None
                for ci in sorted(cis, key=lambda c: c.message_end_time, reverse=True):
                    if last is not None and ci.message_end_time <= last:
                        break
                    times = self._index_times(f, ci, cid)
                    if times:
                        last = max(times) if last is None else max(last, *times)
                if first is not None and last is not None:
                    ranges[cid] = (first, last)
        self._ranges = ranges
        return dict(ranges)

    def _index_times(self, f: Any, ci: ChunkIndex, cid: int) -> list[int]:
        """Log times in the message index of channel ``cid`` in chunk ``ci`` (the chunk's range if unreadable)."""
        fallback = [ci.message_start_time, ci.message_end_time]
        at = ci.message_index_offsets[cid]
        if not 8 <= at <= self.size - 9:
            return fallback
        f.seek(at)
        opcode, length = struct.unpack("<BQ", f.read(9))
        if opcode != Opcode.MESSAGE_INDEX or at + 9 + length > self.size:
            return fallback
        try:
            index = MessageIndex.read(ReadDataStream(io.BytesIO(f.read(length))))
        except Exception:  # a damaged message index: the chunk's range still bounds the channel
            return fallback
        if index.channel_id != cid:
            return fallback
        return [t for t, _ in index.records]

    def iter_raw(
        self, topics: Iterable[str] | None = None, *, on_damaged: OnDamaged | None = None
    ) -> Iterator[RawMessage]:
        """Encoded messages of the given physical topics (all when None), in log-time order.

        Ties in log time are ordered by sequence (the frame index), then by file position, so the
        end-of-run pseudo-frame (which shares the last frame's stamp) always follows the last frame.

        Every chunk read is decompressed and checked (size, CRC). A damaged chunk that holds a
        requested channel raises :class:`DamagedChunkError`, or, with ``on_damaged``, is reported to
        it and skipped. It is reported before any message at or after its first log time is yielded,
        so a caller can tell which of the frames it has not seen yet are affected.
        """
        wanted = None if topics is None else set(topics)
        ids = (
            set(self.channels_by_id)
            if wanted is None
            else {c.id for c in self.channels_by_id.values() if c.topic in wanted}
        )
        if self._messages is not None:
            for stub, held in self._scan_damaged_ids:
                if not held or held & ids:  # unknown channels: it may hold any
                    self._report(self._dated(stub), on_damaged)
            for log_time, _, cid, seq, data in self._messages:
                if cid in ids:
                    yield RawMessage(self.channels_by_id[cid].topic, log_time, seq, data)
            return
        if not ids:
            return

        def bad(ci: ChunkIndex, reason: str) -> None:
            self._report(self.describe_chunk(ci, reason), on_damaged)

        yield from self._iter_chunks(ids, bad)

    @staticmethod
    def _report(chunk: DamagedChunk, on_damaged: OnDamaged | None) -> None:
        if on_damaged is None:
            raise DamagedChunkError(chunk)
        on_damaged(chunk)

    def ticks(self) -> list[tuple[int, int]]:
        """(stamp, frame) of every readable ``/source/frame`` tick of this file (damaged chunks skipped)."""
        if self._ticks is None:
            self._ticks = []  # guards against re-entry while reading them
            self._ticks = sorted(
                (m.log_time, m.sequence) for m in self.iter_raw([FRAME_TOPIC], on_damaged=lambda _: None)
            )
        return self._ticks

    def frame_count(self) -> int:
        """Frames of the file: its ``/source/frame`` count (summary statistics, or the scan)."""
        return sum(self.counts.get(c.id, 0) for c in self.channels_by_id.values() if c.topic == FRAME_TOPIC)

    def _dated(self, chunk: DamagedChunk) -> DamagedChunk:
        """The chunk with the frames its log-time range covers (from :attr:`clock`'s ticks)."""
        try:
            frames = frames_in_range(
                self.clock.ticks(), self.clock.frame_count(), chunk.start_ns, chunk.end_ns
            )
        except LogError:
            frames = None
        return DamagedChunk(
            chunk.path, chunk.offset, chunk.topics, chunk.start_ns, chunk.end_ns, frames, chunk.reason
        )

    def describe_chunk(self, ci: ChunkIndex, reason: str) -> DamagedChunk:
        """A damaged chunk of this file, described from its chunk index."""
        topics = tuple(
            sorted(self.channels_by_id[c].topic for c in ci.message_index_offsets if c in self.channels_by_id)
        )
        stub = DamagedChunk(
            self.path, ci.chunk_start_offset, topics, ci.message_start_time, ci.message_end_time, None, reason
        )
        return self._dated(stub)

    def _read_chunk(self, f: Any, ci: ChunkIndex) -> Chunk:
        """The chunk record an index points at, read within the index's bounds."""
        if (
            ci.chunk_start_offset < 8
            or ci.chunk_start_offset + ci.chunk_length > self.size
            or ci.chunk_length < 9
        ):
            raise _ChunkDamageError(f"the chunk index points outside the file (length {ci.chunk_length})")
        f.seek(ci.chunk_start_offset)
        raw = f.read(ci.chunk_length)
        opcode, length = struct.unpack_from("<BQ", raw)
        if opcode != Opcode.CHUNK or length != ci.chunk_length - 9:
            raise _ChunkDamageError(f"no chunk record there (opcode {opcode:#04x}, length {length})")
        try:
            chunk = Chunk.read(ReadDataStream(io.BytesIO(raw[9:])))
        except Exception as exc:
            raise _ChunkDamageError(f"its header does not parse: {exc}") from None
        if (chunk.compression, len(chunk.data), chunk.uncompressed_size) != (
            ci.compression,
            ci.compressed_size,
            ci.uncompressed_size,
        ):
            raise _ChunkDamageError("its header disagrees with the chunk index (compression or sizes)")
        return chunk

    def _iter_chunks(self, ids: set[int], bad: Callable[[ChunkIndex, str], None]) -> Iterator[RawMessage]:
        """Messages of channel ``ids`` from the chunks that hold any, merged in (log time, sequence) order.

        Only chunks whose message indexes list a requested channel are read and decompressed (so a
        read of small-lane topics never touches the bulk lane). Faster than
        ``SeekingReader.iter_messages`` because it skips record objects: chunk payloads are parsed
        with ``struct`` directly. A chunk that is unreadable goes to ``bad`` (which raises or
        returns; then the chunk is skipped).
        """
        chunks = sorted(
            (c for c in self.chunk_indexes if ids & c.message_index_offsets.keys()),
            key=lambda c: (c.message_start_time, c.chunk_start_offset),
        )
        topics = {cid: self.channels_by_id[cid].topic for cid in ids}
        heap: list[tuple[int, int, int, int, RawMessage]] = []
        unpack_head = struct.Struct("<BQ").unpack_from
        unpack_msg = struct.Struct("<HIQQ").unpack_from
        msg_op = int(Opcode.MESSAGE)
        with open(self.path, "rb") as f:
            for ci in chunks:
                while heap and heap[0][0] < ci.message_start_time:
                    yield heapq.heappop(heap)[4]
                try:
                    data = _decompress(self._read_chunk(f, ci), self.path)
                    found = _parse_messages(
                        data, ids, topics, ci.chunk_start_offset, unpack_head, unpack_msg, msg_op
                    )
                except _ChunkDamageError as exc:
                    bad(ci, str(exc))
                    continue
                for item in found:
                    heapq.heappush(heap, item)
        while heap:
            yield heapq.heappop(heap)[4]

    def attachments(self) -> list[Attachment]:
        """All attachments of the file."""
        if self._attachments is None:
            try:
                with open(self.path, "rb") as f:
                    self._attachments = list(SeekingReader(f).iter_attachments())
            except Exception as exc:  # an attachment index or record that is damaged
                raise LogError(f"{self.path}: an attachment cannot be read ({exc})") from None
        return [unpack_attachment(a, self.path) for a in self._attachments]  # as attached (zstd undone)


class Log:
    """A log with its overlay chain resolved.

    Attributes:
        path: The file that was opened.
        files: The chain, newest first (a standalone log has one file).
        run_info: Run metadata of the opened file.
    """

    def __init__(self, files: list[LogFile]) -> None:
        self.files = files
        self.path = files[0].path
        self.run_info = files[0].run_info
        self._channels: list[ChannelInfo] | None = None
        self._source: dict[str, tuple[LogFile, Channel]] = {}
        for depth, lf in enumerate(files):
            owned = None if depth == 0 else set()
            for newer in files[:depth]:
                if owned is not None:
                    owned |= set(newer.run_info.owned_topics)
            for topic, ch in lf.channels.items():
                if topic in self._source:
                    continue
                logical = ch.metadata.get(META_TOPIC, topic)
                if owned is not None and logical in owned:
                    continue  # a newer log recomputed this topic (possibly with no messages)
                self._source[topic] = (lf, ch)
        clock = self._source.get(FRAME_TOPIC)
        if clock is not None:
            for lf in files:
                lf.clock = clock[0]  # an overlay's chunks are dated by its parent's ticks

    @property
    def truncated(self) -> bool:
        """The opened file has no valid summary (its recorder did not finish)."""
        return self.files[0].truncated

    def channels(self) -> list[ChannelInfo]:
        """Physical channels after overlay resolution, ordered by topic."""
        if self._channels is None:
            infos = {}
            for lf in self.files:
                for info in lf.channel_infos():
                    src = self._source.get(info.topic)
                    if src is not None and src[0] is lf:
                        infos[info.topic] = info
            self._channels = [infos[t] for t in sorted(infos)]
        return list(self._channels)

    def logical_topics(self) -> dict[str, list[ChannelInfo]]:
        """Physical channels grouped by logical topic."""
        out: dict[str, list[ChannelInfo]] = {}
        for info in self.channels():
            out.setdefault(info.logical_topic, []).append(info)
        return out

    def lost(self, topics: Iterable[str]) -> list[DamagedChunk]:
        """Chunks that files of the chain were written without (``fslam.damage``), as far as they matter
        for the given physical topics: the chunks a repair dropped that held one of them, and the
        chunks a ``--skip-damaged`` replay skipped when it wrote one of them.
        """
        wanted = set(topics)
        out: list[DamagedChunk] = []
        for lf in self.files:
            for rec in lf.damage_records:
                if rec.by == "replay":
                    if wanted & {t for t, (src, _) in self._source.items() if src is lf}:
                        out.extend(rec.chunks)
                else:
                    out.extend(c for c in rec.chunks if not c.topics or wanted & set(c.topics))
        return out

    def iter_raw(
        self, topics: Iterable[str] | None = None, *, on_damaged: OnDamaged | None = None
    ) -> Iterator[RawMessage]:
        """Encoded messages of physical topics in (log time, sequence) order, each from the file that owns it.

        A damaged chunk raises :class:`DamagedChunkError`, or goes to ``on_damaged`` and is skipped.
        """
        wanted = set(self._source) if topics is None else set(topics) & set(self._source)
        per_file: dict[int, set[str]] = {}
        for t in wanted:
            per_file.setdefault(id(self._source[t][0]), set()).add(t)
        streams = []
        for rank, lf in enumerate(self.files):
            ts = per_file.get(id(lf))
            if ts:
                streams.append(_keyed(lf.iter_raw(ts, on_damaged=on_damaged), rank))
        for *_, m in heapq.merge(*streams):
            yield m

    def codec(self, logical_topic: str) -> Codec:
        """The codec to decode a logical topic (checks the schema version)."""
        group = self.logical_topics().get(logical_topic)
        if not group:
            raise LogError(f"{self.path}: no channel for topic {logical_topic}")
        primary = [c for c in group if c.role == "primary"]
        if not primary:
            raise LogError(f"{self.path}: topic {logical_topic} has no primary channel")
        meta_by_topic = {c.topic: c.metadata for c in group}
        part = primary[0].metadata.get(META_PART)
        if part is not None:
            msg_type: type = msgs.Frame
        else:
            cls = msgs.MESSAGE_TYPES.get(primary[0].schema_name)
            if cls is None:
                raise LogError(
                    f"{self.path}: channel {primary[0].topic} has schema {primary[0].schema_name!r}, "
                    "which this fslam does not know"
                )
            msg_type = cls
        for c in primary:
            known = _known_version(c.schema_name, c.metadata.get(META_PART))
            if known is not None and c.schema_version > known:
                raise SchemaVersionError(
                    f"{c.path}: channel {c.topic} uses schema {c.schema_name} v{c.schema_version}, but this "
                    f"fslam reads up to v{known}; upgrade fslam"
                )
        stage = primary[0].metadata.get("fslam.stage", "")
        return codec_for_topic(logical_topic, msg_type, stage=stage, channel_metadata=meta_by_topic)

    def iter_frames(
        self, logical_topics: Iterable[str], *, on_damaged: OnDamaged | None = None
    ) -> Iterator[FrameBundle]:
        """Decoded messages of the given logical topics, grouped by frame, in frame order.

        A damaged chunk raises :class:`DamagedChunkError`. With ``on_damaged``, it is reported there
        and skipped instead, and every bundle whose stamp it covers is marked ``damaged`` (so are
        bundles covered by a chunk the chain records as lost, :meth:`lost`); a multi-part message
        with a part in a skipped chunk is then left out of its bundle.
        """
        codecs: dict[str, Codec] = {}
        phys_to_logical: dict[str, str] = {}
        present = self.logical_topics()
        for lt in logical_topics:
            if lt not in present:
                continue
            codec = self.codec(lt)
            codecs[lt] = codec
            for p in codec.primary_topics():
                phys_to_logical[p] = lt
        current: tuple[int, int] | None = None
        parts: dict[str, dict[str, bytes]] = {}
        skipping = on_damaged is not None
        damaged: list[DamagedChunk] = self.lost(phys_to_logical) if skipping else []
        lenient = self.truncated or any(lf.damage_records for lf in self.files)

        def seen(chunk: DamagedChunk) -> None:
            damaged.append(chunk)
            assert on_damaged is not None
            on_damaged(chunk)

        def flush(key: tuple[int, int]) -> FrameBundle:
            stamp, frame = key
            hit = skipping and any(d.covers(stamp) for d in damaged)
            bundle = FrameBundle(frame, stamp, damaged=hit)
            for lt, p in parts.items():
                try:
                    bundle.messages[lt] = codecs[lt].decode(p, frame, stamp)
                except IncompleteMessageError as exc:
                    if not (lenient or hit):
                        raise LogError(f"{self.path}: topic {lt}: {exc}") from None
                    # the other parts were in a chunk the crash lost: this frame has no such message
                except msgs.MessageError as exc:
                    raise LogError(f"{self.path}: topic {lt}, frame {frame}: {exc}") from None
            return bundle

        for m in self.iter_raw(phys_to_logical, on_damaged=seen if skipping else None):
            key = (m.log_time, m.sequence)
            if current is not None and key != current:
                yield flush(current)
                parts = {}
            current = key
            lt = phys_to_logical[m.topic]
            slot = parts.setdefault(lt, {})
            if m.topic in slot:
                raise LogError(f"{self.path}: channel {m.topic} has two messages for frame {m.sequence}")
            slot[m.topic] = m.data
        if current is not None:
            yield flush(current)

    def read_topic(self, logical_topic: str, *, on_damaged: OnDamaged | None = None) -> list[Any]:
        """All decoded messages of one logical topic, in frame order (``on_damaged``: see :meth:`iter_frames`)."""
        return [
            b.messages[logical_topic]
            for b in self.iter_frames([logical_topic], on_damaged=on_damaged)
            if logical_topic in b.messages
        ]

    def attachments(self) -> dict[str, Attachment]:
        """Attachments by name; a newer log's attachment hides the parent's of the same name."""
        out: dict[str, Attachment] = {}
        for lf in reversed(self.files):
            for a in lf.attachments():
                out[a.name] = a
        return out

    def config(self) -> dict[str, Any]:
        """The resolved config the opened log was produced with."""
        return dict(self.run_info.config)


def _parse_messages(
    data: bytes,
    ids: set[int],
    topics: Mapping[int, str],
    order: int,
    unpack_head: Callable[..., tuple[Any, ...]],
    unpack_msg: Callable[..., tuple[Any, ...]],
    msg_op: int,
) -> list[tuple[int, int, int, int, RawMessage]]:
    """Heap items for the messages of channels ``ids`` in a decompressed chunk."""
    out = []
    view = memoryview(data)
    pos, end = 0, len(data)
    try:
        while pos < end:
            op, length = unpack_head(view, pos)
            body = pos + 9
            if body + length > end:
                raise _ChunkDamageError(f"a record at chunk offset {pos} runs past the chunk's end")
            if op == msg_op:
                cid, seq, log_time, _pub = unpack_msg(view, body)
                if cid in ids:
                    payload = bytes(view[body + 22 : body + length])
                    out.append((log_time, seq, order, pos, RawMessage(topics[cid], log_time, seq, payload)))
            pos = body + length
    except struct.error as exc:
        raise _ChunkDamageError(f"its records do not parse: {exc}") from None
    finally:
        del view
    return out


class _ChunkDamageError(Exception):
    """Internal: a chunk is unreadable (the message is the reason); turned into :class:`DamagedChunkError`."""


def _decompress(chunk: Chunk, path: Path) -> bytes:
    """The chunk's records of a chunk of ``path``, decompressed and checked against its size and CRC."""
    try:
        if chunk.compression == "zstd":
            declared = zstandard.frame_content_size(chunk.data)
            if declared >= 0 and declared != chunk.uncompressed_size:  # -1: the frame does not say
                raise _ChunkDamageError(
                    f"its zstd frame declares {declared} bytes, the chunk says {chunk.uncompressed_size}"
                )
            data = zstandard.ZstdDecompressor().decompress(
                chunk.data, max_output_size=chunk.uncompressed_size
            )
        elif chunk.compression == "lz4":
            data = lz4.frame.decompress(chunk.data)
        elif chunk.compression == "":
            data = chunk.data
        else:
            raise _ChunkDamageError(
                f"unknown compression {chunk.compression!r} (not one {path.name} could hold)"
            )
    except _ChunkDamageError:
        raise
    except Exception as exc:  # zstandard.ZstdError, lz4's RuntimeError, ...
        raise _ChunkDamageError(f"{chunk.compression} decompression failed: {exc}") from None
    if len(data) != chunk.uncompressed_size:
        raise _ChunkDamageError(
            f"decompressed to {len(data)} bytes, the chunk says {chunk.uncompressed_size}"
        )
    if chunk.uncompressed_crc != 0:
        crc = zlib.crc32(data)
        if crc != chunk.uncompressed_crc:
            raise _ChunkDamageError(
                f"CRC mismatch: {crc:#010x}, the chunk says {chunk.uncompressed_crc:#010x}"
            )
    return data


def _chunk_records(chunk: Chunk, path: Path) -> list[Any]:
    """The records of a chunk of ``path`` (checked decompression, then parsed)."""
    data = _decompress(chunk, path)
    plain = Chunk(
        message_start_time=chunk.message_start_time,
        message_end_time=chunk.message_end_time,
        uncompressed_size=len(data),
        uncompressed_crc=0,
        compression="",
        data=data,
    )
    try:
        return list(breakup_chunk(plain, validate_crc=False))
    except Exception as exc:
        raise _ChunkDamageError(f"its records do not parse: {exc}") from None


def _keyed(it: Iterator[RawMessage], rank: int) -> Iterator[tuple[int, int, int, int, RawMessage]]:
    for i, m in enumerate(it):
        yield m.log_time, m.sequence, rank, i, m


def _resolve_parent(child: LogFile, *, verify_hash: bool) -> Path:
    ref = child.run_info.replay_of
    assert ref is not None
    p = Path(ref.path)
    if not p.is_absolute():
        p = (child.path.parent / p).resolve()
    if not p.exists():
        raise ParentLogError(
            f"{child.path}: is an overlay of {ref.path}, which is missing (looked for {p}); "
            "keep the parent next to the overlay or replay with --standalone"
        )
    if verify_hash:
        digest = file_sha256(p)
        if digest != ref.sha256:
            raise ParentLogError(
                f"{child.path}: its parent {p} has changed since the overlay was written "
                f"(sha256 {digest[:12]}…, expected {ref.sha256[:12]}…)"
            )
    return p


def open_log(path: str | Path, *, verify_parents: bool = True) -> Log:
    """Open a log, resolving its overlay chain.

    Raises:
        NotMcapError: The file is not MCAP.
        ForeignLogError: The file is MCAP but not written by fslam.
        SchemaVersionError: The log format is newer than this fslam.
        ParentLogError: An overlay's parent is missing or changed.
    """
    files = [LogFile(path)]
    seen = {files[0].path.resolve()}
    while files[-1].run_info.overlay:
        if files[-1].run_info.replay_of is None:
            raise LogError(f"{files[-1].path}: marked as an overlay but names no parent")
        parent = _resolve_parent(files[-1], verify_hash=verify_parents)
        if parent.resolve() in seen:
            raise LogError(f"{files[-1].path}: overlay chain loops back to {parent}")
        seen.add(parent.resolve())
        files.append(LogFile(parent))
    return Log(files)
