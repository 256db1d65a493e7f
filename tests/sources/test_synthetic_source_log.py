"""The synthetic source's frames in a log: noise-free images + /sensor/noise, decoded bit for bit."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

from fslam import msgs
from fslam.log import LogConfig, LogWriter, open_log
from fslam.log.channels import FrameCodec, ImageFormat
from fslam.log.errors import IncompleteMessageError, LogError
from fslam.log.reader import LogFile
from fslam.sources.synthetic_source import SyntheticSource, SyntheticSourceConfig, expand_preset
from tests.log.helpers import run_info

N_FRAMES = 4


def _frames(**overrides: object) -> list[msgs.Frame]:
    cfg = dataclasses.replace(expand_preset(SyntheticSourceConfig(preset="tiny")), **overrides)
    out = []
    for f, _ in SyntheticSource(cfg).frames():
        out.append(f)
        if len(out) == N_FRAMES:
            break
    return out


@pytest.fixture(scope="module")
def frames() -> list[msgs.Frame]:
    return _frames()


def _write(path: Path, frames: list[msgs.Frame], config: LogConfig | None = None) -> Path:
    w = LogWriter(path, run_info(), config)
    for f in frames:
        w.write("/sensor", f, stage="source")
        w.end_frame(f.frame)
    w.close()
    return path


def _read(path: Path) -> list[msgs.Frame]:
    return [b.messages["/sensor"] for b in open_log(path).iter_frames(["/sensor"])]


def test_frames_decode_bit_for_bit(tmp_path: Path, frames: list[msgs.Frame]) -> None:
    """The noisy RGB and depth read back from the MCAP file are the source's, byte for byte."""
    assert all(f.noise is not None for f in frames)
    got = _read(_write(tmp_path / "a.mcap", frames))
    assert len(got) == len(frames)
    for a, b in zip(frames, got, strict=True):
        assert b.rgb.dtype == np.uint8 and np.array_equal(a.rgb, b.rgb)
        assert b.depth is not None and b.depth.dtype == np.uint16 and np.array_equal(a.depth, b.depth)
        assert np.array_equal(a.T_world_cam_gt, b.T_world_cam_gt) and msgs.messages_equal(a.camera, b.camera)
        assert b.noise is not None and np.array_equal(b.noise.rgb_clean, a.noise.rgb_clean)  # type: ignore[union-attr]


def test_channels_hold_the_noise_free_images_for_viewers(tmp_path: Path, frames: list[msgs.Frame]) -> None:
    """/sensor/rgb is a Foxglove CompressedImage (lossless WebP) of the noise-free render; /sensor/noise the rest."""
    path = _write(tmp_path / "a.mcap", frames)
    lf = LogFile(path)
    chans = {c.topic: c for c in lf.channel_infos()}
    assert chans["/sensor/rgb"].schema_name == "foxglove.CompressedImage"
    assert chans["/sensor/rgb"].metadata["fslam.image_format"] == "noise-free"
    assert chans["/sensor/depth"].metadata["fslam.depth_format"] == "noise-free"
    assert chans["/sensor/noise"].schema_name == "fslam.SensorNoise"
    assert {chans[t].schema_version for t in ("/sensor/rgb", "/sensor/depth", "/sensor/noise")} == {2}
    first = next(m for m in lf.iter_raw(["/sensor/rgb"]))
    img = CompressedImage.FromString(first.data)
    assert img.format == "webp"
    shown = cv2.cvtColor(cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    assert np.array_equal(shown, frames[0].noise.rgb_clean)  # type: ignore[union-attr]
    # the noise-free image is the noisy one without its noise: close, not equal
    diff = np.abs(shown.astype(int) - frames[0].rgb)
    assert diff.max() > 0 and diff.mean() < 2.0
    total = sum(len(m.data) for m in lf.iter_raw(["/sensor/rgb", "/sensor/depth", "/sensor/noise"]))
    raw = sum(f.rgb.nbytes + f.depth.nbytes for f in frames)  # type: ignore[union-attr]
    assert total < raw / 3


def test_noisy_pixels_form_without_recipes(tmp_path: Path) -> None:
    """source.noise_free_images = false logs the noisy pixels as before (RawImage, schema v1, no /sensor/noise)."""
    plain = _frames(noise_free_images=False)
    assert all(f.noise is None for f in plain)
    path = _write(tmp_path / "b.mcap", plain, LogConfig(image_format=ImageFormat.RAW))
    chans = {c.topic: c for c in LogFile(path).channel_infos()}
    assert "/sensor/noise" not in chans
    assert (
        chans["/sensor/rgb"].schema_name == "foxglove.RawImage" and chans["/sensor/rgb"].schema_version == 1
    )
    for a, b in zip(plain, _read(path), strict=True):
        assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth)


def test_frame_without_recipe_in_a_noise_free_log(tmp_path: Path, frames: list[msgs.Frame]) -> None:
    """A later frame without a recipe is stored exactly (its pixels as the noise-free image)."""
    odd = dataclasses.replace(frames[1], noise=None)
    got = _read(_write(tmp_path / "c.mcap", [frames[0], odd, frames[2]]))
    assert np.array_equal(got[1].rgb, odd.rgb) and np.array_equal(got[1].depth, odd.depth)
    assert np.array_equal(got[2].rgb, frames[2].rgb)


def _codec() -> FrameCodec:
    return FrameCodec("/sensor", depth_units_per_m=1000.0, image_format=ImageFormat.RAW, noise=True)


def test_tampered_noise_names_frame_and_channels(frames: list[msgs.Frame]) -> None:
    """A /sensor/noise message that does not rebuild its recorded hash is a LogError naming frame and channels."""
    f = frames[2]
    parts = dict(_codec().encode(f))
    noise_codec = msgs.codec_for(msgs.SensorNoise)
    sn = noise_codec.decode(parts["/sensor/noise"])
    parts["/sensor/noise"] = noise_codec.encode(dataclasses.replace(sn, rgb_sha256="0" * 64))
    with pytest.raises(
        LogError, match=r"frame 2: /sensor/rgb, /sensor/depth and /sensor/noise: the RGB pixels"
    ):
        _codec().decode(parts, f.frame, f.stamp_ns)
    del parts["/sensor/noise"]
    with pytest.raises(IncompleteMessageError, match=r"frame 2: missing /sensor/noise"):
        _codec().decode(parts, f.frame, f.stamp_ns)


def test_recording_is_deterministic(frames: list[msgs.Frame]) -> None:
    """The same frame encodes to the same bytes on every channel."""
    assert _codec().encode(frames[0]) == _codec().encode(_frames()[0])
