"""The two-stage prompting runtime on a hand-written back end (no simulation): stages, fates, output."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest

from fslam.msgs.base import Role
from fslam.msgs.perceive import EdgeType, RelationStatus
from fslam.perceive.errors import PerceiveError
from fslam.perceive.relations2d import Det2D, PromptSet, Rules2DConfig
from fslam.perceive.two_stage import RawDetection, run_two_stage

W, H = 200, 150

PROMPTS = PromptSet.from_present(
    [
        {
            "object": "cabinet",
            "functional_carriers": [
                {
                    "carrier": "drawer",
                    "oc_relation": "part of",
                    "interactive_units": [
                        {"unit": "handle", "cu_relation": "pull", "ou_relation": "pull open"}
                    ],
                }
            ],
        },
        {"object": "oven", "direct_interactive_units": [{"unit": "knob", "ou_relation": "rotate"}]},
    ],
    scene_type="kitchen",
)


def det(label: str, role: Role, score: float, box: tuple[int, int, int, int], *, mask: bool = True) -> Det2D:
    """A detection whose mask fills its inclusive box."""
    m = np.zeros((H, W), bool)
    x0, y0, x1, y1 = box
    m[y0 : y1 + 1, x0 : x1 + 1] = True
    return Det2D(label, role, score, tuple(float(v) for v in box), m if mask else None)


class Backend:
    """Answers each stage from a fixed table and records what it was asked."""

    def __init__(self, answers: dict[int, list[RawDetection]]) -> None:
        self.answers = answers
        self.asked: list[tuple[int, tuple[tuple[str, Role], ...]]] = []

    def __call__(self, stage: int, prompts: Sequence[tuple[str, Role]]) -> list[RawDetection]:
        self.asked.append((stage, tuple(prompts)))
        labels = {lab for lab, _ in prompts}
        return [r for r in self.answers[stage] if r.det.label in labels]


def raw(d: Det2D, raw_label: str = "") -> RawDetection:
    return RawDetection(d, raw_label or d.label)


def test_stages_fates_and_detections() -> None:
    """Stage 2 prompts only units of stage-1 survivors; every raw detection gets its fate and index."""
    backend = Backend(
        {
            1: [
                raw(det("cabinet", Role.O, 0.9, (20, 20, 119, 119))),
                raw(det("drawer", Role.C, 0.8, (30, 30, 109, 69))),
                raw(det("drawer", Role.C, 0.75, (30, 30, 109, 70))),  # a near-duplicate: NMS drops it
                raw(det("oven", Role.O, 0.4, (130, 20, 190, 100))),  # under the O threshold
            ],
            2: [
                raw(det("handle", Role.U, 0.9, (60, 45, 79, 54)), "door handle"),
                raw(det("handle", Role.U, 0.2, (40, 40, 45, 45))),  # under the U threshold
                raw(det("handle", Role.U, 0.9, (150, 120, 160, 130))),  # inside no allowed parent: r1
                raw(det("knob", Role.U, 0.9, (140, 30, 150, 40))),  # never asked: the oven did not survive
            ],
        }
    )
    out = run_two_stage(PROMPTS, backend, width=W, height=H, rules=Rules2DConfig(), frame=7, stamp_ns=70)

    assert backend.asked == [
        (1, (("cabinet", Role.O), ("drawer", Role.C), ("oven", Role.O))),
        (2, (("handle", Role.U),)),
    ]
    assert out.prompts_run == ("cabinet", "drawer", "oven", "handle")
    assert out.fates == ("kept", "kept", "nms", "threshold", "kept", "threshold", "r1")
    assert out.det_ids == (0, 1, -1, -1, 2, -1, -1)
    assert out.sources == (0, 1, 4)

    ds = out.detections
    assert (ds.frame, ds.stamp_ns, ds.image_width, ds.image_height, ds.scene_type) == (7, 70, W, H, "kitchen")
    assert [(d.det_id, d.label, d.raw_label, d.role, d.prompt_stage) for d in ds.detections] == [
        (0, "cabinet", "cabinet", Role.O, 1),
        (1, "drawer", "drawer", Role.C, 1),
        (2, "handle", "door handle", Role.U, 2),
    ]
    assert not any(d.touches_border for d in ds.detections)
    assert ds.detections[2].box_xyxy == (60.0, 45.0, 79.0, 54.0)
    assert int(ds.detections[2].mask.to_bool().sum()) == 20 * 10
    # one candidate parent per child and edge type: every local edge is confirmed and selected
    labels = [d.label for d in ds.detections]
    edges = {
        (labels[r.child_det], labels[r.parent_det], r.edge_type, r.status, r.selected, r.relation_text)
        for r in ds.relations
    }
    assert edges == {
        ("drawer", "cabinet", EdgeType.OC, RelationStatus.CONFIRMED, True, "part of"),
        ("handle", "drawer", EdgeType.CU, RelationStatus.CONFIRMED, True, "pull"),
        ("handle", "cabinet", EdgeType.OU, RelationStatus.CONFIRMED, True, "pull open"),
    }


def test_no_stage_one_survivor_prompts_no_units() -> None:
    """With every stage-1 detection under its threshold, stage 2 runs with no prompts and nothing is kept."""
    backend = Backend({1: [raw(det("cabinet", Role.O, 0.3, (20, 20, 119, 119)))], 2: []})
    out = run_two_stage(PROMPTS, backend, width=W, height=H, rules=Rules2DConfig())
    assert backend.asked[1] == (2, ())
    assert out.fates == ("threshold",) and out.det_ids == (-1,) and out.detections.detections == ()


def test_a_kept_detection_without_mask_names_it() -> None:
    """A back end that returns no mask for a kept detection gets an error naming the label and stage."""
    backend = Backend(
        {
            1: [
                raw(det("cabinet", Role.O, 0.9, (20, 20, 119, 119))),
                raw(det("drawer", Role.C, 0.8, (30, 30, 109, 69))),
            ],
            2: [raw(det("handle", Role.U, 0.9, (60, 45, 79, 54), mask=False))],
        }
    )
    with pytest.raises(PerceiveError, match=r"frame 3: stage-\d detection '\w+' has no mask"):
        run_two_stage(PROMPTS, backend, width=W, height=H, rules=Rules2DConfig(), frame=3)
