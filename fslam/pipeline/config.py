"""The run config of a pipeline: sections run, log, cassette, source and one per stage.

Recipes are TOML overlays. A recording preset (``recorders/*.toml``) has a ``[preset]`` table naming
the pipeline and source kind; a replay recipe (``replays/*.toml``) may have a ``[replay]`` table with
``from = "<stage>"``. Every other table overrides config sections; unknown keys are errors that name
the file and suggest the closest valid key.

Keys that moved (:data:`MOVED_KEYS`) are read at their new place wherever a config is resolved: in a
recipe, in ``--set`` and in the recorded config of an older log, which replays, ``fslam config LOG`` and
bench replays resolve like a recipe. So old logs keep replaying, with a resolved config that has the
key at its new place.
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import fslam
from fslam.config import (
    MOVED_KEYS,
    apply_overrides,
    apply_set,
    check_range,
    migrate_moved_keys,
    parse_set,
    setting,
)
from fslam.errors import ConfigError
from fslam.log.writer import LogConfig
from fslam.pipeline.cassette import CassetteConfig
from fslam.pipeline.stage import PipelineSpec, SourceSpec

__all__ = [
    "MOVED_KEYS",
    "Recipe",
    "RunSection",
    "default_config",
    "describe_toml",
    "find_preset",
    "find_recipe",
    "load_recipe",
    "migrate_moved_keys",
    "preset_dirs",
    "preset_names",
    "recipe_dirs",
    "recipe_names",
    "resolve_config",
    "run_config_type",
]

_RESERVED = ("preset", "replay")


@dataclass(frozen=True)
class RunSection:
    """Run-wide settings."""

    seed: int = setting(0, "Root seed; every stage's generator is derived from it and the stage name.")
    max_frames: int = setting(0, "Stop after this many frames (0 = all frames of the source).")

    def __post_init__(self) -> None:
        check_range("run.max_frames", self.max_frames, lo=0)


_TYPES: dict[tuple[str, str], type] = {}


def run_config_type(pipeline: PipelineSpec, source: SourceSpec) -> type:
    """The frozen dataclass type of the full config of ``pipeline`` fed by ``source``."""
    key = (pipeline.name, source.name)
    if key in _TYPES:
        return _TYPES[key]
    fields: list[tuple[str, type, Any]] = [
        ("run", RunSection, field(default_factory=RunSection)),
        ("log", LogConfig, field(default_factory=LogConfig)),
        ("cassette", CassetteConfig, field(default_factory=CassetteConfig)),
        ("source", source.config_type, field(default_factory=source.config_type)),
    ]
    for st in pipeline.stages:
        if st.name in {"run", "log", "cassette", "source", *_RESERVED}:
            raise ConfigError(f"pipeline {pipeline.name!r}: stage name {st.name!r} is reserved")
        fields.append((st.name, st.config_type, field(default_factory=st.config_type)))
    cls = dataclasses.make_dataclass("RunConfig", fields, frozen=True)
    _TYPES[key] = cls
    return cls


def default_config(pipeline: PipelineSpec, source: SourceSpec) -> Any:
    """The default config of ``pipeline`` with ``source``."""
    return run_config_type(pipeline, source)()


@dataclass(frozen=True)
class Recipe:
    """A parsed TOML recipe.

    Attributes:
        path: Where it came from.
        overrides: Config overrides (everything but the reserved tables).
        preset: The ``[preset]`` table (pipeline, source, description), if any.
        replay: The ``[replay]`` table (from), if any.
    """

    path: str
    overrides: Mapping[str, Any]
    preset: Mapping[str, Any]
    replay: Mapping[str, Any]


def load_recipe(path: str | Path) -> Recipe:
    """Parse a TOML recipe; a syntax error names the file and line."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such recipe file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: invalid TOML ({exc})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not a UTF-8 text file") from None
    preset = data.pop("preset", {})
    replay = data.pop("replay", {})
    for name, table, allowed in (
        ("preset", preset, {"pipeline", "source", "description"}),
        ("replay", replay, {"from", "description"}),
    ):
        if not isinstance(table, dict):
            raise ConfigError(f"{p}: [{name}] must be a table")
        for k in table:
            if k not in allowed:
                raise ConfigError(f"{p}: unknown key '{name}.{k}' (allowed: {', '.join(sorted(allowed))})")
    return Recipe(str(p), data, preset, replay)


def _moved_key(key: str) -> str:
    for old, new in MOVED_KEYS.items():
        if key == old or key.startswith(f"{old}."):
            return f"{new}{key[len(old) :]}"
    return key


def resolve_config(
    base: Any,
    recipes: Sequence[Recipe] = (),
    sets: Sequence[str] = (),
) -> Any:
    """Apply recipe overrides, then ``--set`` expressions, to a config (moved keys read at their new place)."""
    cfg = base
    for r in recipes:
        cfg = apply_overrides(cfg, migrate_moved_keys(r.overrides, source=r.path), source=r.path)
    for expr in sets:
        key, value = parse_set(expr)
        new = _moved_key(key)
        if new == key:
            cfg = apply_set(cfg, [expr])
            continue
        nested: Any = value
        for part in reversed(new.split(".")):
            nested = {part: nested}
        cfg = apply_overrides(cfg, nested, source=f"--set {key} (moved to {new})")
    return cfg


def _dirs(name: str) -> list[Path]:
    cands = [Path.cwd() / name, Path(fslam.__file__).resolve().parent.parent / name]
    out: list[Path] = []
    for d in cands:
        if d.is_dir() and d.resolve() not in [o.resolve() for o in out]:
            out.append(d)
    return out


def preset_dirs() -> list[Path]:
    """Where recording presets are searched: ./recorders, then the project's recorders/."""
    return _dirs("recorders")


def recipe_dirs() -> list[Path]:
    """Where replay recipes are searched by name: ./replays, then the project's replays/."""
    return _dirs("replays")


def preset_names() -> list[str]:
    """Names of the presets found in :func:`preset_dirs`."""
    return sorted({p.stem for d in preset_dirs() for p in d.glob("*.toml")})


def recipe_names() -> list[str]:
    """Names of the replay recipes found in :func:`recipe_dirs`."""
    return sorted({p.stem for d in recipe_dirs() for p in d.glob("*.toml")})


def _find(name: str, dirs: list[Path]) -> Path | None:
    p = Path(name)
    if p.suffix == ".toml" and p.exists():
        return p
    for d in dirs:
        cand = d / f"{name}.toml"
        if cand.exists():
            return cand
    return None


def find_preset(name: str) -> Path | None:
    """Path of a preset given by name or path, or None when it is neither."""
    return _find(name, preset_dirs())


def find_recipe(name: str) -> Path:
    """Path of a replay recipe given by path or by name (``replays/<name>.toml``)."""
    found = _find(name, recipe_dirs())
    if found is None:
        if name.endswith(".toml"):
            raise ConfigError(f"{name}: no such recipe file")
        known = ", ".join(recipe_names()) or "none"
        raise ConfigError(f"{name!r} is neither a recipe file nor a recipe in replays/ (known: {known})")
    return found


def describe_toml(cfg: Any) -> str:
    """The config as TOML, every key preceded by its one-line doc (for ``fslam config`` and docs)."""
    import tomli_w

    from fslam.config import config_to_dict, iter_settings

    plain = config_to_dict(cfg)
    docs = {s.key: s.doc for s in iter_settings(cfg)}
    lines: list[str] = []

    def emit(table: Mapping[str, Any], prefix: str) -> None:
        scalars = {k: v for k, v in table.items() if not isinstance(v, Mapping)}
        if scalars:
            if prefix:
                lines.append(f"[{prefix}]")
            for k, v in scalars.items():
                key = f"{prefix}.{k}" if prefix else k
                lines.append(f"# {docs.get(key, '')}")
                if v is None:
                    lines.append(f"# {k} = (unset)")
                else:
                    lines.append(tomli_w.dumps({k: v}).rstrip())
            lines.append("")
        for k, v in table.items():
            if isinstance(v, Mapping):
                emit(v, f"{prefix}.{k}" if prefix else k)

    emit(plain, "")
    return "\n".join(lines)
