"""Routes under ``/v1/meshes``: upload, list, read, delete, descriptor, spectrum, neighbours.

Routes are plain ``def`` functions, so FastAPI runs them in its thread pool: parsing a mesh,
SQLite calls and plotting never block the event loop. The spectrum plot is ``async``: its fine
sweep is a render that waits for a slot on the event loop (its stored-grid plot runs in the
thread pool).
"""

from __future__ import annotations

import posixpath
import threading
from typing import TYPE_CHECKING, Annotated, Any

from fastapi import APIRouter, Depends, File, Form, Query, Request, Response, UploadFile
from starlette.concurrency import run_in_threadpool

from service.api.deps import (
    DESCRIBED_MESH_PROBLEMS,
    KindQuery,
    MeshId,
    SettingsDep,
    SolidRunnerDep,
    StorageDep,
    UploadSlotsDep,
    current_config,
    described_mesh,
    mesh_or_404,
    mesh_out,
    neighbor_out,
    require_done,
    require_multipart,
    require_single_file,
    require_write_access,
)
from service.api.errors import ApiError
from service.api.responses import problems
from service.api.schemas import (
    COLLECTION_PATTERN,
    DEFAULT_COLLECTION,
    DEFAULT_KIND,
    DescriptorBlock,
    DescriptorOut,
    MeshListOut,
    MeshOut,
    NeighborsOut,
    SpectrumOut,
    UploadOut,
)
from service.limits import API_MAX_NEIGHBORS, API_MAX_PAGE, NAME_MAX_LEN
from solver.blocks import kind_blocks

if TYPE_CHECKING:
    from service.store.storage import MeshRecord, Storage

router = APIRouter(prefix="/v1/meshes", tags=["meshes"])

# matplotlib's state is not thread-safe; plots are rendered one at a time.
_PLOT_LOCK = threading.Lock()


def _mesh_links(mesh_id: str) -> dict[str, Any]:
    """OpenAPI links from a response carrying a mesh id at ``mesh_id`` (a JSON pointer) to the
    operations on that mesh: what a client (and the stateful contract test) does next."""
    where = {"mesh_id": f"$response.body#{mesh_id}"}
    return {
        "GetMesh": {"operationId": "getMesh", "parameters": where},
        "GetNeighbors": {"operationId": "getNeighbors", "parameters": where},
        "GetDescriptor": {"operationId": "getDescriptor", "parameters": where},
        "DeleteMesh": {"operationId": "deleteMesh", "parameters": where},
    }


_UPLOAD_LINKS = {
    **_mesh_links("/mesh/id"),
    "GetJob": {"operationId": "getJob", "parameters": {"job_id": "$response.body#/job_id"}},
}


class PNGResponse(Response):
    media_type = "image/png"


def _clean(text: str | None) -> str | None:
    if text is None:
        return None
    text = text.strip()
    return text or None


@router.post(
    "",
    operation_id="uploadMesh",
    summary="Upload a mesh and queue its descriptor computation",
    status_code=202,
    response_model=UploadOut,
    responses={
        200: {
            "model": UploadOut,
            "description": "The same bytes are already stored in this collection; no new job.",
            "links": _UPLOAD_LINKS,
        },
        202: {"description": "Stored; the descriptor job is queued.", "links": _UPLOAD_LINKS},
        **problems(400, 401, 413, 415, 422, 429, 503),
    },
    dependencies=[
        Depends(require_write_access),
        Depends(require_multipart),
        Depends(require_single_file),
    ],
)
def upload_mesh(
    response: Response,
    settings: SettingsDep,
    storage: StorageDep,
    slots: UploadSlotsDep,
    solids: SolidRunnerDep,
    file: Annotated[
        UploadFile,
        File(
            description="The mesh file: OBJ, PLY, STL or OFF "
            "surfaces, or Medit .mesh, Gmsh .msh or "
            "legacy VTK tetrahedral solids (format "
            "sniffed from the content)."
        ),
    ],
    name: Annotated[
        str | None,
        Form(max_length=NAME_MAX_LEN, description="Display name (default: the file name)."),
    ] = None,
    label: Annotated[
        str | None, Form(max_length=NAME_MAX_LEN, description="Class label, for benchmarks.")
    ] = None,
    collection: Annotated[
        str, Form(pattern=COLLECTION_PATTERN, description="Collection the mesh belongs to.")
    ] = DEFAULT_COLLECTION,
) -> UploadOut:
    """Parse and validate the mesh, store its bytes and a queued job in one transaction.

    Answers 202 for a new mesh and 200 with the existing record when the same bytes are already
    in the collection. A mesh that is invalid as stored but has one sound repair (duplicate or
    degenerate faces, bow-tie vertices, ...) is repaired and the record lists its ``repairs``
    (``PHASEDNA_REPAIR=strict`` refuses it instead); other invalid meshes are refused here (422
    with the reason), and so are meshes the descriptor config cannot describe (too few free
    nodes); only the spectral computation is deferred. At most ``PHASEDNA_UPLOAD_SLOTS`` uploads are read and parsed at once (429 past
    the wait).
    """
    from service.api.solid_upload import receive_mesh
    from service.ingest import upload_topology

    data, loaded = receive_mesh(
        file,
        settings,
        slots,
        solids,
        current_config(settings),
        max_bytes=settings.max_upload_bytes,
        max_vertices=settings.max_vertices,
        max_faces=settings.max_faces,
    )
    filename = posixpath.basename((file.filename or "").replace("\\", "/"))
    record, job_id, created = storage.add_mesh(
        data,
        loaded.format,
        name=_clean(name) or _clean(filename) or f"unnamed.{loaded.format}",
        label=_clean(label),
        collection=collection,
        topology=upload_topology(loaded),
    )
    response.status_code = 202 if created else 200
    response.headers["Location"] = f"/v1/meshes/{record.id}"
    return UploadOut(mesh=mesh_out(record), job_id=job_id, created=created)


@router.get(
    "",
    operation_id="listMeshes",
    summary="List stored meshes",
    response_model=MeshListOut,
    responses=problems(422),
)
def list_meshes(
    storage: StorageDep,
    collection: Annotated[
        str | None, Query(pattern=COLLECTION_PATTERN, description="Only this collection.")
    ] = None,
    label: Annotated[
        str | None, Query(max_length=NAME_MAX_LEN, description="Only this label.")
    ] = None,
    offset: Annotated[int, Query(ge=0, le=10_000_000)] = 0,
    limit: Annotated[int, Query(ge=1, le=API_MAX_PAGE)] = 50,
) -> MeshListOut:
    """One page of meshes matching the filters, with the total count."""
    records, total = storage.list_meshes(
        collection=collection, label=label, offset=offset, limit=limit
    )
    return MeshListOut(
        items=[mesh_out(r) for r in records], total=total, offset=offset, limit=limit
    )


@router.get(
    "/{mesh_id}",
    operation_id="getMesh",
    summary="Read a mesh's metadata, topology and status",
    response_model=MeshOut,
    responses={200: {"description": "The mesh.", "links": _mesh_links("/id")}, **problems(404)},
)
def get_mesh(mesh_id: MeshId, storage: StorageDep) -> MeshOut:
    """Metadata, topology and computation status of one mesh."""
    return mesh_out(mesh_or_404(storage, mesh_id))


@router.delete(
    "/{mesh_id}",
    operation_id="deleteMesh",
    summary="Delete a mesh with its descriptors, spectrum and job",
    status_code=204,
    response_class=Response,
    responses=problems(401, 404),
    dependencies=[Depends(require_write_access)],
)
def delete_mesh(mesh_id: MeshId, storage: StorageDep) -> Response:
    """Delete the mesh; its bytes go when no other mesh references them."""
    mesh_or_404(storage, mesh_id)
    if not storage.delete_mesh(mesh_id):
        raise ApiError(404, "not_found", f"no mesh with id {mesh_id!r}")
    return Response(status_code=204)


@router.get(
    "/{mesh_id}/descriptor",
    operation_id="getDescriptor",
    summary="Read a stored descriptor vector",
    response_model=DescriptorOut,
    responses=problems(*DESCRIBED_MESH_PROBLEMS),
)
def get_descriptor(
    mesh_id: MeshId, settings: SettingsDep, storage: StorageDep, kind: KindQuery = DEFAULT_KIND
) -> DescriptorOut:
    """The vector of ``kind`` under the current descriptor config, and that config's hash."""
    record = described_mesh(settings, storage, mesh_id, kind)
    found = storage.get_descriptor(record.id, kind.value)
    if found is None:
        raise ApiError(
            409,
            "not_ready",
            f"mesh {record.id} has no {kind.value!r} descriptor for the current "
            "descriptor config; it is computed when the mesh is re-indexed",
        )
    vector, config_hash = found
    values = [float(x) for x in vector]
    blocks = [
        DescriptorBlock(**b.to_json())
        for b in kind_blocks(storage.config, kind.value)
        if b.stop <= len(values)
    ]
    return DescriptorOut(
        mesh_id=record.id,
        kind=kind,
        config_hash=config_hash,
        length=len(values),
        vector=values,
        blocks=blocks,
    )


def _spectrum_or_409(storage: Storage, mesh_id: str) -> tuple[MeshRecord, dict[str, Any]]:
    record = mesh_or_404(storage, mesh_id)
    require_done(record)
    spectrum = storage.get_spectrum(record.id)
    if spectrum is None:
        raise ApiError(
            409, "not_ready", f"mesh {record.id} has no spectrum for the current descriptor config"
        )
    return record, spectrum


@router.get(
    "/{mesh_id}/spectrum",
    operation_id="getSpectrum",
    summary="Eigenvalues over the phase grid",
    response_model=SpectrumOut,
    responses=problems(404, 409),
)
def get_spectrum(mesh_id: MeshId, storage: StorageDep) -> SpectrumOut:
    """Phases (S, G) and eigenvalues (S, k) of the grid, and the families of the plan."""
    record, spectrum = _spectrum_or_409(storage, mesh_id)
    return SpectrumOut(
        mesh_id=record.id,
        phases=spectrum.get("phases", []),
        eigenvalues=spectrum.get("eigenvalues", []),
        families=spectrum.get("families", []),
        error_bounds=spectrum.get("error_bounds", []),
        max_error_bound=spectrum.get("max_error_bound"),
        solve_paths=spectrum.get("solve_paths", []),
    )


@router.get(
    "/{mesh_id}/spectrum.png",
    operation_id="getSpectrumPlot",
    summary="Plot of the eigenvalues against the phase, one panel per family",
    response_class=PNGResponse,
    responses={
        200: {
            "content": {"image/png": {"schema": {"type": "string", "format": "binary"}}},
            "description": "PNG image.",
        },
        **problems(401, 404, 409, 422, 429, 503, 504),
    },
)
async def get_spectrum_png(
    request: Request,
    mesh_id: MeshId,
    settings: SettingsDep,
    storage: StorageDep,
    steps: Annotated[
        int | None,
        Query(
            ge=3,
            le=65,
            description="Phases per generator of a "
            "fine sweep computed on demand (cached); default: the "
            "stored grid.",
        ),
    ] = None,
    k: Annotated[
        int, Query(ge=1, le=24, description="Eigenvalues per phase of the fine sweep.")
    ] = 8,
) -> Response:
    """Eigenvalues against the phase of each swept generator (PNG). A sweep (``steps``) is a
    render: it waits for its slot without holding a request thread (see
    :mod:`service.api.pictures`)."""
    if steps is not None:
        from service.api.pictures import sweep_png

        return await sweep_png(request, settings, storage, mesh_id, steps, k)
    return await run_in_threadpool(_stored_spectrum_png, storage, mesh_id)


def _stored_spectrum_png(storage: Storage, mesh_id: str) -> Response:
    _, spectrum = _spectrum_or_409(storage, mesh_id)
    from service.retrieval.plots import spectrum_png

    with _PLOT_LOCK:
        png = spectrum_png(spectrum)
    return PNGResponse(content=png)


@router.get(
    "/{mesh_id}/neighbors",
    operation_id="getNeighbors",
    summary="Nearest meshes in the same collection",
    response_model=NeighborsOut,
    responses=problems(*DESCRIBED_MESH_PROBLEMS),
)
def get_neighbors(
    mesh_id: MeshId,
    settings: SettingsDep,
    storage: StorageDep,
    k: Annotated[int, Query(ge=1, le=API_MAX_NEIGHBORS, description="Number of neighbours.")] = 10,
    kind: KindQuery = DEFAULT_KIND,
) -> NeighborsOut:
    """The ``k`` nearest meshes of the collection by descriptor distance, ascending; the mesh
    itself is excluded."""
    record = described_mesh(settings, storage, mesh_id, kind)
    found = storage.neighbors(record.id, k, kind.value, record=record)
    return NeighborsOut(
        mesh_id=record.id,
        kind=kind,
        k=k,
        collection=record.collection,
        neighbors=[neighbor_out(n) for n in found],
    )
