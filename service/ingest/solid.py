"""Tetrahedral solids from upload bytes (Medit ``.mesh``, Gmsh ``.msh``, legacy VTK) via meshio.

meshio reads these formats only from a file, so the bytes are written to a private temporary file
named by the sniffed format (never by the user's file name) and removed at once. Before that,
:func:`service.ingest.solid_header.check_solid_header` refuses what meshio must not read (VTK
datasets that cannot hold tetrahedra, declared counts above the caps or beyond the bytes, padded
text). Only the tetrahedra are kept; vertices no tetrahedron uses are dropped. Every failure,
including the ``sys.exit`` some meshio readers call on a bad file, is a
:class:`service.ingest.errors.MeshLoadError` with a stable code and the reader's reason.
:func:`parse_solid_outcome` is the same for a child process (a picklable answer).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from service.ingest.errors import MeshLoadError
from service.ingest.solid_header import check_solid_header

if TYPE_CHECKING:
    from solver.solid import TetMesh

#: Sniffed solid format -> (meshio reader name, temporary file suffix).
SOLID_FORMATS = {"medit": ("medit", ".mesh"), "gmsh": ("gmsh", ".msh"), "vtk": ("vtk", ".vtk")}
_MAGIC = ((b"MeshVersionFormatted", "medit"), (b"$MeshFormat", "gmsh"), (b"# vtk DataFile", "vtk"))


def sniff(data: bytes) -> str | None:
    """The solid format the bytes start with (Medit lines may be preceded by ``#`` comments)."""
    head = data[:4096].lstrip()
    for magic, name in _MAGIC:
        if head.startswith(magic):
            return name
    lines = [ln.strip() for ln in head.splitlines()]
    first = next((ln for ln in lines if ln and not ln.startswith(b"#")), b"")
    return "medit" if first.startswith(b"MeshVersionFormatted") else None


def _read(data: bytes, fmt: str) -> Any:
    # the format's own reader, which raises: meshio.read prints a ReadError and calls sys.exit(1)
    import meshio.gmsh
    import meshio.medit
    import meshio.vtk

    readers = {"medit": meshio.medit.read, "gmsh": meshio.gmsh.read, "vtk": meshio.vtk.read}
    _, suffix = SOLID_FORMATS[fmt]
    fd, path = tempfile.mkstemp(prefix="phasedna-solid-", suffix=suffix)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        return readers[fmt](path)
    finally:
        with contextlib.suppress(OSError):
            os.unlink(path)


def parse_solid(
    data: bytes,
    fmt: str,
    filename: str | None = None,
    *,
    max_vertices: int | None = None,
    max_cells: int | None = None,
) -> TetMesh:
    """Bytes of a sniffed solid format -> a validated ``solver.solid.TetMesh``.

    Raises ``MeshLoadError``: ``invalid_mesh`` (unreadable, no tetrahedra, invalid solid),
    ``too_large`` (above ``max_vertices`` vertices or ``max_cells`` tetrahedra).
    """
    from solver.solid import TetMesh

    who = f"'{filename}'" if filename else "the file"
    check_solid_header(data, fmt, filename, max_vertices=max_vertices, max_cells=max_cells)
    try:
        parsed = _read(data, fmt)
    except MemoryError:
        raise MeshLoadError(
            "too_large",
            f"reading {who} as a {fmt} solid needs more memory than the parsing process may use "
            "(on a server: PHASEDNA_SOLID_PARSE_MEMORY_MB); upload a smaller solid",
        ) from None
    except (Exception, SystemExit) as exc:  # meshio raises many types, or exits; a bad file
        reason = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
        raise MeshLoadError(
            "invalid_mesh", f"{who} could not be read as a {fmt} solid ({reason})"
        ) from None
    blocks = [np.asarray(c.data) for c in parsed.cells if c.type == "tetra" and len(c.data)]
    if not blocks:
        found = sorted({c.type for c in parsed.cells if len(c.data)}) or ["no cells"]
        raise MeshLoadError(
            "invalid_mesh",
            f"{who} has no tetrahedra (found: "
            f"{', '.join(found)}); a solid needs 'tetra' cells, a surface "
            "can be given as OBJ, PLY, STL or OFF",
        )
    tets = np.concatenate(blocks).astype(np.int64)
    points = np.asarray(parsed.points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] < 3:
        raise MeshLoadError(
            "invalid_mesh",
            f"{who} has points of shape {points.shape}; a solid needs 3 coordinates per point",
        )
    if max_cells is not None and tets.shape[0] > max_cells:
        raise MeshLoadError(
            "too_large", f"{who} has {tets.shape[0]} tetrahedra, more than the limit of {max_cells}"
        )
    if tets.min() < 0 or tets.max() >= points.shape[0]:
        raise MeshLoadError(
            "invalid_mesh",
            f"a tetrahedron of {who} references vertex "
            f"{int(tets.max())}, but there are {points.shape[0]} points",
        )
    used, tets = np.unique(tets, return_inverse=True)
    tets = tets.reshape(-1, 4)
    if max_vertices is not None and used.size > max_vertices:
        raise MeshLoadError(
            "too_large", f"{who} has {used.size} vertices, more than the limit of {max_vertices}"
        )
    try:
        return TetMesh(points[used, :3], tets)
    except ValueError as exc:
        raise MeshLoadError("invalid_mesh", f"{who} is not a valid solid: {exc}") from None


@dataclass(frozen=True)
class SolidRefusal:
    """A :class:`MeshLoadError` as plain data, to cross a process boundary."""

    code: str
    message: str

    def error(self) -> MeshLoadError:
        """The error again."""
        return MeshLoadError(self.code, self.message)


def parse_solid_outcome(
    data: bytes,
    fmt: str,
    filename: str | None,
    max_vertices: int | None,
    max_cells: int | None,
) -> TetMesh | SolidRefusal:
    """:func:`parse_solid` for a child process: the ``TetMesh``, or a :class:`SolidRefusal`."""
    try:
        return parse_solid(data, fmt, filename, max_vertices=max_vertices, max_cells=max_cells)
    except MeshLoadError as exc:
        return SolidRefusal(exc.code, exc.message)


def solid_topology(mesh: Any) -> dict[str, Any]:
    """The stored topology keys for a solid: its boundary surface's faces, genus (b1 of the
    solid), boundary components and area, with the solid's vertices, components and Euler
    characteristic."""
    surface = mesh.boundary_surface
    b0, b1, _b2, _b3 = mesh.betti_numbers
    return {
        "n_vertices": int(mesh.n_vertices),
        "n_faces": int(mesh.boundary_faces.shape[0]),
        "genus": int(b1),
        "n_boundaries": int(surface.n_components) if surface is not None else 0,
        "n_components": int(b0),
        "euler_characteristic": int(mesh.euler_characteristic),
        "area": float(surface.area) if surface is not None else float(mesh.volume),
    }
