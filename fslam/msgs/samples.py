"""Random, valid instances of any message type (for round-trip tests and benchmarks).

Values are drawn from the field annotations, including the floats that break naive codecs (-0.0,
inf, NaN, subnormals), so that exactness is tested bit for bit.
"""

from __future__ import annotations

import dataclasses
import enum
import types
import typing
from typing import Any

import numpy as np

from fslam.msgs.base import CameraIntrinsics, Mask
from fslam.msgs.sensor import Frame

__all__ = ["sample_message"]

_SPECIAL_FLOATS = (0.0, -0.0, float("inf"), float("-inf"), float("nan"), 5e-324, 1.0 / 3.0, -1e300)


def _float(rng: np.random.Generator) -> float:
    if rng.random() < 0.3:
        return float(_SPECIAL_FLOATS[int(rng.integers(len(_SPECIAL_FLOATS)))])
    return float(rng.normal() * 10 ** int(rng.integers(-3, 4)))


def _value(tp: Any, rng: np.random.Generator, name: str) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return None if rng.random() < 0.3 else _value(args[0], rng, name)
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_value(args[0], rng, name) for _ in range(int(rng.integers(0, 4))))
        return tuple(_value(a, rng, name) for a in args)
    if tp is np.ndarray and name.startswith("T_"):
        return rng.standard_normal((4, 4))
    if tp is np.ndarray:
        kind = int(rng.integers(4))
        shape = tuple(int(s) for s in rng.integers(0, 5, size=int(rng.integers(1, 4))))
        if kind == 0:
            return rng.standard_normal(shape).astype(np.float32)
        if kind == 1:
            return rng.standard_normal(shape)
        if kind == 2:
            return rng.integers(0, 255, shape).astype(np.uint8)
        return rng.integers(-(2**40), 2**40, shape).astype(np.int64)
    if tp is Mask:
        h, w = int(rng.integers(1, 20)), int(rng.integers(1, 20))
        return Mask.from_bool(rng.random((h, w)) < 0.4)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        members = list(tp)
        return members[int(rng.integers(len(members)))]
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return _instance(tp, rng)
    if tp is bool:
        return bool(rng.integers(2))
    if tp is int:
        return int(rng.integers(-(2**62), 2**62))
    if tp is float:
        return _float(rng)
    if tp is str:
        return "".join(rng.choice(list("abcxyz _-/→ü€0123"), size=int(rng.integers(0, 12))))
    if tp is bytes:
        return rng.integers(0, 256, int(rng.integers(0, 16))).astype(np.uint8).tobytes()
    raise TypeError(f"no sampler for {tp!r} ({name})")


def _instance(cls: type, rng: np.random.Generator) -> Any:
    hints = typing.get_type_hints(cls)
    return cls(**{f.name: _value(hints[f.name], rng, f.name) for f in dataclasses.fields(cls)})


def sample_message(cls: type, rng: np.random.Generator, *, frame: int = 0, stamp_ns: int = 0) -> Any:
    """A random valid instance of a message type with the given frame and stamp."""
    if cls is Frame:
        h, w = int(rng.integers(2, 40)), int(rng.integers(2, 40))
        cam = CameraIntrinsics(w, h, _float(rng), _float(rng), _float(rng), _float(rng))
        depth = None if rng.random() < 0.3 else rng.integers(0, 65536, (h, w)).astype(np.uint16)
        gt = None if rng.random() < 0.3 else rng.standard_normal((4, 4))
        return Frame(
            frame, stamp_ns, rng.integers(0, 256, (h, w, 3)).astype(np.uint8), depth, 1000.0, cam, gt
        )
    msg = _instance(cls, rng)
    return dataclasses.replace(msg, frame=frame, stamp_ns=stamp_ns)
