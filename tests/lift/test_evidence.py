"""Relation evidence η (Eq. 1), the gate δ from the frame's hierarchy, chains and remote evidence."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fslam.lift import FrameStructure, LiftConfig, relation_key
from fslam.lift.evidence import assign_strength
from fslam.msgs import EdgeType, RelationStatus, Role
from tests.lift.helpers import box_mask, det, detections, frame_result, hint, present, run

CABINET = frame_result(present({"cabinet": {"drawer": ["handle"]}}))


def _handle_drawer(child_score: float = 0.9, parent_score: float = 0.7) -> list:
    """A drawer 20×10 and a handle 10×2 whose mask overlaps the drawer mask in 12 of 20 pixels."""
    drawer_box = (10, 10, 29, 19)
    handle_box = (24, 15, 33, 16)  # x 24..33: 6 columns inside the drawer (24..29) × 2 rows
    return [
        det(0, "drawer", Role.C, drawer_box, parent_score),
        det(1, "handle", Role.U, handle_box, child_score),
    ]


def test_eta_from_masks_and_scores() -> None:
    """η = δ · min(s_o, s_u) · |m_u ∩ m_o| / |m_u| from the full-resolution masks."""
    obs = run(detections(_handle_drawer()), CABINET)
    (ev,) = obs.evidence
    assert (ev.child_det, ev.parent_det, ev.edge_type) == (1, 0, EdgeType.CU)
    assert ev.gate == 1
    assert ev.mask_overlap == pytest.approx(12 / 20)
    assert ev.min_score == pytest.approx(0.7)
    assert ev.eta == pytest.approx(0.7 * 0.6)
    assert ev.contain == pytest.approx(0.6)  # no RelationHint: own box containment
    assert math.isnan(ev.mask_contain) and not ev.pass_thr and not ev.selected
    assert ev.status is RelationStatus.NONE and ev.assign_strength == 0.0
    assert ev.relation_text == "pull to open"


def test_eta_uses_masks_not_boxes() -> None:
    """A parent mask with a hole over the child: boxes overlap fully, η counts mask pixels only."""
    parent_mask = box_mask((10, 10, 29, 19))
    parent_mask[15:17, 12:16] = False  # hole under 4 of the handle's 8 pixels
    dets = [
        det(0, "drawer", Role.C, (10, 10, 29, 19), 0.8, mask=parent_mask),
        det(1, "handle", Role.U, (12, 15, 15, 16), 0.95),
    ]
    (ev,) = run(detections(dets), CABINET).evidence
    assert ev.mask_overlap == pytest.approx(0.0) and ev.eta == 0.0 and ev.contain == 1.0


def test_gate_comes_from_the_frame_hierarchy() -> None:
    """A hierarchy without the drawer → handle link gives δ = 0 (no evidence); changing it flips δ."""
    dets = detections(_handle_drawer())
    other = frame_result(present({"cabinet": {"door": ["handle"]}, "table": {"drawer": ["knob"]}}))
    assert run(dets, other).evidence == ()
    gated = run(dets, other, evidence_include_gated=True).evidence
    assert [(e.gate, e.eta) for e in gated] == [(0, 0.0)]
    assert run(dets, CABINET).evidence[0].gate == 1
    s = FrameStructure.from_frame_result(other)
    assert s.gate("handle", Role.U, "drawer") == 0 and s.gate("handle", Role.U, "door") == 1
    assert s.gate("handle", Role.U, "cabinet") == 1  # the carrier's object is allowed too


def test_no_evidence_without_overlap_or_for_wrong_roles() -> None:
    """Disjoint masks and boxes give no record; O children and U parents never do."""
    dets = [
        det(0, "drawer", Role.C, (0, 0, 9, 9)),
        det(1, "handle", Role.U, (30, 30, 35, 33)),
        det(2, "cabinet", Role.O, (0, 0, 40, 40)),
    ]
    obs = run(detections(dets), CABINET, keep_border_no_link=True)
    pairs = {(e.child_det, e.parent_det, e.edge_type) for e in obs.evidence}
    assert pairs == {(0, 2, EdgeType.OC), (1, 2, EdgeType.OU)}


def test_hint_fields_and_assignment_strength() -> None:
    """The 2D rules' fields are attached; strength 1.0 confirmed_mask, 0.85 confirmed, 0 unselected."""
    dets = _handle_drawer()
    for status, selected, strength in (
        (RelationStatus.CONFIRMED_MASK, True, 1.0),
        (RelationStatus.CONFIRMED, True, 0.85),
        (RelationStatus.AMBIGUOUS, False, 0.0),
    ):
        h = hint(1, 0, EdgeType.CU, contain=0.95, mask_contain=0.4, status=status, selected=selected)
        (ev,) = run(detections(dets, [h]), CABINET).evidence
        assert (ev.contain, ev.mask_contain, ev.pass_thr) == (0.95, 0.4, True)
        assert ev.selected is selected and ev.status is status and ev.assign_strength == strength
    assert assign_strength(True, RelationStatus.CONFIRMED, LiftConfig(strength_confirmed=0.5)) == 0.5


def test_chains_and_subtypes() -> None:
    """handle → drawer → cabinet chosen edges give an O-C-U chain, subtype handle@drawer, owner cabinet."""
    dets = [
        det(0, "cabinet", Role.O, (5, 5, 40, 40)),
        det(1, "drawer", Role.C, (10, 10, 29, 19)),
        det(2, "handle", Role.U, (15, 14, 20, 15)),
    ]
    hints = [
        hint(1, 0, EdgeType.OC, status=RelationStatus.CONFIRMED_MASK),
        hint(2, 1, EdgeType.CU),
        hint(2, 0, EdgeType.OU, selected=False, status=RelationStatus.CONFIRMED),
    ]
    obs = run(detections(dets, hints), CABINET)
    assert [(c.unit_det, c.carrier_det, c.object_det) for c in obs.chains] == [(2, 1, 0)]
    by_id = {o.det_id: o for o in obs.observations}
    assert (by_id[2].subtype, by_id[2].subtype_conf, by_id[2].owner_label) == (
        "handle@drawer",
        0.85,
        "cabinet",
    )
    assert (by_id[1].subtype, by_id[1].subtype_conf, by_id[1].owner_label) == (
        "drawer@cabinet",
        1.0,
        "cabinet",
    )
    assert by_id[0].subtype == "" and by_id[0].allowed_parents == ()


def test_remote_evidence_best_detection_per_label() -> None:
    """One record per candidate from the best detection of each label; evidence = min of the scores."""
    fr = frame_result(
        present({}, direct={"lamp": [], "light switch": []}),
        remote=[("light switch", "lamp", "Turns On"), ("lamp", "tv", "x")],
    )
    dets = [
        det(0, "light switch", Role.O, (5, 5, 8, 8), 0.6),
        det(1, "light switch", Role.O, (20, 5, 23, 8), 0.8),
        det(2, "lamp", Role.O, (30, 20, 40, 30), 0.7),
    ]
    (r,) = run(detections(dets), fr).remote
    assert (r.from_det, r.to_det, r.from_label, r.to_label) == (1, 2, "light switch", "lamp")
    assert (r.from_score, r.to_score, r.evidence) == (0.8, 0.7, 0.7)
    assert r.relation_key == "light switch|turns on|lamp" == relation_key("Light_Switch", "Turns  On", "lamp")


def test_masks_of_an_other_size_are_an_error() -> None:
    """A mask that does not match the detection set's image names the frame and the detection."""
    from fslam.lift import LiftError
    from fslam.msgs import Mask

    d = det(0, "drawer", Role.C, (1, 1, 4, 4))
    bad = detections([type(d)(**{**d.__dict__, "mask": Mask.from_bool(np.zeros((5, 5), bool))})])
    with pytest.raises(LiftError, match=r"frame 3, detection 0 \(drawer\)"):
        run(bad, CABINET)


@pytest.mark.parametrize(("width", "height"), [(32, 24), (13, 7)])
def test_overlap_count_equals_the_pixel_count(width: int, height: int) -> None:
    """|m_child ∩ m_parent| from the packed bytes equals a count over unpacked pixels, also when the
    image size is not a multiple of 8 and a malformed mask sets its padding bits."""
    from fslam.lift.evidence import MaskedDet

    rng = np.random.default_rng(width)
    n_px = width * height
    for trial in range(200):
        masks = []
        for _ in range(2):
            dense = np.zeros(n_px, dtype=bool)
            start, stop = sorted(rng.integers(0, n_px, 2))
            dense[start : stop + 1] = rng.random(stop + 1 - start) < rng.uniform(0.2, 1.0)
            bits = np.packbits(dense)
            if trial % 3 == 0 and n_px % 8:
                bits[-1] |= np.uint8(0xFF >> (n_px % 8))  # set padding bits
            masks.append((dense, bits))
        (dc, bc), (dp, bp) = masks
        child = MaskedDet.build(0, "handle", Role.U, 0.9, (0, 0, 1, 1), bc, width, height)
        parent = MaskedDet.build(1, "drawer", Role.C, 0.9, (0, 0, 1, 1), bp, width, height)
        assert child.area == int(dc.sum())
        assert parent.overlap_count(child) == int(np.count_nonzero(dc & dp))
