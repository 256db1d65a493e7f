"""Exact encode/decode of message dataclasses as protobuf, with schemas generated from the dataclasses.

Every message type is a frozen dataclass. Its protobuf schema is derived from the field annotations,
field numbers follow declaration order (so a new field is only ever appended, with a version bump),
and the schema travels inside the log as a ``FileDescriptorSet``. Protobuf is used rather than JSON
because rerun and Foxglove turn protobuf channels into queryable fields, while JSON stays an opaque
blob there.

Type mapping:

=========================  =====================================================
dataclass annotation        protobuf
=========================  =====================================================
``int``                     ``sint64``
``float``                   ``double`` (bit exact)
``bool`` / ``str`` / ``bytes``  ``bool`` / ``string`` / ``bytes``
``str`` Enum                ``string`` (the member value; robust to reordering)
``numpy.ndarray``           ``fslam.Array`` {dtype, shape, little-endian data}
compact ``numpy.ndarray``   ``fslam.CompactArray`` (fields in ``compact_fields``, below)
nested dataclass            its own message ``fslam.<Name>``
``tuple[X, ...]``           ``repeated X``
``tuple[float, float, float]``  ``repeated double`` (length checked on decode)
``X | None``                proto3 ``optional`` / message presence
=========================  =====================================================

Fields named in the class attribute ``compact_fields`` (a tuple of field names) are stored compactly.
A ``bytes`` field (the bit-packed detection masks) keeps its field number, left empty, and is
written zstd-compressed in an extra field ``<name>_zstd`` numbered after every declared field; a
decoder reads the extra field when it is set and the original one otherwise (an older schema
version). An array field (the label images of the ground-truth masks) is written as ``fslam.CompactArray``: the fields of ``fslam.Array`` (same numbers, so an ``Array``
written by an older schema version parses as a raw ``CompactArray``) plus ``stored_dtype`` (integer
arrays are stored as the smallest unsigned dtype that holds them, when they have no negative values)
and ``codec`` (``zstd``, or empty for raw data). Decoding gives back the declared dtype, shape and
bytes exactly.
"""

from __future__ import annotations

import dataclasses
import enum
import operator
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from fslam.msgs.errors import MessageError

__all__ = ["MessageCodec", "codec_for", "file_descriptor_set"]

_PACKAGE = "fslam"
_ARRAY_NAME = "Array"
_COMPACT_NAME = "CompactArray"

_ZSTD_LEVEL = 3
_MAX_COMPACT_BYTES = 1 << 31  # a sanity bound on a compact bytes field's declared size

_FDP = descriptor_pb2.FieldDescriptorProto
_SCALARS: dict[type, int] = {
    int: _FDP.TYPE_SINT64,
    float: _FDP.TYPE_DOUBLE,
    bool: _FDP.TYPE_BOOL,
    str: _FDP.TYPE_STRING,
    bytes: _FDP.TYPE_BYTES,
}


class _Kind(enum.Enum):
    SCALAR = "scalar"
    ENUM = "enum"
    ARRAY = "array"
    MESSAGE = "message"


@dataclass(frozen=True)
class _FieldPlan:
    name: str
    number: int
    kind: _Kind
    repeated: bool
    optional: bool
    py_type: Any  # scalar type, enum class, or dataclass type
    fixed_len: int | None  # for fixed-size tuples
    compact: bool = False  # an array stored as fslam.CompactArray, or bytes stored zstd-compressed


def _unwrap_optional(tp: Any) -> tuple[Any, bool]:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) != 1:
            raise MessageError(f"unsupported union annotation {tp!r}")
        return args[0], True
    return tp, False


def _classify(tp: Any, where: str) -> tuple[_Kind, Any]:
    if tp is np.ndarray or typing.get_origin(tp) is np.ndarray:
        return _Kind.ARRAY, np.ndarray
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return _Kind.ENUM, tp
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return _Kind.MESSAGE, tp
    if tp in _SCALARS:
        return _Kind.SCALAR, tp
    raise MessageError(f"{where}: unsupported field type {tp!r}")


def _plan_fields(cls: type) -> list[_FieldPlan]:
    hints = typing.get_type_hints(cls)
    plans: list[_FieldPlan] = []
    compact_fields = set(getattr(cls, "compact_fields", ()))
    unknown = compact_fields - {f.name for f in dataclasses.fields(cls)}
    if unknown:
        raise MessageError(f"{cls.__name__}.compact_fields names no field {sorted(unknown)[0]!r}")
    for number, f in enumerate(dataclasses.fields(cls), start=1):
        where = f"{cls.__name__}.{f.name}"
        tp, optional = _unwrap_optional(hints[f.name])
        repeated = False
        fixed_len: int | None = None
        if typing.get_origin(tp) is tuple:
            args = typing.get_args(tp)
            if len(args) == 2 and args[1] is Ellipsis:
                tp = args[0]
            elif args and all(a == args[0] for a in args):
                fixed_len = len(args)
                tp = args[0]
            else:
                raise MessageError(f"{where}: tuples must be tuple[X, ...] or tuple[X, X, X]")
            repeated = True
            if optional:
                raise MessageError(f"{where}: an optional tuple is not supported; use an empty tuple")
        kind, py_type = _classify(tp, where)
        compact = f.name in compact_fields
        plain_bytes = kind is _Kind.SCALAR and py_type is bytes and not repeated and not optional
        if compact and kind is not _Kind.ARRAY and not plain_bytes:
            raise MessageError(f"{where}: only numpy array and (non-optional) bytes fields can be compact")
        plans.append(_FieldPlan(f.name, number, kind, repeated, optional, py_type, fixed_len, compact))
    return plans


def _compact_bytes_fields(plans: list[_FieldPlan]) -> list[tuple[str, int]]:
    """(wire name, number) of the zstd field of every compact bytes field, after the declared ones."""
    names = [p.name for p in plans if p.compact and p.kind is _Kind.SCALAR]
    return [(f"{n}_zstd", len(plans) + i + 1) for i, n in enumerate(names)]


def _array_file() -> descriptor_pb2.FileDescriptorProto:
    fdp = descriptor_pb2.FileDescriptorProto(name="fslam/Array.proto", package=_PACKAGE, syntax="proto3")
    msg = fdp.message_type.add(name=_ARRAY_NAME)
    msg.field.add(name="dtype", number=1, type=_FDP.TYPE_STRING, label=_FDP.LABEL_OPTIONAL)
    msg.field.add(name="shape", number=2, type=_FDP.TYPE_UINT32, label=_FDP.LABEL_REPEATED)
    msg.field.add(name="data", number=3, type=_FDP.TYPE_BYTES, label=_FDP.LABEL_OPTIONAL)
    return fdp


def _compact_file() -> descriptor_pb2.FileDescriptorProto:
    fdp = descriptor_pb2.FileDescriptorProto(
        name=f"fslam/{_COMPACT_NAME}.proto", package=_PACKAGE, syntax="proto3"
    )
    msg = fdp.message_type.add(name=_COMPACT_NAME)
    msg.field.add(name="dtype", number=1, type=_FDP.TYPE_STRING, label=_FDP.LABEL_OPTIONAL)
    msg.field.add(name="shape", number=2, type=_FDP.TYPE_UINT32, label=_FDP.LABEL_REPEATED)
    msg.field.add(name="data", number=3, type=_FDP.TYPE_BYTES, label=_FDP.LABEL_OPTIONAL)
    msg.field.add(name="stored_dtype", number=4, type=_FDP.TYPE_STRING, label=_FDP.LABEL_OPTIONAL)
    msg.field.add(name="codec", number=5, type=_FDP.TYPE_STRING, label=_FDP.LABEL_OPTIONAL)
    return fdp


def _file_name(cls: type) -> str:
    return f"fslam/{cls.__name__}.proto"


class _Registry:
    """Builds one .proto file per dataclass type in a private descriptor pool."""

    def __init__(self) -> None:
        self.pool = descriptor_pool.DescriptorPool()
        self.files: dict[str, descriptor_pb2.FileDescriptorProto] = {}
        self.deps: dict[str, list[str]] = {}
        self.codecs: dict[type, MessageCodec] = {}
        array = _array_file()
        self.pool.Add(array)
        self.files[array.name] = array
        self.deps[array.name] = []
        self.array_cls = message_factory.GetMessageClass(
            self.pool.FindMessageTypeByName(f"{_PACKAGE}.{_ARRAY_NAME}")
        )
        compact = _compact_file()
        self.pool.Add(compact)
        self.files[compact.name] = compact
        self.deps[compact.name] = []
        self._names: dict[str, type] = {_ARRAY_NAME: np.ndarray, _COMPACT_NAME: np.ndarray}

    def file_for(self, cls: type) -> str:
        name = _file_name(cls)
        if name in self.files:
            if self._names.get(cls.__name__) is not cls:
                raise MessageError(f"two message types are named {cls.__name__}")
            return name
        if cls.__name__ in self._names:
            raise MessageError(f"two message types are named {cls.__name__}")
        self._names[cls.__name__] = cls
        plans = _plan_fields(cls)
        fdp = descriptor_pb2.FileDescriptorProto(name=name, package=_PACKAGE, syntax="proto3")
        msg = fdp.message_type.add(name=cls.__name__)
        deps: list[str] = []
        for p in plans:
            fd = msg.field.add(name=p.name, number=p.number)
            fd.label = _FDP.LABEL_REPEATED if p.repeated else _FDP.LABEL_OPTIONAL
            if p.kind is _Kind.SCALAR:
                fd.type = _SCALARS[p.py_type]
            elif p.kind is _Kind.ENUM:
                fd.type = _FDP.TYPE_STRING
            elif p.kind is _Kind.ARRAY:
                array_name = _COMPACT_NAME if p.compact else _ARRAY_NAME
                fd.type = _FDP.TYPE_MESSAGE
                fd.type_name = f".{_PACKAGE}.{array_name}"
                deps.append(f"fslam/{array_name}.proto")
            else:
                dep = self.file_for(p.py_type)
                fd.type = _FDP.TYPE_MESSAGE
                fd.type_name = f".{_PACKAGE}.{p.py_type.__name__}"
                deps.append(dep)
            if p.optional and p.kind in (_Kind.SCALAR, _Kind.ENUM):
                fd.proto3_optional = True
                fd.oneof_index = len(msg.oneof_decl)
                msg.oneof_decl.add(name=f"_{p.name}")
        for wire_name, number in _compact_bytes_fields(plans):
            msg.field.add(name=wire_name, number=number, type=_FDP.TYPE_BYTES, label=_FDP.LABEL_OPTIONAL)
        unique_deps = sorted(set(deps))
        fdp.dependency.extend(unique_deps)
        self.pool.Add(fdp)
        self.files[name] = fdp
        self.deps[name] = unique_deps
        return name

    def closure(self, name: str) -> list[descriptor_pb2.FileDescriptorProto]:
        seen: dict[str, None] = {}

        def visit(n: str) -> None:
            if n in seen:
                return
            for d in self.deps[n]:
                visit(d)
            seen[n] = None

        visit(name)
        return [self.files[n] for n in seen]


_REGISTRY = _Registry()


class MessageCodec:
    """Exact protobuf encoder/decoder for one message dataclass type.

    The per-type fill and read functions are generated as straight-line Python (as ``dataclasses``
    itself does for ``__init__``), which makes replay decoding several times faster than walking
    the field plans at run time.
    """

    def __init__(self, cls: type) -> None:
        self.cls = cls
        self.file_name = _REGISTRY.file_for(cls)
        self.full_name = f"{_PACKAGE}.{cls.__name__}"
        descriptor = _REGISTRY.pool.FindMessageTypeByName(self.full_name)
        self.pb_cls = message_factory.GetMessageClass(descriptor)
        self._plans = _plan_fields(cls)
        for p in self._plans:
            if p.kind is _Kind.MESSAGE:
                codec_for(p.py_type)  # nested codecs first (message types form a DAG)
        self._fill, self._read = _generate(cls, self._plans)

    def to_pb(self, obj: Any) -> Any:
        """The protobuf message of ``obj``."""
        if type(obj) is not self.cls:
            raise MessageError(f"expected {self.cls.__name__}, got {type(obj).__name__}")
        pb = self.pb_cls()
        try:
            self._fill(pb, obj)
        except MessageError:
            raise
        except (TypeError, ValueError, AttributeError) as exc:
            raise MessageError(f"cannot encode {self.cls.__name__}: {exc}") from None
        return pb

    def encode(self, obj: Any) -> bytes:
        """Serialise ``obj`` (deterministic bytes)."""
        return self.to_pb(obj).SerializeToString(deterministic=True)

    def from_pb(self, pb: Any) -> Any:
        """Build the dataclass from a protobuf message of this type."""
        return self._read(pb)

    def decode(self, data: bytes) -> Any:
        """Parse bytes written by :meth:`encode` (or by an older schema version of this type)."""
        pb = self.pb_cls()
        try:
            pb.ParseFromString(data)
        except Exception as exc:  # protobuf raises DecodeError or others depending on backend
            raise MessageError(f"cannot parse {self.full_name}: {exc}") from None
        try:
            return self._read(pb)
        except KeyError as exc:
            raise MessageError(f"{self.full_name}: unknown enum value {exc}") from None

    def schema_data(self) -> bytes:
        """The ``FileDescriptorSet`` of this type and its dependencies (the MCAP schema data)."""
        return file_descriptor_set(self.cls).SerializeToString(deterministic=True)


def file_descriptor_set(cls: type) -> descriptor_pb2.FileDescriptorSet:
    """The ``FileDescriptorSet`` describing ``cls`` and every type it references."""
    name = _REGISTRY.file_for(cls)
    fds = descriptor_pb2.FileDescriptorSet()
    fds.file.extend(_REGISTRY.closure(name))
    return fds


def _array_header(sub: Any, a: Any) -> np.dtype:
    """Check an array for encoding, write its dtype and shape into ``sub``; its little-endian dtype."""
    if not isinstance(a, np.ndarray):
        raise MessageError(f"expected a numpy array, got {type(a).__name__}")
    if a.dtype.hasobject:
        raise MessageError("object arrays cannot be encoded")
    dt = a.dtype.newbyteorder("<") if a.dtype.byteorder == ">" else a.dtype
    sub.dtype = dt.str
    sub.shape.extend(a.shape)
    return dt


def _array_to_pb(sub: Any, a: np.ndarray) -> None:
    dt = _array_header(sub, a)
    sub.data = np.ascontiguousarray(a, dtype=dt).tobytes()


def _array_from_pb(sub: Any) -> np.ndarray:
    dt = np.dtype(sub.dtype)
    arr = np.frombuffer(sub.data, dtype=dt)
    return arr.reshape(tuple(sub.shape))


def _narrow_dtype(a: np.ndarray) -> np.dtype | None:
    """The smallest unsigned dtype holding every value of an integer array, if narrower than its own."""
    if a.dtype.kind not in "iu" or a.size == 0:
        return None
    lo, hi = int(a.min()), int(a.max())
    if lo < 0:
        return None
    for dt in (np.dtype("|u1"), np.dtype("<u2"), np.dtype("<u4")):
        if hi <= np.iinfo(dt).max:
            return dt if dt.itemsize < a.dtype.itemsize else None
    return None


def _compact_to_pb(sub: Any, a: np.ndarray) -> None:
    import zstandard

    dt = _array_header(sub, a)
    stored = _narrow_dtype(a)
    raw = np.ascontiguousarray(a, dtype=dt if stored is None else stored).tobytes()
    if stored is not None:
        sub.stored_dtype = stored.str
    if raw:
        sub.codec = "zstd"
        sub.data = zstandard.ZstdCompressor(level=_ZSTD_LEVEL, write_content_size=True).compress(raw)


def _compact_from_pb(sub: Any) -> np.ndarray:
    dt = np.dtype(sub.dtype)
    shape = tuple(sub.shape)
    stored = np.dtype(sub.stored_dtype) if sub.stored_dtype else dt
    data = sub.data
    if sub.codec == "zstd":
        import zstandard

        n = int(np.prod(shape, dtype=np.int64)) * stored.itemsize
        try:
            data = zstandard.ZstdDecompressor().decompress(data, max_output_size=n)
        except zstandard.ZstdError as exc:
            raise MessageError(f"compact array: {exc}") from None
        if len(data) != n:
            raise MessageError(f"compact array: {len(data)} bytes decompressed, {n} expected")
    elif sub.codec:
        raise MessageError(f"compact array: unknown codec {sub.codec!r}")
    arr = np.frombuffer(data, dtype=stored)
    if stored != dt:
        arr = arr.astype(dt)
        arr.flags.writeable = False  # like every other decoded array
    return arr.reshape(shape)


def _zstd_bytes(v: Any) -> bytes:
    if not isinstance(v, bytes):
        raise TypeError(f"expected bytes, got {type(v).__name__}")
    if not v:
        return b""
    import zstandard

    return zstandard.ZstdCompressor(level=_ZSTD_LEVEL, write_content_size=True).compress(v)


def _unzstd_bytes(data: bytes, where: str) -> bytes:
    import zstandard

    try:
        params = zstandard.get_frame_parameters(data)
        if params.content_size <= 0 or params.content_size > _MAX_COMPACT_BYTES:
            raise MessageError(f"{where}: compressed bytes declare no usable size ({params.content_size})")
        return zstandard.ZstdDecompressor().decompress(data)
    except zstandard.ZstdError as exc:
        raise MessageError(f"{where}: {exc}") from None


def _as_bool(v: Any) -> bool:
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    raise TypeError(f"expected a bool, got {type(v).__name__}")


def _generate(cls: type, plans: list[_FieldPlan]) -> tuple[Callable[[Any, Any], None], Callable[[Any], Any]]:
    """Generate the fill (dataclass → protobuf) and read (protobuf → dataclass) functions of a type."""
    ns: dict[str, Any] = {
        "_cls": cls,
        "_new": object.__new__,
        "_index": operator.index,
        "_bool": _as_bool,
        "_arr_fill": _array_to_pb,
        "_arr": _array_from_pb,
        "_carr_fill": _compact_to_pb,
        "_carr": _compact_from_pb,
        "_zb": _zstd_bytes,
        "_unzb": _unzstd_bytes,
        "MessageError": MessageError,
    }
    fill = ["def fill(pb, o):"]
    read = ["def read(pb):", "    o = _new(_cls)", "    d = o.__dict__"]
    for p in plans:
        n = p.name
        where = f"{cls.__name__}.{n}"
        fill.append(f"    v = o.{n}")
        if p.kind is _Kind.ENUM:
            ns[f"E_{n}"] = {m.value: m for m in p.py_type}
        if p.kind is _Kind.MESSAGE:
            sub = codec_for(p.py_type)
            ns[f"F_{n}"] = sub._fill
            ns[f"R_{n}"] = sub._read
        if p.repeated:
            if p.fixed_len is not None:
                fill.append(f"    if len(v) != {p.fixed_len}:")
                fill.append(
                    f"        raise MessageError('{where} needs {p.fixed_len} values, got %d' % len(v))"
                )
            if p.kind is _Kind.SCALAR:
                conv = {float: "float(x)", int: "_index(x)", bool: "_bool(x)"}.get(p.py_type)
                fill.append(
                    f"    pb.{n}.extend(v)" if conv is None else f"    pb.{n}.extend([{conv} for x in v])"
                )
                read.append(f"    t = tuple(pb.{n})")
                if p.fixed_len is not None:
                    read.append(f"    if len(t) != {p.fixed_len}:")
                    read.append(
                        f"        raise MessageError('{where} needs {p.fixed_len} values, got %d' % len(t))"
                    )
                read.append(f"    d['{n}'] = t")
            elif p.kind is _Kind.ENUM:
                fill.append(f"    pb.{n}.extend([x.value for x in v])")
                read.append(f"    d['{n}'] = tuple([E_{n}[x] for x in pb.{n}])")
            elif p.kind is _Kind.ARRAY:
                pre = "_carr" if p.compact else "_arr"
                fill.append(f"    add = pb.{n}.add")
                fill.append("    for x in v:")
                fill.append(f"        {pre}_fill(add(), x)")
                read.append(f"    d['{n}'] = tuple([{pre}(x) for x in pb.{n}])")
            else:
                fill.append(f"    add = pb.{n}.add")
                fill.append("    for x in v:")
                fill.append(f"        F_{n}(add(), x)")
                read.append(f"    d['{n}'] = tuple([R_{n}(x) for x in pb.{n}])")
            continue
        if p.kind is _Kind.SCALAR and p.compact:
            fill.append(f"    pb.{n}_zstd = _zb(v)")
            read.append(f"    z = pb.{n}_zstd")
            read.append(f"    d['{n}'] = _unzb(z, '{where}') if z else pb.{n}")
            continue
        if p.kind is _Kind.SCALAR:
            conv = {float: "float(v)", int: "_index(v)", bool: "_bool(v)"}.get(p.py_type, "v")
            if p.optional:
                fill.append("    if v is not None:")
                fill.append(f"        pb.{n} = {conv}")
                read.append(f"    d['{n}'] = pb.{n} if pb.HasField('{n}') else None")
            else:
                fill.append("    if v is None:")
                fill.append(f"        raise MessageError('{where} is None but not optional')")
                fill.append(f"    pb.{n} = {conv}")
                read.append(f"    d['{n}'] = pb.{n}")
            continue
        if p.kind is _Kind.ENUM:
            if p.optional:
                fill.append("    if v is not None:")
                fill.append(f"        pb.{n} = v.value")
                read.append(f"    d['{n}'] = E_{n}[pb.{n}] if pb.HasField('{n}') else None")
            else:
                fill.append(f"    pb.{n} = v.value")
                read.append(f"    d['{n}'] = E_{n}[pb.{n}]")
            continue
        if p.kind is _Kind.ARRAY:
            pre = "_carr" if p.compact else "_arr"
            call_fill, call_read = f"{pre}_fill(pb.{n}, v)", f"{pre}(pb.{n})"
        else:
            call_fill, call_read = f"s = pb.{n}; s.SetInParent(); F_{n}(s, v)", f"R_{n}(pb.{n})"
        fill.append("    if v is not None:")
        fill.append(f"        {call_fill}")
        if not p.optional:
            fill.append("    else:")
            fill.append(f"        raise MessageError('{where} is None but not optional')")
            read.append(f"    if not pb.HasField('{n}'):")
            read.append(f"        raise MessageError('{where} is missing')")
            read.append(f"    d['{n}'] = {call_read}")
        else:
            read.append(f"    d['{n}'] = {call_read} if pb.HasField('{n}') else None")
    if len(fill) == 1:
        fill.append("    pass")
    read.append("    return o")
    exec("\n".join(fill), ns)
    exec("\n".join(read), ns)
    return ns["fill"], ns["read"]


def codec_for(cls: type) -> MessageCodec:
    """The (cached) codec of a message dataclass type."""
    codec = _REGISTRY.codecs.get(cls)
    if codec is None:
        codec = MessageCodec(cls)
        _REGISTRY.codecs[cls] = codec
    return codec
