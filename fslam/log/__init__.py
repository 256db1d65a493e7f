"""MCAP run logs: writer (two chunk lanes, background thread), reader (truncation, overlays), repair."""

from __future__ import annotations

from fslam.log.channels import ChannelDef, ImageFormat, Lane, codec_for_topic
from fslam.log.errors import (
    ForeignLogError,
    LogError,
    LogExistsError,
    NotMcapError,
    ParentLogError,
    SchemaVersionError,
)
from fslam.log.reader import ChannelInfo, FrameBundle, Log, LogFile, RawMessage, file_sha256, open_log
from fslam.log.runinfo import FORMAT_VERSION, ParentRef, RunInfo, StageMode, StageRun
from fslam.log.writer import Compression, LogConfig, LogWriter

__all__ = [
    "FORMAT_VERSION",
    "ChannelDef",
    "ChannelInfo",
    "Compression",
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
