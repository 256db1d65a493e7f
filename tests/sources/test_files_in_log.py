"""Dataset frames in the log: the original JPEG / PNG files on /sensor/rgb and /sensor/depth, decoded exactly."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from fslam import msgs
from fslam.log import ImageFormat, LogConfig, open_log
from fslam.sources.tum import TumConfig, open_tum
from tests.conftest import shared_data
from tests.log.helpers import write_log


@pytest.fixture(scope="module")
def cabinet() -> Path:
    return shared_data("tum_fr3_cabinet")


def _copy(data: Path, dst: Path, n: int = 3) -> Path:
    """A frames.txt-layout folder with the first n cabinet frames."""
    (dst / "rgb").mkdir(parents=True)
    (dst / "depth").mkdir()
    rows = [ln for ln in (data / "frames.txt").read_text().splitlines() if ln and not ln.startswith("#")][:n]
    for row in rows:
        _, _, rgb, depth, *_ = row.split()
        shutil.copy(data / rgb, dst / rgb)
        shutil.copy(data / depth, dst / depth)
    (dst / "frames.txt").write_text("\n".join(rows) + "\n")
    return dst


def _decoded(path: Path) -> dict[str, list[object]]:
    out: dict[str, list[object]] = {}
    with open(path, "rb") as fh:
        for _, c, _, m in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            out.setdefault(c.topic, []).append(m)
    return out


@pytest.mark.parametrize("fmt", list(ImageFormat), ids=[f.value for f in ImageFormat])
def test_tum_files_are_stored_and_decode_to_the_pixels_read_today(
    cabinet: Path, tmp_path: Path, fmt: ImageFormat
) -> None:
    """/sensor/rgb holds the JPEG and /sensor/depth the 16-bit PNG byte for byte, whatever log.image_format
    says; the frames read back are the pixels cv2.imread gives (what was logged before)."""
    root = _copy(cabinet, tmp_path / "fr3_cab")
    frames = list(open_tum(root).frames())
    path = write_log(tmp_path / "f.mcap", [("/sensor", f) for f in frames], LogConfig(image_format=fmt))
    back = open_log(path).read_topic("/sensor")
    seq = open_tum(root)
    for i, b in enumerate(back):
        rgb_path, depth_path = seq.frame(i).rgb_path, seq.frame(i).depth_path
        assert rgb_path is not None and depth_path is not None
        np.testing.assert_array_equal(b.rgb, cv2.imread(str(rgb_path), cv2.IMREAD_COLOR)[..., ::-1])
        np.testing.assert_array_equal(b.depth, cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED))
        assert b.depth.dtype == np.uint16 and b.depth_units_per_m == 5000.0
        assert b.rgb_file.data == rgb_path.read_bytes() and b.depth_file.data == depth_path.read_bytes()
        assert msgs.messages_equal(
            (b.rgb, b.depth, b.camera, b.T_world_cam_gt),
            (frames[i].rgb, frames[i].depth, frames[i].camera, None),
        )
    views = _decoded(path)
    rgb_msgs, depth_msgs = views["/sensor/rgb"], views["/sensor/depth"]
    assert [m.format for m in rgb_msgs] == ["jpeg"] * 3 and [m.format for m in depth_msgs] == ["png"] * 3
    assert rgb_msgs[1].data == seq.frame(1).rgb_path.read_bytes()  # type: ignore[union-attr]
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    by_topic = {c.topic: c for c in summary.channels.values()}
    assert by_topic["/sensor/rgb"].metadata["fslam.image_format"] == "source"
    assert by_topic["/sensor/depth"].metadata["fslam.depth_format"] == "source"
    schemas = {summary.schemas[c.schema_id].name for t, c in by_topic.items() if t.startswith("/sensor/")}
    assert "foxglove.RawImage" not in schemas


def test_frames_without_files_keep_their_pixels(cabinet: Path, tmp_path: Path) -> None:
    """After the first frame chose file storage, an undistorted frame (no file) is stored as a lossless PNG."""
    root = _copy(cabinet, tmp_path / "fr3_cab")
    plain = list(open_tum(root).frames())
    warped = list(
        open_tum(root, TumConfig(intrinsics=(535.4, 539.2, 320.1, 247.6, 0.2, -0.5, 0.0, 0.0))).frames()
    )
    assert warped[1].rgb_file is None and warped[1].depth_file is None
    mixed = [plain[0], warped[1], plain[2]]
    path = write_log(tmp_path / "m.mcap", [("/sensor", f) for f in mixed])
    back = open_log(path).read_topic("/sensor")
    for a, b in zip(mixed, back, strict=True):
        np.testing.assert_array_equal(a.rgb, b.rgb)
        np.testing.assert_array_equal(a.depth, b.depth)
    views = _decoded(path)
    assert [m.format for m in views["/sensor/rgb"]] == ["jpeg", "png", "jpeg"]
    # a log whose first frame carries no file stores pixels as before (RawImage with the default format)
    raw = write_log(tmp_path / "r.mcap", [("/sensor", f) for f in [warped[1], plain[2]]])
    rviews = _decoded(raw)
    assert [m.encoding for m in rviews["/sensor/rgb"]] == ["rgb8", "rgb8"]
    assert [m.encoding for m in rviews["/sensor/depth"]] == ["16UC1", "16UC1"]
    rback = open_log(raw).read_topic("/sensor")
    np.testing.assert_array_equal(rback[1].rgb, plain[2].rgb)
    assert rback[1].rgb_file is None
