"""Source kinds as the runner knows them."""

from __future__ import annotations

from typing import Any

from fslam.msgs import GroundTruthMasks, GroundTruthScene
from fslam.pipeline.stage import SourceEnv, SourceSpec
from fslam.sources.builtin import BuiltinConfig, BuiltinSource

__all__ = ["BUILTIN", "SYNTHETIC"]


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
