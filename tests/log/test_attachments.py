"""Large attachments are stored zstd-compressed and read back exactly as attached."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mcap.reader import make_reader

from fslam import msgs
from fslam.log import LogWriter, open_log
from fslam.log.attachments import COMPRESSED
from fslam.log.errors import LogError
from fslam.log.reader import LogFile
from tests.log.helpers import run_info

BIG = json.dumps([{"id": i, "label": "drawer", "box": [i * 0.1, 0.2, 0.3]} for i in range(20_000)]).encode()


def _write(path: Path, attachments: list[tuple[str, str, bytes]]) -> Path:
    w = LogWriter(path, run_info())
    for name, media, data in attachments:
        w.add_attachment(name, media, data)
    w.write("/source/frame", msgs.FrameTick(0, 1000), stage="source")
    w.end_frame(0)
    w.close()
    return path


def test_large_attachment_is_compressed_and_reads_back_exactly(tmp_path: Path) -> None:
    """The file holds the attachment compressed (mcap's own reader sees it so); fslam returns the original."""
    small = b"[run]\nseed = 0\n"
    path = _write(
        tmp_path / "a.mcap",
        [("gt/ann.json", "application/json", BIG), ("config.toml", "application/toml", small)],
    )
    assert path.stat().st_size < len(BIG) / 5
    with open(path, "rb") as f:
        raw = {a.name: a for a in make_reader(f).iter_attachments()}
    assert raw["gt/ann.json"].media_type == "application/json" + COMPRESSED
    assert raw["config.toml"].media_type == "application/toml" and raw["config.toml"].data == small
    got = open_log(path).attachments()
    assert got["gt/ann.json"].data == BIG and got["gt/ann.json"].media_type == "application/json"
    assert got["config.toml"].data == small


def test_truncated_log_still_gives_the_attachment(tmp_path: Path) -> None:
    """A log without its summary (killed recorder) is scanned; its compressed attachment still reads back."""
    path = _write(tmp_path / "a.mcap", [("gt/ann.json", "application/json", BIG)])
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:-300])
    lf = LogFile(cut)
    assert lf.truncated
    assert {a.name: a.data for a in lf.attachments()}["gt/ann.json"] == BIG


def test_damaged_compressed_attachment_names_file_and_attachment(tmp_path: Path) -> None:
    """Bytes that do not decompress are a LogError naming the file and the attachment."""
    path = _write(tmp_path / "a.mcap", [("gt/ann.json", "application/json" + COMPRESSED, b"not zstd at all")])
    with pytest.raises(LogError, match=r"a\.mcap: attachment gt/ann\.json is damaged"):
        open_log(path).attachments()


def test_flipped_byte_in_a_compressed_attachment_is_detected(tmp_path: Path) -> None:
    """The zstd frame's checksum catches a changed byte: an error, never silently different ground truth."""
    from fslam.log.attachments import pack

    media, packed = pack("application/json", BIG)
    bad = bytearray(packed)
    bad[len(bad) // 2] ^= 0x40
    path = _write(tmp_path / "a.mcap", [("gt/ann.json", media, bytes(bad))])
    with pytest.raises(LogError, match=r"attachment gt/ann\.json is damaged"):
        open_log(path).attachments()
