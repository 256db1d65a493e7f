"""The run writer: MCAP with three chunk lanes, written on a background thread.

Why not ``mcap.writer.Writer``: it has a single chunk builder, so image, depth and feature payloads
share chunks with the small decision channels, and a topic-filtered read of the small channels must
decompress every image (ecosystem.md, MCAP pitfall 1). This writer keeps a *small*, a *mid* and a
*bulk* lane (:class:`~fslam.log.channels.Lane`) with their own chunks, and uses the mcap library's
record classes for every byte it writes. A replay from the mapper reads small and mid chunks only.

Crash safety: every finished chunk is written together with its message indexes and flushed to the
operating system, and the small lane is also closed every ``flush_every_frames`` frames; a SIGKILL
loses at most the unfinished chunks (and the messages still queued for the writer thread). A lane's
chunk is only written after the pending chunks of every heavier lane (bulk before mid before small),
so when a message survives a crash, every message of a heavier lane queued before it survives too.
In particular the per-frame ``/source/frame`` tick (small lane, written last in each frame) marks
frames that were recorded completely. ``fslam repair`` rebuilds the summary of such a file.
"""

from __future__ import annotations

import enum
import queue
import struct
import threading
import zlib
from collections import defaultdict
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import lz4.frame
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from fslam import __version__
from fslam.config import check_range, setting
from fslam.log.attachments import pack as pack_attachment
from fslam.log.channels import META_LANE, ChannelDef, Codec, ImageFormat, Lane, codec_for_topic
from fslam.log.errors import LogError, LogExistsError
from fslam.log.runinfo import END_METADATA, PROFILE, RUN_METADATA, RunInfo
from fslam.msgs import Frame

__all__ = ["Compression", "LogConfig", "LogWriter"]

MAGIC = struct.pack("<8B", 137, 77, 67, 65, 80, 48, 13, 10)
LIBRARY = f"fslam/{__version__}"


class Compression(enum.StrEnum):
    """Chunk compression."""

    NONE = "none"
    LZ4 = "lz4"
    ZSTD = "zstd"


@dataclass(frozen=True)
class LogConfig:
    """How logs are written."""

    compression: Compression = setting(Compression.ZSTD, "Chunk compression: none, lz4 or zstd.")
    small_chunk_bytes: int = setting(256 * 1024, "Target uncompressed size of small-lane chunks (bytes).")
    mid_chunk_bytes: int = setting(1024 * 1024, "Target uncompressed size of mid-lane chunks (bytes).")
    bulk_chunk_bytes: int = setting(4 * 1024 * 1024, "Target uncompressed size of bulk-lane chunks (bytes).")
    flush_every_frames: int = setting(
        10, "Close the small-lane chunk every N frames, bounding what a crash can lose (0 = size only)."
    )
    queue_size: int = setting(512, "Messages the writer thread may lag behind before the stage thread waits.")
    image_format: ImageFormat = setting(
        ImageFormat.RAW, "RGB storage on /sensor/rgb: raw (fast; chunk-compressed) or png (smaller, slower)."
    )
    write_timing: bool = setting(True, "Write wall-clock stage timings on /<stage>/timing (ignored by diff).")

    def __post_init__(self) -> None:
        check_range("log.small_chunk_bytes", self.small_chunk_bytes, lo=1024)
        check_range("log.mid_chunk_bytes", self.mid_chunk_bytes, lo=1024)
        check_range("log.bulk_chunk_bytes", self.bulk_chunk_bytes, lo=1024)
        check_range("log.flush_every_frames", self.flush_every_frames, lo=0)
        check_range("log.queue_size", self.queue_size, lo=1)


class _LaneBuilder:
    """Accumulates the records of one chunk."""

    def __init__(self) -> None:
        self.records = RecordBuilder()
        self.indices: dict[int, MessageIndex] = {}
        self.start_time = 0
        self.end_time = 0
        self.count = 0

    def add(self, message: Message) -> None:
        if self.count == 0:
            self.start_time = message.log_time
            self.end_time = message.log_time
        else:
            self.start_time = min(self.start_time, message.log_time)
            self.end_time = max(self.end_time, message.log_time)
        index = self.indices.get(message.channel_id)
        if index is None:
            index = self.indices[message.channel_id] = MessageIndex(channel_id=message.channel_id, records=[])
        index.records.append((message.log_time, self.records.count))
        message.write(self.records)
        self.count += 1

    def size(self) -> int:
        return self.records.count


class _McapFile:
    """Low-level MCAP file writer with three chunk lanes (runs on the writer thread)."""

    def __init__(self, stream: IO[bytes], config: LogConfig) -> None:
        self.stream = stream
        self.config = config
        self.rb = RecordBuilder()
        self.schemas: dict[tuple[str, bytes], Schema] = {}
        self.channels: dict[str, Channel] = {}
        self.channel_lane: dict[int, Lane] = {}
        self.lanes = {lane: _LaneBuilder() for lane in Lane}
        self.limits = {
            Lane.SMALL: config.small_chunk_bytes,
            Lane.MID: config.mid_chunk_bytes,
            Lane.BULK: config.bulk_chunk_bytes,
        }
        self.chunk_indexes: list[ChunkIndex] = []
        self.attachment_indexes: list[AttachmentIndex] = []
        self.metadata_indexes: list[MetadataIndex] = []
        self.stats = Statistics(
            message_count=0,
            schema_count=0,
            channel_count=0,
            attachment_count=0,
            metadata_count=0,
            chunk_count=0,
            message_start_time=0,
            message_end_time=0,
            channel_message_counts=defaultdict(int),
        )
        self.offset = 0
        self._zstd = zstandard.ZstdCompressor(level=3)

    def _emit(self) -> None:
        data = self.rb.end()
        self.stream.write(data)
        self.offset += len(data)

    def start(self) -> None:
        self.stream.write(MAGIC)
        self.offset += len(MAGIC)
        Header(profile=PROFILE, library=LIBRARY).write(self.rb)
        self._emit()

    def register(self, ch: ChannelDef) -> int:
        if ch.topic in self.channels:
            return self.channels[ch.topic].id
        key = (ch.schema_name, ch.schema_data)
        schema = self.schemas.get(key)
        if schema is None:
            schema = Schema(
                id=len(self.schemas) + 1,
                name=ch.schema_name,
                encoding=ch.schema_encoding,
                data=ch.schema_data,
            )
            self.schemas[key] = schema
            self.stats.schema_count += 1
            schema.write(self.rb)
        channel = Channel(
            id=len(self.channels) + 1,
            topic=ch.topic,
            message_encoding=ch.message_encoding,
            schema_id=schema.id,
            metadata={**ch.metadata, META_LANE: ch.lane.value},
        )
        self.channels[ch.topic] = channel
        self.channel_lane[channel.id] = ch.lane
        self.stats.channel_count += 1
        channel.write(self.rb)
        self._emit()
        return channel.id

    def add_message(self, channel_id: int, log_time: int, sequence: int, data: bytes) -> None:
        msg = Message(
            channel_id=channel_id, log_time=log_time, publish_time=log_time, sequence=sequence, data=data
        )
        st = self.stats
        if st.message_count == 0:
            st.message_start_time = log_time
            st.message_end_time = log_time
        else:
            st.message_start_time = min(st.message_start_time, log_time)
            st.message_end_time = max(st.message_end_time, log_time)
        st.message_count += 1
        st.channel_message_counts[channel_id] += 1
        lane = self.channel_lane[channel_id]
        builder = self.lanes[lane]
        builder.add(msg)
        if builder.size() >= self.limits[lane]:
            self.finish_chunk(lane)

    def finish_chunk(self, lane: Lane) -> None:
        builder = self.lanes[lane]
        if builder.count == 0:
            return
        # Heavier lanes go to disk before the lighter chunk that follows them (bulk, then mid, then
        # small), so a frame tick that survives a crash implies that all of its frame's messages did.
        for heavier in Lane:
            if heavier.weight > lane.weight:
                self.finish_chunk(heavier)
        data = builder.records.end()
        comp = self.config.compression
        if comp is Compression.ZSTD:
            compressed, name = self._zstd.compress(data), "zstd"
        elif comp is Compression.LZ4:
            compressed, name = lz4.frame.compress(data), "lz4"
        else:
            compressed, name = data, ""
        chunk = Chunk(
            message_start_time=builder.start_time,
            message_end_time=builder.end_time,
            uncompressed_size=len(data),
            uncompressed_crc=zlib.crc32(data),
            compression=name,
            data=compressed,
        )
        chunk_start = self.offset
        chunk.write(self.rb)
        chunk_length = self.rb.count
        self._emit()
        index = ChunkIndex(
            message_start_time=builder.start_time,
            message_end_time=builder.end_time,
            chunk_start_offset=chunk_start,
            chunk_length=chunk_length,
            message_index_offsets={},
            message_index_length=0,
            compression=name,
            compressed_size=len(compressed),
            uncompressed_size=len(data),
        )
        mi_start = self.offset
        for cid in sorted(builder.indices):
            index.message_index_offsets[cid] = mi_start + self.rb.count
            builder.indices[cid].write(self.rb)
        index.message_index_length = self.rb.count
        self._emit()
        self.chunk_indexes.append(index)
        self.stats.chunk_count += 1
        self.lanes[lane] = _LaneBuilder()
        self.stream.flush()

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        offset = self.offset
        Metadata(name=name, metadata=dict(data)).write(self.rb)
        length = self.rb.count
        self._emit()
        self.metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))
        self.stats.metadata_count += 1
        self.stream.flush()

    def add_attachment(self, name: str, media_type: str, data: bytes, log_time: int) -> None:
        media_type, data = pack_attachment(media_type, data)  # large ground truth: zstd (log/attachments.py)
        offset = self.offset
        Attachment(create_time=0, log_time=log_time, name=name, media_type=media_type, data=data).write(
            self.rb
        )
        length = self.rb.count
        self._emit()
        self.attachment_indexes.append(
            AttachmentIndex(
                offset=offset,
                length=length,
                create_time=0,
                log_time=log_time,
                data_size=len(data),
                name=name,
                media_type=media_type,
            )
        )
        self.stats.attachment_count += 1
        self.stream.flush()

    def finish(self) -> None:
        for lane in Lane:
            self.finish_chunk(lane)
        DataEnd(data_section_crc=0).write(self.rb)
        self._emit()
        summary_start = self.offset
        sb = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: Opcode, records: list[Any]) -> None:
            if not records:
                return
            start = sb.count
            for r in records:
                r.write(sb)
            offsets.append(
                SummaryOffset(
                    group_opcode=opcode, group_start=summary_start + start, group_length=sb.count - start
                )
            )

        group(Opcode.SCHEMA, list(self.schemas.values()))
        group(Opcode.CHANNEL, list(self.channels.values()))
        group(Opcode.STATISTICS, [self.stats])
        group(Opcode.CHUNK_INDEX, self.chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self.attachment_indexes)
        group(Opcode.METADATA_INDEX, self.metadata_indexes)
        summary_offset_start = summary_start + sb.count
        for o in offsets:
            o.write(sb)
        summary = sb.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(
            struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start), crc
        )
        self.stream.write(summary)
        self.offset += len(summary)
        Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc).write(
            self.rb
        )
        self._emit()
        self.stream.write(MAGIC)
        self.offset += len(MAGIC)
        self.stream.flush()


_STOP = object()


class LogWriter:
    """Writes one run to an MCAP file; encoding, compression and I/O run on a writer thread.

    The stage thread only enqueues messages, which must not be mutated after :meth:`write`.

    Args:
        path: Output path; it must not exist (a log is never overwritten).
        run_info: The ``fslam.run`` metadata record.
        config: Log settings.
    """

    def __init__(self, path: str | Path, run_info: RunInfo, config: LogConfig | None = None) -> None:
        self.path = Path(path)
        self.config = config or LogConfig()
        self.run_info = run_info
        try:
            self._stream: IO[bytes] = open(self.path, "xb")  # noqa: SIM115 - closed by close()
        except FileExistsError:
            raise LogExistsError(
                f"{self.path}: exists; fslam never overwrites a log (choose another -o)"
            ) from None
        except OSError as exc:
            raise LogError(f"{self.path}: cannot create ({exc.strerror})") from None
        self._file = _McapFile(self._stream, self.config)
        self._file.start()
        self._file.add_metadata(RUN_METADATA, run_info.to_metadata())
        self._codecs: dict[str, Codec] = {}
        self._channel_ids: dict[str, int] = {}
        self._frames_since_flush = 0
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=self.config.queue_size)
        self._error: BaseException | None = None
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="fslam-log-writer", daemon=True)
        self._thread.start()

    # -- stage-thread API -------------------------------------------------------------------------
    def _check(self) -> None:
        if self._closed:
            raise LogError(f"{self.path}: the writer is closed")
        if self._error is not None:
            raise LogError(f"{self.path}: writing failed: {self._error}") from None

    def write(self, topic: str, msg: Any, *, stage: str) -> None:
        """Queue one message for a logical topic (``stage`` names the producer, for metadata)."""
        self._check()
        self._queue.put(("m", topic, msg, stage))

    def write_raw(self, channel: ChannelDef, log_time: int, sequence: int, data: bytes) -> None:
        """Queue an already encoded message for a physical channel (copying between logs)."""
        self._check()
        self._queue.put(("r", channel, log_time, sequence, data))

    def end_frame(self, frame: int) -> None:
        """Mark the end of a frame (bounds crash loss through ``flush_every_frames``)."""
        self._check()
        self._queue.put(("f", frame))

    def add_attachment(self, name: str, media_type: str, data: bytes, *, log_time: int = 0) -> None:
        """Queue an attachment (config, ground truth)."""
        self._check()
        self._queue.put(("a", name, media_type, data, log_time))

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Queue a metadata record."""
        self._check()
        self._queue.put(("d", name, dict(data)))

    def close(self, end: Mapping[str, str] | None = None) -> None:
        """Write the pending chunks, then the end record and the summary, and close the file.

        Args:
            end: The ``fslam.end`` record (frames, status); ``status`` defaults to ``complete``.
        """
        if self._closed:
            return
        record = {"status": "complete"}
        record.update(end or {})
        # Every chunk goes to disk before the end record, so a file that has it holds all the data.
        self._queue.put(("c",))
        self._queue.put(("d", END_METADATA, record))
        self._queue.put(_STOP)
        self._thread.join()
        self._closed = True
        self._stream.close()
        if self._error is not None:
            raise LogError(f"{self.path}: writing failed: {self._error}") from None

    # -- writer thread ----------------------------------------------------------------------------
    def _codec(self, topic: str, msg: Any, stage: str) -> Codec:
        codec = self._codecs.get(topic)
        if codec is None:
            depth_scale = msg.depth_units_per_m if isinstance(msg, Frame) else 1000.0
            codec = codec_for_topic(
                topic,
                type(msg),
                stage=stage,
                depth_units_per_m=depth_scale,
                image_format=self.config.image_format,
                # the first frame decides: a dataset source's frames carry their image files
                rgb_files=isinstance(msg, Frame) and msg.rgb_file is not None,
                depth_files=isinstance(msg, Frame) and msg.depth_file is not None,
                noise=isinstance(msg, Frame) and msg.noise is not None,  # a synthetic source's frames
            )
            for ch in codec.channels():
                self._channel_ids[ch.topic] = self._file.register(ch)
            self._codecs[topic] = codec
        elif type(msg) is not codec.message_type:
            raise LogError(
                f"topic {topic}: got {type(msg).__name__}, but the channel holds {codec.message_type.__name__}"
            )
        return codec

    def _handle(self, item: Any) -> None:
        kind = item[0]
        if kind == "m":
            _, topic, msg, stage = item
            codec = self._codec(topic, msg, stage)
            for phys, data in codec.encode(msg):
                self._file.add_message(self._channel_ids[phys], msg.stamp_ns, msg.frame, data)
        elif kind == "r":
            _, channel, log_time, sequence, data = item
            cid = self._channel_ids.get(channel.topic)
            if cid is None:
                cid = self._channel_ids[channel.topic] = self._file.register(channel)
            self._file.add_message(cid, log_time, sequence, data)
        elif kind == "f":
            self._frames_since_flush += 1
            n = self.config.flush_every_frames
            if n and self._frames_since_flush >= n:
                self._file.finish_chunk(Lane.SMALL)
                self._frames_since_flush = 0
        elif kind == "c":
            for lane in Lane:
                self._file.finish_chunk(lane)
        elif kind == "a":
            _, name, media_type, data, log_time = item
            self._file.add_attachment(name, media_type, data, log_time)
        elif kind == "d":
            _, name, data = item
            self._file.add_metadata(name, data)

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                break
            if self._error is not None:
                continue  # drain so that the stage thread never blocks on a dead writer
            try:
                self._handle(item)
            except BaseException as exc:  # surfaced on the stage thread by the next call
                self._error = exc
        if self._error is None:
            try:
                self._file.finish()
            except BaseException as exc:
                self._error = exc
