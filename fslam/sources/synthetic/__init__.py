"""The built-in synthetic functional world: seeded rooms with O/C/U ground truth and a CPU RGB-D renderer.

Typical use::

    from fslam.sources.synthetic import SyntheticSequence, preset

    seq = SyntheticSequence(preset("kitchen"))
    frame = seq.frame(0)  # rgb, depth_m, instance / role / semantic masks, T_world_cam
    seq.scene.to_dict()  # ground truth, JSON-serialisable

See ``docs/synthetic-world.md`` for the vocabulary, relation table, conventions and sensor model.
"""

from __future__ import annotations

from fslam.sources.synthetic.errors import SyntheticError
from fslam.sources.synthetic.fungraph import (
    FunGraphExport,
    FunGraphGT,
    GTNode,
    GTRelation,
    export_fungraph,
    load_fungraph,
    read_ply_xyz,
)
from fslam.sources.synthetic.generator import MIN_ROOM_SIZE_M, SceneConfig, generate_scene
from fslam.sources.synthetic.geometry import Axis, Material, Primitive, Shape, TextureKind
from fslam.sources.synthetic.presets import PRESETS, SyntheticConfig, preset
from fslam.sources.synthetic.render import ROLE_CODES, RenderConfig, RenderedFrame, Renderer
from fslam.sources.synthetic.scene import Node, PointOfInterest, Relation, Scene, SurfacePoints
from fslam.sources.synthetic.sequence import SyntheticFrame, SyntheticSequence
from fslam.sources.synthetic.trajectory import RevisitView, TrajectoryConfig, look_at, make_trajectory
from fslam.sources.synthetic.vocab import (
    INTERACTION_ELEMENT_LABELS,
    LABELS,
    RelationKind,
    SceneType,
    label_index,
)

__all__ = [
    "INTERACTION_ELEMENT_LABELS",
    "LABELS",
    "MIN_ROOM_SIZE_M",
    "PRESETS",
    "ROLE_CODES",
    "Axis",
    "FunGraphExport",
    "FunGraphGT",
    "GTNode",
    "GTRelation",
    "Material",
    "Node",
    "PointOfInterest",
    "Primitive",
    "Relation",
    "RelationKind",
    "RenderConfig",
    "RenderedFrame",
    "Renderer",
    "RevisitView",
    "Scene",
    "SceneConfig",
    "SceneType",
    "Shape",
    "SurfacePoints",
    "SyntheticConfig",
    "SyntheticError",
    "SyntheticFrame",
    "SyntheticSequence",
    "TextureKind",
    "TrajectoryConfig",
    "export_fungraph",
    "generate_scene",
    "label_index",
    "load_fungraph",
    "look_at",
    "make_trajectory",
    "preset",
    "read_ply_xyz",
]
