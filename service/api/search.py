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
    require_multipart,
    require_single_file,
    require_write_access,
)
from service.api.responses import problems
from service.api.schemas import (
    COLLECTION_PATTERN,
    DEFAULT_COLLECTION,
    DEFAULT_KIND,
    DescriptorKind,
    SearchOut,
    Topology,
)
from service.limits import API_MAX_NEIGHBORS

router = APIRouter(prefix="/v1", tags=["search"])


@router.post(
    "/search",
    operation_id="searchByMesh",
    summary="Nearest stored meshes of an uploaded query mesh (not stored)",
    response_model=SearchOut,
    responses=problems(400, 401, 413, 415, 422, 429, 500, 503, 504, 507),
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
    from service.api.child_problems import compute_problem
    from service.api.solid_upload import receive_mesh
    from service.ingest import mesh_topology
    from service.jobs.outcome import ComputeError, compute_with

    check_kind(settings, kind)
    config = current_config(settings)
    _data, loaded = receive_mesh(
        file,
        settings,
        slots,
        solids,
        config,
        max_bytes=int(settings.search_max_bytes or settings.max_upload_bytes),
        max_vertices=limits.max_vertices,
        max_faces=limits.max_faces,
    )
    mesh = loaded.mesh
    what = "the descriptor of the query mesh"
    hint = (
        f"query with a coarser mesh (it has {mesh.n_vertices} vertices) or upload it with "
        "POST /v1/meshes, which computes in the background"
    )
    with child_problems(what, slot="every query computation slot ({slots})", timeout_hint=hint):
        result = runner.run(
            compute_with, settings.compute_module, mesh, config.to_json(), file.filename
        )
    if isinstance(result, ComputeError):
        raise compute_problem(result, what, hint)
    found = storage.search(result.vectors[kind.value], k, kind.value, collection)
    return SearchOut(
        kind=kind,
        k=k,
        collection=collection,
        config_hash=str(config.config_hash),
        topology=Topology.model_validate(mesh_topology(loaded)),
        neighbors=[neighbor_out(n) for n in found],
    )
