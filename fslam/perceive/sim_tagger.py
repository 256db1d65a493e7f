"""Simulated open-vocabulary tagger: RAM++-like English tags from a synthetic frame's ground truth.

The tagger sees which ground-truth nodes are visible (instance mask + scene nodes) and answers like
RAM++ (pipeline.md §2.2): one tag per label, scored at or above RAM++'s 0.68 threshold, small or
occluded nodes dropped with a size-dependent probability, some tags replaced by synonyms, and
scene-context "clutter" tags (``kitchen``, ``counter``, ``tile`` …) added. Every random draw comes from
the generator passed in, in a fixed order, so the same generator state gives the same tags.

The vocabulary tables here (:data:`TAG_NAMES`, :data:`SYNONYMS`, :func:`label_names`) are shared with
the simulated segmenter, which matches text prompts against them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from fslam.config import check_range, setting
from fslam.errors import ConfigError
from fslam.perceive.sim_errors import SimPerceptionError

if TYPE_CHECKING:
    from fslam.sources.synthetic.scene import Node

__all__ = [
    "SYNONYMS",
    "TAG_NAMES",
    "NodeTagView",
    "SimTagger",
    "SimTaggerConfig",
    "SimTags",
    "canonical_tag",
    "label_names",
    "logistic",
    "visible_areas",
]

#: Ground-truth labels whose everyday tag differs from the annotation label.
TAG_NAMES: dict[str, str] = {
    "foucet / handle": "faucet",
    "foucet / knob / handle": "faucet",
}

#: Synonyms of each canonical tag (what RAM++ or a segmenter's label head may say instead).
SYNONYMS: dict[str, tuple[str, ...]] = {
    "cabinet": ("cupboard", "cabinetry"),
    "countertop": ("counter top", "worktop"),
    "stove": ("cooktop", "hob"),
    "oven": ("electric oven",),
    "microwave": ("microwave oven",),
    "refrigerator": ("fridge",),
    "sink": ("basin",),
    "kettle": ("electric kettle",),
    "jar": ("glass jar",),
    "lamp": ("pendant lamp", "light fixture"),
    "tv": ("television",),
    "sofa": ("couch",),
    "table": ("dining table",),
    "chair": ("seat",),
    "bed": ("double bed",),
    "nightstand": ("bedside table",),
    "wardrobe": ("closet",),
    "toilet": ("toilet bowl",),
    "bathtub": ("tub",),
    "radiator": ("heater",),
    "window": ("window pane",),
    "shelf": ("bookshelf",),
    "picture": ("poster", "painting"),
    "plant": ("houseplant",),
    "mug": ("coffee cup",),
    "bowl": ("dish",),
    "bottle": ("water bottle",),
    "book": ("books",),
    "cutting board": ("chopping board",),
    "hair dryer": ("blow dryer",),
    "mirror": ("bathroom mirror",),
    "drawer": ("drawers",),
    "door": ("cabinet door",),
    "handle": ("pull", "door handle"),
    "knob": ("dial",),
    "button": ("push button",),
    "faucet": ("tap", "mixer tap"),
    "lid": ("cover",),
    "light switch": ("wall switch",),
    "electric outlet": ("power outlet", "socket"),
    "remote": ("remote control",),
}


def canonical_tag(label: str) -> str:
    """The everyday tag of a ground-truth label (``foucet / handle`` → ``faucet``)."""
    return TAG_NAMES.get(label, label)


def label_names(label: str) -> frozenset[str]:
    """Every text that names a ground-truth label: the label, its tag and the tag's synonyms."""
    tag = canonical_tag(label)
    return frozenset((label, tag, *SYNONYMS.get(tag, ())))


def logistic(z: float) -> float:
    """The logistic function, overflow-safe."""
    if z >= 0:
        return 1.0 / (1.0 + float(np.exp(-z)))
    e = float(np.exp(z))
    return e / (1.0 + e)


def visible_areas(instance: np.ndarray, n_nodes: int) -> np.ndarray:
    """Visible pixel count per node id (index 0 = background), from an instance mask."""
    flat = instance.ravel()
    if flat.size and (int(flat.min()) < 0 or int(flat.max()) > n_nodes):
        raise SimPerceptionError(
            f"instance mask holds ids {int(flat.min())}..{int(flat.max())}, but the scene has {n_nodes} nodes"
        )
    return np.bincount(flat, minlength=n_nodes + 1)


_CTX_KITCHEN = ("kitchen", "counter", "tile", "floor", "wall", "room", "interior", "white")
_CTX_BATHROOM = ("bathroom", "tile", "floor", "wall", "room", "white", "interior")
_CTX_LIVINGROOM = ("living room", "floor", "wall", "room", "interior", "home", "wood")
_CTX_BEDROOM = ("bedroom", "floor", "wall", "room", "interior", "home", "wood")
_CTX_UNKNOWN = ("room", "floor", "wall", "interior")


@dataclass(frozen=True)
class SimTaggerConfig:
    """Knobs of the simulated tagger."""

    drop_base: float = setting(0.03, "Probability that a visible node is not tagged, whatever its size.")
    drop_scale: float = setting(1.0, "Weight of the size-dependent drop term (0 = only drop_base).")
    drop_bias: float = setting(0.0, "Logit of the size-dependent drop probability at the reference area.")
    drop_area_slope: float = setting(
        1.5, "Drop logit added per halving of the visible area below the reference."
    )
    drop_area_ref_frac: float = setting(1.5e-3, "Reference visible area, as a fraction of the image area.")
    min_visible_px: int = setting(1, "Nodes with fewer visible pixels are never tagged.")
    synonym_prob: float = setting(0.15, "Probability that a tag is replaced by one of its synonyms.")
    context_prob: float = setting(0.5, "Probability that each scene-context tag of the scene type is added.")
    context_kitchen: tuple[str, ...] = setting(_CTX_KITCHEN, "Scene-context tags of kitchens.")
    context_bathroom: tuple[str, ...] = setting(_CTX_BATHROOM, "Scene-context tags of bathrooms.")
    context_livingroom: tuple[str, ...] = setting(_CTX_LIVINGROOM, "Scene-context tags of living rooms.")
    context_bedroom: tuple[str, ...] = setting(_CTX_BEDROOM, "Scene-context tags of bedrooms.")
    context_unknown: tuple[str, ...] = setting(_CTX_UNKNOWN, "Scene-context tags of any other scene type.")
    score_min: float = setting(0.68, "Lowest tag score (RAM++'s global threshold).")
    score_max: float = setting(0.97, "Score approached by very large nodes.")
    score_area_slope: float = setting(0.8, "Score logit per doubling of the visible area over the reference.")
    score_noise_std: float = setting(0.03, "Gaussian noise added to object tag scores.")
    context_score_min: float = setting(0.68, "Lowest score of a context tag.")
    context_score_max: float = setting(0.92, "Highest score of a context tag.")

    def __post_init__(self) -> None:
        for key in (
            "drop_base",
            "drop_scale",
            "synonym_prob",
            "context_prob",
            "score_min",
            "score_max",
            "context_score_min",
            "context_score_max",
        ):
            check_range(key, getattr(self, key), lo=0.0, hi=1.0)
        check_range("drop_bias", self.drop_bias, lo=-50.0, hi=50.0)
        check_range("drop_area_slope", self.drop_area_slope, lo=0.0, hi=50.0)
        check_range("drop_area_ref_frac", self.drop_area_ref_frac, lo=1e-9, hi=1.0)
        check_range("min_visible_px", self.min_visible_px, lo=1)
        check_range("score_area_slope", self.score_area_slope, lo=0.0, hi=50.0)
        check_range("score_noise_std", self.score_noise_std, lo=0.0, hi=1.0)
        if self.score_max < self.score_min:
            raise ConfigError(f"'score_max' ({self.score_max}) must be >= 'score_min' ({self.score_min})")
        if self.context_score_max < self.context_score_min:
            raise ConfigError(
                f"'context_score_max' ({self.context_score_max}) must be >= "
                f"'context_score_min' ({self.context_score_min})"
            )
        for key in (
            "context_kitchen",
            "context_bathroom",
            "context_livingroom",
            "context_bedroom",
            "context_unknown",
        ):
            if not all(isinstance(t, str) and t.strip() for t in getattr(self, key)):
                raise ConfigError(f"'{key}' must be a list of non-empty tags")

    def context_tags(self, scene_type: str) -> tuple[str, ...]:
        """The context tags of a scene type."""
        return {
            "kitchen": self.context_kitchen,
            "bathroom": self.context_bathroom,
            "livingroom": self.context_livingroom,
            "bedroom": self.context_bedroom,
        }.get(scene_type, self.context_unknown)

    def drop_probability(self, area_frac: float) -> float:
        """Probability that a node with this visible area (fraction of the image) is not tagged."""
        ratio = max(area_frac, 1e-12) / self.drop_area_ref_frac
        size = self.drop_scale * logistic(self.drop_bias - self.drop_area_slope * float(np.log2(ratio)))
        return 1.0 - (1.0 - self.drop_base) * (1.0 - size)


@dataclass(frozen=True)
class NodeTagView:
    """One visible node as the tagger saw it.

    Attributes:
        node_id: The ground-truth node.
        label: Its label.
        area_px: Visible pixels.
        p_drop: Modelled probability of not tagging it.
        dropped: It was not tagged.
    """

    node_id: int
    label: str
    area_px: int
    p_drop: float
    dropped: bool


@dataclass(frozen=True)
class SimTags:
    """Tags with their ground truth.

    Attributes:
        tags: Tags, by score (highest first), ties by text.
        scores: One score per tag.
        sources: Per tag, the ground-truth label it names (empty for context tags).
        synonym: Per tag, whether it is a synonym of the label's canonical tag.
        views: Every visible node with its drop probability and outcome, in node-id order.
    """

    tags: tuple[str, ...]
    scores: tuple[float, ...]
    sources: tuple[str, ...]
    synonym: tuple[bool, ...]
    views: tuple[NodeTagView, ...]


class SimTagger:
    """RAM++-like tags from ground truth; see the module docstring."""

    name = "sim-tagger"

    def __init__(self, cfg: SimTaggerConfig | None = None) -> None:
        self.cfg = cfg or SimTaggerConfig()

    def tag(
        self,
        instance: np.ndarray,
        nodes: Sequence[Node],
        rng: np.random.Generator,
        scene_type: str = "unknown",
    ) -> tuple[tuple[str, ...], tuple[float, ...]]:
        """Tags and scores of one frame, for :class:`fslam.msgs.Tags`."""
        out = self.tag_with_truth(instance, nodes, rng, scene_type)
        return out.tags, out.scores

    def tag_with_truth(
        self,
        instance: np.ndarray,
        nodes: Sequence[Node],
        rng: np.random.Generator,
        scene_type: str = "unknown",
    ) -> SimTags:
        """Tags of one frame together with what each came from.

        Args:
            instance: H×W node ids (0 = background), as rendered.
            nodes: The scene's nodes; ``nodes[i].node_id == i + 1``.
            rng: The only source of randomness.
            scene_type: Picks the context tags.

        Raises:
            SimPerceptionError: The instance mask refers to ids the scene does not have.
        """
        cfg = self.cfg
        if instance.ndim != 2:
            raise SimPerceptionError(f"the instance mask must be 2-D, got shape {instance.shape}")
        areas = visible_areas(instance, len(nodes))
        image_px = float(instance.size)
        views: list[NodeTagView] = []
        best: dict[str, int] = {}
        for node in nodes:
            area = int(areas[node.node_id])
            if area < cfg.min_visible_px:
                continue
            p = cfg.drop_probability(area / image_px)
            dropped = bool(rng.random() < p)
            views.append(NodeTagView(node.node_id, node.label, area, p, dropped))
            if not dropped:
                best[node.label] = max(best.get(node.label, 0), area)
        entries: dict[str, tuple[float, str, bool]] = {}
        for label in sorted(best):
            tag = canonical_tag(label)
            synonym = False
            syns = SYNONYMS.get(tag, ())
            if syns and rng.random() < cfg.synonym_prob:
                tag, synonym = syns[int(rng.integers(0, len(syns)))], True
            ratio = best[label] / image_px / cfg.drop_area_ref_frac
            score = cfg.score_min + (cfg.score_max - cfg.score_min) * logistic(
                cfg.score_area_slope * float(np.log2(ratio))
            )
            score = float(np.clip(score + rng.normal(0.0, cfg.score_noise_std), cfg.score_min, 1.0))
            if tag not in entries or entries[tag][0] < score:
                entries[tag] = (score, label, synonym)
        for tag in cfg.context_tags(scene_type):
            if rng.random() < cfg.context_prob:
                score = float(rng.uniform(cfg.context_score_min, cfg.context_score_max))
                if tag not in entries:
                    entries[tag] = (score, "", False)
        order = sorted(entries, key=lambda t: (-entries[t][0], t))
        return SimTags(
            tags=tuple(order),
            scores=tuple(entries[t][0] for t in order),
            sources=tuple(entries[t][1] for t in order),
            synonym=tuple(entries[t][2] for t in order),
            views=tuple(views),
        )
