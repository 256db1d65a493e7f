"""Source kinds as the runner knows them."""

from __future__ import annotations

from fslam.pipeline.stage import SourceEnv, SourceSpec
from fslam.sources.builtin import BuiltinConfig, BuiltinSource

__all__ = ["BUILTIN"]


def _builtin(cfg: BuiltinConfig, env: SourceEnv) -> BuiltinSource:
    return BuiltinSource(cfg, env.seed)


BUILTIN = SourceSpec(
    "builtin", BuiltinConfig, _builtin, "A camera orbiting above a textured floor (no data needed)."
)
