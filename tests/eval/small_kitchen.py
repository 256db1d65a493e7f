"""A small kitchen ground truth with O, C and U nodes, and one-hot encoders, for perturbation tests."""

from __future__ import annotations

import numpy as np

from fslam.eval.encoders import EncoderPair, TableEncoder
from fslam.eval.retrieval import Vocabulary
from fslam.graph.annotations import AnnotationRecord, GroundTruthScene, RelationRecord, build_ground_truth
from fslam.graph.boxes import AABB
from fslam.graph.model import FunctionalGraph, GraphEdge

NODES = {
    "cab": ("cabinet", (0.0, 0.0, 0.0), (1.0, 0.6, 0.9)),
    "drw": ("drawer", (0.05, -0.02, 0.6), (0.95, 0.0, 0.85)),
    "hdl": ("handle", (0.4, -0.05, 0.7), (0.6, -0.02, 0.74)),
    "knb": ("knob", (0.8, -0.04, 0.3), (0.84, 0.0, 0.34)),
    "tv": ("tv", (3.0, 0.0, 1.0), (4.0, 0.1, 1.6)),
    "rmt": ("remote", (2.0, 1.0, 0.5), (2.15, 1.05, 0.52)),
    "lamp": ("lamp", (5.0, 0.0, 0.0), (5.3, 0.3, 1.5)),
    "sw": ("light switch", (4.5, -0.01, 1.2), (4.56, 0.0, 1.28)),
}
RELATIONS = (
    ("hdl", "drw", "pull"),
    ("drw", "cab", "open"),
    ("hdl", "cab", "open"),
    ("knb", "cab", "turn"),
    ("rmt", "tv", "turn on"),
    ("rmt", "tv", "turn off"),
    ("sw", "lamp", "switch on"),
)
#: Filler entries first in vocabulary order, so that a zero-cosine query ranks them (not a real label) on top.
FILLERS = tuple(f"filler{i:02d}" for i in range(12))
LABELS = (*FILLERS, "cabinet", "drawer", "handle", "knob", "tv", "remote", "lamp", "light switch")
RELATION_TEXTS = (*FILLERS, "pull", "open", "turn", "turn on", "turn off", "switch on")
WRONG_LABEL = "mislabel"
WRONG_TEXT = "mistext"


def box_points(lo: tuple[float, float, float], hi: tuple[float, float, float]) -> np.ndarray:
    """Box corners and centre (their PCA box is the box)."""
    c = AABB(lo, hi).corners()
    return np.vstack([c, c.mean(axis=0, keepdims=True)])


def ground_truth(extra_relations: tuple[tuple[str, str, str], ...] = ()) -> GroundTruthScene:
    """The ground truth, through the annotation loader."""
    chunks, records, start = [], [], 0
    for annot_id, (label, lo, hi) in NODES.items():
        pts = box_points(lo, hi)
        records.append(AnnotationRecord("kitchen", annot_id, label, np.arange(start, start + len(pts))))
        chunks.append(pts)
        start += len(pts)
    rels = [RelationRecord("kitchen", a, b, d) for a, b, d in (*RELATIONS, *extra_relations)]
    return build_ground_truth("kitchen", records, rels, np.vstack(chunks), frame="world")


def perfect_prediction(gt: GroundTruthScene) -> FunctionalGraph:
    """The ground truth as its own prediction: same nodes (tight boxes, no points), same edges."""
    nodes = tuple(n.__class__(n.node_id, n.label, n.role, n.box) for n in gt.graph.nodes)
    edges = tuple(GraphEdge(e.src, e.dst, e.edge_type, e.relation_text) for e in gt.graph.edges)
    return FunctionalGraph(nodes, edges, gt.graph.frame)


def _one_hot(strings: tuple[str, ...], extra: str, name: str) -> TableEncoder:
    allstr = (*strings, extra)
    eye = np.eye(len(allstr))
    return TableEncoder(name, {s: eye[i] for i, s in enumerate(allstr)})


def encoders() -> EncoderPair:
    """One-hot encoders: a string retrieves only itself; the wrong label / text retrieves fillers."""
    return EncoderPair(
        labels=_one_hot(LABELS, WRONG_LABEL, "onehot-labels"),
        relations=_one_hot(RELATION_TEXTS, WRONG_TEXT, "onehot-relations"),
    )


def vocabulary() -> Vocabulary:
    """Vocabularies with the fillers first."""
    return Vocabulary(LABELS, RELATION_TEXTS)
