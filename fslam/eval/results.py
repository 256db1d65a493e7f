"""Result records of graph evaluation: frozen, JSON-serialisable, naming the profile and the encoders."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from fslam.eval.errors import EvalError

__all__ = [
    "TRIPLET_METRICS",
    "DatasetResult",
    "MacroRecall",
    "NodeRecall",
    "Recall",
    "SceneResult",
    "TripletMatch",
    "TripletRecall",
]

#: Names of the three triplet numbers, in table order.
TRIPLET_METRICS = ("node_assoc", "edge_pred", "overall")


@dataclass(frozen=True)
class Recall:
    """A ratio with its counts.

    Attributes:
        hits: Numerator.
        total: Denominator.
        zero_if_empty: Report 0 instead of undefined when ``total`` is 0 (HH's Edge Pred.).
    """

    hits: int
    total: int
    zero_if_empty: bool = False

    @property
    def value(self) -> float | None:
        """``hits / total``; None (JSON null) when ``total`` is 0, unless ``zero_if_empty``."""
        if self.total == 0:
            return 0.0 if self.zero_if_empty else None
        return self.hits / self.total

    def __add__(self, other: Recall) -> Recall:
        return Recall(self.hits + other.hits, self.total + other.total, self.zero_if_empty)

    def to_dict(self) -> dict[str, Any]:
        """``{"hits", "total", "recall"}`` (recall null when undefined)."""
        return {
            "hits": self.hits,
            "total": self.total,
            "recall": self.value,
            "zero_if_empty": self.zero_if_empty,
        }

    @staticmethod
    def from_dict(d: Mapping[str, Any]) -> Recall:
        """Inverse of :meth:`to_dict`."""
        return Recall(int(d["hits"]), int(d["total"]), bool(d.get("zero_if_empty", False)))


@dataclass(frozen=True)
class NodeRecall:
    """Node Recall@K of one scene (or pooled).

    Attributes:
        k: K.
        categories: Category → recall, in table order. OFG: ``object``, ``element``, ``overall``; HH:
            ``O``, ``C``, ``U``, ``overall`` (each its own assignment, so they need not add up).
        matches: GT node id → matched predicted node id (None if missed), from the ``overall`` pass.
    """

    k: int
    categories: Mapping[str, Recall]
    matches: Mapping[str, str | None] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict."""
        return {
            "k": self.k,
            "categories": {c: r.to_dict() for c, r in self.categories.items()},
            "matches": dict(self.matches),
        }

    @staticmethod
    def from_dict(d: Mapping[str, Any]) -> NodeRecall:
        """Inverse of :meth:`to_dict`."""
        return NodeRecall(
            int(d["k"]),
            {c: Recall.from_dict(r) for c, r in d["categories"].items()},
            dict(d.get("matches", {})),
        )


@dataclass(frozen=True)
class TripletMatch:
    """How one ground-truth relation fared at one K.

    Attributes:
        element_id: GT element node id.
        object_id: GT object node id.
        description: GT relation text.
        associated: Index (into the predicted triplets) of the edge that associated both endpoints, or None.
        recalled: Index of the edge that matched endpoints and predicate, or None.
    """

    element_id: str
    object_id: str
    description: str
    associated: int | None
    recalled: int | None

    def to_dict(self) -> dict[str, Any]:
        """Plain dict."""
        return {
            "element_id": self.element_id,
            "object_id": self.object_id,
            "description": self.description,
            "associated": self.associated,
            "recalled": self.recalled,
        }

    @staticmethod
    def from_dict(d: Mapping[str, Any]) -> TripletMatch:
        """Inverse of :meth:`to_dict`."""
        return TripletMatch(d["element_id"], d["object_id"], d["description"], d["associated"], d["recalled"])


@dataclass(frozen=True)
class TripletRecall:
    """Triplet Recall@K of one scene (or pooled).

    Attributes:
        k: K (used for both endpoint labels and the predicate).
        node_assoc: GT relations with both endpoints associated / valid GT relations.
        edge_pred: Fully recalled / endpoint-associated relations (conditional).
        overall: Fully recalled (endpoints and predicate) / valid GT relations.
        matches: Per valid GT relation, in order.
    """

    k: int
    node_assoc: Recall
    edge_pred: Recall
    overall: Recall
    matches: tuple[TripletMatch, ...] = ()

    def metric(self, name: str) -> Recall:
        """One of :data:`TRIPLET_METRICS`."""
        if name not in TRIPLET_METRICS:
            raise EvalError(f"unknown triplet metric '{name}'; expected one of {list(TRIPLET_METRICS)}")
        return getattr(self, name)  # type: ignore[no-any-return]

    def to_dict(self) -> dict[str, Any]:
        """Plain dict."""
        return {
            "k": self.k,
            "node_assoc": self.node_assoc.to_dict(),
            "edge_pred": self.edge_pred.to_dict(),
            "overall": self.overall.to_dict(),
            "matches": [m.to_dict() for m in self.matches],
        }

    @staticmethod
    def from_dict(d: Mapping[str, Any]) -> TripletRecall:
        """Inverse of :meth:`to_dict`."""
        return TripletRecall(
            int(d["k"]),
            Recall.from_dict(d["node_assoc"]),
            Recall.from_dict(d["edge_pred"]),
            Recall.from_dict(d["overall"]),
            tuple(TripletMatch.from_dict(m) for m in d.get("matches", [])),
        )


def _find(items: Sequence[Any], k: int, what: str) -> Any:
    for it in items:
        if it.k == k:
            return it
    raise EvalError(f"no {what} result for K = {k}; evaluated K values: {[it.k for it in items]}")


@dataclass(frozen=True)
class SceneResult:
    """Node and triplet recall of one (scene, sequence) under one profile.

    Attributes:
        scene_id: Scene id.
        sequence_id: Sequence / video id ("" if not given).
        profile: Profile name.
        label_encoder: Name of the label encoder.
        relation_encoder: Name of the relation encoder.
        nodes: One :class:`NodeRecall` per node K.
        triplets: One :class:`TripletRecall` per triplet K.
        n_gt_nodes: Ground-truth nodes (all records of the scene).
        n_gt_relations: Valid ground-truth relations (the triplet denominator N).
        n_failed_relations: Relations excluded for a missing endpoint.
        n_pred_nodes: Predicted nodes.
        n_pred_candidates: Predicted nodes incident to an evaluated edge (the candidate pool).
        n_pred_triplets: Predicted triplets evaluated (virtual chain triplets included).
        gt_frame: Frame of the ground truth.
        pred_frame: Frame of the prediction after the alignment.
        alignment: Row-major 4×4 matrix and scale applied to the prediction, or None.
    """

    scene_id: str
    sequence_id: str
    profile: str
    label_encoder: str
    relation_encoder: str
    nodes: tuple[NodeRecall, ...]
    triplets: tuple[TripletRecall, ...]
    n_gt_nodes: int
    n_gt_relations: int
    n_failed_relations: int
    n_pred_nodes: int
    n_pred_candidates: int
    n_pred_triplets: int
    gt_frame: str = ""
    pred_frame: str = ""
    alignment: tuple[tuple[float, ...], float] | None = None

    def node(self, k: int) -> NodeRecall:
        """Node recall at K."""
        return _find(self.nodes, k, "node")  # type: ignore[no-any-return]

    def triplet(self, k: int) -> TripletRecall:
        """Triplet recall at K."""
        return _find(self.triplets, k, "triplet")  # type: ignore[no-any-return]

    def to_dict(self) -> dict[str, Any]:
        """Plain, JSON-serialisable dict."""
        return {
            "scene_id": self.scene_id,
            "sequence_id": self.sequence_id,
            "profile": self.profile,
            "label_encoder": self.label_encoder,
            "relation_encoder": self.relation_encoder,
            "nodes": [n.to_dict() for n in self.nodes],
            "triplets": [t.to_dict() for t in self.triplets],
            "n_gt_nodes": self.n_gt_nodes,
            "n_gt_relations": self.n_gt_relations,
            "n_failed_relations": self.n_failed_relations,
            "n_pred_nodes": self.n_pred_nodes,
            "n_pred_candidates": self.n_pred_candidates,
            "n_pred_triplets": self.n_pred_triplets,
            "gt_frame": self.gt_frame,
            "pred_frame": self.pred_frame,
            "alignment": None
            if self.alignment is None
            else {"matrix": list(self.alignment[0]), "scale": self.alignment[1]},
        }

    def to_json(self) -> str:
        """:meth:`to_dict` as JSON text."""
        return json.dumps(self.to_dict(), allow_nan=False)

    @staticmethod
    def from_dict(d: Mapping[str, Any]) -> SceneResult:
        """Inverse of :meth:`to_dict`."""
        al = d.get("alignment")
        return SceneResult(
            scene_id=d["scene_id"],
            sequence_id=d.get("sequence_id", ""),
            profile=d["profile"],
            label_encoder=d["label_encoder"],
            relation_encoder=d["relation_encoder"],
            nodes=tuple(NodeRecall.from_dict(n) for n in d["nodes"]),
            triplets=tuple(TripletRecall.from_dict(t) for t in d["triplets"]),
            n_gt_nodes=int(d["n_gt_nodes"]),
            n_gt_relations=int(d["n_gt_relations"]),
            n_failed_relations=int(d["n_failed_relations"]),
            n_pred_nodes=int(d["n_pred_nodes"]),
            n_pred_candidates=int(d["n_pred_candidates"]),
            n_pred_triplets=int(d["n_pred_triplets"]),
            gt_frame=d.get("gt_frame", ""),
            pred_frame=d.get("pred_frame", ""),
            alignment=None if al is None else (tuple(float(x) for x in al["matrix"]), float(al["scale"])),
        )


@dataclass(frozen=True)
class MacroRecall:
    """Mean of per-scene recalls at one K (scenes where a value is undefined are left out).

    Attributes:
        k: K.
        values: Category or triplet metric → mean recall (None when no scene defines it).
    """

    k: int
    values: Mapping[str, float | None]

    def to_dict(self) -> dict[str, Any]:
        """Plain dict."""
        return {"k": self.k, "values": dict(self.values)}


@dataclass(frozen=True)
class DatasetResult:
    """Scene results of one profile and their micro (pooled counts) and macro (mean) aggregates.

    Attributes:
        profile: Profile name.
        label_encoder: Label encoder name.
        relation_encoder: Relation encoder name.
        primary_aggregation: The profile's own aggregation (``micro`` for HH, ``per_scene`` for OFG).
        scenes: Per-scene results, in input order.
        micro_nodes: Pooled node recall per K (sum of hits / sum of totals).
        micro_triplets: Pooled triplet recall per K.
        macro_nodes: Mean node recall per K.
        macro_triplets: Mean triplet recall per K.
    """

    profile: str
    label_encoder: str
    relation_encoder: str
    primary_aggregation: str
    scenes: tuple[SceneResult, ...]
    micro_nodes: tuple[NodeRecall, ...]
    micro_triplets: tuple[TripletRecall, ...]
    macro_nodes: tuple[MacroRecall, ...]
    macro_triplets: tuple[MacroRecall, ...]

    def to_dict(self) -> dict[str, Any]:
        """Plain, JSON-serialisable dict."""
        return {
            "profile": self.profile,
            "label_encoder": self.label_encoder,
            "relation_encoder": self.relation_encoder,
            "primary_aggregation": self.primary_aggregation,
            "scenes": [s.to_dict() for s in self.scenes],
            "micro": {
                "nodes": [n.to_dict() for n in self.micro_nodes],
                "triplets": [t.to_dict() for t in self.micro_triplets],
            },
            "macro": {
                "nodes": [n.to_dict() for n in self.macro_nodes],
                "triplets": [t.to_dict() for t in self.macro_triplets],
            },
        }

    def to_json(self) -> str:
        """:meth:`to_dict` as JSON text."""
        return json.dumps(self.to_dict(), allow_nan=False)
