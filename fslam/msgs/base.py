"""Registration of top-level stage messages, deep equality, and small shared value types."""

from __future__ import annotations

import dataclasses
import enum
import operator
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

from fslam.msgs.errors import MessageError

__all__ = [
    "MESSAGE_TYPES",
    "CameraIntrinsics",
    "Mask",
    "Role",
    "Value",
    "freeze_arrays",
    "message",
    "messages_equal",
    "schema_name",
    "schema_version",
]

T = TypeVar("T")

#: Every registered top-level message type by schema name (``fslam.<ClassName>``).
MESSAGE_TYPES: dict[str, type] = {}

_VERSIONS: dict[type, int] = {}


_PLANS: dict[type, tuple[tuple[str, str, Any], ...]] = {}


def _plan(cls: type) -> tuple[tuple[str, str, Any], ...]:
    plan = _PLANS.get(cls)
    if plan is None:
        out = []
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            tp = hints[f.name]
            if typing.get_origin(tp) in (typing.Union, types.UnionType):
                args = [a for a in typing.get_args(tp) if a is not type(None)]
                tp = args[0] if len(args) == 1 else tp
            if typing.get_origin(tp) is tuple:
                out.append((f.name, "tuple", typing.get_args(tp)[0]))
            elif tp in (int, float, bool):
                out.append((f.name, "scalar", tp))
        plan = _PLANS[cls] = tuple(out)
    return plan


_SCALAR_TYPES = (int, float, bool)


def _scalar(v: Any, tp: Any) -> Any:
    if v is None or type(v) is tp:
        return v
    if tp is float and isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool):
        return float(v)
    if tp is int and isinstance(v, (int, np.integer)) and not isinstance(v, bool):
        return operator.index(v)
    if tp is bool and isinstance(v, (bool, np.bool_)):
        return bool(v)
    return v  # a wrong type: the codec names it


class Value:
    """Base of every message dataclass: numpy scalars become Python scalars and lists become tuples.

    A live stage output then equals what a replay decodes from the log, down to the Python types
    downstream arithmetic sees (numpy 2 promotes ``float32_array * np.float64`` to float64, but keeps
    float32 with a Python float).
    """

    def __post_init__(self) -> None:
        for name, kind, tp in _PLANS.get(type(self)) or _plan(type(self)):
            v = getattr(self, name)
            if kind == "scalar":
                if v is None or type(v) is tp:
                    continue  # the common case, without a call
                nv = _scalar(v, tp)
            elif type(v) is tuple and (tp not in _SCALAR_TYPES or all(type(x) is tp for x in v)):
                continue  # already what the branch below would return (``tuple(t) is t``)
            elif isinstance(v, (tuple, list)):
                items = tuple(_scalar(x, tp) for x in v) if tp in (int, float, bool) else tuple(v)
                nv = v if type(v) is tuple and all(a is b for a, b in zip(items, v, strict=True)) else items
            else:
                nv = v
            if nv is not v:
                object.__setattr__(self, name, nv)


def freeze_arrays(obj: Any) -> None:
    """Make every numpy array inside a message read-only (decoded messages are read-only too)."""
    if isinstance(obj, np.ndarray):
        obj.flags.writeable = False
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            if isinstance(v, np.ndarray):
                v.flags.writeable = False
            elif isinstance(v, tuple) or (dataclasses.is_dataclass(v) and not isinstance(v, type)):
                freeze_arrays(v)
    elif isinstance(obj, tuple):
        for v in obj:
            if isinstance(v, (np.ndarray, tuple)) or dataclasses.is_dataclass(v):
                freeze_arrays(v)


def message(version: int) -> Callable[[type[T]], type[T]]:
    """Register a frozen dataclass as a top-level stage message with a schema version.

    Every stage message starts with ``frame`` (the source frame index) and ``stamp_ns`` (the source
    stamp, which is also the MCAP log time).
    """

    def wrap(cls: type[T]) -> type[T]:
        if not dataclasses.is_dataclass(cls):
            raise MessageError(f"{cls.__name__} must be a dataclass")
        names = [f.name for f in dataclasses.fields(cls)]
        if names[:2] != ["frame", "stamp_ns"]:
            raise MessageError(f"{cls.__name__} must start with the fields 'frame' and 'stamp_ns'")
        name = f"fslam.{cls.__name__}"
        if name in MESSAGE_TYPES:
            raise MessageError(f"message type {name} registered twice")
        MESSAGE_TYPES[name] = cls
        _VERSIONS[cls] = version
        return cls

    return wrap


def schema_name(cls: type) -> str:
    """The schema name of a message type (``fslam.<ClassName>``)."""
    return f"fslam.{cls.__name__}"


def schema_version(cls: type) -> int:
    """The schema version this fslam writes for a registered message type."""
    try:
        return _VERSIONS[cls]
    except KeyError:
        raise MessageError(f"{cls.__name__} is not a registered message type") from None


def messages_equal(a: Any, b: Any) -> bool:
    """Deep equality of messages: arrays compare by dtype, shape and bytes; floats bit for bit."""
    if type(a) is not type(b):
        return False
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    if dataclasses.is_dataclass(a):
        return all(messages_equal(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(messages_equal(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float):
        return np.float64(a).tobytes() == np.float64(b).tobytes()
    return bool(a == b)


class Role(enum.StrEnum):
    """Role of a functional-graph node: object, functional carrier, or interaction unit (element)."""

    O = "O"  # noqa: E741
    C = "C"
    U = "U"


@dataclass(frozen=True, eq=False)
class CameraIntrinsics(Value):
    """Pinhole intrinsics in pixels of an image of ``width`` × ``height`` (no distortion)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def K(self) -> np.ndarray:
        """The 3×3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True, eq=False)
class Mask(Value):
    """A lossless binary mask at full image resolution, bit-packed row-major (``numpy.packbits``).

    In the log ``bits`` is zstd-compressed (``bits_zstd``, a compact field of the codec); decoding
    gives back the packed bytes exactly.
    """

    height: int
    width: int
    bits: bytes

    compact_fields = ("bits",)  # not a field: stored zstd-compressed by the codec

    @staticmethod
    def from_bool(mask: np.ndarray) -> Mask:
        """Pack an H×W boolean array."""
        if mask.ndim != 2:
            raise MessageError(f"a mask must be 2-D, got shape {mask.shape}")
        return Mask(
            int(mask.shape[0]), int(mask.shape[1]), np.packbits(mask.astype(bool), axis=None).tobytes()
        )

    def to_bool(self) -> np.ndarray:
        """Unpack to an H×W boolean array."""
        n = self.height * self.width
        bits = np.unpackbits(np.frombuffer(self.bits, dtype=np.uint8), count=n)
        return bits.reshape(self.height, self.width).astype(bool)

    def area(self) -> int:
        """Number of set pixels."""
        return int(np.unpackbits(np.frombuffer(self.bits, dtype=np.uint8)).sum())
