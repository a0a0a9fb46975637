"""Routes for the paper's pictures and fields of a stored mesh: eigenfunctions at a phase vector
(JSON and PNG), isolated zeros, nodal sets and characteristic cycles, a fine spectral-flow sweep,
the mesh geometry for a 3D view and a thumbnail.

Each answer is computed from the stored mesh bytes in a killable child process
(:class:`service.api.isolated.IsolatedRunner` with a wall-clock limit; one slot for the quick
renders and one for the sweeps) and cached by
(mesh content, descriptor config, request) in :class:`service.render.cache.RenderCache`. None of
them needs the descriptor job to be done.
"""

from __future__ import annotations

import math
import threading
from typing import Annotated, Any

from fastapi import APIRouter, Path, Query, Request, Response
from pydantic import Field

from service.api.deps import SettingsDep, StorageDep, current_config, mesh_or_404
from service.api.errors import ApiError
from service.api.isolated import (
    ChildCrashed,
    ChildFailed,
    ChildTimeout,
    IsolatedRunner,
    RunnerBusy,
)
from service.api.responses import problems
from service.render.cache import RenderCache
from service.render.schemas import EigenfunctionOut, GeometryOut, NodalOut, ZerosOut
from service.render.tasks import MEDIA_TYPES, RenderRequest, render

router = APIRouter(prefix="/v1/meshes", tags=["pictures"])

MeshId = Annotated[str, Path(description="Mesh id (32 hex digits); anything else is 404.")]

#: Wall-clock limit of one render (child start and mesh parsing included), seconds.
RENDER_TIMEOUT_SECONDS = 120.0
#: Largest eigenfunction index; largest picture width; sweep limits.
MAX_INDEX, MIN_SIZE, MAX_SIZE, MAX_STEPS, MAX_SWEEP_K = 31, 64, 1600, 65, 24
PHASE_LIMIT = 2 * math.pi

Phases = Annotated[
    list[Annotated[float, Field(ge=-PHASE_LIMIT, le=PHASE_LIMIT)]],
    Query(
        max_length=16,
        description="Phase (radians, |β| <= 2π) across each homology "
        "generator, shortest first; missing ones are 0. Repeat the "
        "parameter: phases=1.57&phases=0.",
    ),
]
Index = Annotated[
    int,
    Path(ge=0, le=MAX_INDEX, description="Eigenfunction index, 0-based by ascending eigenvalue."),
]
Size = Annotated[int, Query(ge=MIN_SIZE, le=MAX_SIZE, description="Picture width in pixels.")]

_PNG: dict[int | str, dict[str, Any]] = {
    200: {
        "content": {"image/png": {"schema": {"type": "string", "format": "binary"}}},
        "description": "PNG image.",
    }
}
_STATE_LOCK = threading.Lock()


#: Renders that solve many eigenproblems; they get a slot of their own so that they never hold up
#: the interactive ones (an eigenfunction at a new phase, a thumbnail).
HEAVY = frozenset({"spectrum.png", "nodal"})


def _runner_and_cache(request: Request, what: str) -> tuple[IsolatedRunner, RenderCache]:
    state = request.app.state
    with _STATE_LOCK:
        if getattr(state, "render_cache", None) is None:
            state.render_runners = {
                heavy: IsolatedRunner(
                    timeout_seconds=RENDER_TIMEOUT_SECONDS, slots=1, queue_seconds=60.0
                )
                for heavy in (False, True)
            }
            state.render_cache = RenderCache()
    return state.render_runners[what in HEAVY], state.render_cache


def rendered(
    request: Request, settings: Any, storage: Any, mesh_id: str, what: RenderRequest
) -> Response:
    """The cached or freshly computed answer to ``what`` for the stored mesh ``mesh_id``."""
    record = mesh_or_404(storage, mesh_id)
    config = current_config(settings)
    runner, cache = _runner_and_cache(request, what.what)
    key = (record.sha256, str(config.config_hash), what.key())
    media_type = MEDIA_TYPES[what.what]
    body = cache.get(key)
    if body is None:
        data = storage.get_mesh_bytes(record.id)
        if data is None:
            raise ApiError(404, "not_found", f"no mesh with id {mesh_id!r}")
        body = _run(runner, data, record.name, config.to_json(), what, settings)
        cache.put(key, body)
        cached = "miss"
    else:
        cached = "hit"
    return Response(
        content=body,
        media_type=media_type,
        headers={"X-Render-Cache": cached, "Cache-Control": "private, max-age=3600"},
    )


def _run(
    runner: IsolatedRunner,
    data: bytes,
    name: str,
    config_json: str,
    what: RenderRequest,
    settings: Any,
) -> bytes:
    try:
        out = runner.run(
            render, data, name, config_json, what, settings.max_vertices, settings.max_faces
        )
    except RunnerBusy as exc:
        raise ApiError(
            503,
            "busy",
            f"the picture computation slot stayed busy for {exc.seconds:g} s; retry later",
            headers={"Retry-After": "10"},
        ) from exc
    except ChildTimeout as exc:
        raise ApiError(
            504,
            "compute_timeout",
            f"the {what.what} computation took longer than "
            f"{exc.seconds:g} s and was stopped; ask for a smaller picture or fewer "
            "phases",
        ) from exc
    except ChildFailed as exc:
        if exc.kind in ("ValueError", "MeshLoadError"):
            raise ApiError(422, "invalid_request", exc.message) from exc
        raise ApiError(
            422,
            "compute_failed",
            f"the {what.what} of this mesh could not be computed: {exc.message} ({exc.kind})",
        ) from exc
    except ChildCrashed as exc:
        raise ApiError(
            422,
            "compute_failed",
            f"the {what.what} computation crashed (exit code "
            f"{exc.exitcode}); the mesh may be too large for the server's memory",
        ) from exc
    return bytes(out)


# The .png route comes first: ``{index}`` would otherwise also match "3.png".
@router.get(
    "/{mesh_id}/eigenfunctions/{index}.png",
    operation_id="getEigenfunctionPlot",
    summary="Picture of a complex eigenfunction at a phase vector",
    response_class=Response,
    responses={**_PNG, **problems(404, 422, 503, 504)},
)
def get_eigenfunction_png(
    request: Request,
    mesh_id: MeshId,
    index: Index,
    settings: SettingsDep,
    storage: StorageDep,
    phases: Phases = [],  # noqa: B006
    size: Size = 640,
) -> Response:
    """Phase as a cyclic colour, modulus as contour lines, isolated zeros marked with their
    index (+1 red, -1 blue), the cuts dashed (PNG)."""
    return rendered(
        request,
        settings,
        storage,
        mesh_id,
        RenderRequest("eigenfunction.png", index=index, phases=tuple(phases), size=size),
    )


@router.get(
    "/{mesh_id}/eigenfunctions/{index}",
    operation_id="getEigenfunction",
    summary="A complex eigenfunction at a phase vector: values per vertex, zeros, cuts",
    response_class=Response,
    responses={
        200: {"model": EigenfunctionOut, "description": "The eigenfunction."},
        **problems(404, 422, 503, 504),
    },
)
def get_eigenfunction(
    request: Request,
    mesh_id: MeshId,
    index: Index,
    settings: SettingsDep,
    storage: StorageDep,
    phases: Phases = [],  # noqa: B006
) -> Response:
    """Eigenfunction ``index`` of the bundle Laplacian (P1, Neumann) with the given phases:
    real and imaginary parts, modulus and phase per vertex, isolated zeros with their indices,
    and the cuts (vertex paths) the phases jump across."""
    return rendered(
        request,
        settings,
        storage,
        mesh_id,
        RenderRequest("eigenfunction", index=index, phases=tuple(phases)),
    )


@router.get(
    "/{mesh_id}/zeros",
    operation_id="getZeros",
    summary="Isolated zeros of a complex eigenfunction and their indices",
    response_class=Response,
    responses={
        200: {"model": ZerosOut, "description": "The zeros."},
        **problems(404, 422, 503, 504),
    },
)
def get_zeros(
    request: Request,
    mesh_id: MeshId,
    settings: SettingsDep,
    storage: StorageDep,
    index: Annotated[
        int, Query(ge=0, le=MAX_INDEX, description="Eigenfunction index, 0-based.")
    ] = 0,
    phases: Phases = [],  # noqa: B006
) -> Response:
    """Positions, faces and indices (+1 / -1) of the isolated zeros, and the index sum (0 on a
    closed surface, the boundary winding otherwise)."""
    return rendered(
        request,
        settings,
        storage,
        mesh_id,
        RenderRequest("zeros", index=index, phases=tuple(phases)),
    )


@router.get(
    "/{mesh_id}/nodal",
    operation_id="getNodal",
    summary="Zero sets of real eigenfunctions and the characteristic cycles they give",
    response_class=Response,
    responses={
        200: {"model": NodalOut, "description": "The characteristic cycles."},
        **problems(404, 422, 503, 504),
    },
)
def get_nodal(
    request: Request, mesh_id: MeshId, settings: SettingsDep, storage: StorageDep
) -> Response:
    """For each real bundle (phases 0 or π) the zero set of its first eigenfunction; one cycle
    per homology generator, shortest first, with its Z_2 class (paper §4.4–4.5)."""
    return rendered(request, settings, storage, mesh_id, RenderRequest("nodal"))


@router.get(
    "/{mesh_id}/geometry",
    operation_id="getGeometry",
    summary="Vertices and triangles of the mesh, for a 3D view",
    response_class=Response,
    responses={
        200: {"model": GeometryOut, "description": "Flat vertex and face arrays."},
        **problems(404, 503, 504),
    },
)
def get_geometry(
    request: Request, mesh_id: MeshId, settings: SettingsDep, storage: StorageDep
) -> Response:
    """The validated mesh as flat arrays (x, y, z per vertex; three vertex indices per
    triangle); for a solid, its boundary surface."""
    return rendered(request, settings, storage, mesh_id, RenderRequest("geometry"))


@router.get(
    "/{mesh_id}/thumbnail.png",
    operation_id="getThumbnail",
    summary="A small shaded picture of the mesh",
    response_class=Response,
    responses={**_PNG, **problems(404, 422, 503, 504)},
)
def get_thumbnail(
    request: Request,
    mesh_id: MeshId,
    settings: SettingsDep,
    storage: StorageDep,
    size: Annotated[
        int, Query(ge=MIN_SIZE, le=512, description="Width and height in pixels.")
    ] = 160,
) -> Response:
    """The mesh in grey, shaded by inclination to the viewer (PNG)."""
    return rendered(request, settings, storage, mesh_id, RenderRequest("thumbnail.png", size=size))


def sweep_png(
    request: Request, settings: Any, storage: Any, mesh_id: str, steps: int, k: int
) -> Response:
    """``spectrum.png`` with ``steps`` phases per generator, computed on demand (cached)."""
    return rendered(
        request, settings, storage, mesh_id, RenderRequest("spectrum.png", steps=steps, k=k)
    )
