"""Name → spec registries of pipelines and sources, loaded lazily.

Built-in entries map a name to ``"module:attribute"``; a pipeline or source may also be named by an
import path directly (``mypkg.stages:PIPELINE``), which is how users plug in their own mapper.
"""

from __future__ import annotations

import importlib

from fslam.pipeline.errors import PipelineError
from fslam.pipeline.stage import PipelineSpec, SourceSpec

__all__ = [
    "get_pipeline",
    "get_source",
    "pipeline_names",
    "register_pipeline",
    "register_source",
    "source_names",
]

_PIPELINES: dict[str, str] = {
    "demo": "fslam.pipeline.pipelines:DEMO",
    "slam": "fslam.pipeline.pipelines:SLAM",
    "functional-slam": "fslam.pipeline.pipelines:FUNCTIONAL_SLAM",
}
_SOURCES: dict[str, str] = {
    "builtin": "fslam.pipeline.sources:BUILTIN",
    "synthetic": "fslam.pipeline.sources:SYNTHETIC",
    "tum": "fslam.pipeline.sources:TUM",
    "fungraph3d": "fslam.pipeline.sources:FUNGRAPH3D",
    "scenefun3d": "fslam.pipeline.sources:SCENEFUN3D",
    "images": "fslam.pipeline.sources:IMAGES",
    "video": "fslam.pipeline.sources:VIDEO",
    "camera": "fslam.pipeline.sources:CAMERA",
}
_LOADED: dict[str, object] = {}


def register_pipeline(name: str, target: str | PipelineSpec) -> None:
    """Register a pipeline under ``name`` (an import path or a spec)."""
    if isinstance(target, PipelineSpec):
        _LOADED[f"pipeline:{name}"] = target
        _PIPELINES[name] = f"<registered {name}>"
    else:
        _PIPELINES[name] = target


def register_source(name: str, target: str | SourceSpec) -> None:
    """Register a source kind under ``name`` (an import path or a spec)."""
    if isinstance(target, SourceSpec):
        _LOADED[f"source:{name}"] = target
        _SOURCES[name] = f"<registered {name}>"
    else:
        _SOURCES[name] = target


def _load(kind: str, name: str, table: dict[str, str], want: type) -> object:
    cache_key = f"{kind}:{name}"
    if cache_key in _LOADED:
        return _LOADED[cache_key]
    target = table.get(name, name if ":" in name else None)
    if target is None:
        raise PipelineError(f"unknown {kind} {name!r}; known: {', '.join(sorted(table))}")
    module_name, _, attr = target.partition(":")
    try:
        module = importlib.import_module(module_name)
        obj = getattr(module, attr)
    except (ImportError, AttributeError) as exc:
        raise PipelineError(f"{kind} {name!r}: cannot load {target} ({exc})") from None
    if not isinstance(obj, want):
        raise PipelineError(f"{kind} {name!r}: {target} is a {type(obj).__name__}, not a {want.__name__}")
    _LOADED[cache_key] = obj
    return obj


def get_pipeline(name: str) -> PipelineSpec:
    """The pipeline registered as ``name`` (or at the import path ``name``)."""
    obj = _load("pipeline", name, _PIPELINES, PipelineSpec)
    assert isinstance(obj, PipelineSpec)
    return obj


def get_source(name: str) -> SourceSpec:
    """The source kind registered as ``name`` (or at the import path ``name``)."""
    obj = _load("source", name, _SOURCES, SourceSpec)
    assert isinstance(obj, SourceSpec)
    return obj


def pipeline_names() -> list[str]:
    """Names of the built-in and registered pipelines."""
    return sorted(_PIPELINES)


def source_names() -> list[str]:
    """Names of the built-in and registered source kinds."""
    return sorted(_SOURCES)
