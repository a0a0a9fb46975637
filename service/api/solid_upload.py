"""Solids parsed where their memory is bounded: uploads and search queries in Medit, Gmsh or
legacy VTK are read by meshio in a memory-limited child process.

The header checks (:func:`service.ingest.solid_header.check_solid_header`) run first, in the API
process, so the known bombs are refused in microseconds; what a format can still make meshio
allocate beyond them (arrays the header scan does not know) hits the child's address-space limit
(``PHASEDNA_SOLID_PARSE_MEMORY_MB``) instead of the server's memory: ``too_large`` (413). Surfaces
are parsed in the API process as before (their parsers are bounded up front).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from service.api.errors import ApiError
from service.error_codes import MESH_CODES
from service.ingest import Mesh, ParsedMesh, parse_upload, sniff_solid
from service.ingest.errors import MeshLoadError
from service.ingest.solid import SolidRefusal, parse_solid_outcome
from service.ingest.solid_header import check_solid_header
from service.jobs.child import ChildPool, RunnerBusy
from service.jobs.outcome import CHILD_FAILURES, ComputeError, classify

if TYPE_CHECKING:
    from fastapi import UploadFile

    from service.api.upload_slots import UploadSlots
    from service.settings import Settings
    from solver import DescriptorConfig

__all__ = ["PARSE_TIMEOUT_SECONDS", "parse_upload_bounded", "receive_mesh", "solid_runner"]

#: Wall-clock limit of reading one solid in the child, seconds.
PARSE_TIMEOUT_SECONDS = 120.0

#: Codes of a child that ran out of its memory or time: the solid is too large to read.
_TOO_LARGE = frozenset({"worker_crashed", "compute_timeout", "out_of_memory"})


def solid_runner(settings: Settings) -> ChildPool:
    """The pool of memory-limited children that read solid uploads (one per upload slot)."""
    return ChildPool(
        timeout_seconds=PARSE_TIMEOUT_SECONDS,
        slots=int(settings.upload_slots),
        queue_seconds=float(settings.upload_queue_seconds),
        memory_mb=int(settings.solid_parse_memory_mb),
    )


def receive_mesh(
    file: UploadFile,
    settings: Settings,
    slots: UploadSlots,
    solids: ChildPool,
    config: DescriptorConfig,
    *,
    max_bytes: int,
    max_vertices: int,
    max_faces: int,
) -> tuple[bytes, ParsedMesh[Mesh]]:
    """The uploaded mesh of an upload or a search: its bytes read and parsed while an upload
    slot is held (:func:`parse_upload_bounded` under ``settings``' repair mode and solid memory
    limit), then checked computable under ``config``
    (:func:`service.ingest.check_computable`)."""
    from service.api.deps import read_upload
    from service.ingest import check_computable

    with slots.hold():
        data = read_upload(file, max_bytes)
        loaded = parse_upload_bounded(
            solids,
            data,
            file.filename,
            max_vertices=max_vertices,
            max_faces=max_faces,
            memory_mb=settings.solid_parse_memory_mb,
            repair=settings.repair,
        )
    check_computable(loaded.mesh, config)
    return data, loaded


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
    except CHILD_FAILURES as exc:
        raise _unreadable(classify(exc), f"{who} as a {fmt} solid", memory_mb) from exc
    if isinstance(outcome, SolidRefusal):
        raise outcome.error()
    return ParsedMesh(outcome, "solid", fmt, {})


def _unreadable(error: ComputeError, what: str, memory_mb: int) -> MeshLoadError:
    """The loader's error for a solid the parsing child could not read: ``too_large`` when it
    ran out of memory or time, the error's own mesh code, else ``invalid_mesh``."""
    if error.code in _TOO_LARGE:
        return MeshLoadError(
            "too_large",
            f"reading {what} needs more than the {memory_mb} MiB or {PARSE_TIMEOUT_SECONDS:g} s "
            f"the parsing process may use ({error.message}); upload a smaller solid",
        )
    code = error.code if error.code in MESH_CODES else "invalid_mesh"
    return MeshLoadError(code, f"{what} could not be read ({error.message})")
