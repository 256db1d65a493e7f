"""Evaluator benchmark: time per scene on a kitchen-size graph (for ``fslam bench``; returns numbers only).

The scene is synthetic and seeded: about 60 ground-truth nodes (objects, carriers, units, each a few hundred
points) with about 40 relations, and a prediction that jitters the boxes, renames some labels and relation
texts to near-synonyms and drops a few nodes. Vocabulary embeddings are cached once (as in a dataset run);
the predicted labels and relation texts are encoded anew in every repetition (the per-scene cost).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from fslam.eval.encoders import EncoderPair, load_encoders
from fslam.eval.profiles import EvalConfig, Profile
from fslam.eval.protocol import GraphEvaluator
from fslam.eval.retrieval import Vocabulary
from fslam.graph.annotations import AnnotationRecord, GroundTruthScene, RelationRecord, build_ground_truth
from fslam.graph.boxes import AABB
from fslam.graph.model import EdgeType, FunctionalGraph, GraphEdge, GraphNode, Role

__all__ = ["EvalBenchResult", "bench_evaluator", "kitchen_scene"]

_OBJECTS = (
    "cabinet",
    "refrigerator",
    "oven",
    "microwave",
    "dishwasher",
    "sink",
    "stove",
    "kettle",
    "coffee machine",
    "toaster",
    "lamp",
    "ceiling light",
    "tv",
    "window",
    "wardrobe",
    "range hood",
    "washing machine",
    "trash can",
    "blender",
    "radio",
)
_CARRIERS = (
    "drawer",
    "door",
    "cabinet door",
    "oven door",
    "fridge door",
    "lid",
    "drawer",
    "door",
    "flap",
    "panel",
)
_UNITS = (
    "handle",
    "knob",
    "button",
    "light switch",
    "remote",
    "electric outlet",
    "foucet / handle",
    "power strip",
)
_SYNONYMS = {
    "cabinet": "cupboard",
    "refrigerator": "fridge",
    "tv": "television",
    "trash can": "waste bin",
    "handle": "door handle",
    "knob": "dial",
    "light switch": "wall switch",
    "remote": "remote control",
    "lamp": "table lamp",
}
_REL_SYNONYMS = {"open": "pull open", "turn on": "switch on", "press": "push", "rotate": "turn"}
_FILLER_LABELS = tuple(
    f"{a} {b}"
    for a in ("small", "large", "white", "wooden", "metal")
    for b in (
        "box",
        "shelf",
        "chair",
        "table",
        "bottle",
        "plant",
        "pan",
        "pot",
        "book",
        "towel",
        "mirror",
        "rug",
    )
)
_RELATIONS = (
    "open",
    "turn on",
    "turn off",
    "press",
    "rotate",
    "pull",
    "plug in",
    "adjust",
    "control",
    "close",
)


@dataclass(frozen=True)
class EvalBenchResult:
    """Evaluator timing on one synthetic kitchen scene.

    Attributes:
        n_gt_nodes: Ground-truth nodes.
        n_gt_relations: Ground-truth relations.
        n_pred_nodes: Predicted nodes.
        n_pred_edges: Predicted edges.
        label_vocabulary: Label vocabulary size.
        relation_vocabulary: Relation vocabulary size.
        label_encoder: Label encoder name.
        relation_encoder: Relation encoder name.
        encoder_load_s: Time to load the encoders (0 when they were passed in).
        vocabulary_encode_s: Time of the first evaluation, which fills the vocabulary cache, minus the
            median per-scene time (an estimate of the one-off vocabulary encoding).
        per_scene_s: Profile → median seconds per scene evaluation (warm vocabulary cache).
        per_scene_min_s: Profile → fastest repetition.
        repeats: Timed repetitions per profile.
    """

    n_gt_nodes: int
    n_gt_relations: int
    n_pred_nodes: int
    n_pred_edges: int
    label_vocabulary: int
    relation_vocabulary: int
    label_encoder: str
    relation_encoder: str
    encoder_load_s: float
    vocabulary_encode_s: float
    per_scene_s: Mapping[str, float] = field(default_factory=dict)
    per_scene_min_s: Mapping[str, float] = field(default_factory=dict)
    repeats: int = 0

    def to_dict(self) -> dict[str, object]:
        """Plain dict."""
        return {
            "n_gt_nodes": self.n_gt_nodes,
            "n_gt_relations": self.n_gt_relations,
            "n_pred_nodes": self.n_pred_nodes,
            "n_pred_edges": self.n_pred_edges,
            "label_vocabulary": self.label_vocabulary,
            "relation_vocabulary": self.relation_vocabulary,
            "label_encoder": self.label_encoder,
            "relation_encoder": self.relation_encoder,
            "encoder_load_s": self.encoder_load_s,
            "vocabulary_encode_s": self.vocabulary_encode_s,
            "per_scene_s": dict(self.per_scene_s),
            "per_scene_min_s": dict(self.per_scene_min_s),
            "repeats": self.repeats,
        }


def _box_points(rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray, n: int) -> np.ndarray:
    return lo + rng.random((n, 3)) * (hi - lo)


def kitchen_scene(
    seed: int = 0, *, n_objects: int = 20, n_carriers: int = 10, n_units: int = 30, points_per_node: int = 300
) -> tuple[GroundTruthScene, FunctionalGraph, Vocabulary]:
    """A seeded kitchen-size ground truth, a plausible prediction of it, and the vocabularies.

    Every carrier hangs on an object (C → O) and carries a unit (U → C, plus the legacy U → O); the other
    units act on an object locally or remotely.
    """
    rng = np.random.default_rng(seed)
    records: list[AnnotationRecord] = []
    relations: list[RelationRecord] = []
    chunks: list[np.ndarray] = []
    boxes: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    start = 0

    def add(annot_id: str, label: str, lo: np.ndarray, hi: np.ndarray) -> None:
        nonlocal start
        pts = _box_points(rng, lo, hi, points_per_node)
        records.append(AnnotationRecord("kitchen", annot_id, label, np.arange(start, start + len(pts))))
        chunks.append(pts)
        boxes[annot_id] = (lo, hi)
        start += len(pts)

    objects = []
    for i in range(n_objects):
        lo = np.array([1.5 * (i % 10), 3.0 * (i // 10), 0.0])
        hi = lo + rng.uniform([0.4, 0.4, 0.5], [1.2, 0.8, 1.8])
        oid = f"o{i:02d}"
        add(oid, _OBJECTS[i % len(_OBJECTS)], lo, hi)
        objects.append(oid)
    carriers = []
    for i in range(n_carriers):
        o = objects[i % n_objects]
        olo, ohi = boxes[o]
        lo = np.array([olo[0] + 0.05, olo[1] - 0.03, olo[2] + 0.1])
        hi = np.array([ohi[0] - 0.05, olo[1], olo[2] + 0.1 + 0.4 * (ohi[2] - olo[2])])
        cid = f"c{i:02d}"
        add(cid, _CARRIERS[i % len(_CARRIERS)], lo, hi)
        carriers.append((cid, o))
        relations.append(RelationRecord("kitchen", cid, o, "open"))
    for i in range(n_units):
        uid = f"u{i:02d}"
        label = _UNITS[i % len(_UNITS)]
        if i < n_carriers:
            c, o = carriers[i]
            clo, chi = boxes[c]
            mid = 0.5 * (clo + chi)
            lo = np.array([mid[0] - 0.08, clo[1] - 0.04, mid[2] - 0.02])
            add(uid, label, lo, lo + np.array([0.16, 0.04, 0.04]))
            relations.append(RelationRecord("kitchen", uid, c, "pull"))
            relations.append(RelationRecord("kitchen", uid, o, "open"))
        elif i < n_carriers + 15:
            o = objects[(i * 7) % n_objects]
            olo, ohi = boxes[o]
            lo = np.array([ohi[0] - 0.1, olo[1] - 0.03, ohi[2] - 0.15])
            add(uid, label, lo, lo + np.array([0.05, 0.03, 0.05]))
            relations.append(RelationRecord("kitchen", uid, o, _RELATIONS[i % len(_RELATIONS)]))
        else:
            lo = np.array([rng.uniform(0, 14), rng.uniform(0, 5), rng.uniform(0.5, 1.5)])
            add(uid, label, lo, lo + np.array([0.1, 0.05, 0.03]))
    cloud = np.vstack(chunks)
    gt = build_ground_truth("kitchen", records, relations, cloud, frame="world")

    pred_nodes = []
    keep = {r.annot_id for r in records if rng.random() > 0.08}
    for n in gt.graph.nodes:
        if n.node_id not in keep:
            continue
        jitter = rng.normal(0.0, 0.01, 3)
        lo = np.array(n.box.min_xyz) + jitter
        hi = np.array(n.box.max_xyz) + jitter + rng.normal(0.0, 0.005, 3).clip(-0.004, None)
        label = _SYNONYMS.get(n.label, n.label) if rng.random() < 0.5 else n.label
        pred_nodes.append(
            GraphNode(f"P{n.node_id}", label, n.role, AABB(tuple(lo), tuple(np.maximum(hi, lo))))
        )
    pred_ids = {n.node_id for n in pred_nodes}
    pred_edges = []
    for e in gt.graph.edges:
        src, dst = f"P{e.src}", f"P{e.dst}"
        if src in pred_ids and dst in pred_ids:
            text = (
                _REL_SYNONYMS.get(e.relation_text, e.relation_text) if rng.random() < 0.4 else e.relation_text
            )
            pred_edges.append(GraphEdge(src, dst, e.edge_type, text, support_count=3, evidence_score=0.8))
    loose = [n for n in pred_nodes if n.role is Role.U and all(e.src != n.node_id for e in pred_edges)]
    targets = [n for n in pred_nodes if n.role is Role.O]
    for i, u in enumerate(loose):
        pred_edges.append(GraphEdge(u.node_id, targets[i % len(targets)].node_id, EdgeType.REMOTE, "turn on"))
    pred = FunctionalGraph(tuple(pred_nodes), tuple(pred_edges), "world")
    labels = tuple(dict.fromkeys([*_OBJECTS, *_CARRIERS, *_UNITS, *_FILLER_LABELS]))
    vocab = Vocabulary(labels, _RELATIONS)
    return gt, pred, vocab


def bench_evaluator(
    *,
    encoders: EncoderPair | None = None,
    config: EvalConfig | None = None,
    repeats: int = 5,
    seed: int = 0,
) -> EvalBenchResult:
    """Time the evaluator per scene and profile on :func:`kitchen_scene` (no printing).

    Args:
        encoders: Encoders to use; default: :func:`load_encoders` of ``config.encoders`` (timed).
        config: Evaluation config (profiles, settings).
        repeats: Timed repetitions per profile (after one untimed warm-up that fills the cache).
        seed: Scene seed.
    """
    cfg = config or EvalConfig()
    load_s = 0.0
    if encoders is None:
        t0 = time.perf_counter()
        encoders = load_encoders(cfg.encoders)
        load_s = time.perf_counter() - t0
    gt, pred, vocab = kitchen_scene(seed)
    evaluator = GraphEvaluator(cfg, encoders=encoders)
    t0 = time.perf_counter()
    evaluator.evaluate_scene(gt, pred, profile=cfg.profiles[0], vocabulary=vocab)
    first_s = time.perf_counter() - t0
    medians: dict[str, float] = {}
    minima: dict[str, float] = {}
    for profile in cfg.profiles:
        times = []
        for _ in range(max(1, repeats)):
            evaluator.cache.clear_queries()
            t0 = time.perf_counter()
            evaluator.evaluate_scene(gt, pred, profile=Profile(profile), vocabulary=vocab)
            times.append(time.perf_counter() - t0)
        medians[Profile(profile).value] = float(np.median(times))
        minima[Profile(profile).value] = float(np.min(times))
    first_median = medians[Profile(cfg.profiles[0]).value]
    return EvalBenchResult(
        n_gt_nodes=len(gt.graph.nodes),
        n_gt_relations=len(gt.graph.edges),
        n_pred_nodes=len(pred.nodes),
        n_pred_edges=len(pred.edges),
        label_vocabulary=len(vocab.labels),
        relation_vocabulary=len(vocab.relations),
        label_encoder=encoders.labels.name,
        relation_encoder=encoders.relations.name,
        encoder_load_s=load_s,
        vocabulary_encode_s=max(0.0, first_s - first_median),
        per_scene_s=medians,
        per_scene_min_s=minima,
        repeats=max(1, repeats),
    )
