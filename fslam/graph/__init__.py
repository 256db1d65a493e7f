"""The functional scene graph model, OpenFunGraph-style JSON export / import, and ground-truth loading."""

from __future__ import annotations

from fslam.graph.annotations import (
    ELEMENT_LABELS,
    AnnotationRecord,
    Dataset,
    DatasetPaths,
    EmptyIndices,
    GroundTruthScene,
    RelationRecord,
    build_ground_truth,
    dataset_paths,
    load_ground_truth,
    read_annotation_records,
    read_relation_records,
    scene_ids,
    topology_roles,
)
from fslam.graph.boxes import AABB, iou_aabb, iou_matrix, obb_hull_aabb, pca_obb, tight_aabb
from fslam.graph.errors import GraphError
from fslam.graph.model import EdgeStatus, EdgeType, FunctionalGraph, GraphEdge, GraphNode, Role, Triplet
from fslam.graph.openfungraph import (
    from_openfungraph_dict,
    read_openfungraph_json,
    to_openfungraph_dict,
    write_openfungraph_json,
)
from fslam.graph.ply import read_ply_xyz, write_ply_xyz

__all__ = [
    "AABB",
    "ELEMENT_LABELS",
    "AnnotationRecord",
    "Dataset",
    "DatasetPaths",
    "EdgeStatus",
    "EdgeType",
    "EmptyIndices",
    "FunctionalGraph",
    "GraphEdge",
    "GraphError",
    "GraphNode",
    "GroundTruthScene",
    "RelationRecord",
    "Role",
    "Triplet",
    "build_ground_truth",
    "dataset_paths",
    "from_openfungraph_dict",
    "iou_aabb",
    "iou_matrix",
    "load_ground_truth",
    "obb_hull_aabb",
    "pca_obb",
    "read_annotation_records",
    "read_openfungraph_json",
    "read_ply_xyz",
    "read_relation_records",
    "scene_ids",
    "tight_aabb",
    "to_openfungraph_dict",
    "topology_roles",
    "write_openfungraph_json",
    "write_ply_xyz",
]
