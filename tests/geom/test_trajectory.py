"""Trajectory files and stamps: the exact stamp parser, ICL-NUIM / Open3D .log reading, format choice, layering."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fslam.geom.trajectory import (
    Association,
    TrajectoryError,
    TrajectoryFormat,
    associate_stamps,
    parse_stamp_ns,
    read_log_poses,
    read_log_trajectory,
    read_trajectory,
    trajectory_format,
)
from fslam.sources.errors import SourceError

# Three hand-written camera-to-world poses: identity; a pure translation; a quarter turn about z
# (camera x axis onto world y) at (0.5, -1, 2).
POSES = [
    np.eye(4),
    np.array([[1, 0, 0, 1.0], [0, 1, 0, 2.0], [0, 0, 1, 3.0], [0, 0, 0, 1]]),
    np.array([[0, -1, 0, 0.5], [1, 0, 0, -1.0], [0, 0, 1, 2.0], [0, 0, 0, 1]]),
]
LOG_TEXT = """0 0 1
1 0 0 0
0 1 0 0
0 0 1 0
0 0 0 1
1 1 2
1 0 0 1
0 1 0 2
0 0 1 3
0 0 0 1
2 2 3
0 -1 0 0.5
1 0 0 -1
0 0 1 2
0 0 0 1
"""


def write_log(path: Path, text: str = LOG_TEXT) -> Path:
    """Write a .log file and return its path."""
    path.write_text(text)
    return path


def test_stamp_parser_is_exact_and_names_the_place() -> None:
    """Decimal seconds become nanoseconds without float rounding; bad tokens raise the caller's error."""
    assert parse_stamp_ns("1341841290.0416", "f:1") == 1_341_841_290_041_600_000
    assert parse_stamp_ns("0.000000001", "f:1") == 1
    assert parse_stamp_ns("-1.5", "f:1") == -1_500_000_000
    with pytest.raises(TrajectoryError, match=r"f:3: timestamp 'abc' is not a number"):
        parse_stamp_ns("abc", "f:3")
    with pytest.raises(SourceError, match=r"g:2: timestamp 'inf' is not finite"):
        parse_stamp_ns("inf", "g:2", error=SourceError)


def test_log_file_gives_the_written_poses(tmp_path: Path) -> None:
    """A hand-written .log reads back as the frame indices and 4×4 camera-to-world matrices written."""
    path = write_log(tmp_path / "traj.log")
    index, T = read_log_poses(path)
    assert index.tolist() == [0, 1, 2]
    for k in range(3):
        np.testing.assert_array_equal(T[k], POSES[k])
    # the quarter turn maps the camera's x axis onto the world's y axis
    np.testing.assert_array_equal(T[2][:3, :3] @ [1, 0, 0], [0, 1, 0])


def test_log_stamps_come_from_the_frames_or_the_rate(tmp_path: Path) -> None:
    """Frame index k takes the k-th given frame stamp, else k / fps; without either it is an error."""
    path = write_log(tmp_path / "traj.log")
    traj = read_log_trajectory(path, frame_stamps_ns=[100, 200, 300, 400])
    assert traj.stamp_ns.tolist() == [100, 200, 300]
    by_rate = read_log_trajectory(path, fps=30.0)
    assert by_rate.stamp_ns.tolist() == [0, 33_333_333, 66_666_667]
    np.testing.assert_array_equal(by_rate.positions_m, [[0, 0, 0], [1, 2, 3], [0.5, -1, 2]])
    with pytest.raises(TrajectoryError, match=r"traj.log: frame index 2 is beyond the 2 frames"):
        read_log_trajectory(path, frame_stamps_ns=[100, 200])
    with pytest.raises(TrajectoryError, match=r"holds frame indices; give the frame stamps or an fps"):
        read_log_trajectory(path)


def test_log_errors_name_the_file_and_line(tmp_path: Path) -> None:
    """An incomplete block, a non-numeric value, a non-rigid matrix or a repeated frame names the line."""
    lines = LOG_TEXT.splitlines()
    cases = {
        "short.log": ("\n".join(lines[:8]), r"short.log:6: incomplete pose block"),
        "text.log": (
            "\n".join([*lines[:2], "0 x 0 0", *lines[3:5]]),
            r"text.log:3: non-numeric matrix value",
        ),
        "scaled.log": (
            "\n".join([lines[0], "2 0 0 0", *lines[2:5]]),
            r"scaled.log:1: pose of frame 0 is not a rigid transform",
        ),
        "twice.log": ("\n".join([*lines[:5], *lines[:5]]), r"twice.log:6: frame 0 is also at line 1"),
        "meta.log": ("\n".join(["0 0", *lines[1:5]]), r"meta.log:1: expected the metadata line"),
    }
    for name, (text, match) in cases.items():
        with pytest.raises(TrajectoryError, match=match):
            read_log_poses(write_log(tmp_path / name, text + "\n"))
    with pytest.raises(TrajectoryError, match=r"missing.log: cannot read"):
        read_log_poses(tmp_path / "missing.log")


def test_format_is_chosen_by_extension_or_explicitly(tmp_path: Path) -> None:
    """``.log`` files are read as .log, anything else as TUM, unless the format is given."""
    assert trajectory_format("a/b.LOG") is TrajectoryFormat.LOG
    assert trajectory_format("a/groundtruth.txt") is TrajectoryFormat.TUM
    assert trajectory_format("a/traj.txt", TrajectoryFormat.LOG) is TrajectoryFormat.LOG
    log_as_txt = write_log(tmp_path / "traj.txt")
    with pytest.raises(TrajectoryError, match=r"traj.txt:1: expected 8 values"):
        read_trajectory(log_as_txt)
    traj = read_trajectory(log_as_txt, TrajectoryFormat.LOG, fps=1.0)
    assert traj.stamp_ns.tolist() == [0, 1_000_000_000, 2_000_000_000]
    tum = tmp_path / "gt.txt"
    tum.write_text("1.5 1 2 3 0 0 0 1\n")
    assert read_trajectory(tum).positions_m.tolist() == [[1.0, 2.0, 3.0]]


def test_associate_stamps_picks_the_convention() -> None:
    """one_to_one uses every stamp once; nearest lets the shorter trajectory reuse a stamp."""
    est = np.array([0, 10, 20], dtype=np.int64)
    gt = np.array([1, 30], dtype=np.int64)
    ie, ig = associate_stamps(est, gt, Association.ONE_TO_ONE, max_diff_s=1e-8)
    assert list(zip(ie.tolist(), ig.tolist(), strict=True)) == [(0, 0), (2, 1)]
    ie, ig = associate_stamps(est, gt, Association.NEAREST, max_diff_s=1e-8)
    assert list(zip(ie.tolist(), ig.tolist(), strict=True)) == [(0, 0), (2, 1)]
    ie, ig = associate_stamps(np.array([0, 2]), np.array([1]), Association.NEAREST, max_diff_s=1e-8)
    assert ie.tolist() == [0] and ig.tolist() == [0]
    ie, ig = associate_stamps(np.array([1]), np.array([0, 2]), Association.NEAREST, max_diff_s=1e-8)
    assert ie.tolist() == [0] and ig.tolist() == [0]  # a tie takes the earlier stamp


def test_sources_do_not_load_eval() -> None:
    """The dataset sources read trajectories through fslam.geom.trajectory, never through fslam.eval."""
    code = (
        "import sys, importlib\n"
        "for m in ('fslam.sources', 'fslam.sources.tum', 'fslam.sources.images', 'fslam.sources.fungraph3d',\n"
        "          'fslam.sources.scenefun3d', 'fslam.sources.camera', 'fslam.sources.dataset_source',\n"
        "          'fslam.geom.trajectory'):\n"
        "    importlib.import_module(m)\n"
        "bad = sorted(m for m in sys.modules if m.startswith(('fslam.eval', 'fslam.pipeline', 'fslam.cli')))\n"
        "assert not bad, bad\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert res.returncode == 0, res.stderr
