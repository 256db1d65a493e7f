"""Channel diffs: identical, payload change, missing channels, schema change, exit codes."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from fslam import msgs
from fslam.diff import ChannelStatus, diff_logs
from fslam.log import open_log
from tests.conftest import CliResult
from tests.log.helpers import write_log


def _tags(i: int, tag: str = "x") -> msgs.Tags:
    return msgs.Tags(i, 1000 + i, (tag,), (1.0,), "t")


def test_payload_difference_reports_the_first_frame(tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    """Only frame 3 differs: first_frame is 3 for that channel, the others are identical."""
    a = write_log(
        tmp_path / "a.mcap",
        [(t, m) for i in range(6) for t, m in (("/x/tags", _tags(i)), ("/y/tags", _tags(i)))],
    )
    b = write_log(
        tmp_path / "b.mcap",
        [
            (t, m)
            for i in range(6)
            for t, m in (("/x/tags", _tags(i, "z" if i == 3 else "x")), ("/y/tags", _tags(i)))
        ],
    )
    res = diff_logs(open_log(a), open_log(b))
    by = {c.topic: c for c in res.channels}
    assert by["/x/tags"].status is ChannelStatus.DIFFERENT and by["/x/tags"].first_frame == 3
    assert by["/y/tags"].status is ChannelStatus.IDENTICAL
    r = cli("diff", a, b)
    assert r.exit_code == 1 and "first at frame 3" in r.stdout
    assert cli("diff", a, a).exit_code == 0


def test_missing_extra_messages_and_channels(tmp_path: Path) -> None:
    """A shorter channel differs at its first missing frame; a channel on one side only is reported."""
    a = write_log(tmp_path / "a.mcap", [("/x/tags", _tags(i)) for i in range(5)] + [("/only/tags", _tags(4))])
    b = write_log(tmp_path / "b.mcap", [("/x/tags", _tags(i)) for i in range(3)])
    by = {c.topic: c for c in diff_logs(open_log(a), open_log(b)).channels}
    assert by["/x/tags"].first_frame == 3 and "2 more message(s) in A" in by["/x/tags"].reason
    assert by["/only/tags"].status is ChannelStatus.ONLY_A and by["/only/tags"].first_frame == 4


def test_schema_difference(tmp_path: Path) -> None:
    """The same topic with another message type is a schema difference."""
    pu = msgs.PoseUpdate(
        0, 1000, 1, (0,), np.eye(4)[None], np.ones(1), 0, np.zeros((0, 2), np.int64), np.zeros(0), 0, 0.0, 0.0
    )
    a = write_log(tmp_path / "a.mcap", [("/x/tags", _tags(0))])
    b = write_log(tmp_path / "b.mcap", [("/x/tags", pu)])
    (c,) = diff_logs(open_log(a), open_log(b)).channels
    assert c.status is ChannelStatus.DIFFERENT and c.reason.startswith("schema")


def test_timing_channels_are_ignored_by_default(
    tmp_path: Path, toy_log: Path, cli: Callable[..., CliResult]
) -> None:
    """Two recordings of the same config differ only in wall-clock timing, which diff ignores."""
    from tests.conftest import record_toy

    other = record_toy(tmp_path / "again.mcap")
    assert cli("diff", toy_log, other).exit_code == 0
    r = cli("diff", toy_log, other, "--ignore", "/none")
    assert r.exit_code == 1 and "/alpha/timing" in r.stdout
