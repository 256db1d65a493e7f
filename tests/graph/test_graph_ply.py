"""The numpy PLY reader: ASCII and binary (both endians), extra properties, faces, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fslam.graph.errors import GraphError
from fslam.graph.ply import read_ply_xyz, write_ply_xyz

PTS = np.array([[0.0, 1.0, 2.0], [0.5, -1.25, 3.0], [1e-3, 2.5, -4.0]])


@pytest.mark.parametrize("binary", [True, False])
def test_round_trip(tmp_path: Path, binary: bool) -> None:
    """Written points read back (float32 precision)."""
    p = write_ply_xyz(tmp_path / "a.ply", PTS, binary=binary)
    assert np.allclose(read_ply_xyz(p), PTS.astype(np.float32))


@pytest.mark.parametrize("endian", ["<", ">"])
def test_binary_with_colours_normals_and_faces(tmp_path: Path, endian: str) -> None:
    """Extra vertex properties are skipped; a face element after the vertices is ignored."""
    fmt = "binary_little_endian" if endian == "<" else "binary_big_endian"
    header = (
        f"ply\nformat {fmt} 1.0\ncomment made by a test\nelement vertex 3\n"
        "property double x\nproperty double y\nproperty double z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty float nx\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
    )
    dt = np.dtype(
        [
            (n, endian + t)
            for n, t in [
                ("x", "f8"),
                ("y", "f8"),
                ("z", "f8"),
                ("r", "u1"),
                ("g", "u1"),
                ("b", "u1"),
                ("nx", "f4"),
            ]
        ]
    )
    rec = np.zeros(3, dtype=dt)
    rec["x"], rec["y"], rec["z"] = PTS.T
    face = np.array([3], dtype="u1").tobytes() + np.array([0, 1, 2], dtype=endian + "i4").tobytes()
    p = tmp_path / "b.ply"
    p.write_bytes(header.encode() + rec.tobytes() + face)
    assert np.array_equal(read_ply_xyz(p), PTS)


def test_ascii_with_extra_columns(tmp_path: Path) -> None:
    """ASCII rows may carry colours; x / y / z can be in any position."""
    p = tmp_path / "c.ply"
    body = "".join(f"7 {x} {y} {z} 255\n" for x, y, z in PTS)
    p.write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty uchar label\nproperty float x\nproperty float y\n"
        "property float z\nproperty uchar alpha\nend_header\n" + body
    )
    assert np.allclose(read_ply_xyz(p), PTS)


def test_errors_name_the_file(tmp_path: Path) -> None:
    """Missing file, not a PLY, no vertex x, truncated body."""
    with pytest.raises(GraphError, match="no such file"):
        read_ply_xyz(tmp_path / "missing.ply")
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"hello")
    with pytest.raises(GraphError, match=r"bad.ply: not a PLY"):
        read_ply_xyz(bad)
    nox = tmp_path / "nox.ply"
    nox.write_bytes(
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float y\nproperty float z\nend_header\n1 2\n"
    )
    with pytest.raises(GraphError, match="no 'x' property"):
        read_ply_xyz(nox)
    short = tmp_path / "short.ply"
    write_ply_xyz(short, PTS)
    short.write_bytes(short.read_bytes()[:-5])
    with pytest.raises(GraphError, match="truncated"):
        read_ply_xyz(short)
