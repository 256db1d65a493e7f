"""The run reader: complete and truncated files, overlays resolved transparently.

:func:`open_log` returns a :class:`Log`. A complete file is read through its summary with the mcap
library's seeking reader; a file whose recorder died (no footer) is scanned record by record, and
everything in finished chunks is recovered. An overlay (a replay that wrote only its recomputed
channels) is merged with its parent chain: a topic comes from the newest log that owns it.
"""

from __future__ import annotations

import hashlib
import heapq
import io
import struct
from collections import Counter
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import lz4.frame
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Attachment, Channel, Chunk, ChunkIndex, Header, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk

from fslam import msgs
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
from fslam.log.errors import (
    ForeignLogError,
    IncompleteMessageError,
    LogError,
    NotMcapError,
    ParentLogError,
    SchemaVersionError,
)
from fslam.log.runinfo import END_METADATA, RUN_METADATA, RunInfo
from fslam.log.writer import MAGIC

__all__ = ["ChannelInfo", "FrameBundle", "Log", "LogFile", "RawMessage", "file_sha256", "open_log"]

_FOOTER_LEN = 1 + 8 + 20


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
    """All decoded messages of one frame on the requested logical topics."""

    frame: int
    stamp_ns: int
    messages: dict[str, Any] = field(default_factory=dict)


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
        if complete:
            try:
                self._read_summary()
            except Exception as exc:  # a damaged summary: fall back to the scan
                self.truncated = True
                self.truncation_note = f"summary unreadable ({exc})"
        if self.truncated:
            self._scan()
        run = [m for m in self.metadata if m.name == RUN_METADATA]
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

    # -- opening ----------------------------------------------------------------------------------
    def _read_summary(self) -> None:
        with open(self.path, "rb") as f:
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

    def _scan(self) -> None:
        """Recover everything up to the first incomplete record."""
        messages: list[tuple[int, int, int, int, bytes]] = []
        attachments: list[Attachment] = []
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
                pos += 9 + length
                stream = ReadDataStream(io.BytesIO(body))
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
                        for rec in breakup_chunk(chunk, validate_crc=True):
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
        messages.sort(key=lambda m: (m[0], m[3], m[1]))  # log time, frame (sequence), file order
        self._messages = messages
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

    def iter_raw(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """Encoded messages of the given physical topics (all when None), in log-time order.

        Ties in log time are ordered by sequence (the frame index), then by file position, so the
        end-of-run pseudo-frame (which shares the last frame's stamp) always follows the last frame.
        """
        wanted = None if topics is None else set(topics)
        if self._messages is not None:
            ids = (
                None if wanted is None else {c.id for c in self.channels_by_id.values() if c.topic in wanted}
            )
            for log_time, _, cid, seq, data in self._messages:
                if ids is None or cid in ids:
                    yield RawMessage(self.channels_by_id[cid].topic, log_time, seq, data)
            return
        ids = (
            set(self.channels_by_id)
            if wanted is None
            else {c.id for c in self.channels_by_id.values() if c.topic in wanted}
        )
        if not ids:
            return
        yield from self._iter_chunks(ids)

    def _iter_chunks(self, ids: set[int]) -> Iterator[RawMessage]:
        """Messages of channel ``ids`` from the chunks that hold any, merged in (log time, sequence) order.

        Only chunks whose message indexes list a requested channel are read and decompressed (so a
        read of small-lane topics never touches the bulk lane). Faster than
        ``SeekingReader.iter_messages`` because it skips record objects: chunk payloads are parsed
        with ``struct`` directly.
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
                f.seek(ci.chunk_start_offset + 9)
                chunk = Chunk.read(ReadDataStream(f))
                data = _decompress(chunk, self.path)
                view = memoryview(data)
                pos, end, order = 0, len(data), ci.chunk_start_offset
                while pos < end:
                    op, length = unpack_head(view, pos)
                    body = pos + 9
                    if op == msg_op:
                        cid, seq, log_time, _pub = unpack_msg(view, body)
                        if cid in ids:
                            payload = bytes(view[body + 22 : body + length])
                            heapq.heappush(
                                heap,
                                (log_time, seq, order, pos, RawMessage(topics[cid], log_time, seq, payload)),
                            )
                    pos = body + length
                del view
        while heap:
            yield heapq.heappop(heap)[4]

    def attachments(self) -> list[Attachment]:
        """All attachments of the file."""
        if self._attachments is None:
            with open(self.path, "rb") as f:
                self._attachments = list(SeekingReader(f).iter_attachments())
        return self._attachments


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

    def iter_raw(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """Encoded messages of physical topics in (log time, sequence) order, each from the file that owns it."""
        wanted = set(self._source) if topics is None else set(topics) & set(self._source)
        per_file: dict[int, set[str]] = {}
        for t in wanted:
            per_file.setdefault(id(self._source[t][0]), set()).add(t)
        streams = []
        for rank, lf in enumerate(self.files):
            ts = per_file.get(id(lf))
            if ts:
                streams.append(_keyed(lf.iter_raw(ts), rank))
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

    def iter_frames(self, logical_topics: Iterable[str]) -> Iterator[FrameBundle]:
        """Decoded messages of the given logical topics, grouped by frame, in frame order."""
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

        def flush(key: tuple[int, int]) -> FrameBundle:
            stamp, frame = key
            bundle = FrameBundle(frame, stamp)
            for lt, p in parts.items():
                try:
                    bundle.messages[lt] = codecs[lt].decode(p, frame, stamp)
                except IncompleteMessageError as exc:
                    if not self.truncated:
                        raise LogError(f"{self.path}: topic {lt}: {exc}") from None
                    # the other parts were in a chunk the crash lost: this frame has no such message
                except msgs.MessageError as exc:
                    raise LogError(f"{self.path}: topic {lt}, frame {frame}: {exc}") from None
            return bundle

        for m in self.iter_raw(phys_to_logical):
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

    def read_topic(self, logical_topic: str) -> list[Any]:
        """All decoded messages of one logical topic, in frame order."""
        return [
            b.messages[logical_topic]
            for b in self.iter_frames([logical_topic])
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


def _decompress(chunk: Chunk, path: Path) -> bytes:
    if chunk.compression == "zstd":
        return zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    if chunk.compression == "lz4":
        return lz4.frame.decompress(chunk.data)
    if chunk.compression == "":
        return chunk.data
    raise LogError(f"{path}: chunk compression {chunk.compression!r} is not supported")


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
