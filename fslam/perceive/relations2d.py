"""Rule-based 2D relation extraction and detection post-filters of the SAM3 two-stage runtime.

This is the reference's discrete, label-gated relation structure (mapper.md §2, pipeline.md §2.4), usable
on any detections, real or simulated; :func:`~fslam.perceive.two_stage.run_two_stage` runs it for every
segmenter back end:

* :class:`PromptSet`: the prompt labels with their roles and the allowed-parent maps (the paper's δ),
  built from the LLM's ``present`` structure (:meth:`PromptSet.from_present`);
* per-edge signals (:func:`box_contain`, :func:`mask_contain`) and the per-child decision
  (:func:`decide_one`), the capacity rule (:func:`apply_capacity`) and step C (:func:`apply_step_c`),
  all gathered by :func:`extract_relations`;
* the score thresholds and role-aware NMS of the two prompting stages (:func:`threshold_by_role`,
  :func:`role_aware_nms`);
* the post-merge filters (:func:`suppress_coverage`, :func:`drop_tiny_border`, :func:`rule_r1` …
  :func:`rule_r4`, :func:`drop_policy_labels`), the semantic pipeline's border filter
  (:func:`filter_border_no_link`) and the remote 2D evidence (:func:`remote_evidence`), run in order by
  :func:`postfilter`, which shares one ``contain_cache`` (box containments keyed by child and parent
  detection index) between the rules so that each pair is measured once.

Boxes use the reference's inclusive pixel convention: a box ``(x0, y0, x1, y1)`` covers the pixels
``x0..x1`` × ``y0..y1`` and its area is ``(x1 - x0 + 1) · (y1 - y0 + 1)``. A mask's box is the
inclusive bounding box of its pixels (:func:`mask_box`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from fslam.config import check_range, setting
from fslam.errors import ConfigError
from fslam.msgs.base import Role
from fslam.msgs.perceive import EdgeType, RelationHint, RelationStatus, RemoteHint

__all__ = [
    "ROLE_RANK",
    "Det2D",
    "Drop",
    "Edge2D",
    "PostfilterResult",
    "PromptSet",
    "RemoteEvidence",
    "Rules2DConfig",
    "apply_capacity",
    "apply_step_c",
    "box_area",
    "box_contain",
    "box_coverage",
    "box_iou",
    "candidate_edges",
    "decide_one",
    "drop_policy_labels",
    "drop_tiny_border",
    "extract_relations",
    "filter_border_no_link",
    "mask_box",
    "mask_contain",
    "postfilter",
    "relation_hints",
    "remote_evidence",
    "remote_hints",
    "role_aware_nms",
    "rule_r1",
    "rule_r2",
    "rule_r3",
    "rule_r4",
    "suppress_coverage",
    "threshold_by_role",
    "touched_borders",
]

Box = tuple[float, float, float, float]

#: Rank of each role when a label appears in several roles (the lowest wins) and in NMS (lowest first).
ROLE_RANK: dict[Role, int] = {Role.U: 0, Role.C: 1, Role.O: 2}


# --------------------------------------------------------------------------------------------------
# configuration


@dataclass(frozen=True)
class Rules2DConfig:
    """Constants of the SAM3 runtime's thresholds, relation rules and post-filters (reference defaults)."""

    confidence_thr: float = setting(0.3, "Processor cut: detections with score <= this are discarded.")
    score_thr_o: float = setting(0.5, "Role score threshold for objects (O).")
    score_thr_c: float = setting(0.5, "Role score threshold for functional carriers (C).")
    score_thr_u: float = setting(0.5, "Role score threshold for interaction units (U).")
    nms_iou: float = setting(
        0.9, "Stage-1 role-aware NMS: box IoU at or above which the later one is dropped."
    )
    contain_pad_px: float = setting(0.0, "Padding of the parent box when measuring box containment (pixels).")
    u_parent_contain_thr: float = setting(0.9, "pass_thr: child-box fraction inside the parent box needed.")
    mask_thr_u: float = setting(0.2, "Mask containment a C-U / O-U winner needs (decide_one).")
    mask_thr_oc: float = setting(0.7, "Mask containment an O-C winner needs (decide_one).")
    mask_margin: float = setting(0.1, "Mask containment margin of the winner over the runner-up.")
    closing_kernel_px: int = setting(3, "Side of the square closing kernel applied to the parent mask.")
    dilate_iterations: int = setting(2, "3x3 dilations of the parent mask in the fallback containment.")
    capacity_pairs: tuple[tuple[str, str], ...] = setting(
        (("bottle", "cap"), ("jar", "lid")), "(object, unit) O-U pairs that allow at most one child."
    )
    capacity_mask_thr: float = setting(0.2, "Capacity rule: mask containment the kept child needs.")
    capacity_margin: float = setting(0.1, "Capacity rule: margin the kept child needs over the runner-up.")
    step_c_carriers: tuple[str, ...] = setting(
        ("door", "drawer", "cabinet door"), "Step C: carrier labels re-checked by mask containment."
    )
    step_c_units: tuple[str, ...] = setting(("knob", "handle"), "Step C: unit labels re-checked.")
    step_c_min_children: int = setting(2, "Step C: selected knob/handle children that trigger the re-check.")
    step_c_mask_thr: float = setting(
        0.2, "Step C: selected children below this mask containment are dropped."
    )
    coverage_thr: float = setting(
        0.95, "Same-role coverage suppression threshold (box coverage of the smaller)."
    )
    coverage_pad_px: float = setting(0.0, "Padding of the boxes in coverage suppression (pixels).")
    coverage_last: bool = setting(
        False, "Run coverage suppression after r1-r4 (the reference's debug stage order) instead of first."
    )
    tiny_area_frac: float = setting(
        1 / 25, "Tiny-border rule: C/U boxes smaller than this image fraction may be dropped."
    )
    tiny_min_borders: int = setting(
        2, "Tiny-border rule: a tiny C/U box touching this many borders or more is dropped."
    )
    border_margin_px: float = setting(3.0, "Border margin of the tiny-border rule and r4 (pixels).")
    low_score_u: float = setting(
        0.7, "r3: units below this score are compared with their high-score siblings."
    )
    small_area_ratio: float = setting(
        0.25, "r3: a low-score unit under this ratio of the siblings' median area is dropped."
    )
    keep_parent_without_u: bool = setting(False, "Disable r2 (keep O/C parents without any pass_thr unit).")
    keep_remote_units: bool = setting(
        True,
        "r1 keeps a unit without any allowed parent label that is a remote-relation endpoint (a "
        "standalone light switch, outlet or remote control), as r2 keeps remote-endpoint objects.",
    )
    border_no_link_px: float = setting(2.0, "Border filter: margin at which a detection touches the border.")
    keep_border_no_link: bool = setting(False, "Keep border-touching detections that have no selected link.")

    def __post_init__(self) -> None:
        for key in (
            "confidence_thr",
            "score_thr_o",
            "score_thr_c",
            "score_thr_u",
            "nms_iou",
            "u_parent_contain_thr",
            "mask_thr_u",
            "mask_thr_oc",
            "mask_margin",
            "capacity_mask_thr",
            "capacity_margin",
            "step_c_mask_thr",
            "coverage_thr",
            "tiny_area_frac",
            "low_score_u",
            "small_area_ratio",
        ):
            check_range(key, getattr(self, key), lo=0.0, hi=1.0)
        for key in ("contain_pad_px", "coverage_pad_px", "border_margin_px", "border_no_link_px"):
            check_range(key, getattr(self, key), lo=0.0, hi=1000.0)
        check_range("closing_kernel_px", self.closing_kernel_px, lo=1, hi=31)
        check_range("dilate_iterations", self.dilate_iterations, lo=0, hi=20)
        check_range("step_c_min_children", self.step_c_min_children, lo=2, hi=100)
        check_range("tiny_min_borders", self.tiny_min_borders, lo=1, hi=4)
        for pair in self.capacity_pairs:
            if len(pair) != 2 or not all(isinstance(s, str) and s for s in pair):
                raise ConfigError(f"'capacity_pairs' entries must be (object, unit) labels, got {pair!r}")

    def score_thr(self, role: Role) -> float:
        """The score threshold of a role."""
        return {Role.O: self.score_thr_o, Role.C: self.score_thr_c, Role.U: self.score_thr_u}[role]


# --------------------------------------------------------------------------------------------------
# the prompt structure (the paper's δ)


def _norm(label: str) -> str:
    return " ".join(label.strip().lower().split())


def _standalone_unit(entry: Mapping[str, Any]) -> bool:
    """A ``present`` entry of role U without carriers or units (light switch, outlet, remote control)."""
    roles = entry.get("roles")
    says_u = isinstance(roles, list) and any(isinstance(r, str) and r.strip().upper() == "U" for r in roles)
    return (
        says_u
        and not (entry.get("functional_carriers") or ())
        and not (entry.get("direct_interactive_units") or ())
    )


@dataclass(frozen=True)
class PromptSet:
    """The labels the LLM reasoning selected, with their roles and allowed parents (mapper.md §2.1).

    Attributes:
        prompts: ``(label, role)`` in prompt order; every label is its own text prompt. O and C labels
            are prompted in stage 1, U labels in stage 2.
        u_to_allowed_parents: Unit label → the labels of its allowed parents (carriers and objects).
        c_to_allowed_parents: Carrier label → the labels of its allowed objects.
        remote: Remote relation candidates ``(source, target, relation)``, source = controller.
        relation_texts: ``(edge type value, child label, parent label)`` → functional relation text.
        unit_triggers: Unit label → the stage-1 labels whose surviving detection makes stage 2 prompt it
            (its carriers and their objects, hint-only ones included; its direct objects). Labels missing
            here fall back to their allowed parents.
        hint_only: Object labels that are prompted but dropped at the end (reference default ``cabinet``).
        suppressed: Object labels that are not prompted at all (reference default ``stove``).
        scene_type: The locked scene type (``unknown`` before the lock).
    """

    prompts: tuple[tuple[str, Role], ...]
    u_to_allowed_parents: Mapping[str, frozenset[str]] = field(default_factory=dict)
    c_to_allowed_parents: Mapping[str, frozenset[str]] = field(default_factory=dict)
    remote: tuple[tuple[str, str, str], ...] = ()
    relation_texts: Mapping[tuple[str, str, str], str] = field(default_factory=dict)
    unit_triggers: Mapping[str, frozenset[str]] = field(default_factory=dict)
    hint_only: frozenset[str] = frozenset()
    suppressed: frozenset[str] = frozenset()
    scene_type: str = "unknown"

    def __post_init__(self) -> None:
        seen: set[str] = set()
        prompts = []
        for entry in self.prompts:
            if len(entry) != 2 or not isinstance(entry[0], str) or not entry[0].strip():
                raise ConfigError(f"'prompts' entries must be (label, role), got {entry!r}")
            label, role = _norm(entry[0]), Role(entry[1])
            if label in seen:
                raise ConfigError(f"'prompts' lists the label {label!r} twice")
            seen.add(label)
            prompts.append((label, role))
        object.__setattr__(self, "prompts", tuple(prompts))
        for key in ("u_to_allowed_parents", "c_to_allowed_parents", "unit_triggers"):
            value = getattr(self, key)
            object.__setattr__(
                self, key, {_norm(k): frozenset(_norm(p) for p in v) for k, v in value.items()}
            )
        object.__setattr__(self, "remote", tuple((_norm(a), _norm(b), str(t)) for a, b, t in self.remote))
        object.__setattr__(self, "hint_only", frozenset(_norm(s) for s in self.hint_only))
        object.__setattr__(self, "suppressed", frozenset(_norm(s) for s in self.suppressed))
        object.__setattr__(self, "relation_texts", dict(self.relation_texts))

    def role(self, label: str) -> Role | None:
        """The role of a prompted label, or None."""
        for name, role in self.prompts:
            if name == label:
                return role
        return None

    def labels(self, *roles: Role) -> tuple[str, ...]:
        """Prompted labels of the given roles, in prompt order."""
        return tuple(name for name, role in self.prompts if role in roles)

    def allowed_parents(self, label: str, role: Role) -> frozenset[str]:
        """Allowed parent labels of a child label of this role (empty for objects)."""
        if role is Role.U:
            return self.u_to_allowed_parents.get(label, frozenset())
        if role is Role.C:
            return self.c_to_allowed_parents.get(label, frozenset())
        return frozenset()

    def stage(self, label: str) -> int:
        """The prompting stage of a label: 1 for objects, carriers and parentless units, 2 for units.

        A unit with no allowed parent (a standalone unit such as a light switch, an outlet or a remote
        control) has no stage-1 detection that could trigger it, so it is prompted in stage 1 with the
        objects, as the reference prompts these controllers, which its LLM lists as objects.
        """
        role = self.role(label)
        if role is Role.U and self.u_to_allowed_parents.get(label):
            return 2
        return 1

    def triggers(self, unit_label: str) -> frozenset[str]:
        """Stage-1 labels whose surviving detection makes stage 2 prompt this unit label."""
        found = self.unit_triggers.get(unit_label)
        return found if found is not None else self.u_to_allowed_parents.get(unit_label, frozenset())

    def remote_endpoints(self) -> frozenset[str]:
        """Labels that are a source or a target of a remote candidate."""
        return frozenset(n for a, b, _ in self.remote for n in (a, b))

    def relation_text(self, edge_type: EdgeType, child: str, parent: str) -> str:
        """The relation text of an edge (empty when the structure has none)."""
        return self.relation_texts.get((edge_type.value, child, parent), "")

    @staticmethod
    def from_present(
        objects: Sequence[Mapping[str, Any]],
        remote: Sequence[Mapping[str, Any]] = (),
        *,
        hint_only: Iterable[str] = (),
        suppressed: Iterable[str] = (),
        scene_type: str = "unknown",
    ) -> PromptSet:
        """Derive the prompts and parent maps from a ``frame_result.present`` list (pipeline.md §2.3).

        Each object entry has ``object``, ``functional_carriers`` (``carrier``, ``oc_relation``,
        ``interactive_units``: ``unit``, ``cu_relation``, ``ou_relation``) and ``direct_interactive_units``
        (``unit``, ``ou_relation``). An entry whose ``roles`` holds ``"U"`` and that lists no carriers
        and no units is a standalone unit (light switch, outlet, remote control): a U label with no
        allowed parent of its own. A label listed in several roles takes the lowest (U < C < O). A unit's
        allowed parents are its carriers, the carriers' non-hint-only objects and, for direct units, the
        object; a carrier's are its objects. Suppressed objects are not prompted. Remote candidates
        (``from_object``, ``to_object``, ``relation``) are kept only when both ends are present.
        """
        hint = {_norm(s) for s in hint_only}
        supp = {_norm(s) for s in suppressed}
        rank: dict[str, int] = {}
        order: list[str] = []
        u_par: dict[str, set[str]] = {}
        c_par: dict[str, set[str]] = {}
        trig: dict[str, set[str]] = {}
        texts: dict[tuple[str, str, str], str] = {}

        def note(label: str, r: int) -> None:
            if label not in rank:
                order.append(label)
                rank[label] = r
            else:
                rank[label] = min(rank[label], r)

        def text(kind: EdgeType, child: str, parent: str, value: Any) -> None:
            if isinstance(value, str) and value and (kind.value, child, parent) not in texts:
                texts[(kind.value, child, parent)] = value

        for entry in objects:
            obj = _norm(str(entry.get("object", "")))
            if not obj:
                continue
            if _standalone_unit(entry):
                note(obj, 0)
                continue
            note(obj, 2)
            for car in entry.get("functional_carriers", ()) or ():
                cname = _norm(str(car.get("carrier", "")))
                if not cname:
                    continue
                note(cname, 1)
                c_par.setdefault(cname, set()).add(obj)
                text(EdgeType.OC, cname, obj, car.get("oc_relation"))
                for unit in car.get("interactive_units", ()) or ():
                    uname = _norm(str(unit.get("unit", "")))
                    if not uname:
                        continue
                    note(uname, 0)
                    parents = u_par.setdefault(uname, set())
                    parents.add(cname)
                    trig.setdefault(uname, set()).update((cname, obj))
                    text(EdgeType.CU, uname, cname, unit.get("cu_relation"))
                    if obj not in hint:
                        parents.add(obj)
                        text(EdgeType.OU, uname, obj, unit.get("ou_relation"))
            for unit in entry.get("direct_interactive_units", ()) or ():
                uname = _norm(str(unit.get("unit", "")))
                if not uname:
                    continue
                note(uname, 0)
                u_par.setdefault(uname, set()).add(obj)
                trig.setdefault(uname, set()).add(obj)
                text(EdgeType.OU, uname, obj, unit.get("ou_relation"))
        roles = {label: (Role.U, Role.C, Role.O)[r] for label, r in rank.items()}
        prompts = tuple((label, roles[label]) for label in order if label not in supp)
        present = set(rank)
        rem: list[tuple[str, str, str]] = []
        for cand in remote:
            a, b = _norm(str(cand.get("from_object", ""))), _norm(str(cand.get("to_object", "")))
            if a in present and b in present and a != b and all((a, b) != (x, y) for x, y, _ in rem):
                rem.append((a, b, str(cand.get("relation", ""))))
        return PromptSet(
            prompts=prompts,
            u_to_allowed_parents={k: frozenset(v) for k, v in u_par.items()},
            c_to_allowed_parents={k: frozenset(v) for k, v in c_par.items()},
            remote=tuple(rem),
            relation_texts=texts,
            unit_triggers={k: frozenset(v) for k, v in trig.items()},
            hint_only=frozenset(hint),
            suppressed=frozenset(supp),
            scene_type=scene_type,
        )


# --------------------------------------------------------------------------------------------------
# detections and geometry


@dataclass(frozen=True, eq=False)
class Det2D:
    """A detection as the rules see it.

    Attributes:
        label: Normalised label (the prompt text).
        role: Role of the label in the prompt structure.
        score: Detector probability.
        box_xyxy: Inclusive pixel box.
        mask: H×W boolean mask, or None when the detector gave no mask.
    """

    label: str
    role: Role
    score: float
    box_xyxy: Box
    mask: np.ndarray | None = None

    def area(self) -> float:
        """Mask area in pixels (the box area when there is no mask)."""
        if self.mask is not None:
            return float(np.count_nonzero(self.mask))
        return box_area(self.box_xyxy)


def box_area(box: Box) -> float:
    """Area of an inclusive pixel box (+1 convention)."""
    x0, y0, x1, y1 = box
    return max(0.0, x1 - x0 + 1.0) * max(0.0, y1 - y0 + 1.0)


def _inter(a: Box, b: Box) -> float:
    w = min(a[2], b[2]) - max(a[0], b[0]) + 1.0
    h = min(a[3], b[3]) - max(a[1], b[1]) + 1.0
    return max(0.0, w) * max(0.0, h)


def _pad(box: Box, pad: float) -> Box:
    return (box[0] - pad, box[1] - pad, box[2] + pad, box[3] + pad)


def box_contain(child: Box, parent: Box, pad: float = 0.0) -> float:
    """Fraction of the child box inside the parent box padded by ``pad`` pixels (+1 convention)."""
    area = box_area(child)
    return _inter(child, _pad(parent, pad)) / area if area > 0 else 0.0


def box_iou(a: Box, b: Box) -> float:
    """Intersection over union of two inclusive boxes."""
    inter = _inter(a, b)
    union = box_area(a) + box_area(b) - inter
    return inter / union if union > 0 else 0.0


def box_coverage(a: Box, b: Box, pad: float = 0.0) -> float:
    """Intersection of the (padded) boxes over the area of the smaller one."""
    pa, pb = _pad(a, pad), _pad(b, pad)
    small = min(box_area(pa), box_area(pb))
    return _inter(pa, pb) / small if small > 0 else 0.0


def mask_box(mask: np.ndarray) -> Box | None:
    """Inclusive bounding box of a boolean mask, or None when it is empty."""
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return (float(cols[0]), float(rows[0]), float(cols[-1]), float(rows[-1]))


def touched_borders(box: Box, width: int, height: int, margin: float) -> int:
    """How many image borders (0-4) the box touches within ``margin`` pixels."""
    x0, y0, x1, y1 = box
    return (
        int(x0 <= margin) + int(y0 <= margin) + int(x1 >= width - 1 - margin) + int(y1 >= height - 1 - margin)
    )


def mask_contain(
    child_mask: np.ndarray,
    parent_mask: np.ndarray,
    parent_box: Box,
    thr: float,
    cfg: Rules2DConfig | None = None,
) -> float:
    """Mask containment of a child in a parent (mapper.md §2.2).

    The fraction of the child's pixels inside the parent mask after a square closing, clipped to the
    parent box. When that is below ``thr``, the parent mask dilated ``dilate_iterations`` times (3×3,
    clipped to the box) is tried as well and the larger value is returned.
    """
    cfg = cfg or Rules2DConfig()
    n_child = int(np.count_nonzero(child_mask))
    if n_child == 0:
        return 0.0
    h, w = child_mask.shape
    cb = mask_box(child_mask)
    assert cb is not None
    margin = cfg.closing_kernel_px + cfg.dilate_iterations + 2
    x0, y0 = max(0, int(cb[0]) - margin), max(0, int(cb[1]) - margin)
    x1, y1 = min(w - 1, int(cb[2]) + margin), min(h - 1, int(cb[3]) + margin)
    child = child_mask[y0 : y1 + 1, x0 : x1 + 1]
    parent = parent_mask[y0 : y1 + 1, x0 : x1 + 1].astype(np.uint8)
    clip = np.zeros_like(parent, dtype=bool)
    px0, py0 = max(x0, math.ceil(parent_box[0])), max(y0, math.ceil(parent_box[1]))
    px1, py1 = min(x1, math.floor(parent_box[2])), min(y1, math.floor(parent_box[3]))
    if px1 < px0 or py1 < py0:
        return 0.0
    clip[py0 - y0 : py1 - y0 + 1, px0 - x0 : px1 - x0 + 1] = True
    k = cfg.closing_kernel_px
    closed = cv2.morphologyEx(parent, cv2.MORPH_CLOSE, np.ones((k, k), np.uint8)).astype(bool)
    value = np.count_nonzero(child & closed & clip) / n_child
    if value < thr and cfg.dilate_iterations > 0:
        dil = cv2.dilate(parent, np.ones((3, 3), np.uint8), iterations=cfg.dilate_iterations).astype(bool)
        value = max(value, np.count_nonzero(child & dil & clip) / n_child)
    return float(value)


# --------------------------------------------------------------------------------------------------
# relation extraction


@dataclass(frozen=True)
class Edge2D:
    """One candidate local edge between two detections (indices into the detection list).

    Attributes:
        child, parent: Detection indices.
        edge_type: O-C, C-U or O-U.
        contain: Child-box fraction inside the padded parent box.
        pass_thr: ``contain >= u_parent_contain_thr``.
        mask_contain: Mask containment, or None when the rules did not need it (read as 0).
        status: Decision of :func:`decide_one` for this child and edge type.
        selected: This edge is the child's chosen parent.
    """

    child: int
    parent: int
    edge_type: EdgeType
    contain: float
    pass_thr: bool
    mask_contain: float | None = None
    status: RelationStatus = RelationStatus.NONE
    selected: bool = False


def _edge_type(child: Role, parent: Role) -> EdgeType | None:
    if child is Role.U and parent is Role.C:
        return EdgeType.CU
    if child is Role.U and parent is Role.O:
        return EdgeType.OU
    if child is Role.C and parent is Role.O:
        return EdgeType.OC
    return None


def candidate_edges(
    dets: Sequence[Det2D], prompts: PromptSet, cfg: Rules2DConfig | None = None
) -> list[Edge2D]:
    """Every allowed (child, parent) pair with its box containment, overlapping or not.

    An edge exists only if the parent's label is in the child's allowed set (δ) and the roles form an
    O-C, C-U or O-U pair. Edges below ``u_parent_contain_thr`` are kept with ``pass_thr`` false.
    """
    return _candidate_edges(dets, range(len(dets)), prompts, cfg or Rules2DConfig())


def _candidate_edges(
    dets: Sequence[Det2D],
    idx: Sequence[int],
    prompts: PromptSet,
    cfg: Rules2DConfig,
    contain_cache: dict[tuple[int, int], float] | None = None,
) -> list[Edge2D]:
    """:func:`candidate_edges` of the subset ``idx`` (in that order), with indices into ``dets``.

    ``contain_cache`` keeps box containments between calls on subsets of the same ``dets``.
    """
    by_label: dict[str, list[int]] = {}
    for pos, i in enumerate(idx):
        by_label.setdefault(dets[i].label, []).append(pos)
    cache = {} if contain_cache is None else contain_cache
    pad = cfg.contain_pad_px
    out: list[Edge2D] = []
    for cpos, ci in enumerate(idx):
        c = dets[ci]
        allowed = prompts.allowed_parents(c.label, c.role)
        if not allowed:
            continue
        parents = sorted(pos for label in allowed for pos in by_label.get(label, ()))
        for ppos in parents:
            if ppos == cpos:
                continue
            pi = idx[ppos]
            p = dets[pi]
            kind = _edge_type(c.role, p.role)
            if kind is None:
                continue
            contain = cache.get((ci, pi))
            if contain is None:
                contain = box_contain(c.box_xyxy, p.box_xyxy, pad)
                cache[(ci, pi)] = contain
            out.append(Edge2D(ci, pi, kind, contain, contain >= cfg.u_parent_contain_thr))
    return out


def _mask_thr(kind: EdgeType, cfg: Rules2DConfig) -> float:
    return cfg.mask_thr_oc if kind is EdgeType.OC else cfg.mask_thr_u


def _mc(dets: Sequence[Det2D], e: Edge2D, thr: float, cfg: Rules2DConfig) -> float | None:
    c, p = dets[e.child], dets[e.parent]
    if c.mask is None or p.mask is None:
        return None
    return mask_contain(c.mask, p.mask, p.box_xyxy, thr, cfg)


def decide_one(
    dets: Sequence[Det2D], edges: Sequence[Edge2D], cfg: Rules2DConfig | None = None
) -> list[Edge2D]:
    """Decide one child's edges of one type (mapper.md §2.2); returns the edges with status and selection.

    Over the pass_thr candidates: none → ``none``; one → ``confirmed``; two or more → mask containment
    of each: the best is ``confirmed_mask`` if it reaches the type's threshold and beats the runner-up
    by ``mask_margin``, otherwise the child is ``ambiguous`` (``ambiguous_no_mask`` without masks) and
    nothing is selected.
    """
    cfg = cfg or Rules2DConfig()
    if not edges:
        return []
    kind = edges[0].edge_type
    thr = _mask_thr(kind, cfg)
    cands = [i for i, e in enumerate(edges) if e.pass_thr]
    out = list(edges)
    if not cands:
        return [_replace(e, status=RelationStatus.NONE) for e in out]
    if len(cands) == 1:
        status = RelationStatus.CONFIRMED
        return [_replace(e, status=status, selected=(i == cands[0])) for i, e in enumerate(out)]
    values = {i: _mc(dets, out[i], thr, cfg) for i in cands}
    if any(v is None for v in values.values()):
        return [_replace(e, status=RelationStatus.AMBIGUOUS_NO_MASK) for e in out]
    ranked = sorted(cands, key=lambda i: (-float(values[i] or 0.0), i))
    best, second = float(values[ranked[0]] or 0.0), float(values[ranked[1]] or 0.0)
    if best >= thr and best - second >= cfg.mask_margin:
        status, winner = RelationStatus.CONFIRMED_MASK, ranked[0]
    else:
        status, winner = RelationStatus.AMBIGUOUS, -1
    return [
        _replace(e, status=status, selected=(i == winner), mask_contain=values.get(i, e.mask_contain))
        for i, e in enumerate(out)
    ]


def _replace(e: Edge2D, **changes: Any) -> Edge2D:
    fields = {
        "child": e.child,
        "parent": e.parent,
        "edge_type": e.edge_type,
        "contain": e.contain,
        "pass_thr": e.pass_thr,
        "mask_contain": e.mask_contain,
        "status": e.status,
        "selected": e.selected,
    }
    fields.update(changes)
    return Edge2D(**fields)


def apply_capacity(
    dets: Sequence[Det2D], edges: list[Edge2D], cfg: Rules2DConfig | None = None
) -> list[Edge2D]:
    """Capacity rules: an (object, unit) pair such as jar → lid keeps at most one selected O-U child.

    With two or more selected children of such a parent, the best by mask containment stays selected if
    it reaches ``capacity_mask_thr`` and beats the runner-up by ``capacity_margin``; otherwise none does.
    """
    cfg = cfg or Rules2DConfig()
    out = list(edges)
    pairs = set(cfg.capacity_pairs)
    groups: dict[tuple[int, str], list[int]] = {}
    for i, e in enumerate(out):
        if e.selected and e.edge_type is EdgeType.OU:
            key = (dets[e.parent].label, dets[e.child].label)
            if key in pairs:
                groups.setdefault((e.parent, dets[e.child].label), []).append(i)
    for idx in groups.values():
        if len(idx) < 2:
            continue
        for i in idx:
            if out[i].mask_contain is None:
                out[i] = _replace(out[i], mask_contain=_mc(dets, out[i], cfg.capacity_mask_thr, cfg))
        ranked = sorted(idx, key=lambda i: (-(out[i].mask_contain or 0.0), i))
        best, second = out[ranked[0]].mask_contain or 0.0, out[ranked[1]].mask_contain or 0.0
        keep = ranked[0] if best >= cfg.capacity_mask_thr and best - second >= cfg.capacity_margin else -1
        for i in idx:
            if i != keep:
                out[i] = _replace(out[i], selected=False)
    return out


def apply_step_c(
    dets: Sequence[Det2D], edges: list[Edge2D], cfg: Rules2DConfig | None = None
) -> list[Edge2D]:
    """Step C: a door/drawer with ≥ 2 selected knob/handle C-U children keeps those with mask ≥ 0.2.

    The child with the best mask containment is always kept.
    """
    cfg = cfg or Rules2DConfig()
    out = list(edges)
    groups: dict[int, list[int]] = {}
    for i, e in enumerate(out):
        if (
            e.selected
            and e.edge_type is EdgeType.CU
            and dets[e.parent].label in cfg.step_c_carriers
            and dets[e.child].label in cfg.step_c_units
        ):
            groups.setdefault(e.parent, []).append(i)
    for idx in groups.values():
        if len(idx) < cfg.step_c_min_children:
            continue
        for i in idx:
            if out[i].mask_contain is None:
                out[i] = _replace(out[i], mask_contain=_mc(dets, out[i], cfg.step_c_mask_thr, cfg))
        best = min(idx, key=lambda i: (-(out[i].mask_contain or 0.0), i))
        for i in idx:
            if i != best and (out[i].mask_contain or 0.0) < cfg.step_c_mask_thr:
                out[i] = _replace(out[i], selected=False)
    return out


def extract_relations(
    dets: Sequence[Det2D], prompts: PromptSet, cfg: Rules2DConfig | None = None
) -> list[Edge2D]:
    """Candidate edges, decided per child and edge type, then the capacity rules and step C."""
    return _relations(dets, range(len(dets)), prompts, cfg or Rules2DConfig())


def _relations(
    dets: Sequence[Det2D],
    idx: Sequence[int],
    prompts: PromptSet,
    cfg: Rules2DConfig,
    contain_cache: dict[tuple[int, int], float] | None = None,
) -> list[Edge2D]:
    """:func:`extract_relations` of the subset ``idx``, with indices into ``dets``."""
    edges = _candidate_edges(dets, idx, prompts, cfg, contain_cache)
    pos = {i: p for p, i in enumerate(idx)}
    groups: dict[tuple[int, EdgeType], list[Edge2D]] = {}
    for e in edges:
        groups.setdefault((e.child, e.edge_type), []).append(e)
    decided: list[Edge2D] = []
    for key in sorted(groups, key=lambda k: (pos[k[0]], k[1].value)):
        decided.extend(decide_one(dets, groups[key], cfg))
    decided = apply_capacity(dets, decided, cfg)
    return apply_step_c(dets, decided, cfg)


# --------------------------------------------------------------------------------------------------
# stage filters


@dataclass(frozen=True)
class Drop:
    """Why a detection was removed.

    Attributes:
        rule: ``threshold``, ``nms``, ``coverage``, ``tiny_border``, ``r1`` … ``r4``, ``hint_only``,
            ``suppressed`` or ``border_no_link``.
        index: Index of the detection in the input list of :func:`postfilter` (or of the stage).
        label: Its label.
        score: Its score.
        reason: A short explanation.
    """

    rule: str
    index: int
    label: str
    score: float
    reason: str


def threshold_by_role(
    dets: Sequence[Det2D], cfg: Rules2DConfig | None = None
) -> tuple[list[int], list[Drop]]:
    """Keep detections above the processor cut and at or above their role's threshold."""
    cfg = cfg or Rules2DConfig()
    keep, drops = [], []
    for i, d in enumerate(dets):
        if d.score > cfg.confidence_thr and d.score >= cfg.score_thr(d.role):
            keep.append(i)
        else:
            drops.append(Drop("threshold", i, d.label, d.score, f"score below the {d.role.value} threshold"))
    return keep, drops


def role_aware_nms(dets: Sequence[Det2D], cfg: Rules2DConfig | None = None) -> tuple[list[int], list[Drop]]:
    """Stage-1 NMS over all roles: U ranks before C before O, then by score; IoU ≥ ``nms_iou`` suppresses.

    Two O detections with exactly the same score that overlap at the threshold are both dropped.
    """
    cfg = cfg or Rules2DConfig()
    order = sorted(range(len(dets)), key=lambda i: (ROLE_RANK[dets[i].role], -dets[i].score, i))
    removed: dict[int, str] = {}
    for pos, i in enumerate(order):
        if i in removed:
            continue
        for j in order[pos + 1 :]:
            if j in removed or box_iou(dets[i].box_xyxy, dets[j].box_xyxy) < cfg.nms_iou:
                continue
            removed[j] = f"overlaps detection {i} ({dets[i].label})"
            if dets[i].role is Role.O and dets[j].role is Role.O and dets[i].score == dets[j].score:
                removed[i] = f"exact score tie with detection {j} ({dets[j].label})"
                break
    keep = [i for i in range(len(dets)) if i not in removed]
    drops = [Drop("nms", i, dets[i].label, dets[i].score, removed[i]) for i in sorted(removed)]
    return keep, drops


def suppress_coverage(
    dets: Sequence[Det2D], idx: Sequence[int], cfg: Rules2DConfig | None = None
) -> tuple[list[int], list[Drop]]:
    """Same-role coverage suppression: O and C across labels, U within a label; the lower score goes."""
    cfg = cfg or Rules2DConfig()
    order = sorted(idx, key=lambda i: (-dets[i].score, i))
    kept: list[int] = []
    drops: list[Drop] = []
    for i in order:
        d = dets[i]
        hit = next(
            (
                k
                for k in kept
                if dets[k].role is d.role
                and (d.role is not Role.U or dets[k].label == d.label)
                and box_coverage(d.box_xyxy, dets[k].box_xyxy, cfg.coverage_pad_px) >= cfg.coverage_thr
            ),
            None,
        )
        if hit is None:
            kept.append(i)
        else:
            drops.append(
                Drop("coverage", i, d.label, d.score, f"covered by detection {hit} ({dets[hit].label})")
            )
    keep_set = set(kept)
    return [i for i in idx if i in keep_set], drops


def drop_tiny_border(
    dets: Sequence[Det2D], idx: Sequence[int], width: int, height: int, cfg: Rules2DConfig | None = None
) -> tuple[list[int], list[Drop]]:
    """Drop C/U boxes touching ≥ ``tiny_min_borders`` borders that cover < ``tiny_area_frac`` of the image."""
    cfg = cfg or Rules2DConfig()
    keep, drops = [], []
    for i in idx:
        d = dets[i]
        tiny = box_area(d.box_xyxy) < cfg.tiny_area_frac * width * height
        borders = touched_borders(d.box_xyxy, width, height, cfg.border_margin_px)
        if d.role in (Role.C, Role.U) and tiny and borders >= cfg.tiny_min_borders:
            drops.append(Drop("tiny_border", i, d.label, d.score, f"tiny box touching {borders} borders"))
        else:
            keep.append(i)
    return keep, drops


def rule_r1(
    dets: Sequence[Det2D],
    idx: Sequence[int],
    prompts: PromptSet,
    cfg: Rules2DConfig | None = None,
    *,
    contain_cache: dict[tuple[int, int], float] | None = None,
) -> tuple[list[int], list[Drop]]:
    """r1: drop any unit with no allowed parent label, no detected allowed parent, or no pass_thr edge.

    With ``keep_remote_units`` a unit that has no allowed parent label but is a remote-relation
    endpoint (a standalone light switch, outlet or remote control) is kept.
    """
    cfg = cfg or Rules2DConfig()
    edges = _candidate_edges(dets, idx, prompts, cfg, contain_cache)
    passing = {e.child for e in edges if e.pass_thr}
    with_parent = {e.child for e in edges}
    endpoints = prompts.remote_endpoints() if cfg.keep_remote_units else frozenset()
    keep, drops = [], []
    for i in idx:
        d = dets[i]
        if d.role is not Role.U or i in passing:
            keep.append(i)
            continue
        if not prompts.allowed_parents(d.label, d.role):
            if d.label in endpoints:
                keep.append(i)
                continue
            reason = "no allowed parent label"
        elif i not in with_parent:
            reason = "no allowed parent detected"
        else:
            reason = "no parent box contains it"
        drops.append(Drop("r1", i, d.label, d.score, reason))
    return keep, drops


def rule_r2(
    dets: Sequence[Det2D],
    idx: Sequence[int],
    prompts: PromptSet,
    cfg: Rules2DConfig | None = None,
    *,
    contain_cache: dict[tuple[int, int], float] | None = None,
) -> tuple[list[int], list[Drop]]:
    """r2: drop any O or C without a pass_thr unit child (remote endpoints and their carriers are kept)."""
    cfg = cfg or Rules2DConfig()
    if cfg.keep_parent_without_u:
        return list(idx), []
    edges = _candidate_edges(dets, idx, prompts, cfg, contain_cache)
    with_u = {e.parent for e in edges if e.pass_thr and dets[e.child].role is Role.U}
    endpoints = prompts.remote_endpoints()
    protected = {i for i in idx if dets[i].role is Role.O and dets[i].label in endpoints}
    protected |= {
        e.child for e in edges if e.pass_thr and e.edge_type is EdgeType.OC and e.parent in protected
    }
    keep, drops = [], []
    for i in idx:
        d = dets[i]
        if d.role is Role.U or i in with_u or i in protected:
            keep.append(i)
        else:
            drops.append(Drop("r2", i, d.label, d.score, "parent without any unit child"))
    return keep, drops


def rule_r3(
    dets: Sequence[Det2D],
    idx: Sequence[int],
    prompts: PromptSet,
    cfg: Rules2DConfig | None = None,
    *,
    contain_cache: dict[tuple[int, int], float] | None = None,
) -> tuple[list[int], list[Drop]]:
    """r3: drop a low-score unit much smaller than the median of its high-score siblings.

    Siblings are the units with a pass_thr edge to the same parent; a unit below ``low_score_u`` whose
    mask area is below ``small_area_ratio`` × the median area of the siblings at or above it is dropped
    (under any of its parents).
    """
    cfg = cfg or Rules2DConfig()
    edges = _candidate_edges(dets, idx, prompts, cfg, contain_cache)
    children: dict[int, list[int]] = {}
    for e in edges:
        if e.pass_thr and dets[e.child].role is Role.U:
            children.setdefault(e.parent, []).append(e.child)
    area = {i: dets[i].area() for i in idx}
    bad: dict[int, str] = {}
    for parent, kids in children.items():
        high = [area[k] for k in kids if dets[k].score >= cfg.low_score_u]
        if not high:
            continue
        median = float(np.median(high))
        for k in kids:
            if dets[k].score < cfg.low_score_u and area[k] < cfg.small_area_ratio * median and k not in bad:
                bad[k] = f"low score and small next to the siblings under detection {parent}"
    keep = [i for i in idx if i not in bad]
    drops = [Drop("r3", i, dets[i].label, dets[i].score, bad[i]) for i in idx if i in bad]
    return keep, drops


def rule_r4(
    dets: Sequence[Det2D],
    idx: Sequence[int],
    prompts: PromptSet,
    width: int,
    height: int,
    cfg: Rules2DConfig | None = None,
    *,
    contain_cache: dict[tuple[int, int], float] | None = None,
) -> tuple[list[int], list[Drop]]:
    """r4: a unit near the border that is its parent's only unit child goes, with the parent and its objects.

    "Near the border" is within ``border_margin_px``; children and parents are pass_thr edges; the
    parent's O-C parents (pass_thr) are dropped with it.
    """
    cfg = cfg or Rules2DConfig()
    edges = _candidate_edges(dets, idx, prompts, cfg, contain_cache)
    children: dict[int, set[int]] = {}
    oc_parents: dict[int, set[int]] = {}
    for e in edges:
        if not e.pass_thr:
            continue
        if dets[e.child].role is Role.U:
            children.setdefault(e.parent, set()).add(e.child)
        if e.edge_type is EdgeType.OC:
            oc_parents.setdefault(e.child, set()).add(e.parent)
    bad: dict[int, str] = {}
    for parent in sorted(children):
        kids = children[parent]
        if len(kids) != 1:
            continue
        (u,) = kids
        if touched_borders(dets[u].box_xyxy, width, height, cfg.border_margin_px) == 0:
            continue
        bad.setdefault(u, f"border unit, the only unit of detection {parent}")
        bad.setdefault(parent, f"parent of the border unit {u}")
        for o in sorted(oc_parents.get(parent, ())):
            bad.setdefault(o, f"object of detection {parent}, parent of the border unit {u}")
    keep = [i for i in idx if i not in bad]
    drops = [Drop("r4", i, dets[i].label, dets[i].score, bad[i]) for i in idx if i in bad]
    return keep, drops


def drop_policy_labels(
    dets: Sequence[Det2D], idx: Sequence[int], prompts: PromptSet
) -> tuple[list[int], list[Drop]]:
    """Drop hint-only and suppressed labels (last of the post-merge filters)."""
    keep, drops = [], []
    for i in idx:
        d = dets[i]
        if d.label in prompts.hint_only:
            drops.append(Drop("hint_only", i, d.label, d.score, "hint-only label"))
        elif d.label in prompts.suppressed:
            drops.append(Drop("suppressed", i, d.label, d.score, "suppressed label"))
        else:
            keep.append(i)
    return keep, drops


def filter_border_no_link(
    dets: Sequence[Det2D],
    idx: Sequence[int],
    edges: Sequence[Edge2D],
    width: int,
    height: int,
    cfg: Rules2DConfig | None = None,
) -> tuple[list[int], list[Drop]]:
    """Remove detections touching the border (``border_no_link_px``) that take part in no selected edge."""
    cfg = cfg or Rules2DConfig()
    if cfg.keep_border_no_link:
        return list(idx), []
    linked = {i for e in edges if e.selected for i in (e.child, e.parent)}
    keep, drops = [], []
    for i in idx:
        d = dets[i]
        if i not in linked and touched_borders(d.box_xyxy, width, height, cfg.border_no_link_px) > 0:
            drops.append(
                Drop("border_no_link", i, d.label, d.score, "touches the border without a selected link")
            )
        else:
            keep.append(i)
    return keep, drops


# --------------------------------------------------------------------------------------------------
# remote evidence


@dataclass(frozen=True)
class RemoteEvidence:
    """A remote candidate seen in the frame: the best detection of each end and min(score_a, score_b)."""

    from_det: int
    to_det: int
    from_label: str
    to_label: str
    relation_text: str
    evidence: float


def remote_evidence(dets: Sequence[Det2D], idx: Sequence[int], prompts: PromptSet) -> list[RemoteEvidence]:
    """Remote 2D evidence (mapper.md §2.4): one best-scoring detection per label, one pair per candidate."""
    best: dict[str, int] = {}
    for i in idx:
        d = dets[i]
        j = best.get(d.label)
        if j is None or d.score > dets[j].score:
            best[d.label] = i
    out = []
    for a, b, text in prompts.remote:
        if a in best and b in best:
            ia, ib = best[a], best[b]
            out.append(RemoteEvidence(ia, ib, a, b, text, min(dets[ia].score, dets[ib].score)))
    return out


# --------------------------------------------------------------------------------------------------
# the whole post-merge chain


@dataclass(frozen=True)
class PostfilterResult:
    """Outcome of :func:`postfilter`.

    Attributes:
        keep: Indices of the surviving detections, in input order.
        edges: Candidate edges among them (indices into the input list), decided.
        remote: Remote evidence among them.
        drops: Every removal, in the order the rules ran.
    """

    keep: tuple[int, ...]
    edges: tuple[Edge2D, ...]
    remote: tuple[RemoteEvidence, ...]
    drops: tuple[Drop, ...]


def postfilter(
    dets: Sequence[Det2D],
    prompts: PromptSet,
    width: int,
    height: int,
    cfg: Rules2DConfig | None = None,
    idx: Sequence[int] | None = None,
) -> PostfilterResult:
    """The post-merge filters and the final relations (mapper.md §2.3).

    Order: role threshold, coverage suppression (or after r4 with ``coverage_last``), tiny border boxes,
    r1, r2, r3, r4, hint-only and suppressed labels, then the relations of the survivors, the
    border-no-link filter (its removals re-index the edges; decisions are not recomputed) and the
    remote evidence.
    """
    cfg = cfg or Rules2DConfig()
    cur = list(range(len(dets))) if idx is None else list(idx)
    drops: list[Drop] = []

    def run(step: tuple[list[int], list[Drop]]) -> None:
        nonlocal cur
        cur, d = step
        drops.extend(d)

    keep_thr, d_thr = threshold_by_role([dets[i] for i in cur], cfg)
    drops.extend(_remap(d_thr, cur))
    cur = [cur[i] for i in keep_thr]
    if not cfg.coverage_last:
        run(suppress_coverage(dets, cur, cfg))
    run(drop_tiny_border(dets, cur, width, height, cfg))
    cache: dict[tuple[int, int], float] = {}  # box containments, shared by the rules below
    run(rule_r1(dets, cur, prompts, cfg, contain_cache=cache))
    run(rule_r2(dets, cur, prompts, cfg, contain_cache=cache))
    run(rule_r3(dets, cur, prompts, cfg, contain_cache=cache))
    run(rule_r4(dets, cur, prompts, width, height, cfg, contain_cache=cache))
    if cfg.coverage_last:
        run(suppress_coverage(dets, cur, cfg))
    run(drop_policy_labels(dets, cur, prompts))
    edges = _relations(dets, cur, prompts, cfg, cache)
    run(filter_border_no_link(dets, cur, edges, width, height, cfg))
    alive = set(cur)
    edges = [e for e in edges if e.child in alive and e.parent in alive]
    remote = remote_evidence(dets, cur, prompts)
    return PostfilterResult(tuple(cur), tuple(edges), tuple(remote), tuple(drops))


def _remap(drops: list[Drop], idx: Sequence[int]) -> list[Drop]:
    return [Drop(d.rule, idx[d.index], d.label, d.score, d.reason) for d in drops]


# --------------------------------------------------------------------------------------------------
# message conversion


def relation_hints(
    edges: Iterable[Edge2D],
    index_map: Mapping[int, int],
    dets: Sequence[Det2D],
    prompts: PromptSet,
    *,
    overlapping_only: bool = True,
) -> tuple[RelationHint, ...]:
    """:class:`~fslam.msgs.RelationHint` records of the edges, with detection indices re-mapped.

    Args:
        edges: Decided edges (indices into ``dets``).
        index_map: Input index → final ``det_id``; edges with an unmapped end are left out.
        dets: The detections the edges refer to.
        prompts: For the relation texts.
        overlapping_only: Leave out edges whose boxes do not overlap at all (contain 0).
    """
    out = []
    for e in edges:
        if e.child not in index_map or e.parent not in index_map:
            continue
        if overlapping_only and e.contain <= 0.0:
            continue
        out.append(
            RelationHint(
                child_det=index_map[e.child],
                parent_det=index_map[e.parent],
                edge_type=e.edge_type,
                contain=float(e.contain),
                mask_contain=float(e.mask_contain or 0.0),
                status=e.status,
                selected=e.selected,
                relation_text=prompts.relation_text(e.edge_type, dets[e.child].label, dets[e.parent].label),
            )
        )
    out.sort(key=lambda h: (h.child_det, h.edge_type.value, h.parent_det))
    return tuple(out)


def remote_hints(remote: Iterable[RemoteEvidence], index_map: Mapping[int, int]) -> tuple[RemoteHint, ...]:
    """:class:`~fslam.msgs.RemoteHint` records with re-mapped detection indices."""
    return tuple(
        RemoteHint(
            index_map[r.from_det], index_map[r.to_det], r.from_label, r.to_label, r.relation_text, r.evidence
        )
        for r in remote
        if r.from_det in index_map and r.to_det in index_map
    )
