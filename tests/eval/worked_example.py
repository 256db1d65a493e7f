"""The "toyroom" worked example of evaluation.md §6, shared by the evaluation tests."""

from __future__ import annotations

import numpy as np

from fslam.eval.encoders import EncoderPair, TableEncoder
from fslam.eval.retrieval import Vocabulary
from fslam.graph.annotations import AnnotationRecord, GroundTruthScene, RelationRecord, build_ground_truth
from fslam.graph.boxes import AABB
from fslam.graph.model import EdgeType, FunctionalGraph, GraphEdge, GraphNode, Role

LABELS = (
    "cabinet",
    "tv",
    "handle",
    "knob",
    "remote",
    "drawer",
    "door",
    "button",
    "light switch",
    "shelf",
    "wardrobe",
    "monitor",
)
RELATIONS = ("open", "turn on", "turn off", "switch", "plug in", "press", "control")

GT_NODES = {
    "g1": ("cabinet", (0.0, 0.0, 0.0), (1.0, 0.5, 1.0)),
    "g2": ("tv", (3.0, 0.0, 1.0), (4.0, 0.1, 1.6)),
    "g3": ("handle", (0.40, -0.05, 0.70), (0.60, 0.0, 0.75)),
    "g4": ("knob", (0.20, -0.03, 0.30), (0.25, 0.0, 0.35)),
    "g5": ("remote", (2.00, 1.00, 0.50), (2.15, 1.05, 0.52)),
}
GT_RELATIONS = (("g3", "g1", "open"), ("g4", "g1", "open"), ("g5", "g2", "turn on"))

LABEL_RANKINGS = {
    "cupboard": ["cabinet", "drawer", "door", "shelf", "wardrobe", "handle", "knob"],
    "television": ["tv", "monitor", "remote"],
    "remote control": ["remote", "tv", "button"],
    "door handle": ["door", "handle", "knob"],
    "button": ["button", "knob", "light switch"],
}
RELATION_RANKINGS = {
    "open": ["open"],
    "press": ["press"],
    "switch on": ["switch", "turn off", "plug in", "press", "open", "control", "turn on"],
}


def box_points(lo: tuple[float, float, float], hi: tuple[float, float, float]) -> np.ndarray:
    """The 8 corners plus the centre of a box: points whose PCA box is the box itself."""
    corners = AABB(lo, hi).corners()
    return np.vstack([corners, corners.mean(axis=0, keepdims=True)])


def scene_cloud() -> tuple[np.ndarray, list[AnnotationRecord]]:
    """A scene cloud holding every GT node's points, and annotation records indexing into it."""
    chunks = []
    records = []
    start = 0
    for annot_id, (label, lo, hi) in GT_NODES.items():
        pts = box_points(lo, hi)
        idx = np.arange(start, start + len(pts), dtype=np.int64)
        records.append(AnnotationRecord("toyroom", annot_id, label, idx))
        chunks.append(pts)
        start += len(pts)
    return np.vstack(chunks), records


def gt_relations() -> list[RelationRecord]:
    """The three GT relations."""
    return [RelationRecord("toyroom", a, b, d) for a, b, d in GT_RELATIONS]


def ground_truth() -> GroundTruthScene:
    """The toyroom ground truth, built through the annotation loader."""
    cloud, records = scene_cloud()
    return build_ground_truth("toyroom", records, gt_relations(), cloud, frame="world")


def prediction() -> FunctionalGraph:
    """The prediction of §6: objects A, B, C, parts D, E and edges e1, e2, e3."""

    def node(nid: str, label: str, role: Role, lo: tuple, hi: tuple) -> GraphNode:
        return GraphNode(nid, label, role, AABB(lo, hi))

    nodes = (
        node("A", "cupboard", Role.O, (-0.05, -0.05, 0.0), (1.0, 0.5, 1.0)),
        node("B", "television", Role.O, (3.1, 0.0, 1.05), (4.1, 0.12, 1.6)),
        node("C", "remote control", Role.U, (2.02, 1.00, 0.50), (2.17, 1.06, 0.53)),
        node("D", "door handle", Role.U, (0.38, -0.06, 0.69), (0.62, 0.01, 0.76)),
        node("E", "button", Role.U, (0.70, -0.03, 0.30), (0.75, 0.0, 0.35)),
    )
    edges = (
        GraphEdge("D", "A", EdgeType.OU, "open"),
        GraphEdge("E", "A", EdgeType.OU, "press"),
        GraphEdge("C", "B", EdgeType.REMOTE, "switch on"),
    )
    return FunctionalGraph(nodes, edges, "world")


def encoders() -> EncoderPair:
    """Table encoders with the rankings the example assumes, plus the two HH cosines it states."""
    labels = TableEncoder.from_rankings("table-clip", LABELS, LABEL_RANKINGS, {("cupboard", "knob"): 0.78})
    relations = TableEncoder.from_rankings(
        "table-bert", RELATIONS, RELATION_RANKINGS, {("switch on", "turn on"): 0.93}
    )
    return EncoderPair(labels=labels, relations=relations)


def vocabulary() -> Vocabulary:
    """The dataset-wide vocabularies of the example."""
    return Vocabulary(LABELS, RELATIONS)
