"""The Stage protocol, the runner (live / replay), the cassette cache, and run configs."""

from __future__ import annotations

from fslam.pipeline.cassette import Cassette, CassetteConfig, CassetteMode, CassetteResponse, canonical_json
from fslam.pipeline.config import (
    Recipe,
    RunSection,
    default_config,
    find_preset,
    load_recipe,
    preset_names,
    resolve_config,
    run_config_type,
)
from fslam.pipeline.errors import CassetteMissError, ExternalCallError, PipelineError, StageError
from fslam.pipeline.registry import (
    get_pipeline,
    get_source,
    pipeline_names,
    register_pipeline,
    register_source,
    source_names,
)
from fslam.pipeline.runner import RunResult, RunStatus, derive_seed, record, replay, stage_topics
from fslam.pipeline.stage import (
    PipelineSpec,
    Source,
    SourceEnv,
    SourceSpec,
    Stage,
    StageContext,
    StageEnv,
    StageSpec,
)

__all__ = [
    "Cassette",
    "CassetteConfig",
    "CassetteMissError",
    "CassetteMode",
    "CassetteResponse",
    "ExternalCallError",
    "PipelineError",
    "PipelineSpec",
    "Recipe",
    "RunResult",
    "RunSection",
    "RunStatus",
    "Source",
    "SourceEnv",
    "SourceSpec",
    "Stage",
    "StageContext",
    "StageEnv",
    "StageError",
    "StageSpec",
    "canonical_json",
    "default_config",
    "derive_seed",
    "find_preset",
    "get_pipeline",
    "get_source",
    "load_recipe",
    "pipeline_names",
    "preset_names",
    "record",
    "register_pipeline",
    "register_source",
    "replay",
    "resolve_config",
    "run_config_type",
    "source_names",
    "stage_topics",
]
