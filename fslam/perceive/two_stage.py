"""The reference's two-stage prompting runtime, shared by every text-prompted segmenter (pipeline.md §2.4).

A segmenter back end (SAM3, the simulated segmenter, any other) only answers prompts: for one prompting
stage and its ``(label, role)`` prompts it returns raw detections (a :data:`PromptRunner`).
:func:`run_two_stage` does the rest, the same way for every back end, as the reference's
``sam3_two_stage_runtime`` does:

1. **stage 1** prompts objects, carriers and standalone units (:meth:`PromptSet.stage` = 1); role
   thresholds (:func:`~fslam.perceive.relations2d.threshold_by_role`), then role-aware NMS
   (:func:`~fslam.perceive.relations2d.role_aware_nms`);
2. **stage 2** prompts the units whose trigger labels (:meth:`PromptSet.triggers`) survived stage 1; role
   thresholds, no NMS;
3. the merged survivors go through the post-merge filters and the 2D relation rules
   (:func:`~fslam.perceive.relations2d.postfilter`);
4. the kept detections become a :class:`~fslam.msgs.DetectionSet` with its relation and remote hints.

The :class:`TwoStageResult` also gives every raw detection's fate (``kept`` or the rule that removed it)
and its index in the DetectionSet, so that a back end can keep records of its own (the simulated
segmenter's ground truth) aligned with the output.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from fslam.msgs.base import Mask, Role
from fslam.msgs.perceive import Detection, DetectionSet
from fslam.perceive.errors import PerceiveError
from fslam.perceive.relations2d import (
    Det2D,
    PromptSet,
    Rules2DConfig,
    postfilter,
    relation_hints,
    remote_hints,
    role_aware_nms,
    threshold_by_role,
    touched_borders,
)

__all__ = ["PromptRunner", "RawDetection", "TwoStageResult", "run_two_stage"]


@dataclass(frozen=True, eq=False)
class RawDetection:
    """One answer to a prompt, before thresholds, NMS and post-filters.

    Attributes:
        det: The detection as the rules see it; ``det.label`` is the prompt, ``det.mask`` must be set.
        raw_label: The label the back end reported (a synonym of the prompt, say).
    """

    det: Det2D
    raw_label: str


#: A segmenter's answer to one prompting stage: ``detect(stage, prompts) -> raw detections``, where
#: ``stage`` is 1 or 2 and ``prompts`` the stage's ``(label, role)`` pairs in prompt order.
PromptRunner = Callable[[int, Sequence[tuple[str, Role]]], Sequence[RawDetection]]


@dataclass(frozen=True, eq=False)
class TwoStageResult:
    """The output of :func:`run_two_stage`.

    Attributes:
        detections: What the mapper sees.
        fates: Per raw detection (stage 1's then stage 2's, in the order the runner returned them):
            ``kept``, or the rule that removed it (``threshold``, ``nms``, ``coverage``, ``r1`` …).
        det_ids: Per raw detection, its index in ``detections.detections``, or -1 when removed.
        sources: Per detection, the index of its raw detection (into ``fates``).
        prompts_run: The prompts run, stage 1 then stage 2.
    """

    detections: DetectionSet
    fates: tuple[str, ...]
    det_ids: tuple[int, ...]
    sources: tuple[int, ...]
    prompts_run: tuple[str, ...]


def run_two_stage(
    prompts: PromptSet,
    detect: PromptRunner,
    *,
    width: int,
    height: int,
    rules: Rules2DConfig,
    frame: int = 0,
    stamp_ns: int = 0,
) -> TwoStageResult:
    """Prompt in two stages, filter, and extract the 2D relations of one frame.

    Args:
        prompts: The labels, roles and allowed-parent maps the reasoning selected.
        detect: The segmenter back end; called once for stage 1, then once for stage 2 (possibly with
            no prompts).
        width: Image width in pixels.
        height: Image height in pixels.
        rules: Thresholds, relation rules and post-filters.
        frame: Frame index written into the DetectionSet.
        stamp_ns: Source stamp written into the DetectionSet.

    Raises:
        PerceiveError: A kept detection has no mask (names its label and stage).
    """
    stage1 = tuple((lab, role) for lab, role in prompts.prompts if prompts.stage(lab) == 1)
    raw1 = list(detect(1, stage1))
    dets1 = [r.det for r in raw1]
    keep_thr, _ = threshold_by_role(dets1, rules)
    keep_nms, nms_drops = role_aware_nms([dets1[i] for i in keep_thr], rules)
    fates = ["threshold"] * len(raw1)
    for k in keep_thr:
        fates[k] = "kept"
    for d in nms_drops:
        fates[keep_thr[d.index]] = "nms"
    survivors1 = [keep_thr[i] for i in keep_nms]
    alive = {raw1[i].det.label for i in survivors1}

    stage2 = tuple(
        (lab, role)
        for lab, role in prompts.prompts
        if prompts.stage(lab) == 2 and prompts.triggers(lab) & alive
    )
    raw2 = list(detect(2, stage2))
    keep2, _ = threshold_by_role([r.det for r in raw2], rules)
    fates2 = ["threshold"] * len(raw2)
    for k in keep2:
        fates2[k] = "kept"
    fates += fates2

    raws = raw1 + raw2
    merged = survivors1 + [len(raw1) + i for i in keep2]  # raw indices, in merge order
    mdets = [raws[i].det for i in merged]
    result = postfilter(mdets, prompts, width, height, rules)
    index_map = {old: new for new, old in enumerate(result.keep)}
    merged_fate = ["kept"] * len(merged)
    for d in result.drops:
        merged_fate[d.index] = d.rule
    det_ids = [-1] * len(raws)
    for mi, ri in enumerate(merged):
        fates[ri] = merged_fate[mi]
        if merged_fate[mi] == "kept":
            det_ids[ri] = index_map.get(mi, -1)

    detections = []
    sources = []
    for new, old in enumerate(result.keep):
        ri = merged[old]
        stage = 1 if ri < len(raw1) else 2
        d = raws[ri].det
        if d.mask is None:
            raise PerceiveError(f"frame {frame}: stage-{stage} detection '{d.label}' has no mask")
        detections.append(
            Detection(
                det_id=new,
                label=d.label,
                raw_label=raws[ri].raw_label,
                role=d.role,
                score=d.score,
                box_xyxy=d.box_xyxy,
                mask=Mask.from_bool(d.mask),
                touches_border=touched_borders(d.box_xyxy, width, height, rules.border_no_link_px) > 0,
                prompt_stage=stage,
            )
        )
        sources.append(ri)
    ds = DetectionSet(
        frame=frame,
        stamp_ns=stamp_ns,
        image_width=width,
        image_height=height,
        scene_type=prompts.scene_type,
        detections=tuple(detections),
        relations=relation_hints(result.edges, index_map, mdets, prompts),
        remote=remote_hints(result.remote, index_map),
    )
    return TwoStageResult(
        detections=ds,
        fates=tuple(fates),
        det_ids=tuple(det_ids),
        sources=tuple(sources),
        prompts_run=tuple(lab for lab, _ in stage1) + tuple(lab for lab, _ in stage2),
    )
