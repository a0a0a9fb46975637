"""Bounded checks of a solid upload before meshio reads it.

meshio allocates what a file declares: a legacy VTK ``DATASET STRUCTURED_POINTS`` with
``DIMENSIONS 200 200 200`` becomes eight million points and hexahedra from 111 bytes, and
``numpy.fromfile`` reserves the whole declared count of every array (``POINTS 1000000000``)
before it reads a byte. So, before meshio sees an upload, :func:`check_solid_header`

- refuses the VTK datasets that cannot hold tetrahedra (everything but ``UNSTRUCTURED_GRID``)
  from the ``DATASET`` line;
- reads every declared count (VTK ``POINTS``, ``CELLS``, ``CELL_TYPES``, ...; Medit section
  sizes; Gmsh ``$Nodes`` / ``$Elements``) and refuses one above the vertex or cell cap
  (``too_large``) or one that the file's bytes cannot hold (``invalid_mesh``: a value takes at
  least two bytes of text, or its item size in binary);
- applies the blank/comment-line limits of surface text (:func:`check_line_structure`) to the
  text formats.

Everything here is a few regular-expression passes over the bytes: time linear in the size,
memory independent of what the file declares. What a format can still make meshio allocate
beyond this is bounded by parsing in the memory-limited child (:mod:`service.api.solid_upload`).

>>> bomb = b"# vtk DataFile Version 3.0\\nx\\nASCII\\nDATASET STRUCTURED_POINTS\\nDIMENSIONS 200 200 200\\n"
>>> check_solid_header(bomb, "vtk")  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
service.ingest.errors.MeshLoadError: the upload is a legacy VTK DATASET STRUCTURED_POINTS, ...
"""

from __future__ import annotations

import re
import struct

from service.ingest.errors import MeshLoadError, invalid
from service.ingest.text import check_line_structure

__all__ = ["check_solid_header", "is_text_solid"]

_HEAD = 1 << 16  # bytes searched for the header lines of a format
_VTK_DATASET = re.compile(rb"(?m)^[ \t]*DATASET[ \t]+([A-Za-z_]+)")
_VTK_VERSION_5 = re.compile(rb"\s*#\s*vtk\s+DataFile\s+Version\s+5", re.IGNORECASE)
_VTK_ENCODING = re.compile(rb"(?mi)^[ \t]*(ASCII|BINARY)[ \t]*\r?$")
# sections whose first integers are counts of values that follow
_VTK_SECTION = re.compile(
    rb"(?m)^[ \t]*(POINTS|CELLS|CELL_TYPES|POINT_DATA|CELL_DATA|LOOKUP_TABLE|COLOR_SCALARS|"
    rb"OFFSETS|CONNECTIVITY|FIELD|METADATA)\b([^\r\n]{0,256})"
)
_VTK_ITEM_BYTES = {
    "bit": 1,
    "char": 1,
    "unsigned_char": 1,
    "short": 2,
    "unsigned_short": 2,
    "int": 4,
    "unsigned_int": 4,
    "long": 8,
    "unsigned_long": 8,
    "float": 4,
    "double": 8,
    "vtktypeint64": 8,
    "vtktypeint32": 4,
}
_MEDIT_SECTION = re.compile(rb"(?m)^[ \t]*([A-Za-z]+)[ \t]*\r?\n[ \t]*([0-9]+)[ \t]*\r?$")
# numbers per record of the Medit sections meshio reads (others: at least one)
_MEDIT_RECORD = {
    "Vertices": 4,
    "Edges": 3,
    "Triangles": 4,
    "Quadrilaterals": 5,
    "Tetrahedra": 5,
    "Prisms": 7,
    "Hexahedra": 9,
    "Normals": 3,
}
_GMSH_FORMAT = re.compile(rb"\$MeshFormat[ \t]*\r?\n[ \t]*([0-9.]+)[ \t]+([0-9]+)[ \t]+([0-9]+)")
_GMSH_SECTION = re.compile(rb"(?m)^\$(Nodes|Elements)[ \t]*\r?\n")


def _who(filename: str | None) -> str:
    return f"'{filename}'" if filename else "the upload"


def is_text_solid(data: bytes, fmt: str) -> bool:
    """True for a text solid: Medit (always, the binary ``.meshb`` is not sniffed), ASCII Gmsh,
    ASCII legacy VTK."""
    if fmt == "medit":
        return True
    if fmt == "gmsh":
        found = _GMSH_FORMAT.search(data[:_HEAD])
        return found is None or found.group(2) == b"0"
    found = _VTK_ENCODING.search(data[:_HEAD])
    return found is None or found.group(1).upper() == b"ASCII"


def _declared(who: str, what: str, values: int, size: int, value_bytes: int, text: bool) -> None:
    """Refuse a declared ``values`` count that ``size`` bytes cannot hold."""
    least = values * (2 if text else value_bytes)
    if least > size:
        raise invalid(
            f"{who} declares {what}, which takes at least {least} bytes, but the file has "
            f"{size} bytes: it is truncated or its counts are wrong"
        )


def _cap(who: str, count: int, cap: int | None, noun: str, what: str) -> None:
    if cap is not None and count > cap:
        raise MeshLoadError(
            "too_large",
            f"{who} declares {count} {noun} ({what}), more than the limit of {cap}; "
            "simplify the solid before uploading",
        )


def _ints(text: bytes) -> list[int]:
    return [int(t) for t in text.split() if t.isdigit()]


def _check_vtk(data: bytes, who: str, max_vertices: int | None, max_cells: int | None) -> None:
    head = data[:_HEAD]
    found = _VTK_DATASET.search(head)
    if found is None:
        raise invalid(
            f"{who} is a legacy VTK file without a DATASET line; a solid is a "
            "'DATASET UNSTRUCTURED_GRID' of tetrahedra (cell type 10)"
        )
    dataset = found.group(1).decode().upper()
    if dataset != "UNSTRUCTURED_GRID":
        raise invalid(
            f"{who} is a legacy VTK DATASET {dataset}, which cannot hold tetrahedra; a solid is "
            "a 'DATASET UNSTRUCTURED_GRID' with cell type 10 (VTK_TETRA); a surface can be "
            "uploaded as OBJ, PLY, STL or OFF"
        )
    text = is_text_solid(data, "vtk")
    modern = _VTK_VERSION_5.match(head) is not None
    size = len(data)
    for match in _VTK_SECTION.finditer(data):
        keyword = match.group(1).decode()
        rest = match.group(2).split()
        numbers = _ints(match.group(2))
        line = f"'{keyword} {b' '.join(rest).decode(errors='replace')}'"[:80]
        if keyword == "POINTS" and numbers:
            item = _VTK_ITEM_BYTES.get(rest[-1].decode(errors="replace").lower(), 4)
            _cap(who, numbers[0], max_vertices, "points", line)
            _declared(who, f"{numbers[0]} points ({line})", 3 * numbers[0], size, item, text)
        elif keyword == "CELLS" and numbers:
            # version 5 declares the offsets (cells + 1) and the connectivity
            cells = numbers[0] - 1 if modern and numbers[0] > 0 else numbers[0]
            _cap(who, cells, max_cells, "cells", line)
            values = max(numbers[-1], numbers[0])
            _declared(who, f"{values} cell values ({line})", values, size, 4, text)
        elif keyword == "FIELD" and numbers:
            _declared(who, f"{numbers[-1]} field arrays ({line})", numbers[-1], size, 1, text)
        elif numbers:
            count = numbers[-1] if keyword in ("LOOKUP_TABLE", "COLOR_SCALARS") else numbers[0]
            if keyword == "CELL_TYPES":
                _cap(who, count, max_cells, "cells", line)
            _declared(who, f"{count} values ({line})", count, size, 1, text)


def _check_medit(data: bytes, who: str, max_vertices: int | None, max_cells: int | None) -> None:
    size = len(data)
    for match in _MEDIT_SECTION.finditer(data):
        section, count = match.group(1).decode(), int(match.group(2))
        line = f"'{section} {count}'"
        if section == "Vertices":
            _cap(who, count, max_vertices, "vertices", line)
        elif section == "Tetrahedra":
            _cap(who, count, max_cells, "tetrahedra", line)
        values = count * _MEDIT_RECORD.get(section, 1)
        _declared(who, f"{count} records ({line})", values, size, 1, True)


def _check_gmsh(data: bytes, who: str, max_vertices: int | None, max_cells: int | None) -> None:
    head = _GMSH_FORMAT.search(data[:_HEAD])
    if head is None:
        raise invalid(f"{who} is a Gmsh file without a '$MeshFormat version type size' line")
    version, binary, word = head.group(1), head.group(2) != b"0", int(head.group(3))
    text, size = not binary, len(data)
    for match in _GMSH_SECTION.finditer(data):
        section, start = match.group(1).decode(), match.end()
        if binary and version.startswith(b"4"):
            if word not in (4, 8) or start + 4 * word > size:
                continue  # meshio refuses it as it reads
            numbers = list(struct.unpack_from("<4Q" if word == 8 else "<4I", data, start))
        else:
            end = data.find(b"\n", start, start + 256)
            numbers = _ints(data[start : start + 256 if end < 0 else end])
        if not numbers:
            continue
        count = numbers[1] if version.startswith(b"4") and len(numbers) >= 2 else numbers[0]
        line = f"'${section}' ({count})"
        if section == "Nodes":
            _cap(who, count, max_vertices, "nodes", line)
            _declared(who, f"{count} nodes {line}", 3 * count, size, 8, text)
        else:
            _cap(who, count, max_cells, "elements", line)
            _declared(who, f"{count} elements {line}", 2 * count, size, 4, text)


_CHECKS = {"vtk": _check_vtk, "medit": _check_medit, "gmsh": _check_gmsh}


def check_solid_header(
    data: bytes,
    fmt: str,
    filename: str | None = None,
    *,
    max_vertices: int | None = None,
    max_cells: int | None = None,
) -> None:
    """Refuse a solid whose header meshio must not read (see the module docstring).

    Raises
    ------
    MeshLoadError
        ``invalid_mesh`` (a VTK dataset that cannot hold tetrahedra, counts the bytes cannot
        hold), ``too_large`` (a declared count above ``max_vertices`` or ``max_cells``),
        ``bad_line_structure`` (padded or overlong text).
    """
    who = _who(filename)
    if is_text_solid(data, fmt):
        check_line_structure(data, fmt)
    _CHECKS[fmt](data, who, max_vertices, max_cells)
