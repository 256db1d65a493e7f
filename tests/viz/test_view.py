"""``fslam view``: the .rrd holds images, depth, pinhole, camera poses and trajectories per frame."""

from __future__ import annotations

import subprocess
from collections.abc import Callable
from pathlib import Path

import numpy as np

from fslam.log import open_log
from tests.conftest import CliResult, rerun_cli


def test_view_writes_a_verified_recording(
    tmp_path: Path, toy_log: Path, cli: Callable[..., CliResult]
) -> None:
    """Read back with rerun's RrdReader: one camera pose per frame equal to the tracked pose."""
    from rerun.chunk import RrdReader

    demo = tmp_path / "demo.mcap"
    assert (
        cli(
            "record",
            "builtin",
            "-o",
            demo,
            "--set",
            "source.frames=15",
            "--set",
            "source.width=40",
            "--set",
            "source.height=30",
        ).exit_code
        == 0
    )
    rrd = tmp_path / "demo.rrd"
    r = cli("view", demo, "-o", rrd, "--every", "2")
    assert r.exit_code == 0, r.stderr
    assert "15 frames, 8 images" in r.stdout
    assert (
        subprocess.run([rerun_cli(), "rrd", "verify", str(rrd)], capture_output=True, timeout=120).returncode
        == 0
    )
    store = RrdReader(rrd).stream().collect()
    cam = store.reader(index="frame", contents="/world/camera").to_arrow_table()
    frames = cam.column("frame").to_pylist()
    assert frames == list(range(15))
    got = np.array([row[0] for row in cam.column("/world/camera:Transform3D:translation").to_pylist()])
    ours = np.array([m.T_world_cam[:3, 3] for m in open_log(demo).read_topic("/track/result")])
    np.testing.assert_allclose(got, ours, atol=1e-6)
    img = store.reader(index="frame", contents="/world/camera/image/**").to_arrow_table()
    rgb = [
        f
        for f, v in zip(
            img.column("frame").to_pylist(),
            img.column("/world/camera/image/rgb:Image:buffer").to_pylist(),
            strict=True,
        )
        if v is not None
    ]
    assert rgb == list(range(0, 15, 2))
    assert "/world/camera/image/depth:DepthImage:buffer" in img.column_names
    traj = store.reader(index="frame", contents="/world/trajectory/**").to_arrow_table()
    assert "/world/trajectory/ground_truth:LineStrips3D:strips" in traj.column_names
    # refuses to overwrite
    assert cli("view", demo, "-o", rrd).exit_code == 1


def test_view_shows_detections_decisions_and_llm(tmp_path: Path, cli: Callable[..., CliResult]) -> None:
    """On a functional-SLAM run the recording holds one 2D box per detection, the loop and relation
    decisions as text logs, and the LLM exchanges."""
    from rerun.chunk import RrdReader

    run = tmp_path / "tiny.mcap"
    assert cli("record", "synthetic-tiny", "-o", run).exit_code == 0
    rrd = tmp_path / "tiny.rrd"
    assert cli("view", run, "-o", rrd).exit_code == 0
    store = RrdReader(rrd).stream().collect()
    det = store.reader(index="frame", contents="/world/camera/image/detections").to_arrow_table()
    col = "/world/camera/image/detections:Boxes2D:half_sizes"
    boxes = {
        f: (len(v) if v is not None else 0)
        for f, v in zip(det.column("frame").to_pylist(), det.column(col).to_pylist(), strict=True)
    }
    expected = {
        d.frame: len(d.detections) for d in open_log(run).read_topic("/perceive/detections") if d.detections
    }
    assert expected and all(boxes.get(f) == n for f, n in expected.items())
    logs = store.reader(index="frame", contents="/logs/**").to_arrow_table()
    assert "/logs/loop/verification:TextLog:text" in logs.column_names
    assert "/logs/perceive/tags:TextLog:text" in logs.column_names
    llm = store.reader(index="frame", contents="/llm/**").to_arrow_table()
    docs = [d for d in llm.column("/llm/exchanges:TextDocument:text").to_pylist() if d]
    assert docs and "scene_classify" in docs[0][0]
