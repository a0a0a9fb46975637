"""Route ``POST /v1/search``: nearest stored meshes of an uploaded query mesh.

The query is parsed with tighter caps than an upload (:class:`service.api.deps.SearchLimits`)
because its descriptor is computed while the client waits, by :func:`service.jobs.compute.compute`
in a killable child process (:class:`service.jobs.child.ChildPool`) with a timeout; a failure
has the code the same mesh gets everywhere else. The query is never stored.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, File, Form, UploadFile

from service.api.child_problems import child_problems
from service.api.deps import (
    RunnerDep,
    SearchLimits,
    SettingsDep,
    SolidRunnerDep,
    StorageDep,
    UploadSlotsDep,
    check_kind,
    current_config,
    get_search_limits,
    neighbor_out,
    read_upload,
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
    DescriptorKind,
    SearchOut,
    Topology,
)
from service.error_codes import ERRORS
from service.limits import API_MAX_NEIGHBORS

router = APIRouter(prefix="/v1", tags=["search"])


@router.post(
    "/search",
    operation_id="searchByMesh",
    summary="Nearest stored meshes of an uploaded query mesh (not stored)",
    response_model=SearchOut,
    responses=problems(400, 401, 413, 415, 422, 429, 503, 504),
    dependencies=[
        Depends(require_write_access),
        Depends(require_multipart),
        Depends(require_single_file),
    ],
)
def search_by_mesh(
    settings: SettingsDep,
    slots: UploadSlotsDep,
    storage: StorageDep,
    runner: RunnerDep,
    solids: SolidRunnerDep,
    limits: Annotated[SearchLimits, Depends(get_search_limits)],
    file: Annotated[
        UploadFile,
        File(
            description="The query mesh: an OBJ, PLY, STL or OFF surface, or a Medit, Gmsh or "
            "legacy VTK tetrahedral solid."
        ),
    ],
    k: Annotated[int, Form(ge=1, le=API_MAX_NEIGHBORS, description="Number of neighbours.")] = 10,
    kind: Annotated[DescriptorKind, Form(description="Descriptor kind.")] = DEFAULT_KIND,
    collection: Annotated[
        str, Form(pattern=COLLECTION_PATTERN, description="Collection searched.")
    ] = DEFAULT_COLLECTION,
) -> SearchOut:
    """Compute the query's descriptor (bounded in size and time) and rank the collection."""
    from service.api.solid_upload import parse_upload_bounded
    from service.ingest import check_computable, mesh_topology
    from service.jobs.compute import ComputeError, compute

    check_kind(settings, kind)
    with slots.hold():  # the upload parsing slots: a query mesh is held and parsed alike
        data = read_upload(file, int(settings.search_max_bytes or settings.max_upload_bytes))
        loaded = parse_upload_bounded(
            solids,
            data,
            file.filename,
            max_vertices=limits.max_vertices,
            max_faces=limits.max_faces,
            memory_mb=settings.solid_parse_memory_mb,
            repair=settings.repair,
        )
    mesh = loaded.mesh
    config = current_config(settings)
    check_computable(mesh, config)
    with child_problems(
        "the descriptor computation of the query mesh",
        "the descriptor of the query mesh",
        slot="every query computation slot ({slots})",
        timeout_hint=f"query with a coarser mesh (it has {mesh.n_vertices} vertices) or upload "
        "it with POST /v1/meshes, which computes in the background",
    ):
        result = runner.run(compute, mesh, config.to_json())
    if isinstance(result, ComputeError):
        raise ApiError(
            ERRORS[result.code].status,
            result.code,
            f"the descriptor of the query mesh could not be computed: {result.message}",
        )
    found = storage.search(result.vectors[kind.value], k, kind.value, collection)
    return SearchOut(
        kind=kind,
        k=k,
        collection=collection,
        config_hash=str(config.config_hash),
        topology=Topology.model_validate(mesh_topology(loaded)),
        neighbors=[neighbor_out(n) for n in found],
    )
