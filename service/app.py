"""The FastAPI application factory.

>>> from service.settings import Settings
>>> app = create_app(Settings(database_url="sqlite:///:memory:", workers=0))
>>> sorted(app.openapi()["paths"])[:2]
['/healthz', '/v1/config']
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI

from service.api import collections as collection_routes
from service.api import jobs, meshes, page, pictures, search, system
from service.api.body_limit import BodySizeLimitMiddleware, CloseUnreadBodyMiddleware
from service.api.deps import SearchLimits, StorageProvider
from service.api.errors import PROBLEM_MEDIA_TYPE, install_error_handlers
from service.api.solid_upload import solid_runner
from service.api.system import package_version
from service.api.upload_slots import UploadSlots
from service.api.write_auth import WriteAuthMiddleware
from service.jobs.child import ChildPool
from service.render.cache import RenderCache
from service.settings import Settings, get_settings

DESCRIPTION = """\
Shape retrieval with spectra of complex line bundle Laplacians.

Upload triangle meshes (OBJ, PLY, STL, OFF); each is validated on upload and its descriptors
(Shape-DNA and heat-kernel signatures, ordinary and extended over a grid of phases) are computed
by background workers. Query nearest neighbours of a stored mesh or of an uploaded query mesh.

Errors are `application/problem+json` with a stable `code`. When the server sets
`PHASEDNA_API_KEY`, POST and DELETE need `Authorization: Bearer <key>`.
"""

TAGS = [
    {
        "name": "meshes",
        "description": "Upload, list, read and delete meshes; descriptors, "
        "spectra and neighbours of a stored mesh.",
    },
    {"name": "jobs", "description": "Background descriptor computations."},
    {"name": "search", "description": "Search by an uploaded query mesh."},
    {
        "name": "pictures",
        "description": "Eigenfunctions, zeros, characteristic cycles, "
        "spectral flow and thumbnails of a stored mesh.",
    },
    {
        "name": "collections",
        "description": "The collections that hold meshes and the calibrated metric of each.",
    },
    {"name": "system", "description": "Health and configuration."},
    {"name": "page", "description": "The web page for people."},
]


def create_app(
    settings: Settings | None = None,
    *,
    search_limits: SearchLimits | None = None,
    migrate: bool = True,
) -> FastAPI:
    """Build the phasedna API.

    Parameters
    ----------
    settings : Settings, optional
        Service settings; default :func:`service.settings.get_settings` (the environment). The
        app's routes see exactly these settings (``get_settings`` is overridden with them).
    search_limits : SearchLimits, optional
        Caps and timeout of ``POST /v1/search``; default derived from ``settings``.
    migrate : bool
        Run the database migrations once at the app's start-up (default). ``phasedna serve``,
        which migrates before starting its workers, passes False.

    Returns
    -------
    FastAPI
        The app. Building it touches no database; its start-up (lifespan) migrates, and the
        first request that needs the database opens it; ``app.state.storage_provider.get()``
        gives the ``Storage``.
    """
    settings = settings if settings is not None else get_settings()
    limits = search_limits if search_limits is not None else SearchLimits.from_settings(settings)
    provider = StorageProvider(settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if migrate:
            app.state.migration_error = provider.migrate()
        yield
        provider.close()
        app.state.search_runner.close()
        app.state.solid_runner.close()
        app.state.renders.shutdown()
        app.state.renders.close()

    app = FastAPI(
        title="phasedna",
        version=package_version(),
        description=DESCRIPTION,
        openapi_tags=TAGS,
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.storage_provider = provider
    app.state.migration_error = None  # the start-up migration's failure, if it failed
    app.state.search_limits = limits
    app.state.worker_pool = None  # set by ``phasedna serve`` when it runs workers
    app.state.upload_slots = UploadSlots(settings.upload_slots, settings.upload_queue_seconds)
    app.state.search_runner = ChildPool(
        timeout_seconds=limits.timeout_seconds,
        slots=limits.slots,
        queue_seconds=limits.queue_seconds,
    )
    app.state.solid_runner = solid_runner(settings)
    app.state.renders = pictures.render_scheduler(settings)
    app.state.render_cache = RenderCache()
    app.dependency_overrides[get_settings] = lambda: settings
    install_error_handlers(app)
    for module in (system, collection_routes, meshes, pictures, jobs, search, page):
        app.include_router(module.router)
    page.mount_static(app)
    app.state.route_methods = [
        (route.path_regex, frozenset(route.methods or ()))
        for module in (system, collection_routes, meshes, pictures, jobs, search, page)
        for route in module.router.routes
        if hasattr(route, "path_regex")
    ]
    app.add_middleware(
        BodySizeLimitMiddleware,
        limits={
            "/v1/meshes": settings.max_upload_bytes,
            "/v1/search": int(settings.search_max_bytes or settings.max_upload_bytes),
        },
    )
    app.add_middleware(WriteAuthMiddleware, api_key=settings.api_key)  # head only
    app.add_middleware(CloseUnreadBodyMiddleware)  # outermost: sees every answer

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            from fastapi.openapi.utils import get_openapi

            schema = get_openapi(
                title=app.title,
                version=app.version,
                description=app.description,
                routes=app.routes,
                tags=app.openapi_tags,
            )
            app.openapi_schema = _optional_security(_problem_media_types(schema))
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
    return app


def _optional_security(schema: dict[str, Any]) -> dict[str, Any]:
    """Declare the bearer key of the write operations as optional (``[{}, {HTTPBearer: []}]``):
    a server without ``PHASEDNA_API_KEY`` accepts writes without it, and the committed contract
    must not depend on the settings."""
    for path_item in schema.get("paths", {}).values():
        for operation in path_item.values():
            if isinstance(operation, dict) and operation.get("security"):
                requirements = [r for r in operation["security"] if r]
                operation["security"] = [{}, *requirements]
    return schema


def _problem_media_types(schema: dict[str, Any]) -> dict[str, Any]:
    """Declare every error body as ``application/problem+json`` with the ``Problem`` schema (what
    the handlers send), and drop the framework's default 422 where no parameter can fail
    validation (a route with only a string path id)."""
    problem = {"schema": {"$ref": "#/components/schemas/Problem"}}
    default_422 = {"$ref": "#/components/schemas/HTTPValidationError"}
    for path_item in schema.get("paths", {}).values():
        for operation in path_item.values():
            if not isinstance(operation, dict):
                continue
            responses = operation.get("responses", {})
            for status in list(responses):
                if str(status)[0] not in "45":
                    continue
                content = responses[status].get("content") or {}
                if any(c.get("schema") == default_422 for c in content.values()):
                    del responses[status]
                else:
                    responses[status]["content"] = {PROBLEM_MEDIA_TYPE: dict(problem)}
    components = schema.get("components", {}).get("schemas", {})
    for name in ("HTTPValidationError", "ValidationError"):
        components.pop(name, None)
    return schema
