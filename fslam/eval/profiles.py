"""The two evaluator profiles and the evaluation config.

``openfungraph`` follows the OpenFunGraph reference evaluator (evaluation.md §1.1–§1.9, §2.1–§2.6);
``hhofg`` follows HHOpenFunGraph's ``fungraph3d_recall`` (§1.10, §2.7). Both share box construction, IoU,
label retrieval and ground-truth loading and differ only in the :class:`ProfileSettings` below; every switch
is a config field, so a recipe can move one profile towards the other (``--set eval.hhofg.node_ks=[3,10]``).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from fslam.config import check_range, setting
from fslam.errors import ConfigError
from fslam.eval.encoders import EncoderConfig
from fslam.eval.retrieval import Comparison
from fslam.graph.annotations import ELEMENT_LABELS

__all__ = [
    "ELEMENT_LABELS",
    "HHOFG_SETTINGS",
    "OPENFUNGRAPH_SETTINGS",
    "Aggregation",
    "BoxFit",
    "Comparison",
    "EvalConfig",
    "Matching",
    "NodeCategories",
    "Profile",
    "ProfileSettings",
]

# ELEMENT_LABELS is defined once in fslam.graph.annotations and re-exported here.


class Profile(enum.StrEnum):
    """Evaluator profile."""

    OPENFUNGRAPH = "openfungraph"
    HHOFG = "hhofg"


class BoxFit(enum.StrEnum):
    """How a ground-truth box is built from its points."""

    OBB_HULL = "obb_hull"
    TIGHT_AABB = "tight_aabb"


class Matching(enum.StrEnum):
    """How ground truth is matched to predictions."""

    EXISTENCE = "existence"
    ONE_TO_ONE = "one_to_one"


class NodeCategories(enum.StrEnum):
    """How ground-truth nodes are split into categories."""

    LABEL_LIST = "label_list"
    TOPOLOGY = "topology"


class Aggregation(enum.StrEnum):
    """The primary cross-scene aggregation of a profile (both are always computed)."""

    PER_SCENE = "per_scene"
    MICRO = "micro"


@dataclass(frozen=True)
class ProfileSettings:
    """Every switch of one evaluator profile (defaults: the OpenFunGraph profile)."""

    box_fit: BoxFit = setting(
        BoxFit.OBB_HULL, "GT box: axis-aligned hull of the PCA oriented box (OFG) or tight AABB (HH)."
    )
    obb_pca_on_hull: bool = setting(True, "PCA of the oriented GT box over convex-hull vertices (Open3D).")
    iou_threshold: float = setting(0.0, "Geometric gate: axis-aligned 3D IoU threshold.")
    iou_comparison: Comparison = setting(Comparison.GT, "Geometric gate comparison: '>' (reference) or '>='.")
    matching: Matching = setting(
        Matching.EXISTENCE, "existence (OFG: any valid candidate) or one_to_one (HH: assignment)."
    )
    node_ks: tuple[int, ...] = setting((3, 10), "K values of node Recall@K.")
    triplet_ks: tuple[int, ...] = setting((5, 10), "K values of triplet Recall@K (endpoints and predicate).")
    cosine_alternative: bool = setting(
        False, "Also accept a label / relation whose cosine passes the threshold."
    )
    node_cosine_threshold: float = setting(0.75, "Cosine alternative for node labels (HH).")
    triplet_label_cosine_threshold: float = setting(
        0.70, "Cosine alternative for triplet endpoint labels (HH)."
    )
    relation_cosine_threshold: float = setting(0.70, "Cosine alternative for relation texts (HH).")
    cosine_comparison: Comparison = setting(Comparison.GT, "Cosine comparison: '>' (HH code) or '>='.")
    node_categories: NodeCategories = setting(
        NodeCategories.LABEL_LIST, "label_list (OFG 15-label rule) or topology (HH O / C / U roles)."
    )
    element_labels: tuple[str, ...] = setting(ELEMENT_LABELS, "GT labels counted as interactive elements.")
    committed_only: bool = setting(True, "Evaluate only committed predicted edges (HH drops pending ones).")
    complete_chains: bool = setting(False, "Add virtual U -> O triplets for predicted U -> C -> O chains.")
    edge_pred_empty_is_zero: bool = setting(
        False, "Edge Pred. with no associated relation is 0 (HH) instead of undefined."
    )
    aggregation: Aggregation = setting(Aggregation.PER_SCENE, "Primary cross-scene aggregation.")

    def __post_init__(self) -> None:
        for name in ("node_ks", "triplet_ks"):
            ks = getattr(self, name)
            if not ks or any(isinstance(k, bool) or not isinstance(k, int) or k < 1 for k in ks):
                raise ConfigError(f"'{name}' must be a non-empty list of positive integers, got {list(ks)!r}")
            if len(set(ks)) != len(ks):
                raise ConfigError(f"'{name}' repeats a value: {list(ks)!r}")
        check_range("iou_threshold", self.iou_threshold, lo=0.0, hi=1.0)
        for name in ("node_cosine_threshold", "triplet_label_cosine_threshold", "relation_cosine_threshold"):
            check_range(name, getattr(self, name), lo=-1.0, hi=1.0)


OPENFUNGRAPH_SETTINGS = ProfileSettings()

HHOFG_SETTINGS = ProfileSettings(
    box_fit=BoxFit.TIGHT_AABB,
    matching=Matching.ONE_TO_ONE,
    node_ks=(3,),
    triplet_ks=(5,),
    cosine_alternative=True,
    node_categories=NodeCategories.TOPOLOGY,
    complete_chains=True,
    edge_pred_empty_is_zero=True,
    aggregation=Aggregation.MICRO,
)


@dataclass(frozen=True)
class EvalConfig:
    """Graph evaluation: which profiles to run, their settings, and the text encoders."""

    profiles: tuple[Profile, ...] = setting(
        (Profile.OPENFUNGRAPH, Profile.HHOFG), "Profiles to evaluate and report, in order."
    )
    openfungraph: ProfileSettings = setting(OPENFUNGRAPH_SETTINGS, "Settings of the openfungraph profile.")
    hhofg: ProfileSettings = setting(HHOFG_SETTINGS, "Settings of the hhofg profile.")
    encoders: EncoderConfig = setting(EncoderConfig(), "Text encoders for labels and relations.")

    def __post_init__(self) -> None:
        if not self.profiles:
            raise ConfigError("'profiles' must name at least one profile")
        object.__setattr__(self, "profiles", tuple(Profile(p) for p in self.profiles))

    def settings_for(self, profile: Profile | str) -> ProfileSettings:
        """The settings of a profile."""
        return self.openfungraph if Profile(profile) is Profile.OPENFUNGRAPH else self.hhofg
