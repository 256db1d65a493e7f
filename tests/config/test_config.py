"""Config fields, overlays, --set parsing and their errors."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from fslam.config import apply_overrides, apply_set, config_to_dict, iter_settings, parse_set, setting
from fslam.errors import ConfigError
from fslam.log import Compression, LogConfig


@dataclass(frozen=True)
class Inner:
    """inner."""

    rate_hz: float = setting(10.0, "Rate (Hz).")
    names: tuple[str, ...] = setting(("a",), "Names.")
    token: str = setting("", "API token.", secret=True)


@dataclass(frozen=True)
class Outer:
    """outer."""

    seed: int = setting(0, "Seed.")
    inner: Inner = field(default_factory=Inner)
    log: LogConfig = field(default_factory=LogConfig)


def test_settings_carry_default_and_doc() -> None:
    """Every leaf has a dotted key, its default and a one-line doc."""
    keys = {s.key: s for s in iter_settings(Outer)}
    assert keys["inner.rate_hz"].default == 10.0 and keys["inner.rate_hz"].doc == "Rate (Hz)."
    assert keys["log.compression"].default is Compression.ZSTD
    assert all(s.doc for s in iter_settings(Outer))


def test_overrides_and_set_apply_with_types() -> None:
    """Nested tables and dotted --set keys apply, with ints accepted for floats and lists for tuples."""
    cfg = apply_overrides(Outer(), {"inner": {"rate_hz": 30, "names": ["x", "y"]}}, source="r.toml")
    assert (
        cfg.inner.rate_hz == 30.0 and isinstance(cfg.inner.rate_hz, float) and cfg.inner.names == ("x", "y")
    )
    cfg = apply_set(cfg, ["seed=4", 'log.compression="lz4"', "log.compression=none"])
    assert cfg.seed == 4 and cfg.log.compression is Compression.NONE


def test_unknown_keys_suggest_the_closest() -> None:
    """A typo names its source and the closest valid key."""
    with pytest.raises(
        ConfigError, match=r"r.toml: unknown key 'inner.rat_hz'; did you mean 'inner.rate_hz'"
    ):
        apply_overrides(Outer(), {"inner": {"rat_hz": 1}}, source="r.toml")
    with pytest.raises(ConfigError, match="did you mean 'seed'"):
        apply_set(Outer(), ["sed=1"])


def test_type_errors_name_the_key() -> None:
    """Wrong types and bad enum values are errors naming the key."""
    with pytest.raises(ConfigError, match=r"'seed' expects an integer"):
        apply_set(Outer(), ["seed=1.5"])
    with pytest.raises(ConfigError, match=r"'log\.compression' = 'gzip' is not one of"):
        apply_set(Outer(), ["log.compression=gzip"])
    with pytest.raises(ConfigError, match="section"):
        apply_overrides(Outer(), {"inner": 3}, source="x")
    with pytest.raises(ConfigError, match="expected key=value"):
        parse_set("seed")


def test_validation_in_post_init() -> None:
    """Impossible values are refused by the config's own checks."""
    with pytest.raises(ConfigError, match=r"log\.small_chunk_bytes"):
        apply_set(Outer(), ["log.small_chunk_bytes=5"])


def test_secrets_are_redacted_in_dicts() -> None:
    """config_to_dict hides secret values (what goes into logs)."""
    cfg = apply_set(Outer(), ['inner.token="sk-123"'])
    assert config_to_dict(cfg)["inner"]["token"] == "<redacted>"
    assert config_to_dict(cfg, redact_secrets=False)["inner"]["token"] == "sk-123"


def test_fixed_length_tuples_coerce_element_wise() -> None:
    """A tuple[float, float, float] field takes a 3-list (ints become floats) and refuses other lengths."""

    @dataclass(frozen=True)
    class Box:
        """box."""

        size_m: tuple[float, float, float] = setting((1.0, 1.0, 1.0), "Size (m).")

    assert apply_set(Box(), ["size_m=[2, 3.5, 4]"]).size_m == (2.0, 3.5, 4.0)
    with pytest.raises(ConfigError, match="expects 3 values"):
        apply_set(Box(), ["size_m=[1, 2]"])
