"""Writing meshes as OBJ, PLY (ASCII or binary), STL (ASCII or binary) or OFF bytes, for tests,
exports and the decimated surfaces that batch indexing stores."""

from __future__ import annotations

import struct
from typing import Any

import numpy as np

from service.ingest.sniff import FORMATS
from service.ingest.text import STRING_DTYPE

__all__ = ["mesh_to_bytes"]


def _rows(a: np.ndarray, prefix: str = "") -> list[str]:
    """Rows of a 2-D numeric array as space-separated text (round-trip float repr)."""
    s = a.astype(STRING_DTYPE)
    row = s[:, 0]
    for j in range(1, a.shape[1]):
        row = np.strings.add(np.strings.add(row, " "), s[:, j])
    if prefix:
        row = np.strings.add(prefix, row)
    return row.tolist()


def _as_3d(vertices: Any, faces: Any) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] not in (2, 3):
        raise ValueError(f"vertices must have shape (n, 2) or (n, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] < 3:
        raise ValueError(f"faces must have shape (m, k) with k >= 3, got {f.shape}")
    if v.shape[1] == 2:
        v = np.column_stack([v, np.zeros(v.shape[0])])
    return v, f


def mesh_to_bytes(vertices: Any, faces: Any, fmt: str, *, binary: bool = False) -> bytes:
    """Serialise a polygon mesh (for tests and exports).

    Parameters
    ----------
    vertices : array_like, shape (n, 3) or (n, 2)
        Coordinates (2-D input gets z = 0).
    faces : array_like, shape (m, k), k >= 3
        0-based vertex indices (triangles, or quads etc. for OBJ/PLY/OFF; STL needs k = 3).
    fmt : {"obj", "ply", "stl", "off"}
    binary : bool
        Binary PLY (little-endian) or binary STL instead of ASCII.

    Returns
    -------
    bytes
        ASCII output uses shortest round-trip float representations, so it re-loads exactly;
        binary PLY stores doubles, binary STL float32.

    Examples
    --------
    >>> mesh_to_bytes([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], "off").decode().split()[:3]
    ['OFF', '3', '1']
    """
    v, f = _as_3d(vertices, faces)
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}; expected one of {FORMATS}")
    if binary and fmt not in ("ply", "stl"):
        raise ValueError(f"binary output is available for ply and stl, not {fmt!r}")
    k = f.shape[1]
    if fmt == "obj":
        text = "\n".join(["# phasedna mesh", *_rows(v, "v "), *_rows(f + 1, "f ")])
        return (text + "\n").encode()
    if fmt == "off":
        counted = np.column_stack([np.full(f.shape[0], k), f])
        text = "\n".join(["OFF", f"{v.shape[0]} {f.shape[0]} 0", *_rows(v), *_rows(counted)])
        return (text + "\n").encode()
    if fmt == "ply":
        header = (
            "ply\nformat {} 1.0\ncomment phasedna mesh\n"
            "element vertex {}\nproperty double x\nproperty double y\nproperty double z\n"
            "element face {}\nproperty list uchar int vertex_indices\nend_header\n"
        ).format("binary_little_endian" if binary else "ascii", v.shape[0], f.shape[0])
        if not binary:
            counted = np.column_stack([np.full(f.shape[0], k), f])
            return (header + "\n".join([*_rows(v), *_rows(counted)]) + "\n").encode()
        frec = np.zeros(f.shape[0], dtype=[("n", "u1"), ("i", "<i4", (k,))])
        frec["n"], frec["i"] = k, f
        return header.encode() + v.astype("<f8").tobytes() + frec.tobytes()
    # stl
    if k != 3:
        raise ValueError(f"STL stores triangles only; faces have {k} vertices")
    tri = v[f]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    normal = np.divide(normal, length, out=np.zeros_like(normal), where=length > 0)
    if binary:
        rec = np.zeros(f.shape[0], dtype=[("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
        rec["n"], rec["v"] = normal, tri
        head = b"phasedna binary STL".ljust(80, b" ")
        return head + struct.pack("<I", f.shape[0]) + rec.tobytes()
    n_rows = _rows(normal, "facet normal ")
    c_rows = [_rows(tri[:, c], "vertex ") for c in range(3)]
    blocks = np.strings.add(np.array(n_rows, dtype=STRING_DTYPE), "\nouter loop\n")
    for c in range(3):
        blocks = np.strings.add(
            np.strings.add(blocks, np.array(c_rows[c], dtype=STRING_DTYPE)), "\n"
        )
    blocks = np.strings.add(blocks, "endloop\nendfacet")
    return ("solid phasedna\n" + "\n".join(blocks.tolist()) + "\nendsolid phasedna\n").encode()
