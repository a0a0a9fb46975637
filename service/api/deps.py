"""Dependencies shared by the route modules: settings, storage, auth, uploads, parameters.

Routes stay thin: they take what they need from here, call :class:`service.store.storage.Storage` and
:func:`service.ingest.loader.parse_mesh`, and turn records into :mod:`service.api.schemas` models.
"""

from __future__ import annotations

import hmac
import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Any

from fastapi import Depends, Path, Query, Request, UploadFile
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import BaseModel

from service.api.errors import ApiError
from service.api.schemas import (
    DescriptorKind,
    JobOut,
    MeshOut,
    NeighborOut,
    Topology,
)
from service.api.upload_slots import UploadSlots
from service.ingest.topology import topology_dict
from service.jobs.child import ChildPool
from service.limits import COLLECTION_RULE, is_valid_id
from service.retrieval.backends import make_neighbor_index
from service.settings import Settings, get_settings, load_config
from service.store.db import SchemaError
from service.store.pgvector_probe import PgvectorUnavailable
from service.store.storage import JobRecord, MeshRecord, Neighbor, Storage

if TYPE_CHECKING:
    from solver import DescriptorConfig

__all__ = [
    "DESCRIBED_MESH_PROBLEMS",
    "KindQuery",
    "MeshId",
    "RunnerDep",
    "SearchLimits",
    "SettingsDep",
    "SolidRunnerDep",
    "StorageDep",
    "StorageProvider",
    "UploadSlotsDep",
    "check_kind",
    "config_kinds",
    "current_config",
    "described_mesh",
    "get_runner",
    "get_search_limits",
    "get_settings",
    "get_storage",
    "get_solid_runner",
    "get_upload_slots",
    "is_valid_id",
    "job_out",
    "mesh_or_404",
    "mesh_out",
    "neighbor_out",
    "read_upload",
    "require_done",
    "require_multipart",
    "require_single_file",
    "require_write_access",
    "topology_dict",
    "write_access_error",
]


@dataclass(frozen=True)
class SearchLimits:
    """Limits of ``POST /v1/search``, which computes a descriptor while the client waits.

    Parameters
    ----------
    max_vertices, max_faces : int
        Largest query mesh. Far below the upload caps (500k / 1M by default) because the
        computation is synchronous: with the default descriptor config and one BLAS thread a
        10k-vertex torus took 28 s and a 25.6k-vertex one 79 s on a busy 2-core machine, so 25k
        vertices stays within the default timeout. Larger queries should be uploaded (computed
        in the background) and compared with ``GET /v1/meshes/{id}/neighbors``.
    timeout_seconds : float
        Wall-clock limit of the computation; the computing process is killed past it.
    slots : int
        Number of query computations that may run at the same time.
    queue_seconds : float
        How long a query waits for a free slot before it is refused with 503 ``busy``.
    """

    max_vertices: int = 25_000
    max_faces: int = 50_000
    timeout_seconds: float = 120.0
    slots: int = 2
    queue_seconds: float = 30.0

    @classmethod
    def from_settings(cls, settings: Settings) -> SearchLimits:
        """The default limits, never above the upload caps of ``settings``; the timeout of the
        one policy (:func:`service.jobs.outcome.compute_timeout`)."""
        from service.jobs.outcome import compute_timeout

        base = cls()
        return cls(
            max_vertices=min(base.max_vertices, settings.max_vertices),
            max_faces=min(base.max_faces, settings.max_faces),
            timeout_seconds=compute_timeout(settings, synchronous=True) or base.timeout_seconds,
            slots=base.slots,
            queue_seconds=base.queue_seconds,
        )


class StorageProvider:
    """Creates the app's :class:`~service.store.storage.Storage` on first use (thread-safe).

    Creating the app therefore touches no database (``openapi_export`` needs none); the app's
    start-up runs the migrations (:meth:`migrate`) and the first request opens it, never
    migrating: a database behind the code's schema is 503 ``unavailable`` naming
    ``phasedna migrate``.
    """

    def __init__(self, settings: Settings) -> None:
        self._settings = settings
        self._storage: Storage | None = None
        self._lock = threading.Lock()

    def migrate(self) -> Exception | None:
        """Bring the database to the newest schema (the app's start-up); the failure, if any,
        is returned, and requests then answer 503 ``unavailable`` until it is fixed."""
        from service.store.db import make_engine, upgrade_database

        try:
            engine = make_engine(self._settings.database_url)
            try:
                upgrade_database(engine, neighbor_backend=self._settings.neighbor_backend)
            finally:
                engine.dispose()
        except Exception as exc:  # noqa: BLE001 - reported by the first request instead
            return exc
        return None

    def get(self) -> Storage:
        """The storage; 503 ``unavailable`` while the database cannot be opened or its schema
        is behind the code (retried on the next call)."""
        if self._storage is None:
            with self._lock:
                if self._storage is None:
                    try:
                        self._storage = Storage(self._settings, index=make_neighbor_index)
                    except (SchemaError, PgvectorUnavailable) as exc:
                        raise ApiError(503, "unavailable", str(exc)) from exc
                    except Exception as exc:  # noqa: BLE001 - any open failure is "unavailable"
                        from service.api.health import describe_failure

                        raise ApiError(
                            503,
                            "unavailable",
                            f"the database cannot be opened ({describe_failure(exc)}); "
                            "check PHASEDNA_DATABASE_URL and the disk",
                        ) from exc
        return self._storage

    def close(self) -> None:
        """Dispose of the storage's engine if it was created."""
        with self._lock:
            storage, self._storage = self._storage, None
        if storage is not None:
            storage.close()


SettingsDep = Annotated[Settings, Depends(get_settings)]

#: A mesh id in a route's path (any other string is answered 404 by :func:`mesh_or_404`).
MeshId = Annotated[str, Path(description="Mesh id (32 hex digits); anything else is 404.")]

#: The descriptor kind a route reads (``?kind=``; default: the service's default kind).
KindQuery = Annotated[DescriptorKind, Query(description="Descriptor kind.")]


def get_storage(request: Request) -> Storage:
    """The app's :class:`~service.store.storage.Storage` (one per app, sessions per call)."""
    provider: StorageProvider = request.app.state.storage_provider
    return provider.get()


#: The storage as a route parameter type.
StorageDep = Annotated[Storage, Depends(get_storage)]


def get_runner(request: Request) -> ChildPool:
    """The app's :class:`service.jobs.child.ChildPool` for query computations."""
    runner: ChildPool = request.app.state.search_runner
    return runner


def get_solid_runner(request: Request) -> ChildPool:
    """The app's :class:`service.jobs.child.ChildPool` that reads solid uploads."""
    runner: ChildPool = request.app.state.solid_runner
    return runner


def get_upload_slots(request: Request) -> UploadSlots:
    """The app's :class:`service.api.upload_slots.UploadSlots`."""
    slots: UploadSlots = request.app.state.upload_slots
    return slots


#: The query computation pool, the solid parsing pool and the upload slots as route parameter
#: types.
RunnerDep = Annotated[ChildPool, Depends(get_runner)]
SolidRunnerDep = Annotated[ChildPool, Depends(get_solid_runner)]
UploadSlotsDep = Annotated[UploadSlots, Depends(get_upload_slots)]


def get_search_limits(request: Request) -> SearchLimits:
    """The app's :class:`SearchLimits`."""
    limits: SearchLimits = request.app.state.search_limits
    return limits


_bearer = HTTPBearer(
    auto_error=False,
    description="Required on POST and DELETE when the server sets PHASEDNA_API_KEY.",
)


def write_access_error(expected: str | None, authorization: str | None) -> ApiError | None:
    """The 401 ``unauthorized`` for a write with this ``Authorization`` header, or None when the
    header carries the key (or no key is set). Shared by the route dependency and the
    head-only check of :mod:`service.api.write_auth`."""
    if not expected:
        return None
    challenge = {"WWW-Authenticate": 'Bearer realm="phasedna"'}
    scheme, _, token = (authorization or "").partition(" ")
    if not authorization or scheme.lower() != "bearer" or not token.strip():
        return ApiError(
            401,
            "unauthorized",
            "this server requires an API key for writes; send the header "
            "'Authorization: Bearer <key>'",
            headers=challenge,
        )
    if not hmac.compare_digest(token.strip().encode(), expected.encode()):
        return ApiError(
            401,
            "unauthorized",
            "the API key in 'Authorization: Bearer' is wrong; use the key the server "
            "was started with (PHASEDNA_API_KEY)",
            headers=challenge,
        )
    return None


def require_write_access(
    settings: SettingsDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """Refuse a write without the right ``Authorization: Bearer <key>`` when a key is set."""
    header = None if credentials is None else f"Bearer {credentials.credentials}"
    error = write_access_error(settings.api_key, header)
    if error is not None:
        raise error


def require_multipart(request: Request) -> None:
    """Refuse a body that is not ``multipart/form-data`` with 415 ``unsupported_media_type``."""
    content_type = request.headers.get("content-type", "")
    if content_type.split(";", 1)[0].strip().lower() != "multipart/form-data":
        shown = content_type or "none"
        raise ApiError(
            415,
            "unsupported_media_type",
            f"the request body must be multipart/form-data with the mesh in the field "
            f"'file', got content type {shown!r}",
        )


def read_upload(file: UploadFile, limit: int) -> bytes:
    """Read an uploaded file part, at most ``limit`` bytes (a second guard after the streaming
    limit of :mod:`service.api.body_limit`), in one read (no list of chunks to join: the upload
    is held once). Empty files are returned as ``b""``; the loader refuses them with
    ``empty_mesh``."""
    file.file.seek(0)
    data = file.file.read(limit + 1)
    if len(data) > limit:
        raise ApiError(
            413,
            "too_large",
            f"the uploaded file has more than {limit} bytes, the upload limit; "
            "upload a smaller or decimated mesh",
        )
    return bytes(data)


async def require_single_file(request: Request) -> None:
    """One rule per form field on the upload routes (the form is already parsed and cached):
    exactly one ``file`` part (422 for two), and an empty ``collection`` is refused as the list
    route refuses it, not silently replaced by the default."""
    form = await request.form()
    parts = form.getlist("file")
    if len(parts) > 1:
        raise ApiError(
            422,
            "invalid_request",
            f"form field 'file': the request has {len(parts)} 'file' parts; send "
            "exactly one mesh per request",
            errors=[
                {
                    "loc": ["body", "file"],
                    "msg": "more than one file part",
                    "type": "too_many_parts",
                }
            ],
        )
    for value in form.getlist("collection"):
        if isinstance(value, str) and not value.strip():
            raise ApiError(
                422,
                "invalid_request",
                "form field 'collection': an empty collection name is not valid; "
                f"leave the field out for the default collection or give {COLLECTION_RULE}",
                errors=[
                    {
                        "loc": ["body", "collection"],
                        "msg": "empty collection",
                        "type": "string_too_short",
                    }
                ],
            )


def mesh_or_404(storage: Storage, mesh_id: str) -> MeshRecord:
    """The stored mesh record, or 404 ``not_found`` (also for a malformed id)."""
    record = storage.get_mesh(mesh_id) if is_valid_id(mesh_id) else None
    if record is None:
        raise ApiError(
            404, "not_found", f"no mesh with id {mesh_id!r}; list meshes with GET /v1/meshes"
        )
    return record


#: The problems :func:`described_mesh` answers: unknown mesh, descriptors not ready, kind not
#: computed by this server.
DESCRIBED_MESH_PROBLEMS = (404, 409, 422)


def described_mesh(
    settings: Settings, storage: Storage, mesh_id: str, kind: DescriptorKind
) -> MeshRecord:
    """The record of a stored mesh whose ``kind`` descriptor a route reads: 422 when this
    server's config does not compute ``kind`` (:func:`check_kind`), 404 for an unknown mesh,
    409 until its descriptors are computed (:func:`require_done`)."""
    check_kind(settings, kind)
    record = mesh_or_404(storage, mesh_id)
    require_done(record)
    return record


def require_done(record: MeshRecord) -> None:
    """409 ``not_ready`` unless the mesh's descriptors are computed."""
    if record.status == "done":
        return
    if record.status == "failed":
        raise ApiError(
            409,
            "not_ready",
            f"the descriptor computation of mesh {record.id} failed; see "
            f"GET /v1/jobs/{record.job_id} for the error",
        )
    raise ApiError(
        409,
        "not_ready",
        f"the descriptors of mesh {record.id} are not computed yet (status "
        f"{record.status!r}); poll GET /v1/jobs/{record.job_id} until it is 'done'",
    )


def mesh_out(record: MeshRecord) -> MeshOut:
    """Response model of a ``MeshRecord``."""
    topology = Topology.model_validate(_topology_fields(record.topology))
    return MeshOut(**record_fields(record, MeshOut, "topology"), topology=topology)


def record_fields(record: object, model: type[BaseModel], *left_out: str) -> dict[str, Any]:
    """The fields of the response ``model`` read off a store ``record`` by name (a record and
    its response model share their field names; the model validates the values), but
    ``left_out``."""
    return {name: getattr(record, name) for name in model.model_fields if name not in left_out}


def _topology_fields(topology: dict[str, Any]) -> dict[str, Any]:
    keys = Topology.model_fields.keys()
    return {k: topology[k] for k in keys if k in topology}


def job_out(record: JobRecord) -> JobOut:
    """Response model of a ``JobRecord``."""
    return JobOut(**record_fields(record, JobOut))


def neighbor_out(neighbor: Neighbor) -> NeighborOut:
    """Response model of a storage ``Neighbor``."""
    return NeighborOut(
        id=neighbor.id, name=neighbor.name, label=neighbor.label, distance=float(neighbor.distance)
    )


def current_config(settings: Settings) -> DescriptorConfig:
    """The ``DescriptorConfig`` this server computes with (``PHASEDNA_DESCRIPTOR_CONFIG`` or the
    documented default)."""
    return load_config(settings)


def config_kinds(config: DescriptorConfig) -> list[DescriptorKind]:
    """Descriptor kinds produced under ``config``, in :class:`DescriptorKind` order."""
    produced = {str(k) for k in config.kinds}
    return [k for k in DescriptorKind if k.value in produced]


def check_kind(settings: Settings, kind: DescriptorKind) -> None:
    """422 ``invalid_request`` when the current config does not produce ``kind``."""
    available = config_kinds(current_config(settings))
    if kind not in available:
        names = ", ".join(k.value for k in available)
        raise ApiError(
            422,
            "invalid_request",
            f"descriptor kind {kind.value!r} is not computed by this server's "
            f"descriptor config; use one of: {names}",
        )
