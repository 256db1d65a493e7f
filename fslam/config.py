"""Typed configuration: frozen dataclasses whose fields carry their default and a one-line doc.

Every constant of the paper or the reference becomes a field declared with :func:`setting`::

    @dataclass(frozen=True)
    class TrackConfig:
        match_frac_thresh: float = setting(0.4, "New keyframe when the match fraction drops below this.")

Overlays (TOML recipes, ``--set key=value``) are applied with :func:`apply_overrides` and
:func:`apply_set`; an unknown key is a :class:`~fslam.errors.ConfigError` that names the key, where
it came from, and the closest valid key.
"""

from __future__ import annotations

import dataclasses
import difflib
import enum
import math
import tomllib
import types
import typing
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, fields, is_dataclass, replace
from typing import Any, TypeVar

from fslam.errors import ConfigError

__all__ = [
    "MOVED_KEYS",
    "RangeError",
    "SettingInfo",
    "apply_overrides",
    "apply_set",
    "check_range",
    "config_from_dict",
    "config_to_dict",
    "iter_settings",
    "migrate_moved_keys",
    "parse_set",
    "setting",
    "strip_redacted",
]

T = TypeVar("T")

_DOC = "fslam.doc"
_SECRET = "fslam.secret"

REDACTED = "<redacted>"


def setting(default: Any, doc: str, *, secret: bool = False) -> Any:
    """Declare a config field with its default and a one-line doc.

    Args:
        default: The default value. Dataclass instances, lists and dicts are copied per instance.
        doc: One line saying what the field does, with its unit.
        secret: A secret (API key, token) is never written to a log or printed; it is redacted.
    """
    metadata = {_DOC: doc, _SECRET: secret}
    if is_dataclass(default) and not isinstance(default, type):
        return field(default_factory=lambda: replace(default), metadata=metadata)
    if isinstance(default, (list, dict, set)):
        return field(default_factory=lambda: type(default)(default), metadata=metadata)
    return field(default=default, metadata=metadata)


@dataclass(frozen=True)
class SettingInfo:
    """One documented config key (for the config reference and ``--help``)."""

    key: str
    type_name: str
    default: Any
    doc: str
    secret: bool


def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _type_name(tp: Any) -> str:
    if isinstance(tp, type):
        return tp.__name__
    return str(tp).replace("typing.", "")


def iter_settings(cfg_or_cls: Any, prefix: str = "") -> Iterator[SettingInfo]:
    """Yield every leaf setting of a config class or instance, with dotted keys."""
    cls = cfg_or_cls if isinstance(cfg_or_cls, type) else type(cfg_or_cls)
    hints = _hints(cls)
    inst = None if isinstance(cfg_or_cls, type) else cfg_or_cls
    for f in fields(cls):
        key = f"{prefix}{f.name}"
        if inst is not None:
            value = getattr(inst, f.name)
        elif f.default is not dataclasses.MISSING:
            value = f.default
        elif f.default_factory is not dataclasses.MISSING:
            value = f.default_factory()
        else:
            value = None
        if is_dataclass(value) and not isinstance(value, type):
            yield from iter_settings(value, prefix=f"{key}.")
            continue
        yield SettingInfo(
            key=key,
            type_name=_type_name(hints[f.name]),
            default=value,
            doc=f.metadata.get(_DOC, ""),
            secret=bool(f.metadata.get(_SECRET, False)),
        )


def _plain(value: Any) -> Any:
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


def config_to_dict(cfg: Any, *, redact_secrets: bool = True) -> dict[str, Any]:
    """Nested plain dict of a config (enums as values, tuples as lists, secrets redacted)."""
    out: dict[str, Any] = {}
    for f in fields(cfg):
        value = getattr(cfg, f.name)
        if is_dataclass(value) and not isinstance(value, type):
            out[f.name] = config_to_dict(value, redact_secrets=redact_secrets)
        elif f.metadata.get(_SECRET) and redact_secrets:
            out[f.name] = REDACTED if value else ""
        else:
            out[f.name] = _plain(value)
    return out


def _closest(name: str, options: list[str]) -> str:
    match = difflib.get_close_matches(name, options, n=1, cutoff=0.5)
    return f"; did you mean '{match[0]}'?" if match else ""


def _coerce(value: Any, tp: Any, key: str, source: str) -> Any:
    origin = typing.get_origin(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, key, source)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(f"{source}: '{key}' = {value!r} does not fit {_type_name(tp)}")
    if origin is typing.Literal:
        allowed = typing.get_args(tp)
        if value not in allowed:
            raise ConfigError(f"{source}: '{key}' = {value!r} is not one of {list(allowed)}")
        return value
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{source}: '{key}' expects a list, got {value!r}")
        args = typing.get_args(tp)
        if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], key, source) for v in value)
        if origin is tuple and args:
            if len(args) != len(value):
                raise ConfigError(f"{source}: '{key}' expects {len(args)} values, got {len(value)}")
            return tuple(_coerce(v, a, key, source) for v, a in zip(value, args, strict=True))
        return tuple(value)
    if origin is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{source}: '{key}' expects a table, got {value!r}")
        return dict(value)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        try:
            return tp(value)
        except ValueError:
            options = [m.value for m in tp]
            raise ConfigError(
                f"{source}: '{key}' = {value!r} is not one of {options}{_closest(str(value), [str(o) for o in options])}"
            ) from None
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{source}: '{key}' expects true or false, got {value!r}")
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{source}: '{key}' expects an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{source}: '{key}' expects a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{source}: '{key}' expects a string, got {value!r}")
        return value
    return value


def apply_overrides(cfg: T, overrides: Mapping[str, Any], *, source: str, prefix: str = "") -> T:
    """Return ``cfg`` with a nested mapping of overrides applied.

    Args:
        cfg: A frozen config dataclass instance.
        overrides: Nested mapping (as parsed from TOML) of keys to new values.
        source: Where the overrides come from (a file path or ``--set``), used in errors.
        prefix: Dotted prefix of ``cfg`` within the root config, used in errors.

    Raises:
        ConfigError: An unknown key (with the closest valid key), or a value of the wrong type.
    """
    hints = _hints(type(cfg))
    by_name = {f.name: f for f in fields(cfg)}
    changes: dict[str, Any] = {}
    for name, value in overrides.items():
        key = f"{prefix}{name}"
        if name not in by_name:
            options = [s.key for s in iter_settings(cfg, prefix)] + [f"{prefix}{f.name}" for f in fields(cfg)]
            raise ConfigError(f"{source}: unknown key '{key}'{_closest(key, options)}")
        current = getattr(cfg, name)
        if is_dataclass(current) and not isinstance(current, type):
            if not isinstance(value, Mapping):
                raise ConfigError(f"{source}: '{key}' is a section; give a table, not {value!r}")
            changes[name] = apply_overrides(current, value, source=source, prefix=f"{key}.")
        else:
            changes[name] = _coerce(value, hints[name], key, source)
    try:
        return replace(cfg, **changes)  # type: ignore[type-var]
    except RangeError as exc:
        leaf = exc.field.split(" ", 1)[0]  # "sim_llm_model (length)" checks the field sim_llm_model
        if not prefix or leaf not in by_name:  # a root config, or a check across sections, keeps the name
            raise ConfigError(f"{source}: {exc}") from None
        raise ConfigError(f"{source}: '{prefix}{exc.field}' {exc.detail}") from None
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def parse_set(expr: str) -> tuple[str, Any]:
    """Parse one ``key=value`` (value in TOML syntax; a bare word is taken as a string)."""
    if "=" not in expr:
        raise ConfigError(f"--set {expr!r}: expected key=value")
    key, raw = expr.split("=", 1)
    key = key.strip()
    raw = raw.strip()
    if not key:
        raise ConfigError(f"--set {expr!r}: empty key")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key, value


def _nest(key: str, value: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    cur = out
    parts = key.split(".")
    for p in parts[:-1]:
        cur = cur.setdefault(p, {})
    cur[parts[-1]] = value
    return out


def apply_set(cfg: T, exprs: list[str] | tuple[str, ...]) -> T:
    """Apply ``--set key=value`` expressions in order (dotted keys into nested sections)."""
    for expr in exprs:
        key, value = parse_set(expr)
        cfg = apply_overrides(cfg, _nest(key, value), source=f"--set {key}")
    return cfg


def config_from_dict(cls: type[T], data: Mapping[str, Any], *, source: str) -> T:
    """Build a config from its defaults and a nested mapping (e.g. the resolved config of a log)."""
    return apply_overrides(cls(), data, source=source)


class RangeError(ConfigError):
    """A config value out of its range, raised by :func:`check_range`.

    Attributes:
        field: The field of the checked dataclass (the last part of the name given to ``check_range``).
        detail: What is wrong, without the key (``must be >= 0.0, got -1.0``).
    """

    def __init__(self, name: str, detail: str) -> None:
        super().__init__(f"'{name}' {detail}")
        self.field = name.rsplit(".", 1)[-1]
        self.detail = detail


def check_range(name: str, value: float, *, lo: float | None = None, hi: float | None = None) -> None:
    """Raise :class:`RangeError` unless ``lo <= value <= hi`` (and finite).

    ``name`` should be the full dotted key; when the config is resolved within a larger one
    (:func:`apply_overrides`), the message is rewritten with the key derived from the config path.
    """
    if isinstance(value, float) and not math.isfinite(value):
        raise RangeError(name, f"must be finite, got {value!r}")
    if lo is not None and value < lo:
        raise RangeError(name, f"must be >= {lo}, got {value!r}")
    if hi is not None and value > hi:
        raise RangeError(name, f"must be <= {hi}, got {value!r}")


def strip_redacted(data: Mapping[str, Any]) -> dict[str, Any]:
    """A nested config dict without its redacted secrets (so that defaults or the environment apply)."""
    out: dict[str, Any] = {}
    for k, v in data.items():
        if isinstance(v, Mapping):
            out[k] = strip_redacted(v)
        elif v != REDACTED:
            out[k] = v
    return out


# -- keys that moved ---------------------------------------------------------------------------------

#: Config keys (sections or leaves) that moved: old dotted key -> new dotted key. Recipes, ``--set``
#: and the recorded configs of older logs that use an old key are read as if they used the new one.
MOVED_KEYS: Mapping[str, str] = types.MappingProxyType(
    {
        # the 2D relation rules run on every segmenter's output, not only the simulated one's
        "perceive.sim_segmenter.rules": "perceive.rules",
    }
)


_ABSENT = object()


def _copy_tables(data: Mapping[str, Any]) -> dict[str, Any]:
    return {k: _copy_tables(v) if isinstance(v, Mapping) else v for k, v in data.items()}


def _pop_key(data: dict[str, Any], parts: list[str]) -> Any:
    table: Any = data
    for p in parts[:-1]:
        table = table.get(p) if isinstance(table, dict) else None
    if not isinstance(table, dict) or parts[-1] not in table:
        return _ABSENT
    return table.pop(parts[-1])


def migrate_moved_keys(overrides: Mapping[str, Any], *, source: str) -> dict[str, Any]:
    """A copy of nested ``overrides`` with every key of :data:`MOVED_KEYS` moved to its new place.

    Args:
        overrides: Nested mapping of config keys (a recipe's tables, or a log's recorded config).
        source: Where the overrides come from, used in errors.

    Raises:
        ConfigError: ``overrides`` set a moved key at both its old and its new place.
    """
    out = _copy_tables(overrides)
    for old, new in MOVED_KEYS.items():
        value = _pop_key(out, old.split("."))
        if value is _ABSENT:
            continue
        *parents, leaf = new.split(".")
        table = out
        for p in parents:
            nxt = table.setdefault(p, {})
            if not isinstance(nxt, dict):
                raise ConfigError(f"{source}: '{old}' moved to '{new}', but '{p}' is not a section there")
            table = nxt
        if leaf in table:
            raise ConfigError(f"{source}: sets both '{old}' and '{new}' (the key moved to '{new}'); keep one")
        table[leaf] = value
    return out
