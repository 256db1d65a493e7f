"""A small PLY reader for vertex positions (ASCII and binary, little or big endian), numpy only.

Only the ``vertex`` element's ``x``, ``y``, ``z`` are returned; other vertex properties (colours, normals)
are skipped. Elements after ``vertex`` (faces) are ignored. In a binary file, an element before ``vertex``
must have fixed-size properties (no lists), since its records are skipped by size.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fslam.graph.errors import GraphError

__all__ = ["read_ply_xyz", "write_ply_xyz"]

_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}


@dataclass(frozen=True)
class _Property:
    name: str
    dtype: str
    list_count: str | None = None
    list_item: str | None = None


@dataclass(frozen=True)
class _Element:
    name: str
    count: int
    properties: tuple[_Property, ...]


def _parse_header(data: bytes, path: Path) -> tuple[str, list[_Element], int]:
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise GraphError(f"{path}: not a PLY file (no 'ply' magic or no 'end_header')")
    nl = data.find(b"\n", end)
    body_start = len(data) if nl < 0 else nl + 1
    lines = data[:end].decode("ascii", errors="replace").splitlines()
    fmt = ""
    elements: list[_Element] = []
    props: list[_Property] = []
    current: tuple[str, int] | None = None
    for raw in lines[1:]:
        words = raw.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format":
            if len(words) < 2:
                raise GraphError(f"{path}: malformed format line {raw!r}")
            fmt = words[1]
        elif words[0] == "element":
            if current is not None:
                elements.append(_Element(current[0], current[1], tuple(props)))
            if len(words) != 3 or not words[2].isdigit():
                raise GraphError(f"{path}: malformed element line {raw!r}")
            current = (words[1], int(words[2]))
            props = []
        elif words[0] == "property":
            if current is None:
                raise GraphError(f"{path}: property before any element: {raw!r}")
            if len(words) == 5 and words[1] == "list":
                if words[2] not in _TYPES or words[3] not in _TYPES:
                    raise GraphError(f"{path}: unknown list property types in {raw!r}")
                props.append(_Property(words[4], "", _TYPES[words[2]], _TYPES[words[3]]))
            elif len(words) == 3 and words[1] in _TYPES:
                props.append(_Property(words[2], _TYPES[words[1]]))
            else:
                raise GraphError(f"{path}: unsupported property line {raw!r}")
    if current is not None:
        elements.append(_Element(current[0], current[1], tuple(props)))
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise GraphError(f"{path}: unsupported PLY format {fmt!r}")
    return fmt, elements, body_start


def read_ply_xyz(path: str | Path) -> np.ndarray:
    """Read the vertex positions of a PLY file as an N×3 float64 array.

    Raises:
        GraphError: Not a PLY file, no ``vertex`` element, no x/y/z properties, or a truncated body.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise GraphError(f"{p}: no such file") from None
    fmt, elements, offset = _parse_header(data, p)
    names = [e.name for e in elements]
    if "vertex" not in names:
        raise GraphError(f"{p}: no 'vertex' element")
    v_idx = names.index("vertex")
    vertex = elements[v_idx]
    pnames = [q.name for q in vertex.properties]
    for axis in ("x", "y", "z"):
        if axis not in pnames:
            raise GraphError(f"{p}: vertex element has no '{axis}' property")
    if any(q.list_count is not None for q in vertex.properties):
        raise GraphError(f"{p}: list properties on 'vertex' are not supported")
    if fmt == "ascii":
        lines = data[offset:].decode("ascii", errors="replace").splitlines()
        skip = 0
        for e in elements[:v_idx]:
            skip += e.count
        rows = [ln for ln in lines if ln.strip()][skip : skip + vertex.count]
        if len(rows) < vertex.count:
            raise GraphError(f"{p}: expected {vertex.count} vertices, found {len(rows)}")
        cols = [pnames.index(a) for a in ("x", "y", "z")]
        try:
            table = np.array([[float(w) for w in r.split()[: len(pnames)]] for r in rows], dtype=np.float64)
        except ValueError:
            raise GraphError(f"{p}: malformed ASCII vertex row") from None
        if table.size == 0:
            return np.zeros((0, 3))
        if table.shape[1] != len(pnames):
            raise GraphError(f"{p}: vertex rows have {table.shape[1]} values, header declares {len(pnames)}")
        return np.ascontiguousarray(table[:, cols])
    endian = "<" if fmt == "binary_little_endian" else ">"
    for e in elements[:v_idx]:
        if any(q.list_count is not None for q in e.properties):
            raise GraphError(f"{p}: binary element '{e.name}' with list properties precedes 'vertex'")
        offset += e.count * int(sum(np.dtype(q.dtype).itemsize for q in e.properties))
    dtype = np.dtype([(q.name, endian + q.dtype) for q in vertex.properties])
    need = vertex.count * dtype.itemsize
    if offset + need > len(data):
        raise GraphError(f"{p}: truncated: {vertex.count} vertices need {need} bytes after the header")
    rec = np.frombuffer(data, dtype=dtype, count=vertex.count, offset=offset)
    return np.stack([rec["x"], rec["y"], rec["z"]], axis=1).astype(np.float64)


def write_ply_xyz(path: str | Path, points: np.ndarray, *, binary: bool = True) -> Path:
    """Write N×3 points as a PLY file with float32 x, y, z (binary little endian or ASCII)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    p = Path(path)
    fmt = "binary_little_endian" if binary else "ascii"
    header = (
        f"ply\nformat {fmt} 1.0\nelement vertex {pts.shape[0]}\n"
        "property float x\nproperty float y\nproperty float z\nend_header\n"
    )
    if binary:
        p.write_bytes(header.encode("ascii") + pts.astype("<f4").tobytes())
    else:
        body = "".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in pts.astype(np.float32).tolist())
        p.write_text(header + body, encoding="ascii")
    return p
