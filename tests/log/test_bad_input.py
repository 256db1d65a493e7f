"""Bad input: one clear message naming the file, no traceback, nothing written over the input."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer

from fslam import msgs
from fslam.log import ForeignLogError, LogExistsError, NotMcapError, SchemaVersionError, open_log
from fslam.log import runinfo as runinfo_mod
from fslam.msgs import base as msgs_base
from tests.conftest import CliResult, sha256
from tests.log.helpers import frame, write_log


def _ros2_bag(path: Path) -> Path:
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="rosbag2_storage_mcap")
        sid = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        cid = w.register_channel("/chatter", "cdr", sid)
        for i in range(3):
            w.add_message(cid, log_time=i, publish_time=i, data=b"\x00\x01\x00\x00\x03\x00\x00\x00hi\x00")
        w.finish()
    return path


def _assert_one_line_error(r: CliResult, *needles: str) -> None:
    assert r.exit_code == 1, r
    lines = [line for line in r.stderr.strip().splitlines() if line.strip()]
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr + r.stdout
    for n in needles:
        assert n in r.stderr, (n, r.stderr)


def test_not_mcap(tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    """A text file: NotMcapError naming it; info exits 1 with one line."""
    p = tmp_path / "notes.mcap"
    p.write_text("hello, I am not a log\n" * 10)
    before = sha256(p)
    with pytest.raises(NotMcapError, match=r"notes\.mcap"):
        open_log(p)
    _assert_one_line_error(cli("info", p), "notes.mcap", "not an MCAP file")
    _assert_one_line_error(cli("replay", p, "-o", tmp_path / "out.mcap"), "notes.mcap")
    assert sha256(p) == before
    assert not (tmp_path / "out.mcap").exists()


def test_empty_and_missing_files(tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    """An empty file and a missing path are clear errors."""
    (tmp_path / "empty.mcap").write_bytes(b"")
    _assert_one_line_error(cli("info", tmp_path / "empty.mcap"), "empty.mcap")
    _assert_one_line_error(cli("info", tmp_path / "nope.mcap"), "nope.mcap", "no such file")


def test_ros2_bag_is_recognised_as_foreign(tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    """An MCAP written by rosbag2 is named as a ROS 2 bag, not an fslam log."""
    bag = _ros2_bag(tmp_path / "bag_0.mcap")
    before = sha256(bag)
    with pytest.raises(ForeignLogError, match="ROS 2 bag"):
        open_log(bag)
    _assert_one_line_error(cli("info", bag), "bag_0.mcap", "ROS 2 bag", "not an fslam log")
    _assert_one_line_error(cli("replay", bag, "-o", tmp_path / "o.mcap"), "bag_0.mcap")
    r = cli("diff", bag, bag)
    assert r.exit_code == 2 and "ROS 2 bag" in r.stderr
    assert sha256(bag) == before
    assert not (tmp_path / "o.mcap").exists()


def test_newer_schema_version_is_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, cli: Callable[..., CliResult]
) -> None:
    """A channel written by a newer fslam (schema v99) is refused when decoded, naming channel and versions."""
    rng = np.random.default_rng(0)
    tr = msgs.TrackingResult(
        0, 1000, 0, 0, True, np.eye(4), np.eye(4), msgs.TrackStatus.OK, 0, 0, 1.0, -1, ""
    )
    current = msgs_base._VERSIONS[msgs.TrackingResult]
    with monkeypatch.context() as m:
        m.setitem(msgs_base._VERSIONS, msgs.TrackingResult, 99)
        path = write_log(tmp_path / "new.mcap", [("/sensor", frame(0, rng)), ("/track/result", tr)])
    log = open_log(path)  # opening and listing still work
    assert any(c.schema_version == 99 for c in log.channels())
    with pytest.raises(SchemaVersionError, match=rf"/track/result.*v99.*up to v{current}\b"):
        log.read_topic("/track/result")
    r = cli("info", path)
    assert r.exit_code == 0 and "99" in r.stdout


def test_newer_log_format_is_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, cli: Callable[..., CliResult]
) -> None:
    """A log whose format version is newer than the reader is refused at open."""
    monkeypatch.setattr(runinfo_mod, "FORMAT_VERSION", 7)
    from fslam.log import LogWriter
    from tests.log.helpers import run_info

    w = LogWriter(tmp_path / "fmt.mcap", run_info(format_version=7))
    w.close()
    monkeypatch.setattr(runinfo_mod, "FORMAT_VERSION", 1)
    with pytest.raises(SchemaVersionError, match="format version 7 is newer"):
        open_log(tmp_path / "fmt.mcap")
    _assert_one_line_error(cli("info", tmp_path / "fmt.mcap"), "fmt.mcap", "upgrade fslam")


def test_existing_output_is_never_overwritten(
    tmp_path: Path, toy_log: Path, cli: Callable[..., CliResult]
) -> None:
    """Recording or replaying onto an existing file fails and leaves it untouched."""
    target = tmp_path / "taken.mcap"
    target.write_bytes(b"precious")
    with pytest.raises(LogExistsError):
        write_log(target, [])
    _assert_one_line_error(
        cli("replay", toy_log, "--from", "beta", "-o", target), "taken.mcap", "never overwrites"
    )
    _assert_one_line_error(cli("record", "demo", "-o", target), "taken.mcap")
    assert target.read_bytes() == b"precious"
