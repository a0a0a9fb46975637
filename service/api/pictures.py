"""Routes for the paper's pictures and fields of a stored mesh: eigenfunctions at a phase vector
(JSON and PNG), isolated zeros, nodal sets and characteristic cycles, a fine spectral-flow sweep,
the mesh geometry for a 3D view and a thumbnail.

Each answer is computed from the stored mesh bytes in a killable child process with a wall-clock
limit, admitted by the app's :class:`service.render.scheduler.RenderScheduler` (one slot for
the quick renders, one for the heavy ones), and cached by (mesh content, descriptor config,
request) in :class:`service.render.cache.RenderCache`. The routes are ``async``: a render that
waits for its slot holds no request thread; the queue is bounded (429 ``too_many_renders`` with
``Retry-After``), each client has a share of it, identical concurrent requests are computed once
(``X-Render-Cache: shared``), and a shutdown refuses what waits (503 ``shutting_down``). With
``PHASEDNA_RENDER_KEY_REQUIRED`` on a keyed server the expensive renders need the key. None of
them needs the descriptor job to be done.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Path, Query, Request, Response
from pydantic import BaseModel, Field
from starlette.concurrency import run_in_threadpool

from service.api.child_problems import child_problems
from service.api.deps import (
    MeshId,
    SettingsDep,
    StorageDep,
    current_config,
    mesh_or_404,
    write_access_error,
)
from service.api.errors import ApiError
from service.api.responses import problems
from service.jobs.outcome import SYNCHRONOUS_TIMEOUT_SECONDS, compute_timeout, render_with
from service.render.cache import RenderCache
from service.render.scheduler import RenderRefused, RenderScheduler, RenderShutdown
from service.render.schemas import EigenfunctionOut, GeometryOut, NodalOut, ZerosOut
from service.render.tasks import MEDIA_TYPES, RenderRequest
from service.settings import Settings
from service.store.storage import Storage

router = APIRouter(prefix="/v1/meshes", tags=["pictures"])

#: Wall-clock limit of one render (mesh parsing included), seconds: the synchronous limit of
#: the one timeout policy (:func:`service.jobs.outcome.compute_timeout`).
RENDER_TIMEOUT_SECONDS = SYNCHRONOUS_TIMEOUT_SECONDS
#: Largest eigenfunction index; largest picture width; sweep limits.
MAX_INDEX, MIN_SIZE, MAX_SIZE, MAX_STEPS, MAX_SWEEP_K = 31, 64, 1600, 65, 24
#: Pictures wider than this are expensive renders (``PHASEDNA_RENDER_KEY_REQUIRED``), pixels.
LARGE_PICTURE = 1024
PHASE_LIMIT = 2 * math.pi
#: The statuses every picture route may answer besides its own (401: the expensive ones).
RENDER_PROBLEMS = (404, 422, 429, 500, 503, 504, 507)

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

#: Renders that solve many eigenproblems; they get a slot of their own so that they never hold up
#: the interactive ones (an eigenfunction at a new phase, a thumbnail).
HEAVY = frozenset({"spectrum.png", "nodal"})


def render_route(
    path: str,
    operation_id: str,
    summary: str,
    json: tuple[type[BaseModel], str] | None = None,
    statuses: tuple[int, ...] = RENDER_PROBLEMS,
) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """``GET path`` of a picture route: its answer is the rendered bytes as they are, a PNG or,
    with ``json`` = (model, description), JSON that ``model`` documents; ``statuses`` are the
    problems it may answer."""
    ok: dict[int | str, dict[str, Any]] = (
        _PNG if json is None else {200: {"model": json[0], "description": json[1]}}
    )
    return router.get(
        path,
        operation_id=operation_id,
        summary=summary,
        response_class=Response,
        responses={**ok, **problems(*statuses)},
    )


def render_scheduler(settings: Settings) -> RenderScheduler:
    """The app's render admission: one quick and one heavy slot, the queue and share limits of
    ``settings``."""
    return RenderScheduler(
        {"quick": 1, "heavy": 1},
        queue=int(settings.render_queue),
        share=int(settings.render_client_share),
        timeout_seconds=compute_timeout(settings, synchronous=True) or RENDER_TIMEOUT_SECONDS,
    )


def is_expensive(what: RenderRequest) -> bool:
    """Sweeps, characteristic cycles and pictures wider than :data:`LARGE_PICTURE`."""
    large = what.what.endswith(".png") and what.size > LARGE_PICTURE
    return what.what == "nodal" or (what.what == "spectrum.png" and what.steps > 0) or large


def _require_key(request: Request, settings: Settings, what: RenderRequest) -> None:
    if not (settings.render_key_required and settings.api_key and is_expensive(what)):
        return
    error = write_access_error(settings.api_key, request.headers.get("authorization"))
    if error is not None:
        raise ApiError(
            401,
            "unauthorized",
            "this server requires its API key for expensive renders (spectral-flow sweeps, "
            f"characteristic cycles, pictures wider than {LARGE_PICTURE} pixels; setting "
            "PHASEDNA_RENDER_KEY_REQUIRED): send the header 'Authorization: Bearer <key>'",
            headers=error.headers,
        )


async def rendered(
    request: Request, settings: Settings, storage: Storage, mesh_id: str, what: RenderRequest
) -> Response:
    """The cached or freshly computed answer to ``what`` for the stored mesh ``mesh_id``."""
    _require_key(request, settings, what)
    record = await run_in_threadpool(mesh_or_404, storage, mesh_id)
    config = current_config(settings)
    state = request.app.state
    renders: RenderScheduler = state.renders
    cache: RenderCache = state.render_cache
    key = (record.sha256, str(config.config_hash), what.key())
    media_type = MEDIA_TYPES[what.what]
    body = cache.get(key)
    if body is None:

        def prepare() -> tuple[Any, ...]:  # in the render thread, once the slot is taken
            data = storage.get_mesh_bytes(record.id)
            if data is None:
                raise ApiError(404, "not_found", f"no mesh with id {mesh_id!r}")
            return (
                settings.compute_module,
                data,
                record.name,
                config.to_json(),
                what,
                settings.max_vertices,
                settings.max_faces,
            )

        client = request.client.host if request.client else "unknown"
        body, shared = await _run(renders, key, client, what, prepare)
        cache.put(key, body)
        cached = "shared" if shared else "miss"
    else:
        cached = "hit"
    return Response(
        content=body,
        media_type=media_type,
        headers={"X-Render-Cache": cached, "Cache-Control": "private, max-age=3600"},
    )


async def _run(
    renders: RenderScheduler, key: Any, client: str, what: RenderRequest, prepare: Any
) -> tuple[bytes, bool]:
    lane = "heavy" if what.what in HEAVY else "quick"
    try:
        with child_problems(
            f"the {what.what} of this mesh",
            slot="the picture computation slot",
            timeout_hint="ask for a smaller picture or fewer phases",
            invalid_kinds=frozenset({"ValueError", "MeshLoadError"}),
        ):
            out, shared = await renders.run(lane, key, client, render_with, prepare)
    except RenderRefused as exc:
        raise ApiError(
            429, "too_many_renders", exc.message, headers={"Retry-After": str(exc.retry_after)}
        ) from exc
    except RenderShutdown as exc:
        raise ApiError(
            503,
            "shutting_down",
            f"{exc}; the render was not computed, retry in a moment",
            headers={"Retry-After": "5"},
        ) from exc
    return bytes(out), shared


@dataclass(frozen=True)
class MeshRender:
    """A stored mesh to render, with the request context that renders it."""

    request: Request
    settings: Settings
    storage: Storage
    mesh_id: str

    async def render(self, what: RenderRequest) -> Response:
        """The cached or freshly computed answer to ``what`` (see :func:`rendered`)."""
        return await rendered(self.request, self.settings, self.storage, self.mesh_id, what)


async def mesh_render(
    request: Request, mesh_id: MeshId, settings: SettingsDep, storage: StorageDep
) -> MeshRender:
    """Dependency of every picture route: the stored mesh it renders."""
    return MeshRender(request, settings, storage, mesh_id)


MeshRenderDep = Annotated[MeshRender, Depends(mesh_render)]


@dataclass(frozen=True)
class EigenfunctionParams:
    """The parameters both eigenfunction routes take: the mesh, the eigenfunction index and
    the phases."""

    target: MeshRender
    index: int
    phases: tuple[float, ...]

    async def render(self, what: str, **options: Any) -> Response:
        """The answer to the render ``what`` of this eigenfunction (``options``: e.g. size)."""
        return await self.target.render(
            RenderRequest(what, index=self.index, phases=self.phases, **options)
        )


async def eigenfunction_index(index: Index) -> int:
    """Dependency of the eigenfunction index (a path parameter after the mesh id)."""
    return index


async def eigenfunction_params(
    target: MeshRenderDep,
    index: Annotated[int, Depends(eigenfunction_index)],
    phases: Phases = [],  # noqa: B006
) -> EigenfunctionParams:
    """Dependency of the eigenfunction routes: their shared path and query parameters."""
    return EigenfunctionParams(target, index, tuple(phases))


EigenfunctionDep = Annotated[EigenfunctionParams, Depends(eigenfunction_params)]


async def picture_size(size: Size = 640) -> int:
    """Dependency of the picture width (after the eigenfunction's own parameters)."""
    return size


# The .png route comes first: ``{index}`` would otherwise also match "3.png".
@render_route(
    "/{mesh_id}/eigenfunctions/{index}.png",
    "getEigenfunctionPlot",
    "Picture of a complex eigenfunction at a phase vector",
    statuses=(401, *RENDER_PROBLEMS),
)
async def get_eigenfunction_png(
    params: EigenfunctionDep, size: Annotated[int, Depends(picture_size)]
) -> Response:
    """Phase as a cyclic colour, modulus as contour lines, isolated zeros marked with their
    index (+1 red, -1 blue), the cuts dashed (PNG)."""
    return await params.render("eigenfunction.png", size=size)


@render_route(
    "/{mesh_id}/eigenfunctions/{index}",
    "getEigenfunction",
    "A complex eigenfunction at a phase vector: values per vertex, zeros, cuts",
    json=(EigenfunctionOut, "The eigenfunction."),
)
async def get_eigenfunction(params: EigenfunctionDep) -> Response:
    """Eigenfunction ``index`` of the bundle Laplacian (P1, Neumann) with the given phases:
    real and imaginary parts, modulus and phase per vertex, isolated zeros with their indices,
    and the cuts (vertex paths) the phases jump across."""
    return await params.render("eigenfunction")


@render_route(
    "/{mesh_id}/zeros",
    "getZeros",
    "Isolated zeros of a complex eigenfunction and their indices",
    json=(ZerosOut, "The zeros."),
)
async def get_zeros(
    target: MeshRenderDep,
    index: Annotated[
        int, Query(ge=0, le=MAX_INDEX, description="Eigenfunction index, 0-based.")
    ] = 0,
    phases: Phases = [],  # noqa: B006
) -> Response:
    """Positions, faces and indices (+1 / -1) of the isolated zeros, and the index sum (0 on a
    closed surface, the boundary winding otherwise)."""
    return await target.render(RenderRequest("zeros", index=index, phases=tuple(phases)))


@render_route(
    "/{mesh_id}/nodal",
    "getNodal",
    "Zero sets of real eigenfunctions and the characteristic cycles they give",
    json=(NodalOut, "The characteristic cycles."),
    statuses=(401, *RENDER_PROBLEMS),
)
async def get_nodal(target: MeshRenderDep) -> Response:
    """For each real bundle (phases 0 or π) the zero set of its first eigenfunction; one cycle
    per homology generator, shortest first, with its Z_2 class (paper §4.4–4.5)."""
    return await target.render(RenderRequest("nodal"))


@render_route(
    "/{mesh_id}/geometry",
    "getGeometry",
    "Vertices and triangles of the mesh, for a 3D view",
    json=(GeometryOut, "Flat vertex and face arrays."),
    statuses=(404, 429, 503, 504),
)
async def get_geometry(target: MeshRenderDep) -> Response:
    """The validated mesh as flat arrays (x, y, z per vertex; three vertex indices per
    triangle); for a solid, its boundary surface."""
    return await target.render(RenderRequest("geometry"))


@render_route("/{mesh_id}/thumbnail.png", "getThumbnail", "A small shaded picture of the mesh")
async def get_thumbnail(
    target: MeshRenderDep,
    size: Annotated[
        int, Query(ge=MIN_SIZE, le=512, description="Width and height in pixels.")
    ] = 160,
) -> Response:
    """The mesh in grey, shaded by inclination to the viewer (PNG)."""
    return await target.render(RenderRequest("thumbnail.png", size=size))


async def sweep_png(
    request: Request, settings: Settings, storage: Storage, mesh_id: str, steps: int, k: int
) -> Response:
    """``spectrum.png`` with ``steps`` phases per generator, computed on demand (cached)."""
    return await rendered(
        request, settings, storage, mesh_id, RenderRequest("spectrum.png", steps=steps, k=k)
    )
