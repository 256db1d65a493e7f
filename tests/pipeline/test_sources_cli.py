"""Every source kind through `fslam record`: datasets, videos, RGB-only errors, the camera's clean stop."""

from __future__ import annotations

import itertools
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from fslam.log import open_log
from fslam.pipeline import PipelineSpec, record
from fslam.sources import camera as camera_mod
from tests.conftest import CliResult
from tests.sources.test_fungraph3d import make_video
from tests.sources.test_images import write_video


def test_fungraph3d_folder_records_with_depth_and_ground_truth(
    tmp_path: Path, cli: Callable[..., CliResult]
) -> None:
    """A FunGraph3D video folder records through the ground-truth backbone with its poses and depth."""
    video = make_video(tmp_path, names=("frame_0", "frame_3", "frame_6"), posed=3)
    out = tmp_path / "fg.mcap"
    r = cli("record", f"fungraph3d:{video}", "-o", out, "--set", 'track.backbone="ground_truth"')
    assert r.exit_code == 0, r.stderr
    log = open_log(out)
    frames = log.read_topic("/sensor")
    assert len(frames) == 3 and all(f.depth is not None and f.T_world_cam_gt is not None for f in frames)
    assert [f.stamp_ns for f in frames] == [0, 100_000_000, 200_000_000]  # frame_<n> / 30 s, from 0
    assert log.run_info.source["kind"] == "fungraph3d"


def test_rgb_only_video_is_refused_by_the_rgbd_tracker(tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    """A video has no depth: refused before a log is created, naming the sources that would work."""
    path = tmp_path / "clip.avi"
    write_video(path, 5)
    out = tmp_path / "v.mcap"
    r = cli("record", f"video:{path}", "-o", out)
    assert r.exit_code == 1
    assert "no depth" in r.stderr and "track.backbone = rgbd" in r.stderr and "tum:<folder>" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_missing_dataset_path_is_named(tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    """A path that does not exist is one clear error and no log is written."""
    out = tmp_path / "x.mcap"
    r = cli("record", f"fungraph3d:{tmp_path / 'nope'}", "-o", out)
    assert r.exit_code == 1 and "nope" in r.stderr
    assert not out.exists()


class _FakeCapture:
    """Serves frames, then raises KeyboardInterrupt as Ctrl-C would while waiting for the next one."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.i = 0

    def isOpened(self) -> bool:
        return True

    def read(self) -> tuple[bool, np.ndarray | None]:
        if self.i >= self.n:
            raise KeyboardInterrupt
        self.i += 1
        img = np.zeros((24, 32, 3), np.uint8)
        img[:, self.i] = 255
        return True, img

    def set(self, prop: int, value: float) -> bool:
        return True

    def get(self, prop: int) -> float:
        return 0.0

    def release(self) -> None:
        pass


def test_camera_ctrl_c_finishes_the_log(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Ctrl-C while the camera waits for a frame ends the recording cleanly: a complete log, status stopped."""
    real = camera_mod.open_camera

    def fake_open(spec: object, cfg: object = None, **kw: object) -> object:
        return real(spec, cfg, capture_factory=lambda _dev: _FakeCapture(4), **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(camera_mod, "open_camera", fake_open)
    out = tmp_path / "cam.mcap"
    # The camera has neither depth nor poses: record with a pipeline that only logs the source.
    res = record(pipeline_name=_SOURCE_ONLY, source_name="camera", sets=['source.device="0"'], out=out)
    assert res.status == "stopped" and res.frames == 4
    log = open_log(out)
    assert not log.truncated and log.files[0].end["status"] == "stopped"
    stamps = [f.stamp_ns for f in log.read_topic("/sensor")]
    assert len(stamps) == 4 and all(b > a for a, b in itertools.pairwise(stamps))


_SOURCE_ONLY = "tests.pipeline.test_sources_cli:SOURCE_ONLY"
SOURCE_ONLY = PipelineSpec(name=_SOURCE_ONLY, stages=(), doc="the source alone")
