"""Source kinds as the runner knows them."""

from __future__ import annotations

from typing import Any

from fslam.msgs import GroundTruthMasks, GroundTruthScene
from fslam.pipeline.stage import SourceEnv, SourceSpec
from fslam.sources.builtin import BuiltinConfig, BuiltinSource

__all__ = ["BUILTIN", "CAMERA", "FUNGRAPH3D", "IMAGES", "SCENEFUN3D", "SYNTHETIC", "TUM", "VIDEO"]


def _builtin(cfg: BuiltinConfig, env: SourceEnv) -> BuiltinSource:
    return BuiltinSource(cfg, env.seed)


BUILTIN = SourceSpec(
    "builtin", BuiltinConfig, _builtin, "A camera orbiting above a textured floor (no data needed)."
)


def _synthetic(cfg: Any, env: SourceEnv) -> Any:
    from fslam.sources.synthetic_source import SyntheticSource

    return SyntheticSource(cfg)


def _synthetic_expand(cfg: Any) -> Any:
    from fslam.sources.synthetic_source import expand_preset

    return expand_preset(cfg)


def _synthetic_config() -> type:
    from fslam.sources.synthetic_source import SyntheticSourceConfig

    return SyntheticSourceConfig


SYNTHETIC = SourceSpec(
    "synthetic",
    _synthetic_config(),
    _synthetic,
    "The synthetic functional world (rooms with O/C/U ground truth, CPU RGB-D renderer).",
    outputs={"/gt/masks": GroundTruthMasks, "/gt/scene": GroundTruthScene},
    expand=_synthetic_expand,
    default_pipeline="functional-slam",
)


def _tum(cfg: Any, env: SourceEnv) -> Any:
    from fslam.sources.dataset_source import TumSource

    return TumSource(cfg)


def _tum_config() -> type:
    from fslam.sources.dataset_source import TumSourceConfig

    return TumSourceConfig


TUM = SourceSpec(
    "tum",
    _tum_config(),
    _tum,
    "A TUM RGB-D sequence folder (with source.functional_gt: oracle /gt/masks and /gt/scene).",
    outputs={"/gt/masks": GroundTruthMasks, "/gt/scene": GroundTruthScene},
    default_pipeline="slam",
)


def _reader_spec(kind: str, module: str, cfg_name: str, doc: str) -> SourceSpec:
    import importlib

    from fslam.sources.dataset_source import _reader_config, open_reader_source

    cfg_type = getattr(importlib.import_module(module), cfg_name)

    def factory(cfg: Any, env: SourceEnv) -> Any:
        return open_reader_source(kind, cfg)

    return SourceSpec(kind, _reader_config(kind, cfg_type, doc), factory, doc, default_pipeline="slam")


FUNGRAPH3D = _reader_spec(
    "fungraph3d",
    "fslam.sources.fungraph3d",
    "FunGraph3DConfig",
    "A FunGraph3D video folder (or its rgb_SLAM folder).",
)
SCENEFUN3D = _reader_spec(
    "scenefun3d",
    "fslam.sources.scenefun3d",
    "SceneFun3DConfig",
    "A SceneFun3D video folder (or its image folder).",
)
IMAGES = _reader_spec(
    "images", "fslam.sources.images", "ImageFolderConfig", "A folder of images (RGB only, or with depth)."
)
VIDEO = _reader_spec("video", "fslam.sources.images", "VideoConfig", "A video file (RGB only).")
CAMERA = _reader_spec(
    "camera", "fslam.sources.camera", "CameraConfig", "A live camera through OpenCV (Ctrl-C stops)."
)
