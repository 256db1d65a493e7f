"""The lift stage wrapper: outputs per perceived frame, clear errors for missing inputs, config checks."""

from __future__ import annotations

import numpy as np
import pytest

from fslam.config import apply_set
from fslam.errors import ConfigError
from fslam.lift import DbscanBackend, LiftConfig, LiftError
from fslam.msgs import Frame, ObservationSet, PointMap, PointMapSource, Role
from fslam.pipeline.cassette import Cassette, CassetteMode
from fslam.pipeline.stage import StageContext, StageEnv
from fslam.pipeline.stages.lift import LIFT, LiftStage
from tests.lift.helpers import CAMERA, H, W, det, detections, frame_result, present, tracking


def _ctx(inputs: dict) -> StageContext:
    return StageContext(3, 3000, inputs, {}, np.random.default_rng(0), "lift", Cassette(CassetteMode.REPLAY))


def _inputs() -> dict:
    depth = np.full((H, W), 1000, np.uint16)
    sensor = Frame(3, 3000, np.zeros((H, W, 3), np.uint8), depth, 1000.0, CAMERA, None)
    pm = PointMap(3, 3000, PointMapSource.DEPTH, None, None, 0.1, 4.0, 0.003, 0.0, 1.0)
    return {
        "/sensor": sensor,
        "/track/result": tracking(),
        "/track/pointmap": pm,
        "/perceive/detections": detections([det(0, "drawer", Role.C, (10, 10, 20, 20))]),
        "/perceive/frame_result": frame_result(present({"cabinet": {"drawer": ["handle"]}})),
    }


def test_stage_lifts_a_frame() -> None:
    """The stage resolves the depth pointmap and returns the frame's ObservationSet."""
    out = LiftStage(LiftConfig(), StageEnv(seed=0, live=True)).step(_ctx(_inputs()))
    obs = out["/lift/observations"]
    assert isinstance(obs, ObservationSet) and obs.frame == 3 and obs.kf_id == 1
    assert len(obs.observations) == 1 and obs.observations[0].n_points == 121
    assert set(LIFT.outputs) == {"/lift/observations"} and LIFT.config_type is LiftConfig


def test_stage_without_detections_writes_nothing() -> None:
    """A frame that was not perceived gets no observations message."""
    inputs = _inputs()
    del inputs["/perceive/detections"], inputs["/perceive/frame_result"]
    assert LiftStage(LiftConfig(), StageEnv(seed=0, live=False)).step(_ctx(inputs)) == {}


@pytest.mark.parametrize("missing", ["/track/pointmap", "/perceive/frame_result", "/track/result"])
def test_stage_names_missing_inputs(missing: str) -> None:
    """Detections without the other inputs are a LiftError naming the frame and the topic."""
    inputs = _inputs()
    del inputs[missing]
    with pytest.raises(LiftError, match=f"frame 3: .*{missing}"):
        LiftStage(LiftConfig(), StageEnv(seed=0, live=False)).step(_ctx(inputs))


def test_rgb_only_frame_is_an_error() -> None:
    """A depth pointmap without depth cannot be resolved: the error names the frame."""
    inputs = _inputs()
    s = inputs["/sensor"]
    inputs["/sensor"] = Frame(s.frame, s.stamp_ns, s.rgb, None, 1000.0, s.camera, None)
    with pytest.raises(LiftError, match="frame 3: cannot resolve /track/pointmap"):
        LiftStage(LiftConfig(), StageEnv(seed=0, live=False)).step(_ctx(inputs))


def test_config_ranges_and_overrides() -> None:
    """Out-of-range values name the key; --set style overrides reach the fields."""
    with pytest.raises(ConfigError, match=r"lift\.point_conf_thr"):
        LiftConfig(point_conf_thr=1.5)
    with pytest.raises(ConfigError, match=r"lift\.max_points"):
        LiftConfig(max_points=0)
    cfg = apply_set(LiftConfig(), ['dbscan_backend="sklearn"', 'skip_labels=["cabinet", "stove"]'])
    assert cfg.dbscan_backend is DbscanBackend.SKLEARN and cfg.skip_labels == ("cabinet", "stove")


def test_every_setting_is_documented() -> None:
    """Each lift constant is a documented config field (the config reference lists them)."""
    from fslam.config import iter_settings

    settings = {s.key: s for s in iter_settings(LiftConfig)}
    assert all(s.doc for s in settings.values())
    assert settings["point_conf_thr"].default == 0.3 and settings["max_points"].default == 512
    assert settings["kf_dbscan_eps_m"].default == 0.025 and settings["obs_dbscan_eps_m"].default == 0.03


def test_malformed_hierarchy_names_the_frame() -> None:
    """A frame_result that is not the hierarchy is a LiftError naming the frame."""
    from fslam.msgs import FrameResult

    inputs = _inputs()
    inputs["/perceive/frame_result"] = FrameResult(3, 3000, "kitchen", True, '{"present": 3}')
    with pytest.raises(LiftError, match="frame 3: /perceive/frame_result 'present' must be a list"):
        LiftStage(LiftConfig(), StageEnv(seed=0, live=False)).step(_ctx(inputs))
