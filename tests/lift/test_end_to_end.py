"""The lift stage over a recorded synthetic run: centroids project into their boxes, no ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fslam.diff import diff_logs
from fslam.lift import LiftConfig, lift_frame, resolve_pointmap
from fslam.log import open_log
from fslam.msgs import ObservationSet, messages_equal
from fslam.pipeline import PipelineSpec, find_preset, load_recipe, record, replay
from fslam.pipeline.stages.lift import LIFT
from fslam.pipeline.stages.perceive import PERCEIVE
from fslam.pipeline.stages.track import TRACK

#: Track → perceive → lift, for this test only (the lead registers the real pipeline).
PIPELINE = PipelineSpec(name="lift-test", stages=(TRACK, PERCEIVE, LIFT), doc="track, perceive, lift")
PIPELINE_PATH = "tests.lift.test_end_to_end:PIPELINE"


@pytest.fixture(scope="module")
def lifted_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The synthetic-tiny preset through track, perceive and lift."""
    out = tmp_path_factory.mktemp("lift") / "tiny.mcap"
    preset = find_preset("synthetic-tiny")
    assert preset is not None
    record(pipeline_name=PIPELINE_PATH, source_name="synthetic", recipes=[load_recipe(preset)], out=out)
    return out


def test_lift_reads_no_ground_truth() -> None:
    """The stage's declared inputs hold no /gt topic (the runner passes it nothing else)."""
    assert not [t for t in LIFT.inputs if t.startswith("/gt")]
    assert set(LIFT.inputs) == {
        "/sensor",
        "/track/result",
        "/track/pointmap",
        "/perceive/detections",
        "/perceive/frame_result",
    }


def test_centroids_project_inside_their_boxes(lifted_log: Path) -> None:
    """Every observation's centroid projects into its detection box; evidence and chains are there."""
    log = open_log(lifted_log)
    sets: list[ObservationSet] = log.read_topic("/lift/observations")
    dets = {d.frame: d for d in log.read_topic("/perceive/detections")}
    assert [s.frame for s in sets] == sorted(dets)
    observations = [o for s in sets for o in s.observations]
    assert len(observations) >= 20
    assert sum(len(s.evidence) for s in sets) > 0
    for s in sets:
        cam = s.camera
        for o in s.observations:
            x, y, z = o.centroid_cam
            u, v = cam.fx * x / z + cam.cx, cam.fy * y / z + cam.cy
            x0, y0, x1, y1 = o.box_xyxy
            assert x0 - 0.5 <= u <= x1 + 0.5 and y0 - 0.5 <= v <= y1 + 0.5, (s.frame, o.det_id, u, v)
            assert 0 < len(o.points_cam) <= 512 and o.n_points >= 8
        for e in s.evidence:
            assert e.gate == 1 and 0.0 <= e.eta <= e.min_score
        assert len(s.observations) + len(s.dropped) == len(dets[s.frame].detections)


def test_stage_output_equals_lift_frame_on_the_recorded_inputs(lifted_log: Path) -> None:
    """lift_frame on the logged inputs gives the logged observations, message for message."""
    log = open_log(lifted_log)
    topics = ("/sensor", "/track/result", "/track/pointmap", "/perceive/detections", "/perceive/frame_result")
    by_topic = {t: {m.frame: m for m in log.read_topic(t)} for t in topics}
    lifted = log.read_topic("/lift/observations")
    for obs in lifted:
        f = obs.frame
        sensor = by_topic["/sensor"][f]
        pointmap = by_topic["/track/pointmap"][f]
        xyz, conf = resolve_pointmap(pointmap, sensor)
        again = lift_frame(
            by_topic["/perceive/detections"][f],
            by_topic["/perceive/frame_result"][f],
            by_topic["/track/result"][f],
            xyz,
            conf,
            sensor.camera,
            LiftConfig().for_pointmap(pointmap.source),
        )
        assert messages_equal(again, obs), f
        assert np.all(np.isfinite(np.asarray([o.centroid_cam for o in again.observations])))


def test_replay_from_lift_is_identical(tmp_path: Path, lifted_log: Path) -> None:
    """Recomputing the lift from the log reproduces /lift/observations byte for byte."""
    out = tmp_path / "again.mcap"
    replay(lifted_log, out=out, from_stage="lift")
    res = diff_logs(open_log(lifted_log), open_log(out))
    assert res.identical, [(c.topic, c.first_frame, c.reason) for c in res.differing()]


def test_bench_times_every_perceived_frame(lifted_log: Path) -> None:
    """time_lift_log gives one finite time and the observation count per perceived frame."""
    from fslam.lift.bench import time_lift_log

    t = time_lift_log(lifted_log, repeats=1)
    sets = open_log(lifted_log).read_topic("/lift/observations")
    assert t.frames.tolist() == [s.frame for s in sets]
    assert t.n_observations.tolist() == [len(s.observations) for s in sets]
    assert np.all(np.isfinite(t.wall_ms)) and np.all(t.cpu_ms >= 0)
    assert t.summary()["frames"] == len(sets)
