"""Live camera: device errors, monotonic stamps, stop(), and a clean end on KeyboardInterrupt (fake capture)."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from fslam.msgs import Frame
from fslam.sources.calibration import ResizeConfig
from fslam.sources.camera import CameraConfig, CameraSource, open_camera, parse_camera_spec
from fslam.sources.errors import SourceError
from fslam.sources.images import require_depth
from tests.sources.test_calibration import k

W, H = 32, 24


class FakeCapture:
    """A scripted capture: each read returns the next image, ``None`` (a failed read) or raises."""

    def __init__(self, script: list[np.ndarray | type[BaseException] | None], opened: bool = True) -> None:
        self.script = list(script)
        self.opened = opened
        self.released = False
        self.reads = 0
        self.props: dict[int, float] = {}

    def isOpened(self) -> bool:
        return self.opened and not self.released

    def read(self) -> tuple[bool, np.ndarray | None]:
        self.reads += 1
        if not self.script:
            return False, None
        item = self.script.pop(0)
        if isinstance(item, type) and issubclass(item, BaseException):
            raise item()
        if item is None:
            return False, None
        return True, item

    def set(self, prop: int, value: float) -> bool:
        self.props[prop] = value
        return True

    def release(self) -> None:
        self.released = True


def image(i: int) -> np.ndarray:
    """A BGR frame whose blue channel holds its number."""
    img = np.zeros((H, W, 3), np.uint8)
    img[..., 0] = i
    return img


def factory(cap: FakeCapture, seen: list[int | str] | None = None) -> Callable[[int | str], FakeCapture]:
    """A capture factory returning ``cap`` (recording the device it was asked for)."""

    def make(device: int | str) -> FakeCapture:
        if seen is not None:
            seen.append(device)
        return cap

    return make


def clock(values: list[int]) -> Callable[[], int]:
    """A fake monotonic clock returning the given readings in order."""
    it: Iterator[int] = iter(values)
    return lambda: next(it)


def test_spec_parsing() -> None:
    """camera:0 and 0 are indices; device paths and URLs pass through."""
    assert parse_camera_spec("camera:0") == 0 and parse_camera_spec("2") == 2 and parse_camera_spec(1) == 1
    assert parse_camera_spec("camera:/dev/video2") == "/dev/video2"
    assert parse_camera_spec("rtsp://10.0.0.2/stream") == "rtsp://10.0.0.2/stream"
    with pytest.raises(SourceError, match="give camera:<index>"):
        parse_camera_spec("camera:")


def test_missing_device_is_a_clear_error() -> None:
    """A device that does not open (real OpenCV, and a fake) gives the one-line hint."""
    with pytest.raises(
        SourceError, match=r"^camera 97 could not be opened; check the device or pass a video file$"
    ):
        open_camera("camera:97")
    cap = FakeCapture([], opened=False)
    with pytest.raises(
        SourceError, match=r"^camera 0 could not be opened; check the device or pass a video file$"
    ):
        open_camera("camera:0", capture_factory=factory(cap))
    assert cap.released
    silent = FakeCapture([None] * 10)
    with pytest.raises(SourceError, match=r"camera /dev/video5 opened but delivered no frame"):
        open_camera("/dev/video5", capture_factory=factory(silent))
    assert silent.released


def test_frames_stamps_and_end_of_stream() -> None:
    """Stamps come from the clock minus the first frame and strictly increase; a dead stream ends iteration."""
    cap = FakeCapture([image(0), image(1), image(2), None, None])
    seen: list[int | str] = []
    cam = open_camera(
        "camera:3",
        CameraConfig(width=640, max_failed_reads=2),
        capture_factory=factory(cap, seen),
        clock=clock([5_000, 5_000, 9_000]),
    )
    assert seen == [3] and cap.props and cam.num_frames() is None and not cam.has_depth
    assert cam.groundtruth() is None and k(cam.intrinsics)[:2] == (W, H)
    frames = list(cam)
    assert [f.index for f in frames] == [0, 1, 2]
    assert [f.stamp_ns for f in frames] == [0, 1, 4_000]
    assert [int(f.rgb[0, 0, 2]) for f in frames] == [0, 1, 2]  # BGR -> RGB
    assert cam.stop_reason == "end of stream" and cap.released
    with pytest.raises(SourceError, match="can be iterated only once"):
        list(cam)
    with pytest.raises(SourceError, match="frame\\(0\\) is not available for a live source"):
        cam.frame(0)


def test_keyboard_interrupt_mid_read_ends_cleanly() -> None:
    """Ctrl-C while waiting for frame 3: frames 0-2 are delivered, iteration ends, the device is released."""
    cap = FakeCapture([image(0), image(1), image(2), KeyboardInterrupt, image(4)])
    cam = CameraSource("camera:0", capture_factory=factory(cap), clock=clock([0, 10, 20, 30, 40]))
    msgs = list(cam.frames())
    assert [m.frame for m in msgs] == [0, 1, 2] and all(isinstance(m, Frame) for m in msgs)
    assert [int(m.rgb[0, 0, 2]) for m in msgs] == [0, 1, 2]
    assert cam.stop_reason == "interrupted" and cap.released and cap.reads == 4


def test_stop_ends_before_the_next_read() -> None:
    """stop() (as a Ctrl-C handler would call it) ends iteration with every frame read so far delivered."""
    cap = FakeCapture([image(i) for i in range(10)])
    cam = open_camera("camera:0", capture_factory=factory(cap), clock=clock(list(range(0, 100, 10))))
    got = []
    for f in cam:
        got.append(f.index)
        if f.index == 1:
            cam.stop()
    assert got == [0, 1] and cam.stop_reason == "stopped" and cap.released and cap.reads == 2


def test_interrupt_during_open_propagates() -> None:
    """A Ctrl-C while waiting for the first frame (nothing recorded yet) is not swallowed."""
    cap = FakeCapture([KeyboardInterrupt])
    with pytest.raises(KeyboardInterrupt):
        open_camera("camera:0", capture_factory=factory(cap))
    assert cap.released


def test_max_frames_resize_and_calibration(tmp_path: Path) -> None:
    """max_frames caps a live run; resize and a calibration file set the intrinsics."""
    (tmp_path / "cam.yaml").write_text(f"width: {W}\nheight: {H}\ncalibration: [30, 30, 15.5, 11.5]\n")
    cap = FakeCapture([image(i) for i in range(5)])
    cam = open_camera(
        "camera:0",
        CameraConfig(
            calibration=str(tmp_path / "cam.yaml"),
            max_frames=2,
            resize=ResizeConfig(long_side=16, multiple=4),
        ),
        capture_factory=factory(cap),
        clock=clock([0, 1, 2, 3]),
    )
    frames = list(cam)
    assert len(frames) == 2 and cam.stop_reason == "max_frames"
    assert frames[0].rgb.shape == (H // 2, W // 2, 3) and k(frames[0].camera)[2] == 15.0
    info = cam.describe()
    assert info["intrinsics"]["source"].endswith("cam.yaml") and json.loads(json.dumps(info)) == info


def test_require_depth_on_a_camera() -> None:
    """A camera has no depth and no poses: require_depth says which source and why nothing fits."""
    cam = open_camera("camera:0", capture_factory=factory(FakeCapture([image(0)])), clock=clock([0]))
    with pytest.raises(
        SourceError, match=r"source camera camera:0 is RGB-only, but the rgbd backbone needs depth"
    ):
        require_depth(cam, "rgbd")
    cam.close()
