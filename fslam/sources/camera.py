"""A live camera (or stream URL) through ``cv2.VideoCapture``.

``camera:0`` opens device index 0; ``camera:/dev/video2`` or any other string (a device path, an
``rtsp://`` / ``http://`` URL) is passed to OpenCV as given.

**The clock.** This is the one place in fslam that reads a clock: a frame's stamp is the monotonic
clock (``time.monotonic_ns``, injectable) when its read returns, minus that of the first frame, so the
first frame is at 0 and stamps strictly increase (a repeated reading is bumped by 1 ns). Everything
downstream uses these stamps, and a replay reads them from the log.

**Stopping.** :meth:`CameraSource.stop` (callable from a signal handler or another thread) ends the
iteration before the next read. A ``KeyboardInterrupt`` raised while a frame is being read or converted
ends the iteration cleanly too: every complete frame before it has been delivered, the incomplete one
is dropped, and :attr:`CameraSource.stop_reason` says ``"interrupted"``, so a recorder can finish
its log. The device is released when iteration ends.

The first frame is read on open, so a device that opens but delivers nothing fails early with a clear
error, and the frame size (hence the intrinsics) is known before iteration.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Protocol

import cv2
import numpy as np

from fslam.config import check_range, setting
from fslam.geom.trajectory import Trajectory
from fslam.msgs import CameraIntrinsics, Frame
from fslam.sources.calibration import Calibration, ImageTransform, ResizeConfig, intrinsics_from_fov
from fslam.sources.errors import SourceError
from fslam.sources.images import (
    RGB_ONLY_DEPTH_UNITS_PER_M,
    ImageFrame,
    check_size,
    load_calibration,
    quiet_opencv,
)

__all__ = ["CameraConfig", "CameraSource", "Capture", "CaptureFactory", "open_camera", "parse_camera_spec"]


class Capture(Protocol):
    """The part of ``cv2.VideoCapture`` the camera source uses (fakes implement it in tests)."""

    def isOpened(self) -> bool:
        """True when the device opened."""
        ...

    def read(self) -> tuple[bool, np.ndarray | None]:
        """Block until the next frame; ``(False, None)`` at the end of the stream."""
        ...

    def set(self, prop: int, value: float) -> bool:
        """Request a capture property."""
        ...

    def release(self) -> None:
        """Close the device."""
        ...


CaptureFactory = Callable[[int | str], Capture]


def _opencv_capture(device: int | str) -> Capture:
    with quiet_opencv():
        return cv2.VideoCapture(device)  # type: ignore[return-value]


@dataclass(frozen=True)
class CameraConfig:
    """Settings of the live camera (section ``source.camera``)."""

    width: int = setting(0, "Requested capture width in pixels (0 = the device default).")
    height: int = setting(0, "Requested capture height in pixels (0 = the device default).")
    fps: float = setting(0.0, "Requested frame rate (0 = the device default).")
    calibration: str = setting(
        "", "Calibration file (.yaml, .pincam or COLMAP cameras.txt); empty = guess from fov_deg."
    )
    fov_deg: float = setting(
        60.0, "Horizontal field of view of the intrinsics guess without calibration (degrees)."
    )
    undistort: bool = setting(True, "Undistort frames when the calibration has distortion coefficients.")
    max_failed_reads: int = setting(5, "Consecutive failed reads after which the stream counts as ended.")
    resize: ResizeConfig = field(default_factory=ResizeConfig)
    max_frames: int = setting(0, "Stop after this many frames (0 = until stopped).")

    def __post_init__(self) -> None:
        check_range("source.camera.width", self.width, lo=0)
        check_range("source.camera.height", self.height, lo=0)
        check_range("source.camera.fps", self.fps, lo=0.0)
        check_range("source.camera.fov_deg", self.fov_deg, lo=1.0, hi=179.0)
        check_range("source.camera.max_failed_reads", self.max_failed_reads, lo=1)
        check_range("source.camera.max_frames", self.max_frames, lo=0)


def parse_camera_spec(spec: int | str) -> int | str:
    """The device to open: ``camera:<n>`` or ``<n>`` → index ``n``; ``camera:<path>`` or a path / URL → as given.

    Raises:
        SourceError: An empty spec.
    """
    if isinstance(spec, int):
        return spec
    text = spec.strip()
    if text.startswith("camera:"):
        text = text[len("camera:") :].strip()
    if not text:
        raise SourceError(f"camera spec {spec!r}: give camera:<index>, a device path or a URL")
    return int(text) if text.isdigit() else text


class CameraSource:
    """Frames of a live camera, stamped by the monotonic clock; iterate once.

    Args:
        spec: ``camera:0``, an index, a device path or a URL.
        config: Settings.
        capture_factory: Opens the device (default ``cv2.VideoCapture``); tests inject a fake.
        clock: Monotonic clock in nanoseconds (default ``time.monotonic_ns``).

    Raises:
        SourceError: The device cannot be opened, delivers no first frame, or the calibration file is bad.
    """

    def __init__(
        self,
        spec: int | str,
        config: CameraConfig | None = None,
        *,
        capture_factory: CaptureFactory | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.spec = spec
        self.device = parse_camera_spec(spec)
        self.config = cfg = config if config is not None else CameraConfig()
        self._clock = clock
        self._stop = threading.Event()
        self.stop_reason: str | None = None
        self._iterated = False
        factory = capture_factory if capture_factory is not None else _opencv_capture
        self._cap: Capture | None = factory(self.device)
        if not self._cap.isOpened():
            self._release()
            raise SourceError(
                f"camera {self.device} could not be opened; check the device or pass a video file"
            )
        if cfg.width:
            self._cap.set(cv2.CAP_PROP_FRAME_WIDTH, float(cfg.width))
        if cfg.height:
            self._cap.set(cv2.CAP_PROP_FRAME_HEIGHT, float(cfg.height))
        if cfg.fps:
            self._cap.set(cv2.CAP_PROP_FPS, cfg.fps)
        self._t0: int | None = None
        self._last_stamp = -1
        try:
            first = self._read()
        except BaseException:
            self._release()
            raise
        if first is None:
            self._release()
            raise SourceError(
                f"camera {self.device} opened but delivered no frame; check the device or pass a video file"
            )
        self._pending: tuple[np.ndarray, int] | None = first
        h, w = first[0].shape[:2]
        if cfg.calibration:
            self.calibration = load_calibration(cfg.calibration, "source.camera.calibration")
        else:
            self.calibration = Calibration(
                intrinsics_from_fov(w, h, cfg.fov_deg), (), f"fov_guess {cfg.fov_deg:g} deg"
            )
        check_size(first[0], self.calibration.camera, f"camera {self.device}: frame 0", "frame", None)
        self._transform = ImageTransform(self.calibration, cfg.resize, undistort=cfg.undistort)

    def _read(self) -> tuple[np.ndarray, int] | None:
        """Next raw frame and its stamp, or None when the stream ended."""
        assert self._cap is not None
        for _ in range(self.config.max_failed_reads):
            ok, bgr = self._cap.read()
            if ok and bgr is not None:
                now = int(self._clock())
                if self._t0 is None:
                    self._t0 = now
                stamp = max(now - self._t0, self._last_stamp + 1)
                self._last_stamp = stamp
                return bgr, stamp
        return None

    def _release(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    # ---------------------------------------------------------------------------------- interface

    def stop(self) -> None:
        """End the iteration before the next read (safe from a signal handler or another thread)."""
        self._stop.set()

    def close(self) -> None:
        """Release the device (iteration ends at the next step)."""
        self._stop.set()
        self._release()

    @property
    def has_depth(self) -> bool:
        """A camera is RGB only."""
        return False

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """Intrinsics of the frames (after undistortion and resize)."""
        return self._transform.camera

    def num_frames(self) -> int | None:
        """None: a live source has no known length (``max_frames`` caps it)."""
        return None

    def groundtruth(self) -> Trajectory | None:
        """None: a camera has no ground truth."""
        return None

    def attachments(self) -> list[tuple[str, str, bytes]]:
        """Nothing to attach."""
        return []

    def describe(self) -> dict[str, Any]:
        """Source description for the log."""
        cam = self.intrinsics
        return {
            "name": "camera",
            "path": str(self.spec),
            "device": self.device,
            "size": [cam.width, cam.height],
            "has_depth": False,
            "stamps": "monotonic clock at read, minus the first frame",
            "intrinsics": self.calibration.describe(),
        }

    def frame(self, i: int) -> ImageFrame:
        """Not available: a live camera can only be iterated.

        Raises:
            SourceError: Always.
        """
        raise SourceError(f"camera {self.device}: frame({i}) is not available for a live source; iterate it")

    def __iter__(self) -> Iterator[ImageFrame]:
        if self._iterated:
            raise SourceError(f"camera {self.device}: a live source can be iterated only once")
        self._iterated = True
        index = 0
        try:
            while True:
                if self._stop.is_set():
                    self.stop_reason = "stopped"
                    return
                if self.config.max_frames and index >= self.config.max_frames:
                    self.stop_reason = "max_frames"
                    return
                try:
                    raw = self._pending if self._pending is not None else self._read()
                    self._pending = None
                    if raw is None:
                        self.stop_reason = "end of stream"
                        return
                    out = self._convert(index, *raw)
                except KeyboardInterrupt:
                    self.stop_reason = "interrupted"
                    return
                yield out
                index += 1
        finally:
            self._release()

    def frames(self) -> Iterator[Frame]:
        """The frames as :class:`fslam.msgs.Frame` messages until stopped, interrupted or ended."""
        for f in self:
            yield f.to_msg()

    def _convert(self, index: int, bgr: np.ndarray, stamp_ns: int) -> ImageFrame:
        where = f"camera {self.device}: frame {index}"
        if bgr.ndim != 3 or bgr.shape[2] != 3 or bgr.dtype != np.uint8:
            raise SourceError(f"{where}: expected an H×W×3 uint8 image, got {bgr.dtype} {bgr.shape}")
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        check_size(rgb, self.calibration.camera, where, "frame", None)
        rgb, _ = self._transform.apply(rgb, None)
        return ImageFrame(
            index=index,
            stamp_ns=stamp_ns,
            rgb=rgb,
            depth=None,
            depth_units_per_m=RGB_ONLY_DEPTH_UNITS_PER_M,
            camera=self._transform.camera,
            T_world_cam_gt=None,
        )


def open_camera(
    spec: int | str,
    config: CameraConfig | None = None,
    *,
    capture_factory: CaptureFactory | None = None,
    clock: Callable[[], int] = time.monotonic_ns,
) -> CameraSource:
    """Open a live camera; see :class:`CameraSource`."""
    return CameraSource(spec, config, capture_factory=capture_factory, clock=clock)
