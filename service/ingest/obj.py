"""Wavefront OBJ: ``v`` and ``f`` lines, strict about indices.

Relative (negative) indices count back from the latest vertex defined before the face (trimesh
resolves them against the end of the file), index 0 is refused, and ``mtllib``/``usemtl`` lines
are ignored, never opened.
"""

from __future__ import annotations

import re

import numpy as np

from service.ingest.errors import check_caps, invalid
from service.ingest.raw import RawMesh
from service.ingest.text import (
    STRING_DTYPE,
    fan_triangulate,
    split_tokens,
    text_lines,
    to_numbers,
    xyz,
)

__all__ = ["parse_obj"]


def parse_obj(data: bytes, max_vertices: int | None, max_faces: int | None) -> RawMesh:
    """Vertices and fan-triangulated faces of an OBJ file; refuses bad indices with their line."""
    # cheap lower bounds first, so that a file of a million tiny face lines is refused early
    check_caps(data.count(b"\nv "), data.count(b"\nf "), max_vertices, max_faces, "the OBJ file")
    text = data.decode("utf-8", errors="replace").replace("\\\r\n", " ").replace("\\\n", " ")
    lines = text_lines(text, comments=True)
    is_v = np.strings.startswith(lines, "v ")
    is_f = np.strings.startswith(lines, "f ")
    n_v, n_f = int(is_v.sum()), int(is_f.sum())
    check_caps(n_v, n_f, max_vertices, max_faces, "the OBJ file")
    v_lines = np.flatnonzero(is_v)
    f_lines = np.flatnonzero(is_f)
    vertices = xyz(np.strings.slice(lines[is_v], 2, None), v_lines + 1, "OBJ")
    if n_f == 0:
        return RawMesh(vertices, np.zeros((0, 3), np.int64), n_v, 0)

    face_text = np.strings.slice(lines[is_f], 2, None)
    # keep only the vertex index of "v/vt/vn" corners
    face_text = np.array(
        re.sub(r"/[^ \n]*", "", "\n".join(face_text.tolist())).split("\n"), dtype=STRING_DTYPE
    )
    tokens, counts, _ = split_tokens(face_text)
    short = counts < 3
    if short.any():
        i = int(np.flatnonzero(short)[0])
        raise invalid(
            f"OBJ face on line {int(f_lines[i]) + 1} has {int(counts[i])} vertices; "
            "a face needs at least 3"
        )
    check_caps(n_v, int((counts - 2).sum()), None, max_faces, "the OBJ file (triangulated)")
    token_line = np.repeat(f_lines, counts)
    idx = to_numbers(tokens, np.int64, "OBJ face data", token_line + 1)
    # vertices defined before each face line: relative (negative) indices count back from there
    defined_before = np.cumsum(is_v)[token_line]
    resolved = np.where(idx > 0, idx - 1, defined_before + idx)
    zero = idx == 0
    if zero.any():
        k = int(np.flatnonzero(zero)[0])
        raise invalid(
            f"OBJ face on line {int(token_line[k]) + 1} uses vertex index 0; OBJ indices start "
            "at 1 (negative indices count back from the latest vertex)"
        )
    below = resolved < 0
    if below.any():
        k = int(np.flatnonzero(below)[0])
        raise invalid(
            f"OBJ face on line {int(token_line[k]) + 1} uses relative index {int(idx[k])}, but only "
            f"{int(defined_before[k])} vertices are defined before it"
        )
    above = resolved >= n_v
    if above.any():
        k = int(np.flatnonzero(above)[0])
        raise invalid(
            f"OBJ face on line {int(token_line[k]) + 1} references vertex {int(idx[k])}, but the "
            f"file defines {n_v} vertices (valid indices 1..{n_v})"
        )
    return RawMesh(vertices, fan_triangulate(resolved, counts), n_v, n_f)
