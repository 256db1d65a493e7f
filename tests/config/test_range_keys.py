"""Range errors name the full dotted key of the field, derived from where the config sits."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from fslam.config import RangeError, apply_set, check_range, setting
from fslam.errors import ConfigError


@dataclass(frozen=True)
class _Leaf:
    gain: float = setting(1.0, "A gain.")
    lo: float = setting(0.0, "Lower end.")
    hi: float = setting(1.0, "Upper end.")

    def __post_init__(self) -> None:
        check_range("leaf.gain", self.gain, lo=0.0)  # a hand-typed, incomplete prefix
        if self.lo > self.hi:
            check_range("inner.leaf.lo (<= hi)", self.lo, hi=self.hi)


@dataclass(frozen=True)
class _Inner:
    leaf: _Leaf = field(default_factory=_Leaf)


@dataclass(frozen=True)
class _Root:
    inner: _Inner = field(default_factory=_Inner)


def test_check_range_raises_a_config_error_with_the_field() -> None:
    """RangeError is a ConfigError that knows the field it checked."""
    with pytest.raises(RangeError) as exc:
        check_range("a.b.c", -1.0, lo=0.0)
    assert isinstance(exc.value, ConfigError) and exc.value.field == "c"
    assert str(exc.value) == "'a.b.c' must be >= 0.0, got -1.0"


def test_nested_range_error_names_the_full_key() -> None:
    """The key is rebuilt from the config path, not from the name typed in the check."""
    with pytest.raises(
        ConfigError, match=r"^--set inner.leaf.gain: 'inner.leaf.gain' must be >= 0.0, got -2.0$"
    ):
        apply_set(_Root(), ["inner.leaf.gain=-2"])


def test_qualified_names_keep_their_field_and_note() -> None:
    """A name with a note after the field keeps the note under the full key."""
    with pytest.raises(ConfigError, match=r"'inner.leaf.lo \(<= hi\)' must be <= 1.0, got 2.0"):
        apply_set(_Root(), ["inner.leaf.lo=2"])
