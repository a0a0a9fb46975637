"""Solids parsed where their memory is bounded: uploads and search queries in Medit, Gmsh or
legacy VTK are read by meshio in a memory-limited child process.

The header checks (:func:`service.ingest.solid_header.check_solid_header`) run first, in the API
process, so the known bombs are refused in microseconds; what a format can still make meshio
allocate beyond them (arrays the header scan does not know) hits the child's address-space limit
(``PHASEDNA_SOLID_PARSE_MEMORY_MB``) instead of the server's memory: ``too_large`` (413). Surfaces
are parsed in the API process as before (their parsers are bounded up front).
"""

from __future__ import annotations

from typing import Any

from service.api.errors import ApiError
from service.ingest import Mesh, ParsedMesh, parse_upload, sniff_solid
from service.ingest.errors import MeshLoadError
from service.ingest.solid import SolidRefusal, parse_solid_outcome
from service.ingest.solid_header import check_solid_header
from service.jobs.child import ChildCrashed, ChildFailed, ChildPool, ChildTimeout, RunnerBusy

__all__ = ["PARSE_TIMEOUT_SECONDS", "parse_upload_bounded", "solid_runner"]

#: Wall-clock limit of reading one solid in the child (its start included), seconds.
PARSE_TIMEOUT_SECONDS = 120.0


def solid_runner(settings: Any) -> ChildPool:
    """The pool of memory-limited children that read solid uploads (one per upload slot)."""
    return ChildPool(
        timeout_seconds=PARSE_TIMEOUT_SECONDS,
        slots=int(settings.upload_slots),
        queue_seconds=float(settings.upload_queue_seconds),
        memory_mb=int(settings.solid_parse_memory_mb),
    )


def parse_upload_bounded(
    runner: ChildPool,
    data: bytes,
    filename: str | None,
    *,
    max_vertices: int | None,
    max_faces: int | None,
    memory_mb: int,
    repair: str = "on",
) -> ParsedMesh[Mesh]:
    """:func:`service.ingest.parse_upload`, with a solid read in a child of ``runner``
    (``repair`` applies to surfaces, as :func:`service.ingest.parse_upload` takes it).

    Raises ``MeshLoadError`` as the loader does (``too_large`` when the child runs out of its
    ``memory_mb`` or time) and :class:`ApiError` 429 ``too_many_uploads`` when every child stays
    busy.
    """
    fmt = sniff_solid(data)
    if fmt is None:
        return parse_upload(
            data, filename, max_vertices=max_vertices, max_faces=max_faces, repair=repair
        )
    check_solid_header(data, fmt, filename, max_vertices=max_vertices, max_cells=max_faces)
    who = f"'{filename}'" if filename else "the upload"
    try:
        outcome = runner.run(parse_solid_outcome, data, fmt, filename, max_vertices, max_faces)
    except RunnerBusy as exc:
        raise ApiError(
            429,
            "too_many_uploads",
            f"every solid parsing slot ({exc.slots}) stayed busy for {exc.seconds:g} s; retry",
            headers={"Retry-After": "5"},
        ) from exc
    except ChildTimeout as exc:
        raise MeshLoadError(
            "too_large",
            f"reading {who} as a {fmt} solid took longer than {exc.seconds:g} s and was stopped; "
            "upload a smaller solid",
        ) from exc
    except ChildCrashed as exc:
        raise MeshLoadError(
            "too_large",
            f"reading {who} as a {fmt} solid needs more than the {memory_mb} MiB the parsing "
            f"process may use (it {exc.description}); upload a smaller solid",
        ) from exc
    except ChildFailed as exc:
        code = "too_large" if exc.kind == "MemoryError" else "invalid_mesh"
        raise MeshLoadError(
            code, f"{who} could not be read as a {fmt} solid ({exc.kind}: {exc.message})"
        ) from exc
    if isinstance(outcome, SolidRefusal):
        raise outcome.error()
    return ParsedMesh(outcome, "solid", fmt, {})
