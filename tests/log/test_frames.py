"""The sensor frame over Foxglove channels: exact round trip, optional depth and ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from fslam import msgs
from fslam.log import ImageFormat, LogConfig, LogError, LogWriter, open_log
from tests.log.helpers import frame, run_info, write_log


@pytest.mark.parametrize("fmt", list(ImageFormat), ids=[f.value for f in ImageFormat])
@pytest.mark.parametrize(("depth", "gt"), [(True, True), (False, True), (True, False)])
def test_frame_round_trip(tmp_path: Path, fmt: ImageFormat, depth: bool, gt: bool) -> None:
    """RGB, depth, intrinsics and the ground-truth pose come back bit for bit."""
    rng = np.random.default_rng(1)
    frames = [frame(i, rng, depth=depth, gt=gt) for i in range(4)]
    path = write_log(tmp_path / "f.mcap", [("/sensor", f) for f in frames], LogConfig(image_format=fmt))
    back = open_log(path).read_topic("/sensor")
    assert len(back) == 4
    for a, b in zip(frames, back, strict=True):
        assert msgs.messages_equal(a, b)


def test_foxglove_views_hold_the_same_camera_and_pose(tmp_path: Path) -> None:
    """Decoded with the Foxglove schemas by mcap-protobuf: intrinsics and the GT transform match."""
    rng = np.random.default_rng(2)
    f = frame(0, rng)
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [1.0, 2.0, 3.0]
    f = msgs.Frame(0, f.stamp_ns, f.rgb, f.depth, f.depth_units_per_m, f.camera, T)
    path = write_log(tmp_path / "f.mcap", [("/sensor", f)])
    with open(path, "rb") as fh:
        decoded = {
            c.topic: m
            for _, c, _, m in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages()
        }
    cal: CameraCalibration = decoded["/sensor/camera_info"]
    assert (cal.width, cal.height) == (f.camera.width, f.camera.height)
    assert list(cal.K) == [f.camera.fx, 0.0, f.camera.cx, 0.0, f.camera.fy, f.camera.cy, 0.0, 0.0, 1.0]
    tf: FrameTransform = decoded["/gt/T_world_cam"]
    assert (tf.parent_frame_id, tf.child_frame_id) == ("world", "camera_gt")
    assert (tf.translation.x, tf.translation.y, tf.translation.z) == (1.0, 2.0, 3.0)
    # 90° about z: q = (0, 0, sin 45°, cos 45°)
    np.testing.assert_allclose(
        [tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w], [0, 0, 2**-0.5, 2**-0.5], atol=1e-12
    )
    assert decoded["/sensor/depth"].encoding == "16UC1"


def test_bad_frame_is_refused_naming_the_frame(tmp_path: Path) -> None:
    """A float RGB image is refused with the frame index."""
    rng = np.random.default_rng(3)
    f = frame(7, rng)
    bad = msgs.Frame(7, f.stamp_ns, f.rgb.astype(np.float32), f.depth, 5000.0, f.camera, None)
    w = LogWriter(tmp_path / "bad.mcap", run_info())
    w.write("/sensor", bad, stage="source")
    with pytest.raises(LogError, match="frame 7"):
        w.close()
