"""Simulated text-prompted segmentation (SAM3-like) on the synthetic world, with ground truth kept aside.

:class:`SimSegmenter` answers the prompts the LLM reasoning selected (:class:`~fslam.perceive.relations2d.PromptSet`)
from a rendered instance mask and the scene's nodes, the way the reference's two-stage SAM3 runtime
would (pipeline.md §2.4):

1. every prompt detects the visible nodes whose label (or a synonym) it names; a parent's mask covers
   its descendants (a drawer's mask holds its handle, a cabinet's its fronts and handles);
2. a node is missed with a probability from a logistic model of its visible area, its truncation
   (fraction of its projected 3D box outside the image) and its occlusion (visible pixels over the
   in-image projected box area), on top of a base miss rate;
3. noise: synonyms in ``raw_label``, confusion between prompts of one role (handle ↔ knob,
   door ↔ drawer), false-positive blobs, mask boundary noise (erosion / dilation / jitter of a few pixels),
   parent masks *bleeding* into an adjacent node of the same role (so a neighbouring drawer's box and
   mask also cover a handle: single-frame ambiguity), score noise, and an identity swap of units (a
   unit's detection carries the pixels of a nearby same-label unit of another parent);
4. the prompting itself is the reference's two-stage runtime that every segmenter shares
   (:func:`~fslam.perceive.two_stage.run_two_stage`): stage 1 prompts objects, carriers and standalone
   units (units with no allowed parent: light switches, outlets, remote controls; role threshold,
   role-aware NMS), stage 2 the units of the labels that survived; the merged detections then go
   through the reference's post-filters and relation rules (:func:`~fslam.perceive.relations2d.postfilter`).
   This module only answers the prompts of each stage.

The output :class:`SimDetections` holds the :class:`~fslam.msgs.DetectionSet` the mapper sees, and,
separately, which ground-truth node each detection came from and every random event, so that rates can
be measured and evaluation can use them. The DetectionSet never contains ground truth.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import cv2
import numpy as np
from scipy import ndimage

from fslam.config import check_range, setting
from fslam.errors import ConfigError
from fslam.msgs.base import CameraIntrinsics, Role
from fslam.msgs.perceive import DetectionSet
from fslam.perceive.relations2d import Det2D, PromptSet, Rules2DConfig, mask_box
from fslam.perceive.sim_errors import SimPerceptionError
from fslam.perceive.sim_tagger import SYNONYMS, canonical_tag, label_names, logistic, visible_areas
from fslam.perceive.two_stage import RawDetection, run_two_stage

if TYPE_CHECKING:
    from fslam.sources.synthetic.scene import Node

__all__ = [
    "CandidateTruth",
    "NodeView",
    "PromptSet",
    "SimDetections",
    "SimSegmenter",
    "SimSegmenterConfig",
    "box_view_stats",
]

_CONFUSABLE = (("handle", "knob"), ("door", "drawer"), ("button", "knob"))


@dataclass(frozen=True)
class SimSegmenterConfig:
    """Knobs of the simulated segmenter. Probabilities are per node-view unless the doc says otherwise."""

    miss_base: float = setting(0.02, "Probability that a visible node is missed, whatever its size.")
    miss_scale: float = setting(1.0, "Weight of the logistic miss term (0 = only miss_base).")
    miss_bias: float = setting(0.0, "Miss logit at the reference area, no truncation, no occlusion.")
    miss_area_slope: float = setting(
        1.2, "Miss logit added per halving of the visible area below the reference."
    )
    miss_area_ref_frac: float = setting(3e-4, "Reference visible area, as a fraction of the image area.")
    miss_trunc_slope: float = setting(
        3.0, "Miss logit per unit truncation (fraction of the box outside the image)."
    )
    miss_occ_slope: float = setting(2.5, "Miss logit per unit occlusion (1 - visible / in-image box area).")
    min_visible_px: int = setting(3, "Nodes with fewer visible pixels (with descendants) are never detected.")
    score_bias: float = setting(2.2, "Score logit at the reference area (the score is its logistic).")
    score_area_slope: float = setting(
        0.25, "Score logit per doubling of the visible area over the reference."
    )
    score_occ_slope: float = setting(1.0, "Score logit removed per unit occlusion.")
    score_trunc_slope: float = setting(1.0, "Score logit removed per unit truncation.")
    score_noise_std: float = setting(0.6, "Gaussian noise of the score logit.")
    synonym_prob: float = setting(0.1, "Probability that a detection's raw_label is a synonym of its label.")
    confusion_prob: float = setting(
        0.05, "Probability that a detected node answers a confusable prompt instead."
    )
    confusable: tuple[tuple[str, str], ...] = setting(
        _CONFUSABLE, "Label pairs of one role that get confused."
    )
    confusion_score_factor: float = setting(0.85, "Score multiplier of a confused detection.")
    fp_prob: float = setting(0.05, "Probability that a prompt run yields one false-positive blob.")
    fp_score_min: float = setting(0.3, "Lowest false-positive score.")
    fp_score_max: float = setting(0.8, "Highest false-positive score.")
    fp_area_o: tuple[float, float] = setting(
        (0.01, 0.08), "False-positive blob area range for O prompts (image fraction)."
    )
    fp_area_c: tuple[float, float] = setting((0.005, 0.04), "False-positive blob area range for C prompts.")
    fp_area_u: tuple[float, float] = setting((3e-4, 2e-3), "False-positive blob area range for U prompts.")
    mask_noise_prob: float = setting(0.5, "Probability that a mask is eroded or dilated.")
    mask_noise_max_px: int = setting(2, "Largest erosion / dilation radius at the reference width (pixels).")
    mask_erode_prob: float = setting(0.4, "Share of the perturbed masks that are eroded rather than dilated.")
    mask_jitter_max_px: int = setting(
        1, "Largest shift of a mask along x and y at the reference width (pixels)."
    )
    noise_ref_width_px: int = setting(
        512, "Image width at which the pixel noise sizes apply (SAM3's 512 crop)."
    )
    bleed_prob: float = setting(0.4, "Probability that an O/C mask bleeds into an adjacent node of its role.")
    bleed_max_frac: float = setting(
        0.8, "Largest bleed depth, as a fraction of the neighbour's longer box side."
    )
    bleed_adjacency_px: int = setting(3, "Nodes within this many pixels of each other count as adjacent.")
    swap_prob: float = setting(0.1, "Probability that a unit takes the pixels of a nearby same-label unit.")
    swap_max_dist_frac: float = setting(0.25, "Farthest swap partner, as a fraction of the image diagonal.")

    def __post_init__(self) -> None:
        for key in (
            "miss_base",
            "miss_scale",
            "synonym_prob",
            "confusion_prob",
            "confusion_score_factor",
            "fp_prob",
            "fp_score_min",
            "fp_score_max",
            "mask_noise_prob",
            "mask_erode_prob",
            "bleed_prob",
            "bleed_max_frac",
            "swap_prob",
            "swap_max_dist_frac",
        ):
            check_range(key, getattr(self, key), lo=0.0, hi=1.0)
        for key in ("miss_bias", "score_bias"):
            check_range(key, getattr(self, key), lo=-50.0, hi=50.0)
        for key in (
            "miss_area_slope",
            "miss_trunc_slope",
            "miss_occ_slope",
            "score_area_slope",
            "score_occ_slope",
            "score_trunc_slope",
        ):
            check_range(key, getattr(self, key), lo=0.0, hi=50.0)
        check_range("miss_area_ref_frac", self.miss_area_ref_frac, lo=1e-9, hi=1.0)
        check_range("score_noise_std", self.score_noise_std, lo=0.0, hi=10.0)
        check_range("min_visible_px", self.min_visible_px, lo=1)
        check_range("mask_noise_max_px", self.mask_noise_max_px, lo=0, hi=50)
        check_range("mask_jitter_max_px", self.mask_jitter_max_px, lo=0, hi=50)
        check_range("noise_ref_width_px", self.noise_ref_width_px, lo=16, hi=8192)
        check_range("bleed_adjacency_px", self.bleed_adjacency_px, lo=0, hi=50)
        if self.fp_score_max < self.fp_score_min:
            raise ConfigError(
                f"'fp_score_max' ({self.fp_score_max}) must be >= 'fp_score_min' ({self.fp_score_min})"
            )
        for key in ("fp_area_o", "fp_area_c", "fp_area_u"):
            lo, hi = getattr(self, key)
            if not (0.0 < lo <= hi <= 1.0):
                raise ConfigError(f"'{key}' must be (lo, hi) with 0 < lo <= hi <= 1, got {(lo, hi)!r}")
        for pair in self.confusable:
            if len(pair) != 2 or not all(isinstance(s, str) and s for s in pair) or pair[0] == pair[1]:
                raise ConfigError(f"'confusable' entries must be two different labels, got {pair!r}")

    def miss_probability(self, area_frac: float, truncation: float, occlusion: float) -> float:
        """Modelled miss probability of a node-view."""
        ratio = max(area_frac, 1e-12) / self.miss_area_ref_frac
        z = (
            self.miss_bias
            - self.miss_area_slope * math.log2(ratio)
            + self.miss_trunc_slope * truncation
            + self.miss_occ_slope * occlusion
        )
        return 1.0 - (1.0 - self.miss_base) * (1.0 - self.miss_scale * logistic(z))

    def fp_area(self, role: Role) -> tuple[float, float]:
        """False-positive area range of a role."""
        return {Role.O: self.fp_area_o, Role.C: self.fp_area_c, Role.U: self.fp_area_u}[role]


# --------------------------------------------------------------------------------------------------
# ground-truth records


@dataclass(frozen=True)
class NodeView:
    """One (node, prompt) opportunity: a visible node that a prompt names.

    Attributes:
        node_id: The ground-truth node.
        label: Its label.
        prompt: The prompt naming it.
        role: The prompt's role.
        area_px: Visible pixels of the node and its descendants.
        truncation: Fraction of its projected 3D box (with descendants) outside the image.
        occlusion: ``1 - area_px / in-image projected box area`` (clipped to [0, 1]).
        distance_m: Distance from the camera centre to the centre of that box.
        p_miss: Modelled miss probability.
        missed: The draw missed it.
        prompt_run: The prompt was run (stage-2 prompts run only for surviving parents).
    """

    node_id: int
    label: str
    prompt: str
    role: Role
    area_px: int
    truncation: float
    occlusion: float
    distance_m: float
    p_miss: float
    missed: bool
    prompt_run: bool


@dataclass(frozen=True)
class CandidateTruth:
    """Ground truth of one raw detection, before thresholds and post-filters.

    Attributes:
        node_id: The node the detection was generated for (0 = false positive).
        pixel_node: The node whose pixels the mask was made from (differs after an identity swap).
        prompt: The prompt that produced it (its ``label``).
        role: The prompt's role.
        stage: Prompting stage, 1 or 2.
        score: Its score.
        false_positive: A background blob.
        confused: The node answered a confusable prompt rather than its own.
        confusion_eligible: A confusable prompt of the node's role was run.
        synonym: ``raw_label`` is a synonym.
        synonym_eligible: The label has synonyms.
        swapped: A unit that took another unit's pixels.
        swap_eligible: A same-label unit of another parent was near enough to swap with.
        bled_into: Node the mask bled into (0 = none).
        fate: ``kept``, or the rule that removed it (``threshold``, ``nms``, ``coverage``, ``r1`` …).
        det_id: Index in the DetectionSet, or -1 when removed.
    """

    node_id: int
    pixel_node: int
    prompt: str
    role: Role
    stage: int
    score: float
    false_positive: bool
    confused: bool
    confusion_eligible: bool
    synonym: bool
    synonym_eligible: bool
    swapped: bool
    swap_eligible: bool
    bled_into: int
    fate: str
    det_id: int


@dataclass(frozen=True, eq=False)
class SimDetections:
    """The simulated segmenter's output.

    Attributes:
        detections: What the mapper sees; contains no ground truth.
        source_node: Per detection, the ground-truth node whose pixels it carries (0 = false positive).
        truth: Per detection, its :class:`CandidateTruth`.
        candidates: Every raw detection, kept or not, in generation order.
        views: Every (node, prompt) opportunity with its miss probability and outcome.
        prompts_run: The prompts run, stage 1 then stage 2.
    """

    detections: DetectionSet
    source_node: tuple[int, ...]
    truth: tuple[CandidateTruth, ...]
    candidates: tuple[CandidateTruth, ...]
    views: tuple[NodeView, ...]
    prompts_run: tuple[str, ...]


# --------------------------------------------------------------------------------------------------
# geometry helpers


def box_view_stats(
    box_min_m: Sequence[float],
    box_max_m: Sequence[float],
    T_world_cam: np.ndarray,
    camera: CameraIntrinsics,
    visible_px: int,
    near_m: float = 0.05,
) -> tuple[float, float]:
    """Truncation and occlusion of a world box seen from a camera.

    The box's edges are clipped to ``z >= near_m`` and projected; the convex hull of the projection is
    the box's image footprint. Truncation is the share of that footprint outside the image; occlusion is
    ``1 - visible_px / in-image footprint`` clipped to [0, 1]. A box entirely behind the camera gives
    (1, 1).
    """
    lo, hi = np.asarray(box_min_m, float), np.asarray(box_max_m, float)
    corners = np.array(
        [[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)]
    )
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
    cam = (corners - t) @ R
    pts = [c for c in cam if c[2] >= near_m]
    for a in range(8):
        for b in range(a + 1, 8):
            if bin(a ^ b).count("1") != 1:
                continue
            za, zb = cam[a][2] - near_m, cam[b][2] - near_m
            if za * zb < 0:
                s = za / (za - zb)
                pts.append(cam[a] + s * (cam[b] - cam[a]))
    if len(pts) < 3:
        return 1.0, 1.0
    p = np.array(pts)
    uv = np.stack(
        [camera.fx * p[:, 0] / p[:, 2] + camera.cx, camera.fy * p[:, 1] / p[:, 2] + camera.cy], axis=1
    )
    uv = np.clip(uv, -1e6, 1e6).astype(np.float32)
    hull = cv2.convexHull(uv)
    full = float(cv2.contourArea(hull))
    if full < 1.0:
        return 0.0, 0.0
    rect = np.array(
        [
            [-0.5, -0.5],
            [camera.width - 0.5, -0.5],
            [camera.width - 0.5, camera.height - 0.5],
            [-0.5, camera.height - 0.5],
        ],
        np.float32,
    )
    inside, _ = cv2.intersectConvexConvex(hull.reshape(-1, 2), rect)
    inside = max(0.0, float(inside))
    truncation = float(np.clip(1.0 - inside / full, 0.0, 1.0))
    occlusion = float(np.clip(1.0 - visible_px / inside, 0.0, 1.0)) if inside >= 1.0 else 1.0
    return truncation, occlusion


def _shift(a: np.ndarray, dx: int, dy: int) -> np.ndarray:
    out = np.zeros_like(a)
    h, w = a.shape
    xs, xd = (slice(0, w - dx), slice(dx, w)) if dx >= 0 else (slice(-dx, w), slice(0, w + dx))
    ys, yd = (slice(0, h - dy), slice(dy, h)) if dy >= 0 else (slice(-dy, h), slice(0, h + dy))
    out[yd, xd] = a[ys, xs]
    return out


class _FrameCtx:
    """Per-frame lookups: visible areas, id bounding boxes, subtrees, adjacency."""

    def __init__(self, instance: np.ndarray, nodes: Sequence[Node]) -> None:
        self.instance = instance
        self.h, self.w = instance.shape
        self.nodes = nodes
        n = len(nodes)
        self.areas = visible_areas(instance, n)
        slices = ndimage.find_objects(instance, max_label=n)
        self.bbox: dict[int, tuple[int, int, int, int]] = {}
        for i, sl in enumerate(slices, start=1):
            if sl is not None:
                self.bbox[i] = (sl[1].start, sl[0].start, sl[1].stop - 1, sl[0].stop - 1)
        self.children: dict[int, list[int]] = {}
        for node in nodes:
            if node.parent_id is not None:
                self.children.setdefault(node.parent_id, []).append(node.node_id)
        self._subtree: dict[int, tuple[int, ...]] = {}
        self._region_area: dict[int, int] = {}
        self._region_bbox: dict[int, tuple[int, int, int, int] | None] = {}
        self._by_label: dict[str, list[int]] = {}
        self._visible_by_label: dict[tuple[str, int], list[tuple[int, tuple[float, float]]]] = {}
        for node in nodes:
            self._by_label.setdefault(node.label, []).append(node.node_id)

    def visible_with_label(self, label: str, min_px: int) -> list[tuple[int, tuple[float, float]]]:
        """Nodes with this label and at least ``min_px`` visible pixels (with descendants), with centroids."""
        key = (label, min_px)
        found = self._visible_by_label.get(key)
        if found is None:
            found = []
            for k in self._by_label.get(label, ()):
                if self.region_area(k) < min_px:
                    continue
                c = self.centroid(k)
                if c is not None:
                    found.append((k, c))
            self._visible_by_label[key] = found
        return found

    def subtree(self, node_id: int) -> tuple[int, ...]:
        found = self._subtree.get(node_id)
        if found is None:
            out, stack = [], [node_id]
            while stack:
                k = stack.pop()
                out.append(k)
                stack.extend(self.children.get(k, ()))
            found = tuple(sorted(out))
            self._subtree[node_id] = found
        return found

    def ancestors(self, node_id: int) -> set[int]:
        out: set[int] = set()
        parent = self.nodes[node_id - 1].parent_id
        while parent is not None and parent not in out:
            out.add(parent)
            parent = self.nodes[parent - 1].parent_id
        return out

    def region_area(self, node_id: int) -> int:
        found = self._region_area.get(node_id)
        if found is None:
            found = int(sum(int(self.areas[k]) for k in self.subtree(node_id)))
            self._region_area[node_id] = found
        return found

    def region_bbox(self, node_id: int) -> tuple[int, int, int, int] | None:
        if node_id in self._region_bbox:
            return self._region_bbox[node_id]
        boxes = [self.bbox[k] for k in self.subtree(node_id) if k in self.bbox]
        found = (
            (
                min(b[0] for b in boxes),
                min(b[1] for b in boxes),
                max(b[2] for b in boxes),
                max(b[3] for b in boxes),
            )
            if boxes
            else None
        )
        self._region_bbox[node_id] = found
        return found

    def lut(self, ids: Sequence[int]) -> np.ndarray:
        table = np.zeros(len(self.nodes) + 1, bool)
        table[list(ids)] = True
        return table

    def crop(self, bbox: tuple[int, int, int, int], pad: int) -> tuple[int, int, int, int]:
        x0, y0, x1, y1 = bbox
        return max(0, x0 - pad), max(0, y0 - pad), min(self.w - 1, x1 + pad), min(self.h - 1, y1 + pad)

    def region(self, node_id: int, crop: tuple[int, int, int, int], own: bool = True) -> np.ndarray:
        ids = self.subtree(node_id) if own else tuple(k for k in self.subtree(node_id) if k != node_id)
        x0, y0, x1, y1 = crop
        return self.lut(ids)[self.instance[y0 : y1 + 1, x0 : x1 + 1]]

    def centroid(self, node_id: int) -> tuple[float, float] | None:
        b = self.region_bbox(node_id)
        return None if b is None else ((b[0] + b[2]) / 2, (b[1] + b[3]) / 2)


@dataclass
class _Cand:
    truth: CandidateTruth
    det: Det2D
    raw_label: str


# --------------------------------------------------------------------------------------------------
# the segmenter


class SimSegmenter:
    """SAM3-like two-stage text-prompted segmentation of a synthetic frame; see the module docstring."""

    name = "sim-segmenter"

    def __init__(self, cfg: SimSegmenterConfig | None = None, *, rules: Rules2DConfig | None = None) -> None:
        """Build the segmenter.

        Args:
            cfg: The simulation's knobs (``perceive.sim_segmenter``).
            rules: The reference's thresholds, relation rules and post-filters that the shared two-stage
                runtime applies (``perceive.rules``, common to every segmenter back end).
        """
        self.cfg = cfg or SimSegmenterConfig()
        self.rules = rules or Rules2DConfig()

    def segment(
        self,
        instance: np.ndarray,
        nodes: Sequence[Node],
        camera: CameraIntrinsics,
        T_world_cam: np.ndarray,
        prompts: PromptSet,
        rng: np.random.Generator,
        *,
        frame: int = 0,
        stamp_ns: int = 0,
    ) -> SimDetections:
        """Detect the prompts in one frame.

        Args:
            instance: H×W int node ids of the rendered frame (0 = background); node roles come from
                ``nodes`` (the rendered role mask carries the same information).
            nodes: The scene's nodes; ``nodes[i].node_id == i + 1``.
            camera: Intrinsics of the frame (its size must match the mask).
            T_world_cam: 4×4 camera-to-world pose of the frame.
            prompts: The labels, roles and allowed-parent maps the reasoning selected.
            rng: The only source of randomness; draws happen in a fixed order.
            frame: Frame index written into the DetectionSet.
            stamp_ns: Source stamp written into the DetectionSet.

        Raises:
            SimPerceptionError: The mask does not match the intrinsics, or holds unknown node ids.
        """
        cfg = self.cfg
        if instance.ndim != 2 or instance.shape != (camera.height, camera.width):
            raise SimPerceptionError(
                f"instance mask of shape {instance.shape} does not match the camera's "
                f"{camera.height}x{camera.width}"
            )
        if any(n.node_id != i + 1 for i, n in enumerate(nodes)):
            raise SimPerceptionError("scene nodes must have ids 1..N in order")
        ctx = _FrameCtx(np.ascontiguousarray(instance, dtype=np.int64), nodes)
        scale = camera.width / cfg.noise_ref_width_px
        views, answers = self._views(ctx, camera, T_world_cam, prompts, rng)

        cands: list[_Cand] = []

        def detect(stage: int, stage_prompts: Sequence[tuple[str, Role]]) -> list[RawDetection]:
            found = self._run_stage(ctx, camera, prompts, stage_prompts, answers, views, stage, scale, rng)
            cands.extend(found)
            return [RawDetection(c.det, c.raw_label) for c in found]

        result = run_two_stage(
            prompts,
            detect,
            width=camera.width,
            height=camera.height,
            rules=self.rules,
            frame=frame,
            stamp_ns=stamp_ns,
        )
        run = set(result.prompts_run)
        marked = tuple(replace(v, prompt_run=False) if v.prompt not in run else v for v in views)
        candidates = [
            replace(c.truth, fate=fate, det_id=det_id)
            for c, fate, det_id in zip(cands, result.fates, result.det_ids, strict=True)
        ]
        truth = [candidates[i] for i in result.sources]
        return SimDetections(
            detections=result.detections,
            source_node=tuple(t.pixel_node for t in truth),
            truth=tuple(truth),
            candidates=tuple(candidates),
            views=marked,
            prompts_run=result.prompts_run,
        )

    # ---------------------------------------------------------------------------------------------

    def _views(
        self,
        ctx: _FrameCtx,
        camera: CameraIntrinsics,
        T_world_cam: np.ndarray,
        prompts: PromptSet,
        rng: np.random.Generator,
    ) -> tuple[list[NodeView], dict[str, list[tuple[int, bool, bool]]]]:
        """Miss and confusion draws for every visible node, in node-id order.

        Returns the views and, per prompt label, the nodes answering it as ``(node, confused, eligible)``.
        """
        cfg = self.cfg
        image_px = float(ctx.w * ctx.h)
        prompt_role = dict(prompts.prompts)
        confusable: dict[str, set[str]] = {}
        for a, b in cfg.confusable:
            confusable.setdefault(a, set()).add(b)
            confusable.setdefault(b, set()).add(a)
        views: list[NodeView] = []
        answers: dict[str, list[tuple[int, bool, bool]]] = {lab: [] for lab, _ in prompts.prompts}
        for node in ctx.nodes:
            area = ctx.region_area(node.node_id)
            if area < cfg.min_visible_px or int(ctx.areas[node.node_id]) == 0:
                continue
            names = label_names(node.label)
            own = [lab for lab, _ in prompts.prompts if lab in names]
            role = prompt_role[own[0]] if own else node.role
            conf_labels = confusable.get(canonical_tag(node.label), set()) | confusable.get(node.label, set())
            conf = [lab for lab, r in prompts.prompts if lab in conf_labels and lab not in own and r is role]
            if not own and not conf:
                continue
            ids = ctx.subtree(node.node_id)
            lo = np.min([ctx.nodes[k - 1].box_min_m for k in ids], axis=0)
            hi = np.max([ctx.nodes[k - 1].box_max_m for k in ids], axis=0)
            trunc, occ = box_view_stats(lo, hi, T_world_cam, camera, area)
            dist = float(np.linalg.norm((lo + hi) / 2 - T_world_cam[:3, 3]))
            p_miss = cfg.miss_probability(area / image_px, trunc, occ)
            for lab in own or [""]:
                missed = bool(rng.random() < p_miss)
                if lab:
                    views.append(
                        NodeView(
                            node.node_id,
                            node.label,
                            lab,
                            prompt_role[lab],
                            area,
                            trunc,
                            occ,
                            dist,
                            p_miss,
                            missed,
                            True,
                        )
                    )
                if missed:
                    continue
                confused = bool(conf) and bool(rng.random() < cfg.confusion_prob)
                if confused:
                    answers[conf[int(rng.integers(0, len(conf)))]].append((node.node_id, True, True))
                elif lab:
                    answers[lab].append((node.node_id, False, bool(conf)))
        return views, answers

    def _run_stage(
        self,
        ctx: _FrameCtx,
        camera: CameraIntrinsics,
        prompts: PromptSet,
        stage_prompts: Sequence[tuple[str, Role]],
        answers: dict[str, list[tuple[int, bool, bool]]],
        views: Sequence[NodeView],
        stage: int,
        scale: float,
        rng: np.random.Generator,
    ) -> list[_Cand]:
        """Raw detections of the stage's prompts, in prompt order: node answers, then a false positive."""
        cfg = self.cfg
        out: list[_Cand] = []
        view_of = {(v.node_id, v.prompt): v for v in views}
        for lab, role in stage_prompts:
            for node_id, confused, conf_eligible in answers.get(lab, ()):
                pixel, swap_eligible = node_id, False
                if role is Role.U:
                    partner = self._swap_partner(ctx, node_id)
                    swap_eligible = partner is not None
                    if partner is not None and rng.random() < cfg.swap_prob:
                        pixel = partner
                mask, bled = self._mask(ctx, pixel, role, scale, rng)
                box = mask_box(mask)
                assert box is not None
                v = view_of.get((node_id, lab))
                area = ctx.region_area(pixel)
                trunc = v.truncation if v is not None else 0.0
                occ = v.occlusion if v is not None else 0.0
                z = (
                    cfg.score_bias
                    + cfg.score_area_slope
                    * math.log2(max(area / (ctx.w * ctx.h), 1e-12) / cfg.miss_area_ref_frac)
                    - cfg.score_occ_slope * occ
                    - cfg.score_trunc_slope * trunc
                    + float(rng.normal(0.0, cfg.score_noise_std))
                )
                score = logistic(z) * (cfg.confusion_score_factor if confused else 1.0)
                raw_label, synonym, syn_eligible = self._raw_label(lab, rng)
                truth = CandidateTruth(
                    node_id=node_id,
                    pixel_node=pixel,
                    prompt=lab,
                    role=role,
                    stage=stage,
                    score=score,
                    false_positive=False,
                    confused=confused,
                    confusion_eligible=conf_eligible,
                    synonym=synonym,
                    synonym_eligible=syn_eligible,
                    swapped=pixel != node_id,
                    swap_eligible=swap_eligible,
                    bled_into=bled,
                    fate="",
                    det_id=-1,
                )
                out.append(_Cand(truth, Det2D(lab, role, score, box, mask), raw_label))
            if rng.random() < cfg.fp_prob:
                out.append(self._false_positive(ctx, lab, role, stage, rng))
        return out

    def _raw_label(self, label: str, rng: np.random.Generator) -> tuple[str, bool, bool]:
        syns = SYNONYMS.get(canonical_tag(label), ())
        syns = tuple(s for s in syns if s != label)
        if syns and rng.random() < self.cfg.synonym_prob:
            return syns[int(rng.integers(0, len(syns)))], True, True
        return label, False, bool(syns)

    def _swap_partner(self, ctx: _FrameCtx, node_id: int) -> int | None:
        """The nearest visible same-label unit of another parent within ``swap_max_dist_frac``."""
        node = ctx.nodes[node_id - 1]
        here = ctx.centroid(node_id)
        if here is None:
            return None
        limit = self.cfg.swap_max_dist_frac * math.hypot(ctx.w, ctx.h)
        best, best_d = None, limit
        for other_id, there in ctx.visible_with_label(node.label, self.cfg.min_visible_px):
            other = ctx.nodes[other_id - 1]
            if other_id == node_id or other.role is not node.role or other.parent_id == node.parent_id:
                continue
            d = math.hypot(there[0] - here[0], there[1] - here[1])
            if d <= best_d:
                best, best_d = other.node_id, d
        return best

    def _mask(
        self, ctx: _FrameCtx, node_id: int, role: Role, scale: float, rng: np.random.Generator
    ) -> tuple[np.ndarray, int]:
        """Full-resolution mask of a node and its descendants, with boundary noise and bleeding."""
        cfg = self.cfg
        r_max = max(1, round(cfg.mask_noise_max_px * scale)) if cfg.mask_noise_max_px > 0 else 0
        j_max = max(1, round(cfg.mask_jitter_max_px * scale)) if cfg.mask_jitter_max_px > 0 else 0
        radius, erode = 0, False
        if r_max > 0 and rng.random() < cfg.mask_noise_prob:
            radius = int(rng.integers(1, r_max + 1))
            erode = bool(rng.random() < cfg.mask_erode_prob)
        dx = dy = 0
        if j_max > 0:
            dx, dy = (int(v) for v in rng.integers(-j_max, j_max + 1, size=2))
        bleed_target = 0
        bleed_depth = 0.0
        if role is not Role.U and cfg.bleed_prob > 0 and rng.random() < cfg.bleed_prob:
            neighbours = self._adjacent(ctx, node_id)
            if neighbours:
                bleed_target = neighbours[int(rng.integers(0, len(neighbours)))]
                nb = ctx.region_bbox(bleed_target)
                assert nb is not None
                bleed_depth = float(rng.uniform(0.0, cfg.bleed_max_frac)) * max(
                    nb[2] - nb[0] + 1, nb[3] - nb[1] + 1
                )
        bbox = ctx.region_bbox(node_id)
        assert bbox is not None
        if bleed_target:
            nb = ctx.region_bbox(bleed_target)
            assert nb is not None
            bbox = (min(bbox[0], nb[0]), min(bbox[1], nb[1]), max(bbox[2], nb[2]), max(bbox[3], nb[3]))
        crop = ctx.crop(bbox, radius + j_max + 2)
        region = ctx.region(node_id, crop)
        m = region.astype(np.uint8)
        if radius > 0:
            kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
            if erode:
                eroded = cv2.erode(m, kernel)
                if np.count_nonzero(eroded) >= 0.5 * np.count_nonzero(m):
                    m = eroded
            else:
                m = cv2.dilate(m, kernel)
        if dx or dy:
            m = _shift(m, dx, dy)
        mask = m.astype(bool) | ctx.region(node_id, crop, own=False)
        if bleed_target and bleed_depth > 0:
            dist = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 3)
            mask |= ctx.region(bleed_target, crop) & (dist <= bleed_depth)
        if not mask.any():
            mask = region
        full = np.zeros((ctx.h, ctx.w), bool)
        x0, y0, x1, y1 = crop
        full[y0 : y1 + 1, x0 : x1 + 1] = mask
        return full, bleed_target

    def _adjacent(self, ctx: _FrameCtx, node_id: int) -> list[int]:
        """Visible nodes of the same role, outside the node's family, within ``bleed_adjacency_px``."""
        node = ctx.nodes[node_id - 1]
        bbox = ctx.region_bbox(node_id)
        if bbox is None:
            return []
        a = self.cfg.bleed_adjacency_px
        crop = ctx.crop(bbox, a + 1)
        family = set(ctx.subtree(node_id)) | ctx.ancestors(node_id)
        grown: np.ndarray | None = None
        out = []
        for other in ctx.nodes:
            if other.node_id in family or other.role is not node.role or int(ctx.areas[other.node_id]) == 0:
                continue
            ob = ctx.region_bbox(other.node_id)
            if ob is None or ob[0] > crop[2] or ob[2] < crop[0] or ob[1] > crop[3] or ob[3] < crop[1]:
                continue
            if grown is None:
                k = np.ones((2 * a + 1, 2 * a + 1), np.uint8)
                grown = cv2.dilate(ctx.region(node_id, crop).astype(np.uint8), k).astype(bool)
            if (grown & ctx.region(other.node_id, crop)).any():
                out.append(other.node_id)
        return out

    def _false_positive(
        self, ctx: _FrameCtx, label: str, role: Role, stage: int, rng: np.random.Generator
    ) -> _Cand:
        """An elliptical background blob answering a prompt."""
        cfg = self.cfg
        lo, hi = cfg.fp_area(role)
        area = math.exp(rng.uniform(math.log(lo), math.log(hi))) * ctx.w * ctx.h
        aspect = math.exp(rng.uniform(math.log(0.5), math.log(2.0)))
        ax = max(1.0, math.sqrt(area * aspect / math.pi))
        ay = max(1.0, math.sqrt(area / aspect / math.pi))
        ax, ay = min(ax, ctx.w / 2 - 1), min(ay, ctx.h / 2 - 1)
        cx = rng.uniform(ax, ctx.w - 1 - ax)
        cy = rng.uniform(ay, ctx.h - 1 - ay)
        score = float(rng.uniform(cfg.fp_score_min, cfg.fp_score_max))
        canvas = np.zeros((ctx.h, ctx.w), np.uint8)
        cv2.ellipse(
            canvas, (round(cx), round(cy)), (max(1, round(ax)), max(1, round(ay))), 0.0, 0.0, 360.0, 1, -1
        )
        mask = canvas.astype(bool)
        box = mask_box(mask)
        assert box is not None
        raw_label, synonym, syn_eligible = self._raw_label(label, rng)
        truth = CandidateTruth(
            node_id=0,
            pixel_node=0,
            prompt=label,
            role=role,
            stage=stage,
            score=score,
            false_positive=True,
            confused=False,
            confusion_eligible=False,
            synonym=synonym,
            synonym_eligible=syn_eligible,
            swapped=False,
            swap_eligible=False,
            bled_into=0,
            fate="",
            det_id=-1,
        )
        return _Cand(truth, Det2D(label, role, score, box, mask), raw_label)
