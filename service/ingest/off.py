"""Object File Format: ``OFF`` (also COFF, NOFF, CNOFF), ASCII only; the header's counts must
match the data, so a truncated file is refused instead of loading with fewer faces."""

from __future__ import annotations

import numpy as np

from service.ingest.errors import MeshLoadError, check_caps, invalid
from service.ingest.raw import RawMesh
from service.ingest.sniff import OFF_KEYWORDS
from service.ingest.text import (
    fan_triangulate,
    gather_ragged,
    split_tokens,
    text_lines,
    to_numbers,
    xyz,
)

__all__ = ["parse_off"]


def parse_off(data: bytes, max_vertices: int | None, max_faces: int | None) -> RawMesh:
    """Vertices and fan-triangulated faces of an ASCII OFF file (binary OFF is refused)."""
    lines = text_lines(data.decode("utf-8", errors="replace"), comments=True)
    nonempty = np.strings.str_len(lines) > 0
    lines, lineno = lines[nonempty], np.flatnonzero(nonempty) + 1
    if lines.size == 0:
        raise MeshLoadError("empty_mesh", "the OFF file is empty")
    head = str(lines[0]).split(" ")
    keyword = head[0].upper()
    if keyword not in OFF_KEYWORDS:
        raise invalid(f"the OFF file starts with {head[0]!r}; expected OFF")
    if len(head) > 1 and head[1].upper() == "BINARY":
        raise MeshLoadError(
            "unsupported_format", "binary OFF is not supported; save the mesh as ASCII OFF"
        )
    if len(head) > 1:  # "OFF n_vertices n_faces n_edges" on one line
        counts_tokens, body = head[1:], 1
    else:
        counts_tokens, body = (str(lines[1]).split(" ") if lines.size > 1 else []), 2
    if len(counts_tokens) < 2:
        raise invalid(
            "the OFF header must give the vertex and face counts ('n_vertices n_faces "
            f"n_edges'), got {' '.join(counts_tokens)!r}"
        )
    try:
        nv, nf = int(counts_tokens[0]), int(counts_tokens[1])
    except ValueError:
        raise invalid(
            f"the OFF counts line {' '.join(counts_tokens)!r} does not start with two integers"
        ) from None
    if nv < 0 or nf < 0:
        raise invalid(f"the OFF header declares negative counts ({nv} vertices, {nf} faces)")
    check_caps(nv, nf, max_vertices, max_faces, "the OFF file")
    available = lines.size - body
    if available < nv + nf:
        raise invalid(
            f"the OFF header declares {nv} vertices and {nf} faces, but the file has only "
            f"{available} data lines: the file is truncated"
        )
    v_rows = lines[body : body + nv]
    vertices = xyz(v_rows, lineno[body : body + nv], "OFF")
    if nf == 0:
        return RawMesh(vertices, np.zeros((0, 3), np.int64), nv, 0)
    f_rows = lines[body + nv : body + nv + nf]
    f_lineno = lineno[body + nv : body + nv + nf]
    tokens, counts, starts = split_tokens(f_rows)
    k = to_numbers(tokens[starts], np.int64, "OFF face vertex count", f_lineno)
    bad = (k < 3) | (counts < k + 1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        why = (
            f"declares {int(k[i])} vertices; a face needs at least 3"
            if k[i] < 3
            else f"declares {int(k[i])} vertices but lists {int(counts[i]) - 1} (truncated line?)"
        )
        raise invalid(f"OFF face {i} (line {int(f_lineno[i])}) {why}")
    check_caps(nv, int((k - 2).sum()), None, max_faces, "the OFF file (triangulated)")
    idx = to_numbers(
        tokens[gather_ragged(starts + 1, k)], np.int64, "OFF face data", np.repeat(f_lineno, k)
    )
    return RawMesh(vertices, fan_triangulate(idx, k), nv, nf)
