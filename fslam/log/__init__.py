"""MCAP run logs: writer (chunk lanes, background thread), reader (truncation, damage, overlays), repair."""

from __future__ import annotations

from fslam.log.channels import ChannelDef, ImageFormat, Lane, codec_for_topic
from fslam.log.damage import DamagedChunk, DamagedChunkError, DamageRecord
from fslam.log.errors import (
    ForeignLogError,
    LogError,
    LogExistsError,
    NotMcapError,
    ParentLogError,
    SchemaVersionError,
)
from fslam.log.reader import ChannelInfo, FrameBundle, Log, LogFile, RawMessage, file_sha256, open_log
from fslam.log.runinfo import FORMAT_VERSION, BackendKind, ParentRef, RunInfo, StageMode, StageRun
from fslam.log.writer import Compression, LogConfig, LogWriter

__all__ = [
    "FORMAT_VERSION",
    "BackendKind",
    "ChannelDef",
    "ChannelInfo",
    "Compression",
    "DamageRecord",
    "DamagedChunk",
    "DamagedChunkError",
    "ForeignLogError",
    "FrameBundle",
    "ImageFormat",
    "Lane",
    "Log",
    "LogConfig",
    "LogError",
    "LogExistsError",
    "LogFile",
    "LogWriter",
    "NotMcapError",
    "ParentLogError",
    "ParentRef",
    "RawMessage",
    "RunInfo",
    "SchemaVersionError",
    "StageMode",
    "StageRun",
    "codec_for_topic",
    "file_sha256",
    "open_log",
]
