"""lift_frame: border rule, view score, strong parents, owner modes, skipped labels, errors."""

from __future__ import annotations

import numpy as np
import pytest

from fslam.lift import PREFER_CARRIER, PREFER_OBJECT, LiftConfig, LiftError, lift_frame
from fslam.msgs import EdgeType, Role
from tests.lift.helpers import (
    CAMERA,
    H,
    W,
    det,
    detections,
    frame_result,
    hint,
    plane,
    present,
    run,
    tracking,
)

CABINET = frame_result(present({"cabinet": {"drawer": ["handle"]}}))


def test_border_detection_without_selected_edge_is_dropped() -> None:
    """A box within 2 px of the edge needs a selected 2D edge, unless keep_border_no_link."""
    drawer = det(0, "drawer", Role.C, (2, 10, 20, 20))  # x0 = 2: within the 2 px margin
    inner = det(1, "handle", Role.U, (5, 14, 9, 15))
    obs = run(detections([drawer, inner]), CABINET)
    assert [o.det_id for o in obs.observations] == [1]
    assert obs.dropped[0].det_id == 0 and obs.dropped[0].reason.startswith("border_no_link")
    linked = run(detections([drawer, inner], [hint(1, 0, EdgeType.CU)]), CABINET)
    assert [o.det_id for o in linked.observations] == [0, 1]
    assert linked.observations[0].touches_border and not linked.observations[1].touches_border
    kept = run(detections([drawer, inner]), CABINET, keep_border_no_link=True)
    assert len(kept.observations) == 2
    away = run(detections([det(0, "drawer", Role.C, (3, 10, 20, 20))]), CABINET)
    assert len(away.observations) == 1 and not away.observations[0].touches_border


def test_view_score() -> None:
    """q = s · c̄ · |m| / |I| with c̄ the mean confidence of the valid points."""
    xyz, _ = plane()
    conf = np.ones((H, W), np.float32)
    box = (10, 10, 19, 19)  # 100 pixels
    conf[10:15, 10:20] = 0.5  # 50 at 0.5, 50 at 1.0 → c̄ = 0.75
    conf[19, 10:20] = 0.2  # 10 of the 1.0 ones invalid → c̄ = (50·0.5 + 40·1.0) / 90
    obs = run(detections([det(0, "drawer", Role.C, box, 0.8)]), CABINET, xyz, conf)
    (o,) = obs.observations
    cbar = (50 * 0.5 + 40 * 1.0) / 90
    assert o.mask_area_px == 100 and o.n_points_valid == 90
    assert o.mean_confidence == pytest.approx(cbar)
    assert o.view_score == pytest.approx(0.8 * cbar * 100 / (W * H))


def _unit_scene(cu_kw: dict, ou_kw: dict) -> tuple:
    """handle inside a drawer inside a cabinet; the handle is also listed directly on the cabinet."""
    fr = frame_result(present({"cabinet": {"drawer": ["handle"]}}, direct={"cabinet": ["handle"]}))
    dets = [
        det(0, "cabinet", Role.O, (5, 5, 40, 40)),
        det(1, "drawer", Role.C, (10, 10, 29, 19)),
        det(2, "handle", Role.U, (15, 14, 20, 15)),
    ]
    hints = [hint(2, 1, EdgeType.CU, **cu_kw), hint(2, 0, EdgeType.OU, **ou_kw)]
    return detections(dets, hints), fr


@pytest.mark.parametrize(
    ("kw", "strong"),
    [
        ({"contain": 0.3, "mask_contain": 0.5, "selected": False}, False),
        ({"contain": 0.3, "mask_contain": 0.6, "selected": False}, True),
        ({"contain": 0.5, "mask_contain": 0.0, "selected": False}, True),
        ({"contain": 0.1, "mask_contain": 0.0, "selected": True}, True),
    ],
)
def test_strong_parent_rule(kw: dict, strong: bool) -> None:
    """Strong = selected, or mask containment ≥ 0.6, or box containment ≥ 0.5; local = any δ overlap."""
    dets, fr = _unit_scene(kw, {"contain": 0.2, "selected": False})
    handle = next(o for o in run(dets, fr).observations if o.det_id == 2)
    assert handle.local_parent_dets == (0, 1)
    assert handle.strong_parent_dets == ((1,) if strong else ())


def test_owner_modes_from_the_hierarchy() -> None:
    """Listed under a carrier: prefer_carrier (objects as fallback); direct only: prefer_object."""
    dets, fr = _unit_scene({"selected": False, "contain": 0.2}, {"selected": False, "contain": 0.2})
    handle = next(o for o in run(dets, fr).observations if o.det_id == 2)
    assert handle.owner_mode == PREFER_CARRIER and handle.preferred_parent_role == "C"
    assert handle.preferred_parents == ("drawer",) and handle.fallback_parents == ("cabinet",)
    assert handle.is_direct_unit and handle.allowed_parents == ("cabinet", "drawer")
    direct = frame_result(present({}, direct={"kettle": ["button"]}))
    d = detections([det(0, "kettle", Role.O, (5, 5, 40, 40)), det(1, "button", Role.U, (10, 10, 12, 12))])
    button = run(d, direct).observations[1]
    assert (button.owner_mode, button.preferred_parents, button.fallback_parents) == (
        PREFER_OBJECT,
        ("kettle",),
        (),
    )
    drawer = run(dets, fr).observations[1]
    assert drawer.owner_mode == "" and drawer.preferred_parents == ("cabinet",)


def test_owner_override_by_strong_edges() -> None:
    """A strong O-U edge to a direct-unit object → prefer_object; a strong C-U edge → prefer_carrier."""
    dets, fr = _unit_scene({"selected": False, "contain": 0.2}, {"selected": True})
    handle = next(o for o in run(dets, fr).observations if o.det_id == 2)
    assert (handle.owner_mode, handle.preferred_parents, handle.fallback_parents) == (
        PREFER_OBJECT,
        ("cabinet",),
        (),
    )
    dets, fr = _unit_scene({"selected": True}, {"selected": True})
    handle = next(o for o in run(dets, fr).observations if o.det_id == 2)
    assert (handle.owner_mode, handle.preferred_parents) == (PREFER_CARRIER, ("drawer",))


def test_skip_labels_and_label_normalisation() -> None:
    """Skipped labels are dropped with a reason and are no parents; labels are normalised."""
    dets = [det(0, "Cabinet", Role.O, (5, 5, 40, 40)), det(1, "drawer", Role.C, (10, 10, 29, 19))]
    obs = run(detections(dets), CABINET, skip_labels=("cabinet",))
    assert [(d.det_id, d.reason.split(":")[0]) for d in obs.dropped] == [(0, "skip_label")]
    assert obs.observations[0].allowed_parents == () and obs.evidence == ()
    obs = run(detections(dets), CABINET)
    assert obs.observations[0].label == "cabinet" and obs.observations[0].raw_label == "Cabinet"
    assert len(obs.evidence) == 1


def test_inputs_of_other_frames_are_an_error() -> None:
    """Detections, hierarchy and tracking result must be of the same frame."""
    xyz, conf = plane()
    d = detections([det(0, "drawer", Role.C, (10, 10, 20, 20))], frame=3)
    with pytest.raises(LiftError, match="frame 3: /track/result is of frame 4"):
        lift_frame(d, CABINET, tracking(frame=4), xyz, conf, CAMERA, LiftConfig())


def test_pointmap_of_another_size() -> None:
    """A coarser pointmap is sampled by nearest neighbour; η and areas stay at mask resolution."""
    xyz, conf = plane()
    half = xyz[::2, ::2].copy(), conf[::2, ::2].copy()
    d = detections([det(0, "drawer", Role.C, (10, 10, 29, 19))])
    (o,) = run(d, CABINET, *half).observations
    assert o.mask_area_px == 200 and o.n_points_valid == 50
    np.testing.assert_allclose(o.centroid_cam[2], 1.0)
