"""Mesh uploads: bytes in, a validated :class:`~solver.mesh.SurfaceMesh` out.

Uploads are bytes, never paths. The format is sniffed from the content (the file name is only used
in messages): OBJ, PLY (ASCII and binary), STL (ASCII and binary) and OFF. Archives and compressed
files, and every other format, are refused with :class:`MeshLoadError` code ``unsupported_format``
(HTTP 415). Nothing is ever opened besides the given bytes: OBJ ``mtllib``/``usemtl`` and PLY
``TextureFile`` references are ignored, so a file that names ``/etc/passwd`` or a URL cannot make
the loader read it.

Parsers
-------
* Binary PLY and STL (ASCII and binary) are read with trimesh's loaders
  (``trimesh.exchange.ply.load_ply`` / ``trimesh.exchange.stl.load_stl`` on an ``io.BytesIO``,
  materials skipped, no resolver), after checking the header against the byte size.
* OBJ, OFF and ASCII PLY are read by the strict, vectorised tokenizer below. trimesh's text loaders
  are lenient where an upload service must not be: truncated ASCII PLY and OFF files load silently
  with fewer faces, OBJ relative (negative) indices are resolved against the end of the file rather
  than the current vertex, and OBJ index 0 is accepted.

After parsing, every format goes through the same steps: non-finite coordinates and out-of-range
indices are rejected, polygons are fan-triangulated, duplicate vertices are merged (see
:data:`DEFAULT_MERGE_TOL`; an OBJ/PLY/OFF file keeps its own connectivity when merging would make
it invalid), unreferenced vertices are dropped, an inconsistent orientation is repaired by
reversing faces (optional) and the mesh is validated by :class:`~solver.mesh.SurfaceMesh`. A mesh
that fails validation is repaired where one repair is sound
(:mod:`service.ingest.topology_repair`: faces using a vertex twice, duplicate and opposite faces,
bow-ties and sheets meeting at an edge, zero-area faces flipped away) and validated again; what is
left is refused with the :class:`~solver.mesh.MeshError` code. Components of less than
:data:`~service.ingest.repair.STRAY_AREA_SHARE` of the area are dropped. Every change is counted
in ``ParsedMesh.repairs``; ``repair="strict"`` (``PHASEDNA_REPAIR=strict``) refuses instead.

Error codes and HTTP statuses
-----------------------------
``unsupported_format`` 415 · ``too_large`` 413 · ``empty_mesh``, ``invalid_mesh``,
``non_manifold``, ``degenerate_faces``, ``decimation_changes_topology``, ``bad_line_structure``
422.

Bounded work on hostile text
----------------------------
Before a text file is split into lines, :func:`check_line_structure` refuses one that is mostly
blank or comment lines, or has a line longer than :data:`MAX_LINE_BYTES`
(:mod:`service.ingest.text`).

Modules
-------
The steps live in one module each: :mod:`~service.ingest.sniff` (format detection),
:mod:`~service.ingest.text` (line checks and tokenizer), :mod:`~service.ingest.obj`,
:mod:`~service.ingest.ply`, :mod:`~service.ingest.stl`, :mod:`~service.ingest.off` (one parser
per format), :mod:`~service.ingest.repair` (merging, orientation, validation) and
:mod:`~service.ingest.write` (:func:`mesh_to_bytes`). Decimation is
:func:`service.batch.decimate.decimate`.
"""

from __future__ import annotations

import codecs
from collections.abc import Callable
from typing import get_args

import numpy as np

from service.ingest.errors import ERROR_STATUS, MeshLoadError, check_caps, invalid
from service.ingest.obj import parse_obj
from service.ingest.off import parse_off
from service.ingest.parsed import ParsedMesh, ReadCounts
from service.ingest.ply import parse_ply
from service.ingest.raw import RawMesh
from service.ingest.repair import (
    build_mesh,
    drop_stray_components,
    merge_vertices,
    repaired_mesh,
)
from service.ingest.sniff import (
    FORMATS,
    damaged_binary_stl,
    first_text_token,
    is_binary_stl,
    sniff_format,
    unsupported,
)
from service.ingest.stl import parse_stl
from service.ingest.text import (
    FREE_PADDING_LINES,
    MAX_LINE_BYTES,
    PADDING_CHECK_BYTES,
    check_line_structure,
    text_lines,
)
from service.ingest.topology_repair import REPAIR_NAMES, describe_repairs
from service.ingest.write import mesh_to_bytes
from service.settings import RepairMode
from solver.mesh import SurfaceMesh

__all__ = [
    "DEFAULT_MERGE_TOL",
    "ERROR_STATUS",
    "FORMATS",
    "FREE_PADDING_LINES",
    "MAX_LINE_BYTES",
    "PADDING_CHECK_BYTES",
    "REPAIR_MODES",
    "ParsedMesh",
    "MeshLoadError",
    "check_line_structure",
    "mesh_to_bytes",
    "parse_mesh",
    "sniff_format",
]

#: Default vertex merge tolerance, relative to the bounding-box diagonal. Vertices closer than
#: ``merge_tol * diagonal`` are merged (transitively). STL stores every triangle corner separately,
#: so merging is what turns an STL triangle soup into a connected surface; bit-identical duplicates
#: always merge. 1e-9 is far below any meaningful feature size yet above float64 round-off of
#: coordinates written with 10+ significant digits.
DEFAULT_MERGE_TOL = 1e-9

#: Repair modes (:data:`service.settings.RepairMode`, ``PHASEDNA_REPAIR``): ``"on"`` repairs what
#: has one sound repair and records it, ``"strict"`` refuses every mesh that needs a repair.
REPAIR_MODES: tuple[str, ...] = get_args(RepairMode)
STRICT_NOTE = "this server refuses meshes that need repairs (PHASEDNA_REPAIR=strict)"

_PARSERS: dict[str, Callable[[bytes, int | None, int | None], RawMesh]] = {
    "obj": parse_obj,
    "off": parse_off,
    "ply": parse_ply,
    "stl": parse_stl,
}


def _finish(
    raw: RawMesh,
    fmt: str,
    max_vertices: int | None,
    max_faces: int | None,
    merge_tol: float,
    orient: bool,
    repair: str,
) -> ParsedMesh[SurfaceMesh]:
    v, f = raw.vertices, raw.faces
    if v.shape[0] == 0:
        raise MeshLoadError("empty_mesh", f"the {fmt.upper()} file has no vertices")
    if f.shape[0] == 0:
        raise MeshLoadError(
            "empty_mesh", f"the {fmt.upper()} file has {v.shape[0]} vertices but no faces"
        )
    finite = np.isfinite(v).all(axis=1)
    if not finite.all():
        i = int(np.flatnonzero(~finite)[0])
        raise invalid(
            f"vertex {i} has a non-finite coordinate ({', '.join(repr(float(x)) for x in v[i])}); "
            f"{int((~finite).sum())} vertices have NaN or infinite coordinates: fix or remove them"
        )
    out = (f < 0) | (f >= v.shape[0])
    if out.any():
        i, j = (int(x) for x in np.argwhere(out)[0])
        raise invalid(
            f"face {i} references vertex {int(f[i, j])}, but the file has {v.shape[0]} vertices "
            f"(valid indices 0..{v.shape[0] - 1})"
        )
    check_caps(0, f.shape[0], None, max_faces, f"the {fmt.upper()} file")
    with np.errstate(over="ignore", invalid="ignore"):
        diag = float(np.sqrt(np.sum(np.square(v.max(axis=0) - v.min(axis=0)))))
    if not np.isfinite(diag):
        raise invalid(
            f"the coordinates span more than double precision can measure (up to "
            f"{float(np.abs(v).max()):.3g}; the bounding-box diagonal overflows): rescale the mesh"
        )
    merged, inv = merge_vertices(v, merge_tol * diag)
    n_merged = v.shape[0] - merged.shape[0]
    what = "the STL file (after merging corners)" if fmt == "stl" else f"the {fmt.upper()} file"
    check_caps(int(np.unique(inv[f]).size), 0, max_vertices, None, what)
    repairs: dict[str, int] = {}
    try:
        mesh, n_unref, n_flipped = build_mesh(merged, inv[f], f, orient)
    except MeshLoadError as merged_error:
        if merged_error.code == "too_large":
            raise
        found = None
        # An indexed file states its own connectivity. When merging coincident vertices breaks a
        # mesh that is valid as stored (e.g. two sheets touching at a point), keep the file's.
        if n_merged and fmt != "stl":
            try:
                found = build_mesh(v, f, f, orient)
                n_merged = 0
            except MeshLoadError:
                pass
        if found is None:
            if repair == "strict":
                raise MeshLoadError(
                    merged_error.code, f"{merged_error.message} ({STRICT_NOTE})"
                ) from None
            try:
                mesh, n_unref, n_flipped, repairs = repaired_mesh(merged, inv[f], orient)
            except MeshLoadError as repaired_error:
                if repaired_error.code == merged_error.code == "degenerate_faces":
                    raise merged_error from None  # as the file has it, not after the repairs
                raise
        else:
            mesh, n_unref, n_flipped = found
    record = {
        "merged_vertices": 0 if fmt == "stl" else n_merged,  # STL stores corners, not vertices
        "unreferenced_vertices": n_unref,
        **repairs,
    }
    record["flipped_faces"] = record.get("flipped_faces", 0) + n_flipped
    mesh, n_stray = drop_stray_components(mesh)
    record["small_components"] = n_stray
    record = {k: int(record[k]) for k in REPAIR_NAMES if record.get(k)}
    if repair == "strict" and record:
        raise MeshLoadError(
            "invalid_mesh",
            f"the {fmt.upper()} file needs repairs ({describe_repairs(record)}); {STRICT_NOTE}",
        )
    counts = ReadCounts(
        raw.n_input_vertices, raw.n_input_faces, n_merged, n_unref, record.get("flipped_faces", 0)
    )
    return ParsedMesh(mesh, "surface", fmt, record, counts)


def _only_comments(data: bytes) -> bool:
    """True for text whose every non-blank line is a ``#`` comment (an OBJ or OFF file with
    nothing in it); the line checks bound the work on a long one."""
    if b"\x00" in data[:4096] or first_text_token(data) != b"" or b"#" not in data[:4096]:
        return False
    check_line_structure(data, "obj")
    lines = text_lines(data.decode("utf-8", errors="replace"), comments=True)
    return not bool((np.strings.str_len(lines) > 0).any())


def parse_mesh(
    data: bytes,
    filename: str | None = None,
    *,
    max_vertices: int | None = None,
    max_faces: int | None = None,
    merge_tol: float | None = None,
    orient: bool = True,
    repair: str = "on",
) -> ParsedMesh[SurfaceMesh]:
    """Parse an uploaded mesh into a validated :class:`~solver.mesh.SurfaceMesh`.

    Parameters
    ----------
    data : bytes
        The upload. The format is sniffed from the content (:func:`sniff_format`).
    filename : str, optional
        Only used in error messages; never opened and never used to pick the format.
    max_vertices, max_faces : int, optional
        Caps; exceeding one raises code ``too_large`` (413). Header counts are checked before
        parsing. Vertices are counted as stored in the file (for STL: distinct corners after
        merging); faces are counted as triangles after fan triangulation.
    merge_tol : float, optional
        Vertex merge tolerance relative to the bounding-box diagonal (default
        :data:`DEFAULT_MERGE_TOL`; 0 merges bit-identical vertices only). If merging makes an
        OBJ/PLY/OFF mesh invalid but the file's own connectivity is valid, the latter is kept.
    orient : bool
        Reverse faces where needed so that the orientation is consistent (per component, the
        majority orientation is kept). With False, inconsistent orientation is an error.
    repair : {"on", "strict"}
        ``"on"``: a mesh that is invalid as stored is repaired where the repair is sound
        (:mod:`service.ingest.topology_repair`) and components of less than
        :data:`~service.ingest.repair.STRAY_AREA_SHARE` of the area are dropped, all recorded in
        ``ParsedMesh.repairs``; ``"strict"``: a mesh that needs any change is refused.

    Returns
    -------
    ParsedMesh
        ``kind`` ``"surface"``, ``mesh`` the ``SurfaceMesh``, ``repairs`` what was changed and
        ``counts`` (:class:`~service.ingest.parsed.ReadCounts`) what the file held.

    Raises
    ------
    MeshLoadError
        With ``code`` one of :data:`ERROR_STATUS` and ``status`` the HTTP status.

    Examples
    --------
    >>> quad = b"v 0 0 0\\nv 1 0 0\\nv 1 1 0\\nv 0 1 0\\nf 1 2 3 4\\n"
    >>> loaded = parse_mesh(quad)
    >>> loaded.format, loaded.mesh.n_faces, loaded.mesh.n_boundaries
    ('obj', 2, 1)
    """
    if not isinstance(data, bytes | bytearray | memoryview):
        raise TypeError(f"parse_mesh takes the upload as bytes, got {type(data).__name__}")
    data = bytes(data)
    if data.startswith(codecs.BOM_UTF8) and not is_binary_stl(data):
        data = data[len(codecs.BOM_UTF8) :]  # text saved "with BOM" by some editors
    tol = DEFAULT_MERGE_TOL if merge_tol is None else float(merge_tol)
    if repair not in REPAIR_MODES:
        raise ValueError(f"repair must be one of {REPAIR_MODES}, got {repair!r}")
    if not (tol >= 0 and np.isfinite(tol)):
        raise ValueError(f"merge_tol must be a finite number >= 0, got {merge_tol!r}")
    if not data.strip():
        who = f"'{filename}'" if filename else "the file"
        raise MeshLoadError("empty_mesh", f"{who} is empty ({len(data)} bytes); give a mesh file")
    fmt = sniff_format(data)
    if fmt is None:
        damaged = damaged_binary_stl(data)
        if damaged is not None:
            raise invalid(damaged)
        if _only_comments(data):
            who = f"'{filename}'" if filename else "the upload"
            raise MeshLoadError(
                "empty_mesh", f"{who} has only comments and blank lines, no vertices or faces"
            )
        raise unsupported(data, filename)
    check_line_structure(data, fmt)
    try:
        raw = _PARSERS[fmt](data, max_vertices, max_faces)
    except MeshLoadError:
        raise
    except (MemoryError, RecursionError):
        raise MeshLoadError(
            "too_large", f"the {fmt.upper()} file is too large or too deeply nested to parse"
        ) from None
    except Exception as exc:  # parsers must never leak an exception type to the caller
        raise invalid(
            f"the {fmt.upper()} file could not be parsed ({type(exc).__name__}: {exc})"
        ) from None
    return _finish(raw, fmt, max_vertices, max_faces, tol, orient, repair)
