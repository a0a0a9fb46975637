"""Polygon File Format: the header is parsed and checked against the byte size here; ASCII data
goes through the strict tokenizer, binary data (little or big endian) through the structured
reader below: every element and property the header declares, any number of list properties per
element, polygons of mixed sizes. Nothing the file names (a ``TextureFile``) is ever opened."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from service.ingest.errors import MeshLoadError, check_caps, invalid
from service.ingest.raw import RawMesh
from service.ingest.sniff import PLY_HEADER_LIMIT
from service.ingest.text import fan_triangulate, gather_ragged, split_tokens, text_lines, to_numbers

__all__ = ["parse_ply"]

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "int64": "i8", "uint64": "u8",
    "float": "f4", "float32": "f4", "float16": "f2", "double": "f8", "float64": "f8",
}  # fmt: skip
_FACE_LISTS = ("vertex_indices", "vertex_index")


@dataclass(frozen=True)
class _PlyProperty:
    name: str
    dtype: str  # value type
    count_dtype: str | None  # list length type, None for a scalar


@dataclass(frozen=True)
class _PlyElement:
    name: str
    count: int
    properties: tuple[_PlyProperty, ...]

    def min_record_bytes(self, ascii_: bool) -> int:
        """Lower bound of the bytes one record needs (face lists assumed to be triangles)."""
        total = 0
        for p in self.properties:
            items = 3 if (p.count_dtype and p.name in _FACE_LISTS) else 0
            if ascii_:
                total += 2 * (1 + items if p.count_dtype else 1)
            elif p.count_dtype:
                total += np.dtype(p.count_dtype).itemsize + items * np.dtype(p.dtype).itemsize
            else:
                total += np.dtype(p.dtype).itemsize
        return total


def _parse_ply_header(data: bytes) -> tuple[str, list[_PlyElement], int]:
    """(encoding, elements, offset of the data section)."""
    end = re.search(rb"(?m)^end_header[ \t]*\r?\n?", data[:PLY_HEADER_LIMIT])
    if end is None:
        raise invalid(
            f"the PLY header has no 'end_header' line within the first {PLY_HEADER_LIMIT} bytes "
            "(truncated or not a PLY file)"
        )
    try:
        header = data[: end.start()].decode("ascii")
    except UnicodeDecodeError:
        raise invalid("the PLY header contains non-ASCII bytes") from None
    encoding = None
    elements: list[_PlyElement] = []
    current: tuple[str, int, list[_PlyProperty]] | None = None
    for raw in header.splitlines()[1:]:
        words = raw.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format":
            if len(words) < 2 or words[1] not in (
                "ascii", "binary_little_endian", "binary_big_endian"
            ):  # fmt: skip
                raise invalid(f"unknown PLY format line {raw.strip()!r}")
            encoding = words[1]
        elif words[0] == "element":
            if current is not None:
                elements.append(_PlyElement(current[0], current[1], tuple(current[2])))
            if len(words) != 3 or not re.fullmatch(r"\d{1,18}", words[2]):
                raise invalid(f"malformed PLY element line {raw.strip()!r}")
            current = (words[1], int(words[2]), [])
        elif words[0] == "property":
            if current is None:
                raise invalid(f"PLY property {raw.strip()!r} comes before any element")
            if len(words) == 3 and words[1] in _PLY_TYPES:
                current[2].append(_PlyProperty(words[2], _PLY_TYPES[words[1]], None))
            elif (
                len(words) == 5
                and words[1] == "list"
                and words[2] in _PLY_TYPES
                and words[3] in _PLY_TYPES
                and _PLY_TYPES[words[2]][0] in "iu"
            ):
                current[2].append(
                    _PlyProperty(words[4], _PLY_TYPES[words[3]], _PLY_TYPES[words[2]])
                )
            else:
                raise invalid(f"malformed PLY property line {raw.strip()!r}")
        else:
            raise invalid(f"unexpected PLY header line {raw.strip()!r}")
    if current is not None:
        elements.append(_PlyElement(current[0], current[1], tuple(current[2])))
    if encoding is None:
        raise invalid("the PLY header has no 'format' line")
    return encoding, elements, end.end()


def _ply_ascii_element(
    lines: np.ndarray, element: _PlyElement, first_line: int, want: tuple[str, ...]
) -> dict[str, Any]:
    """Values of the wanted properties of one ASCII PLY element (one record per line).

    Scalars come back as (count,) StringDType token arrays, lists as (flat tokens, lengths).
    """
    tokens, counts, starts = split_tokens(lines)
    ends = starts + counts
    off = starts.copy()
    out: dict[str, Any] = {}
    data_line = first_line + 1 + np.arange(lines.size)

    def fail(bad: np.ndarray) -> MeshLoadError:
        i = int(np.flatnonzero(bad)[0])
        return invalid(
            f"PLY {element.name} record {i} (data line {first_line + i + 1}) has "
            f"{int(counts[i])} values, which does not match the properties declared in the "
            "header (truncated or malformed line)"
        )

    for p in element.properties:
        if (off >= ends).any():
            raise fail(off >= ends)
        if p.count_dtype is None:
            if p.name in want:
                out[p.name] = (tokens[off], data_line)
            off = off + 1
            continue
        k = to_numbers(tokens[off], np.int64, f"PLY {element.name} list lengths", data_line)
        if (k < 0).any() or (off + 1 + k > ends).any():
            raise fail((k < 0) | (off + 1 + k > ends))
        if p.name in want:
            out[p.name] = (tokens[gather_ragged(off + 1, k)], k, np.repeat(data_line, k))
        off = off + 1 + k
    if (off != ends).any():
        raise fail(off != ends)
    return out


def _ply_faces(flat: np.ndarray, k: np.ndarray) -> np.ndarray:
    bad = k < 3
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise invalid(f"PLY face {i} has {int(k[i])} vertices; a face needs at least 3")
    return fan_triangulate(flat, k)


def parse_ply(data: bytes, max_vertices: int | None, max_faces: int | None) -> RawMesh:
    """Vertices and fan-triangulated faces of an ASCII or binary PLY file."""
    encoding, elements, offset = _parse_ply_header(data)
    by_name = {e.name: e for e in elements}
    vertex, face = by_name.get("vertex"), by_name.get("face")
    if vertex is None or vertex.count == 0:
        raise MeshLoadError("empty_mesh", "the PLY file has no vertices")
    names = [p.name for p in vertex.properties]
    if not all(c in names for c in "xyz"):
        raise invalid(f"the PLY vertex element must have x, y and z properties, it has {names}")
    if face is None or face.count == 0:
        raise MeshLoadError("empty_mesh", "the PLY file has no faces (a point cloud is not a mesh)")
    face_list = next((p for p in face.properties if p.count_dtype and p.name in _FACE_LISTS), None)
    if face_list is None:
        raise invalid(
            "the PLY face element has no 'vertex_indices' list property, got "
            f"{[p.name for p in face.properties]}"
        )
    check_caps(vertex.count, face.count, max_vertices, max_faces, "the PLY file")
    is_ascii = encoding == "ascii"
    body = len(data) - offset
    need = sum(e.count * e.min_record_bytes(is_ascii) for e in elements)
    if need > body:
        counts = ", ".join(f"{e.count} {e.name}" for e in elements)
        raise invalid(
            f"the PLY header declares {counts} records, which need at least {need} bytes, but "
            f"the data section has only {body} bytes: the file is truncated or its header is wrong"
        )
    if is_ascii:
        return _parse_ply_ascii(data[offset:], elements, vertex, face, face_list, max_faces)
    return _parse_ply_binary(
        data,
        offset,
        elements,
        vertex,
        face,
        face_list,
        encoding == "binary_big_endian",
        max_faces,
    )


def _parse_ply_ascii(
    body: bytes,
    elements: list[_PlyElement],
    vertex: _PlyElement,
    face: _PlyElement,
    face_list: _PlyProperty,
    max_faces: int | None,
) -> RawMesh:
    lines = text_lines(body.decode("utf-8", errors="replace"), comments=False)
    lines = lines[np.strings.str_len(lines) > 0]
    total = sum(e.count for e in elements)
    if lines.size < total:
        raise invalid(
            "the ASCII PLY header declares "
            + ", ".join(f"{e.count} {e.name}" for e in elements)
            + f" records ({total} lines), but the data has only {lines.size} lines: the file is "
            "truncated"
        )
    vertices = faces = None
    row = 0
    for e in elements:
        rows = lines[row : row + e.count]
        if e is vertex:
            got = _ply_ascii_element(rows, e, row, ("x", "y", "z"))
            xyz = np.stack([got[c][0] for c in "xyz"], axis=1)
            line_of = np.repeat(got["x"][1], 3)
            vertices = to_numbers(xyz, np.float64, "PLY vertex data (data section)", line_of)
        elif e is face:
            got = _ply_ascii_element(rows, e, row, (face_list.name,))
            flat, k, line_of = got[face_list.name]
            check_caps(0, int(np.maximum(k - 2, 0).sum()), None, max_faces, "the PLY file")
            idx = to_numbers(flat, np.int64, "PLY face data (data section)", line_of)
            faces = _ply_faces(idx, k)
        row += e.count
    assert vertices is not None and faces is not None
    return RawMesh(vertices, faces, vertex.count, face.count)


#: Records of a list-carrying binary element checked per step of :func:`_binary_records`; the
#: window doubles while the records keep the layout of the first one.
_FIRST_WINDOW = 1024


def _record_dtype(element: _PlyElement, lengths: tuple[int, ...], end: str) -> np.dtype:
    """Structured dtype of one record of ``element`` whose lists have ``lengths``."""
    fields: list[tuple[str, str] | tuple[str, str, tuple[int]]] = []
    lists = iter(lengths)
    for i, p in enumerate(element.properties):
        if p.count_dtype is None:
            fields.append((f"s{i}", end + p.dtype))
        else:
            fields.append((f"n{i}", end + p.count_dtype))
            fields.append((f"l{i}", end + p.dtype, (next(lists),)))
    return np.dtype(fields)


def _list_lengths_at(
    data: bytes, offset: int, element: _PlyElement, end: str
) -> tuple[int, ...] | None:
    """The list lengths of the record of ``element`` at ``offset`` (None when the record does not
    fit in the data)."""
    lengths = []
    at = offset
    for p in element.properties:
        if p.count_dtype is None:
            at += np.dtype(p.dtype).itemsize
            continue
        size = np.dtype(p.count_dtype).itemsize
        if at + size > len(data):
            return None
        k = int(np.frombuffer(data, dtype=end + p.count_dtype, count=1, offset=at)[0])
        if k < 0:
            raise invalid(f"a PLY {element.name} record at byte {at} has a negative list length")
        lengths.append(k)
        at += size + k * np.dtype(p.dtype).itemsize
    if at > len(data):  # the record runs past the data (a list length of billions, say)
        return None
    return tuple(lengths)


def _binary_records(
    data: bytes, offset: int, element: _PlyElement, end: str
) -> tuple[list[tuple[tuple[int, ...], np.ndarray]], int]:
    """The records of a binary ``element`` from ``offset``: runs of records with equal list
    lengths, each one structured array, and the offset after the element.

    A file whose records all have one layout (all triangles) is one run read at once; a mixed
    one costs a step per run of equal polygon sizes.
    """
    runs: list[tuple[tuple[int, ...], np.ndarray]] = []
    left, at = element.count, offset
    window = _FIRST_WINDOW
    while left > 0:  # loops over runs of equal record layout
        lengths = _list_lengths_at(data, at, element, end)
        if lengths is None:
            raise invalid(
                f"the binary PLY data ends inside the {element.name} records "
                f"({element.count - left} of {element.count} read): the file is truncated"
            )
        dtype = _record_dtype(element, lengths, end)
        n = min(left, window, (len(data) - at) // dtype.itemsize)
        if n == 0:
            raise invalid(
                f"the binary PLY data ends inside the {element.name} records "
                f"({element.count - left} of {element.count} read): the file is truncated"
            )
        block = np.frombuffer(data, dtype=dtype, count=n, offset=at)
        same = np.ones(n, dtype=bool)
        for slot, k in zip(_list_slots(element), lengths, strict=True):
            same &= block[f"n{slot}"] == k
        run = n if same.all() else int(np.argmin(same))
        runs.append((lengths, block[:run]))
        at += run * dtype.itemsize
        left -= run
        window = window * 2 if run == n else _FIRST_WINDOW
    return runs, at


def _list_slots(element: _PlyElement) -> list[int]:
    """Indices of the list properties of ``element``."""
    return [i for i, p in enumerate(element.properties) if p.count_dtype is not None]


def _parse_ply_binary(
    data: bytes,
    offset: int,
    elements: list[_PlyElement],
    vertex: _PlyElement,
    face: _PlyElement,
    face_list: _PlyProperty,
    big_endian: bool,
    max_faces: int | None,
) -> RawMesh:
    """Every element in file order, vectorised per run of records of one layout; only the
    vertex coordinates and the face vertex lists are kept."""
    end = ">" if big_endian else "<"
    vertices = faces = None
    at = offset
    for e in elements:
        if not _list_slots(e):
            dtype = _record_dtype(e, (), end)
            size = e.count * dtype.itemsize
            if at + size > len(data):
                raise invalid(
                    f"the binary PLY data ends inside the {e.name} records: the file is truncated"
                )
            if e is vertex:
                rec = np.frombuffer(data, dtype=dtype, count=e.count, offset=at)
                names = [p.name for p in e.properties]
                vertices = np.column_stack(
                    [rec[f"s{names.index(c)}"].astype(np.float64) for c in "xyz"]
                )
            at += size
            continue
        runs, at = _binary_records(data, at, e, end)
        if e is vertex:  # a vertex element that carries lists too
            names = [p.name for p in e.properties]
            vertices = np.concatenate(
                [
                    np.column_stack([rec[f"s{names.index(c)}"].astype(np.float64) for c in "xyz"])
                    for _, rec in runs
                ]
            )
        if e is face:
            slot = e.properties.index(face_list)
            which = _list_slots(e).index(slot)
            parts, counts = [], []
            for lengths, rec in runs:
                k = lengths[which]
                if k < 3:
                    raise invalid(f"a PLY face has {k} vertices; a face needs at least 3")
                parts.append(rec[f"l{slot}"].astype(np.int64).reshape(-1))
                counts.append(np.full(rec.shape[0], k, dtype=np.int64))
            flat, k_all = np.concatenate(parts), np.concatenate(counts)
            check_caps(0, int((k_all - 2).sum()), None, max_faces, "the PLY file (triangulated)")
            faces = fan_triangulate(flat, k_all)
    if at != len(data):
        raise invalid(
            f"the binary PLY data has {len(data) - at} bytes after the records its header "
            "declares: the file is truncated, has extra bytes or its header is wrong"
        )
    assert vertices is not None and faces is not None
    return RawMesh(vertices, faces, vertex.count, face.count)
