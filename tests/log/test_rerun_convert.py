"""``rerun mcap convert`` of a recorded log gives rerun images, pinholes and transforms."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

from fslam.log import ImageFormat, open_log
from fslam.pipeline import record
from tests.conftest import rerun_cli


@pytest.mark.parametrize("fmt", list(ImageFormat), ids=[f.value for f in ImageFormat])
def test_convert_yields_images_and_camera_transforms(tmp_path: Path, fmt: ImageFormat) -> None:
    """Every frame's RGB becomes an Image/EncodedImage and every camera pose a Transform3D with our values."""
    from rerun.chunk import RrdReader

    log_path = tmp_path / "run.mcap"
    record(
        pipeline_name="demo",
        source_name="builtin",
        sets=["source.frames=12", "source.width=48", "source.height=32", f'log.image_format="{fmt.value}"'],
        out=log_path,
    )
    rrd = tmp_path / "run.rrd"
    r = subprocess.run(
        [rerun_cli(), "mcap", "convert", str(log_path), "-o", str(rrd)],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert r.returncode == 0, r.stderr
    verify = subprocess.run(
        [rerun_cli(), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=180
    )
    assert verify.returncode == 0, verify.stderr
    printed = subprocess.run(
        [rerun_cli(), "rrd", "print", str(rrd)], capture_output=True, text=True, timeout=180
    ).stdout
    image_col = "EncodedImage:blob" if fmt is ImageFormat.PNG else "Image:buffer"
    assert f"/sensor/rgb - data columns: [CoordinateFrame:frame {image_col.split(':')[0]}" in printed
    assert "/track/T_world_cam - data columns: [Transform3D:" in printed

    store = RrdReader(rrd).stream().collect()
    sensor = store.reader(index="message_log_time", contents="/sensor/**").to_arrow_table()
    assert sensor.column(f"/sensor/rgb:{image_col}").null_count == 0
    assert sensor.num_rows == 12
    assert sensor.column("/sensor/camera_info:Pinhole:image_from_camera").null_count == 0
    tf = store.reader(index="message_log_time", contents="/track/T_world_cam").to_arrow_table()
    got = np.array([row[0] for row in tf.column("/track/T_world_cam:Transform3D:translation").to_pylist()])
    ours = np.array([m.T_world_cam[:3, 3] for m in open_log(log_path).read_topic("/track/result")])
    np.testing.assert_allclose(got, ours, rtol=0, atol=1e-6)  # rerun stores float32
