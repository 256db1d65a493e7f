"""Attachments stored zstd-compressed when that saves space, decompressed transparently on reading.

A synthetic run's ground truth (the FunGraph3D-format point cloud and annotations, about 12 MB) is
written once per run but is a tenth of a short log; zstd takes it to about a tenth. The MCAP attachment
keeps its name; its media type gets the parameter ``fslam-compression=zstd`` appended (for example
``application/json; fslam-compression=zstd``), and :func:`unpack` gives back the original media type
and bytes, so every reader of :meth:`fslam.log.reader.LogFile.attachments` sees what was attached.
"""

from __future__ import annotations

import dataclasses

import zstandard
from mcap.records import Attachment

from fslam.log.errors import LogError

__all__ = ["COMPRESSED", "pack", "unpack"]

#: Media type parameter of a compressed attachment.
COMPRESSED = "; fslam-compression=zstd"
_MIN_BYTES = 64 * 1024  # smaller attachments (the config) stay as they are, readable by any tool
_LEVEL = 3


def pack(media_type: str, data: bytes) -> tuple[str, bytes]:
    """``(media type, data)`` to store: compressed when the attachment is large and shrinks by a tenth."""
    if len(data) < _MIN_BYTES or media_type.endswith(COMPRESSED):
        return media_type, data
    packed = zstandard.ZstdCompressor(level=_LEVEL, write_checksum=True, write_content_size=True).compress(
        data
    )
    if len(packed) > 0.9 * len(data):
        return media_type, data
    return media_type + COMPRESSED, packed


def unpack(a: Attachment, path: object) -> Attachment:
    """The attachment as it was attached (decompressed, original media type)."""
    if not a.media_type.endswith(COMPRESSED):
        return a
    try:
        size = zstandard.get_frame_parameters(a.data).content_size
        if size <= 0 or size > 1 << 34:
            raise zstandard.ZstdError(f"declared size {size}")
        data = zstandard.ZstdDecompressor().decompress(a.data, max_output_size=size)
    except zstandard.ZstdError as exc:
        raise LogError(f"{path}: attachment {a.name} is damaged ({exc})") from None
    return dataclasses.replace(a, media_type=a.media_type[: -len(COMPRESSED)], data=data)
