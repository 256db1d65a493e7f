"""The 2D relation rules and post-filters of mapper.md §2, one rule per test, on hand-built detections."""

from __future__ import annotations

import numpy as np
import pytest

from fslam.errors import ConfigError
from fslam.msgs.base import Role
from fslam.msgs.perceive import EdgeType, RelationStatus
from fslam.perceive.relations2d import (
    Det2D,
    Edge2D,
    PromptSet,
    Rules2DConfig,
    apply_capacity,
    apply_step_c,
    box_contain,
    box_coverage,
    box_iou,
    candidate_edges,
    decide_one,
    drop_policy_labels,
    drop_tiny_border,
    extract_relations,
    filter_border_no_link,
    mask_box,
    mask_contain,
    postfilter,
    relation_hints,
    remote_evidence,
    remote_hints,
    role_aware_nms,
    rule_r1,
    rule_r2,
    rule_r3,
    rule_r4,
    suppress_coverage,
    threshold_by_role,
)

H, W = 100, 120
Box = tuple[int, int, int, int]


def rect(*boxes: Box) -> np.ndarray:
    """A mask that is the union of inclusive rectangles."""
    m = np.zeros((H, W), bool)
    for x0, y0, x1, y1 in boxes:
        m[y0 : y1 + 1, x0 : x1 + 1] = True
    return m


def det(label: str, role: Role, mask: np.ndarray, score: float = 0.9) -> Det2D:
    """A detection whose box is its mask's box."""
    box = mask_box(mask)
    assert box is not None
    return Det2D(label, role, score, box, mask)


def cabinet_prompts(**kw: object) -> PromptSet:
    """cabinet (O) → drawer (C) → handle (U); jar → lid; light switch (standalone U) → lamp remote."""
    return PromptSet.from_present(
        [
            {
                "object": "cabinet",
                "functional_carriers": [
                    {
                        "carrier": "drawer",
                        "oc_relation": "slides out of",
                        "interactive_units": [
                            {"unit": "handle", "cu_relation": "pull to open", "ou_relation": "opens"}
                        ],
                    }
                ],
            },
            {"object": "jar", "direct_interactive_units": [{"unit": "lid", "ou_relation": "twist"}]},
            {"object": "light switch", "roles": ["U"]},
            {"object": "lamp"},
        ],
        [{"from_object": "light switch", "to_object": "lamp", "relation": "toggle"}],
        **kw,  # type: ignore[arg-type]
    )


# -- geometry -------------------------------------------------------------------------------------


def test_box_contain_uses_the_plus_one_convention_and_padding() -> None:
    """A 10×10 child half inside a 5-wide parent gives 0.5; a 1-pixel pad adds one column."""
    assert box_contain((0, 0, 9, 9), (0, 0, 4, 9)) == pytest.approx(0.5)
    assert box_contain((0, 0, 9, 9), (0, 0, 4, 9), pad=1) == pytest.approx(0.6)
    assert box_contain((0, 0, 0, 0), (0, 0, 0, 0)) == 1.0  # a single pixel is inside itself
    assert box_contain((20, 20, 29, 29), (0, 0, 9, 9)) == 0.0


def test_box_iou_and_coverage() -> None:
    """IoU uses the union; coverage is relative to the smaller box."""
    assert box_iou((0, 0, 9, 9), (0, 0, 9, 9)) == 1.0
    assert box_iou((0, 0, 9, 9), (5, 0, 14, 9)) == pytest.approx(50 / 150)
    assert box_coverage((0, 0, 99, 99), (10, 10, 19, 19)) == 1.0


def test_mask_box_is_inclusive() -> None:
    """The box of a mask is its min/max row and column."""
    assert mask_box(rect((3, 4, 7, 9))) == (3.0, 4.0, 7.0, 9.0)
    assert mask_box(np.zeros((H, W), bool)) is None


def test_mask_contain_closes_small_gaps_and_clips_to_the_parent_box() -> None:
    """A 1-pixel slit in the parent is closed; pixels beyond the parent box never count."""
    child = rect((40, 40, 49, 44))
    parent = rect((30, 30, 44, 60), (46, 30, 70, 60))  # column 45 missing: a slit through the child
    pbox = (30.0, 30.0, 70.0, 60.0)
    assert mask_contain(child, parent, pbox, thr=0.2) == pytest.approx(1.0)
    clipped = (30.0, 30.0, 44.0, 60.0)  # the parent box ends at column 44: half the child is outside
    assert mask_contain(child, parent, clipped, thr=0.2) == pytest.approx(0.5)


def test_mask_contain_falls_back_to_the_dilated_parent_below_the_threshold() -> None:
    """Two 3×3 dilations reach 2 px beyond the parent mask: columns 50-51 count, 52-53 do not."""
    parent = rect((30, 30, 49, 60))  # ends at column 49
    pbox = (30.0, 30.0, 70.0, 60.0)
    child = rect((50, 40, 53, 44))
    assert mask_contain(child, parent, pbox, thr=0.2) == pytest.approx(0.5)
    assert mask_contain(child, parent, pbox, thr=0.2, cfg=Rules2DConfig(dilate_iterations=0)) == 0.0
    # at or above the threshold the dilated mask is not tried: closing alone counts
    near = rect((48, 40, 51, 44))
    assert mask_contain(near, parent, pbox, thr=0.5) == pytest.approx(0.5)
    assert mask_contain(near, parent, pbox, thr=0.6) == pytest.approx(1.0)


# -- the gate and the decision ---------------------------------------------------------------------


def test_candidate_edges_exist_only_for_allowed_parent_labels() -> None:
    """A handle inside a drawer and a table box gets an edge to the drawer only (δ), typed C-U."""
    prompts = PromptSet.from_present(
        [
            {
                "object": "cabinet",
                "functional_carriers": [{"carrier": "drawer", "interactive_units": [{"unit": "handle"}]}],
            },
            {"object": "table"},
        ]
    )
    dets = [
        det("handle", Role.U, rect((40, 40, 49, 44))),
        det("drawer", Role.C, rect((20, 30, 80, 60))),
        det("table", Role.O, rect((0, 0, 119, 99))),
    ]
    edges = candidate_edges(dets, prompts)
    assert [(e.child, e.parent, e.edge_type) for e in edges] == [(0, 1, EdgeType.CU)]
    assert edges[0].contain == 1.0 and edges[0].pass_thr


def test_pass_thr_is_box_containment_at_0_9() -> None:
    """90 % inside passes, 89 % does not, and the failing edge is still recorded."""
    prompts = cabinet_prompts()
    parent = det("drawer", Role.C, rect((0, 0, 49, 99)))
    inside = det("handle", Role.U, rect((41, 10, 50, 10)))  # 9 of 10 columns inside
    outside = det("handle", Role.U, rect((42, 20, 51, 20)))  # 8 of 10
    edges = candidate_edges([inside, outside, parent], prompts)
    by_child = {e.child: e for e in edges if e.parent == 2}
    assert by_child[0].pass_thr and by_child[0].contain == pytest.approx(0.9)
    assert not by_child[1].pass_thr and by_child[1].contain == pytest.approx(0.8)


def two_drawers_and_a_handle(handle_in_b_mask: bool) -> list[Det2D]:
    """A handle on drawer A near the seam, with drawer B's box padded over it (boundary noise)."""
    handle = rect((40, 46, 59, 48))
    drawer_a = rect((20, 40, 80, 70))  # A's mask includes its handle
    b = rect((20, 10, 80, 38))
    b_mask = b | rect((20, 39, 80, 49)) if handle_in_b_mask else b | rect((20, 39, 80, 39), (20, 49, 80, 49))
    # B's box reaches row 49 either way, so the handle is inside both boxes
    return [det("handle", Role.U, handle), det("drawer", Role.C, drawer_a), det("drawer", Role.C, b_mask)]


def test_decide_one_mask_containment_picks_the_drawer_whose_mask_holds_the_handle() -> None:
    """Inside both drawer boxes: A's mask holds it, B's only touches its rim → confirmed_mask on A."""
    dets = two_drawers_and_a_handle(handle_in_b_mask=False)
    edges = [e for e in candidate_edges(dets, cabinet_prompts()) if e.child == 0]
    assert len(edges) == 2 and all(e.pass_thr for e in edges)
    decided = {e.parent: e for e in decide_one(dets, edges)}
    assert decided[1].status is RelationStatus.CONFIRMED_MASK and decided[1].selected
    assert not decided[2].selected
    assert decided[1].mask_contain == pytest.approx(1.0)
    assert decided[2].mask_contain is not None and decided[2].mask_contain < 0.9


def test_decide_one_tie_is_ambiguous() -> None:
    """Both masks hold the handle (B bled over it): no winner by 0.1 → ambiguous, nothing selected."""
    dets = two_drawers_and_a_handle(handle_in_b_mask=True)
    edges = [e for e in candidate_edges(dets, cabinet_prompts()) if e.child == 0]
    decided = decide_one(dets, edges)
    assert {e.status for e in decided} == {RelationStatus.AMBIGUOUS}
    assert not any(e.selected for e in decided)
    assert all(e.mask_contain == pytest.approx(1.0) for e in decided)


def test_decide_one_none_confirmed_and_no_mask() -> None:
    """0 passing candidates → none; 1 → confirmed without a mask check; 2 without masks → ambiguous_no_mask."""
    e_fail = Edge2D(0, 1, EdgeType.CU, 0.5, False)
    dets = two_drawers_and_a_handle(False)
    assert decide_one(dets, [e_fail])[0].status is RelationStatus.NONE
    one = decide_one(dets, [Edge2D(0, 1, EdgeType.CU, 1.0, True), Edge2D(0, 2, EdgeType.CU, 0.5, False)])
    assert one[0].status is RelationStatus.CONFIRMED and one[0].selected and one[0].mask_contain is None
    assert not one[1].selected
    bare = [Det2D(d.label, d.role, d.score, d.box_xyxy, None) for d in dets]
    both = [Edge2D(0, 1, EdgeType.CU, 1.0, True), Edge2D(0, 2, EdgeType.CU, 1.0, True)]
    assert {e.status for e in decide_one(bare, both)} == {RelationStatus.AMBIGUOUS_NO_MASK}


def test_decide_one_oc_needs_mask_containment_0_7() -> None:
    """A drawer 60 % inside one cabinet's (dilated) mask passes a 0.5 threshold but not the O-C 0.7."""
    drawer = rect((20, 20, 29, 29))
    cab_a = rect((0, 0, 23, 99))  # 4 of the drawer's 10 columns, 6 after the 2× dilation
    cab_b = rect((0, 0, 15, 99))  # none of them (dilation reaches column 17)
    # both cabinet boxes are padded by noise over the drawer
    dets = [
        det("drawer", Role.C, drawer),
        Det2D("cabinet", Role.O, 0.9, (0, 0, 40, 99), cab_a),
        Det2D("cabinet", Role.O, 0.9, (0, 0, 40, 99), cab_b),
    ]
    edges = [Edge2D(0, 1, EdgeType.OC, 1.0, True), Edge2D(0, 2, EdgeType.OC, 1.0, True)]
    assert {e.status for e in decide_one(dets, edges)} == {RelationStatus.AMBIGUOUS}
    loose = Rules2DConfig(mask_thr_oc=0.5)
    assert {e.status for e in decide_one(dets, edges, loose)} == {RelationStatus.CONFIRMED_MASK}


def test_capacity_rule_keeps_one_lid_per_jar() -> None:
    """Two lids on one jar: the lid inside the jar's mask is kept; two equal lids are both dropped."""
    prompts = cabinet_prompts()
    jar = rect((20, 20, 60, 80))
    lid_in = rect((30, 22, 40, 26))
    lid_out = rect((45, 40, 55, 44))
    jar_mask = jar & ~rect((44, 39, 56, 45))  # the second lid is a hole in the jar mask
    dets = [det("jar", Role.O, jar_mask), det("lid", Role.U, lid_in), det("lid", Role.U, lid_out)]
    dets[0] = Det2D("jar", Role.O, 0.9, (20, 20, 60, 80), jar_mask)
    edges = extract_relations(dets, prompts)
    selected = {(e.child, e.parent) for e in edges if e.selected}
    assert selected == {(1, 0)}
    # without the capacity rule both lids would be confirmed
    raw = [e for e in candidate_edges(dets, prompts)]
    assert all(e.pass_thr for e in raw)
    same = [Det2D("jar", Role.O, 0.9, (20, 20, 60, 80), jar), dets[1], dets[2]]
    edges = extract_relations(same, prompts)
    assert not any(e.selected for e in edges)


def test_apply_capacity_ignores_pairs_not_in_the_table() -> None:
    """Two selected handles of one cabinet are not a capacity pair."""
    dets = [
        det("cabinet", Role.O, rect((0, 0, 99, 99))),
        det("handle", Role.U, rect((10, 10, 20, 12))),
        det("handle", Role.U, rect((50, 10, 60, 12))),
    ]
    edges = [
        Edge2D(1, 0, EdgeType.OU, 1.0, True, selected=True),
        Edge2D(2, 0, EdgeType.OU, 1.0, True, selected=True),
    ]
    assert all(e.selected for e in apply_capacity(dets, edges))


def test_step_c_deselects_weak_handles_of_a_drawer_but_keeps_the_best() -> None:
    """A drawer with 3 selected handles: those with mask containment < 0.2 go, the best always stays."""
    drawer_mask = rect((0, 0, 59, 59))
    dets = [
        Det2D("drawer", Role.C, 0.9, (0, 0, 99, 99), drawer_mask),
        det("handle", Role.U, rect((10, 10, 20, 12))),  # inside the mask
        det("handle", Role.U, rect((70, 10, 80, 12))),  # outside the mask, inside the box
        det("handle", Role.U, rect((70, 70, 80, 72))),
    ]
    edges = [Edge2D(i, 0, EdgeType.CU, 1.0, True, selected=True) for i in (1, 2, 3)]
    out = apply_step_c(dets, edges)
    assert [e.selected for e in out] == [True, False, False]
    weak = [dets[0], dets[2], dets[3]]
    out = apply_step_c(weak, [Edge2D(i, 0, EdgeType.CU, 1.0, True, selected=True) for i in (1, 2)])
    assert [e.selected for e in out] == [True, False]  # all weak: the first best is kept
    knobs_on_a_cabinet = [Det2D("cabinet", Role.O, 0.9, (0, 0, 99, 99), drawer_mask), dets[2], dets[3]]
    out = apply_step_c(
        knobs_on_a_cabinet, [Edge2D(i, 0, EdgeType.CU, 1.0, True, selected=True) for i in (1, 2)]
    )
    assert all(e.selected for e in out)  # not a door/drawer label


# -- stage filters ----------------------------------------------------------------------------------


def test_threshold_by_role() -> None:
    """Scores at the role threshold pass; the processor cut (0.3) applies first."""
    dets = [
        Det2D("a", Role.O, 0.5, (0, 0, 1, 1)),
        Det2D("b", Role.C, 0.49, (0, 0, 1, 1)),
        Det2D("c", Role.U, 0.6, (0, 0, 1, 1)),
    ]
    keep, drops = threshold_by_role(dets)
    assert keep == [0, 2] and [d.index for d in drops] == [1]
    keep, _ = threshold_by_role(dets, Rules2DConfig(score_thr_u=0.7))
    assert keep == [0]


def test_role_aware_nms_ranks_carriers_before_objects_and_drops_exact_o_ties() -> None:
    """A door box equal to its cabinet box suppresses the cabinet; two O with one score both go."""
    dets = [
        Det2D("cabinet", Role.O, 0.95, (0, 0, 49, 49)),
        Det2D("door", Role.C, 0.6, (0, 0, 49, 48)),
        Det2D("oven", Role.O, 0.8, (60, 0, 99, 49)),
        Det2D("microwave", Role.O, 0.8, (60, 0, 99, 49)),
        Det2D("sink", Role.O, 0.8, (0, 60, 49, 99)),
        Det2D("sink", Role.O, 0.7, (0, 61, 49, 99)),
    ]
    keep, drops = role_aware_nms(dets)
    assert keep == [1, 4]
    assert {d.index for d in drops} == {0, 2, 3, 5}


def test_coverage_suppression_same_role_across_labels_for_o_c_within_label_for_u() -> None:
    """A covered drawer/door pair loses the weaker one; covered handle/knob of different labels both stay."""
    dets = [
        Det2D("drawer", Role.C, 0.9, (0, 0, 49, 29)),
        Det2D("door", Role.C, 0.7, (1, 1, 48, 28)),
        Det2D("handle", Role.U, 0.8, (10, 10, 20, 12)),
        Det2D("knob", Role.U, 0.9, (10, 10, 20, 12)),
        Det2D("handle", Role.U, 0.6, (11, 10, 20, 12)),
        Det2D("cabinet", Role.O, 0.9, (0, 0, 99, 99)),
    ]
    keep, drops = suppress_coverage(dets, range(6))
    assert keep == [0, 2, 3, 5]
    assert sorted(d.index for d in drops) == [1, 4]


def test_tiny_border_boxes_are_dropped() -> None:
    """A tiny handle in the image corner (2 borders) goes; an object or a large carrier there stays."""
    dets = [
        Det2D("handle", Role.U, 0.9, (0, 0, 9, 9)),
        Det2D("cabinet", Role.O, 0.9, (0, 0, 9, 9)),
        Det2D("handle", Role.U, 0.9, (0, 40, 9, 49)),  # one border
        Det2D("door", Role.C, 0.9, (0, 0, 59, 59)),  # 3600 px ≥ 12000 / 25
    ]
    keep, drops = drop_tiny_border(dets, range(4), W, H)
    assert keep == [1, 2, 3] and [d.index for d in drops] == [0]


def test_r1_drops_units_without_allowed_detected_containing_parent() -> None:
    """No allowed label, no detected parent, parent outside: all dropped; a contained handle stays."""
    prompts = cabinet_prompts()
    dets = [
        det("drawer", Role.C, rect((0, 0, 49, 49))),
        det("handle", Role.U, rect((10, 10, 20, 12))),
        det("handle", Role.U, rect((70, 70, 80, 72))),  # outside the drawer
        det("button", Role.U, rect((10, 20, 12, 22))),  # not in the structure
        det("lid", Role.U, rect((10, 30, 12, 32))),  # jar not detected
    ]
    keep, drops = rule_r1(dets, range(5), prompts)
    assert keep == [0, 1]
    reasons = {d.index: d.reason for d in drops}
    assert reasons == {
        2: "no parent box contains it",
        3: "no allowed parent label",
        4: "no allowed parent detected",
    }


def test_r1_keeps_standalone_units_that_are_remote_endpoints() -> None:
    """A light switch (U, no parent label) is kept as a remote end; not without its remote or the option."""
    prompts = cabinet_prompts()
    dets = [
        det("light switch", Role.U, rect((60, 60, 65, 70))),
        det("lamp", Role.O, rect((0, 60, 20, 90))),
    ]
    keep, drops = rule_r1(dets, range(2), prompts)
    assert keep == [0, 1] and drops == []
    assert prompts.role("light switch") is Role.U and prompts.stage("light switch") == 1
    assert prompts.stage("handle") == 2 and prompts.stage("drawer") == 1
    keep, drops = rule_r1(dets, range(2), prompts, Rules2DConfig(keep_remote_units=False))
    assert keep == [1] and [(d.index, d.reason) for d in drops] == [(0, "no allowed parent label")]
    no_remote = PromptSet.from_present(
        [{"object": "light switch", "roles": ["U"]}, {"object": "lamp"}],
    )
    keep, _ = rule_r1(dets, range(2), no_remote)
    assert keep == [1]


def test_r2_drops_parents_without_units_except_remote_endpoints() -> None:
    """A drawer without a handle goes; the lamp (remote target) stays, and so does a switch listed as O."""
    prompts = cabinet_prompts()
    dets = [
        det("drawer", Role.C, rect((0, 0, 49, 49))),
        det("handle", Role.U, rect((10, 10, 20, 12))),
        det("drawer", Role.C, rect((60, 0, 109, 49))),
        det("lamp", Role.O, rect((0, 60, 20, 90))),
        det("light switch", Role.U, rect((60, 60, 65, 70))),
        det("cabinet", Role.O, rect((0, 0, 119, 52))),
    ]
    keep, drops = rule_r2(dets, range(6), prompts)
    assert keep == [0, 1, 3, 4, 5] and [d.index for d in drops] == [2]
    keep, _ = rule_r2(dets, range(6), prompts, Rules2DConfig(keep_parent_without_u=True))
    assert keep == list(range(6))
    # an LLM that lists the switch as an object (the reference's DeepSeek does): r2 protects it
    as_object = PromptSet.from_present(
        [{"object": "light switch"}, {"object": "lamp"}],
        [{"from_object": "light switch", "to_object": "lamp"}],
    )
    switch = det("light switch", Role.O, rect((60, 60, 65, 70)))
    assert as_object.role("light switch") is Role.O
    assert rule_r2([switch], [0], as_object)[0] == [0]


def test_r2_protects_carriers_of_remote_endpoint_objects() -> None:
    """A door of a remote-target microwave has no unit but is kept because its object is protected."""
    prompts = PromptSet.from_present(
        [
            {
                "object": "microwave",
                "functional_carriers": [{"carrier": "door", "interactive_units": [{"unit": "handle"}]}],
            },
            {"object": "electric outlet", "roles": ["U"]},
        ],
        [{"from_object": "electric outlet", "to_object": "microwave"}],
    )
    dets = [
        det("microwave", Role.O, rect((0, 0, 59, 49))),
        det("door", Role.C, rect((5, 5, 40, 45))),
        det("door", Role.C, rect((70, 5, 110, 45))),  # some other door, no unit
    ]
    keep, _ = rule_r2(dets, range(3), prompts)
    assert keep == [0, 1]


def test_r3_drops_low_score_units_much_smaller_than_their_siblings() -> None:
    """Under one drawer: a 0.6-score handle with 1/5 of the median area goes; low score but normal size stays."""
    prompts = cabinet_prompts()
    dets = [
        det("drawer", Role.C, rect((0, 0, 99, 99))),
        det("handle", Role.U, rect((10, 10, 19, 19)), score=0.9),  # 100 px
        det("handle", Role.U, rect((30, 10, 39, 19)), score=0.8),  # 100 px
        det("handle", Role.U, rect((50, 10, 53, 14)), score=0.6),  # 20 px < 0.25 × 100
        det("handle", Role.U, rect((60, 10, 68, 18)), score=0.6),  # 81 px
        det("handle", Role.U, rect((70, 10, 73, 14)), score=0.75),  # small but high score
    ]
    keep, drops = rule_r3(dets, range(6), prompts)
    assert [d.index for d in drops] == [3]
    assert keep == [0, 1, 2, 4, 5]


def test_r4_drops_a_border_only_child_with_its_parent_chain() -> None:
    """A handle at the image border that is its drawer's only unit takes the drawer and the cabinet along."""
    prompts = cabinet_prompts()
    dets = [
        det("cabinet", Role.O, rect((0, 0, 59, 99))),
        det("drawer", Role.C, rect((0, 10, 50, 40))),
        det("handle", Role.U, rect((1, 20, 10, 22))),  # x0 = 1 ≤ 3 px margin
    ]
    keep, drops = rule_r4(dets, range(3), prompts, W, H)
    assert keep == [] and sorted(d.index for d in drops) == [0, 1, 2]
    # a second handle on the drawer makes the border handle not the only child
    more = [*dets, det("handle", Role.U, rect((30, 20, 40, 22)))]
    keep, drops = rule_r4(more, range(4), prompts, W, H)
    assert keep == [0, 1, 2, 3] and drops == []


def test_drop_policy_labels() -> None:
    """Hint-only and suppressed labels are removed at the end."""
    prompts = cabinet_prompts(hint_only=("cabinet",), suppressed=("jar",))
    dets = [
        det("cabinet", Role.O, rect((0, 0, 9, 9))),
        det("jar", Role.O, rect((0, 0, 9, 9))),
        det("lamp", Role.O, rect((0, 0, 9, 9))),
    ]
    keep, drops = drop_policy_labels(dets, range(3), prompts)
    assert keep == [2] and [d.rule for d in drops] == ["hint_only", "suppressed"]


def test_border_no_link_keeps_linked_border_detections() -> None:
    """A border detection with a selected edge stays; one without any goes; inner ones stay."""
    dets = [
        det("drawer", Role.C, rect((0, 10, 50, 40))),
        det("handle", Role.U, rect((20, 20, 30, 22))),
        det("drawer", Role.C, rect((60, 0, 100, 40))),  # touches the top border, no link
        det("drawer", Role.C, rect((60, 50, 100, 90))),  # inside, no link
    ]
    edges = [Edge2D(1, 0, EdgeType.CU, 1.0, True, selected=True)]
    keep, drops = filter_border_no_link(dets, range(4), edges, W, H)
    assert keep == [0, 1, 3] and [d.index for d in drops] == [2]
    keep, _ = filter_border_no_link(dets, range(4), edges, W, H, Rules2DConfig(keep_border_no_link=True))
    assert keep == [0, 1, 2, 3]


def test_remote_evidence_uses_the_best_detection_per_label_and_the_min_score() -> None:
    """Two lamps: the better one is the end; evidence = min(switch, lamp); one pair per candidate."""
    prompts = cabinet_prompts()
    dets = [
        Det2D("lamp", Role.O, 0.7, (0, 0, 9, 9)),
        Det2D("light switch", Role.U, 0.8, (20, 0, 29, 9)),
        Det2D("lamp", Role.O, 0.95, (40, 0, 49, 9)),
    ]
    (ev,) = remote_evidence(dets, range(3), prompts)
    assert (ev.from_det, ev.to_det, ev.evidence) == (1, 2, pytest.approx(0.8))
    assert remote_evidence(dets, [0, 2], prompts) == []
    (hint,) = remote_hints([ev], {1: 0, 2: 1})
    assert (hint.from_det, hint.to_det, hint.from_label, hint.to_label, hint.relation_text) == (
        0,
        1,
        "light switch",
        "lamp",
        "toggle",
    )


# -- structure and the whole chain ----------------------------------------------------------------


def test_prompt_set_from_present_follows_the_reference_gate() -> None:
    """Lowest role wins, hint-only objects are not unit parents, suppressed labels are not prompted."""
    prompts = PromptSet.from_present(
        [
            {
                "object": "Cabinet",
                "functional_carriers": [
                    {"carrier": "door", "interactive_units": [{"unit": "handle"}, {"unit": "knob"}]}
                ],
            },
            {"object": "door", "direct_interactive_units": [{"unit": "handle", "ou_relation": "push down"}]},
            {"object": "stove", "direct_interactive_units": [{"unit": "knob"}]},
        ],
        [{"from_object": "switch", "to_object": "stove"}],
        hint_only=("cabinet",),
        suppressed=("stove",),
    )
    assert prompts.prompts == (("cabinet", Role.O), ("door", Role.C), ("handle", Role.U), ("knob", Role.U))
    assert prompts.u_to_allowed_parents["handle"] == {"door"}
    assert prompts.u_to_allowed_parents["knob"] == {"door", "stove"}
    assert prompts.c_to_allowed_parents["door"] == {"cabinet"}
    assert prompts.triggers("handle") == {"door", "cabinet"}
    assert prompts.remote == ()  # "switch" is not present
    assert prompts.relation_text(EdgeType.OU, "handle", "door") == "push down"


def test_prompt_set_rejects_duplicate_labels() -> None:
    """Each label is one prompt."""
    with pytest.raises(ConfigError, match="twice"):
        PromptSet(prompts=(("handle", Role.U), ("Handle", Role.U)))


def test_postfilter_end_to_end_with_relation_hints() -> None:
    """Threshold, coverage, r1, r2 and the final decisions; hints are re-indexed to the survivors."""
    prompts = cabinet_prompts()
    dets = [
        det("cabinet", Role.O, rect((10, 5, 100, 95))),
        det("drawer", Role.C, rect((15, 10, 95, 40))),
        det("handle", Role.U, rect((40, 20, 60, 23))),
        det("drawer", Role.C, rect((15, 50, 95, 80)), score=0.4),  # below the C threshold
        det("handle", Role.U, rect((40, 60, 60, 63))),  # its drawer is gone: O-U only
        det("handle", Role.U, rect((41, 20, 60, 23)), score=0.6),  # duplicate of 2
        det("lid", Role.U, rect((50, 85, 55, 88))),  # no jar
    ]
    res = postfilter(dets, prompts, W, H)
    assert res.keep == (0, 1, 2, 4)
    assert {d.index: d.rule for d in res.drops} == {3: "threshold", 5: "coverage", 6: "r1"}
    sel = {(e.child, e.parent, e.edge_type) for e in res.edges if e.selected}
    assert sel == {(1, 0, EdgeType.OC), (2, 1, EdgeType.CU), (2, 0, EdgeType.OU), (4, 0, EdgeType.OU)}
    index_map = {old: new for new, old in enumerate(res.keep)}
    hints = relation_hints(res.edges, index_map, dets, prompts)
    assert {(h.child_det, h.parent_det, h.edge_type.value) for h in hints if h.selected} == {
        (1, 0, "O-C"),
        (2, 1, "C-U"),
        (2, 0, "O-U"),
        (3, 0, "O-U"),
    }
    cu = next(h for h in hints if h.edge_type is EdgeType.CU and h.child_det == 2)
    assert cu.relation_text == "pull to open" and cu.status is RelationStatus.CONFIRMED


def test_coverage_last_changes_the_order() -> None:
    """With coverage last, a duplicate handle survives r1 and is removed afterwards; the result matches."""
    prompts = cabinet_prompts()
    dets = [
        det("drawer", Role.C, rect((15, 10, 95, 40))),
        det("handle", Role.U, rect((40, 20, 60, 23))),
        det("handle", Role.U, rect((41, 20, 60, 23)), score=0.6),
    ]
    a = postfilter(dets, prompts, W, H)
    b = postfilter(dets, prompts, W, H, Rules2DConfig(coverage_last=True))
    assert a.keep == b.keep == (0, 1)
    assert [d.rule for d in b.drops] == ["coverage"]


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("u_parent_contain_thr", 1.2),
        ("mask_margin", -0.1),
        ("border_margin_px", -1.0),
        ("closing_kernel_px", 0),
    ],
)
def test_bad_rules_config_names_the_key(key: str, value: float) -> None:
    """Out-of-range constants raise ConfigError naming the key."""
    with pytest.raises(ConfigError, match=key):
        Rules2DConfig(**{key: value})  # type: ignore[arg-type]
