"""Service configuration, read from the environment (prefix ``PHASEDNA_``).

Every value is checked when the settings are built; an unsafe or meaningless value is refused
with a message that names the variable, the value and the accepted range, so a misconfigured
deployment fails at start-up rather than at the first upload.

The descriptor configuration has one loader, :func:`load_config`: from the settings
(``PHASEDNA_DESCRIPTOR_CONFIG`` or the documented default), from a stored JSON text, or the default.

>>> s = Settings(database_url="sqlite:///:memory:", workers=0)
>>> s.search_max_bytes == s.max_upload_bytes
True
>>> load_config(s).config_hash == load_config(load_config(None).to_json()).config_hash
True
"""

from __future__ import annotations

import json
from functools import lru_cache
from typing import TYPE_CHECKING, Any, Literal, TypeAlias

from pydantic import (
    Field,
    JsonValue,
    ValidationError,
    ValidationInfo,
    ValidatorFunctionWrapHandler,
    field_validator,
    model_validator,
)
from pydantic.fields import FieldInfo
from pydantic_settings import BaseSettings, SettingsConfigDict

if TYPE_CHECKING:
    from solver import DescriptorConfig

MIB = 1024 * 1024

#: Hard ceilings: values above these are refused as unsafe, not merely large.
MAX_UPLOAD_CEILING = 1024 * MIB
MAX_VERTICES_CEILING = 20_000_000
MAX_FACES_CEILING = 40_000_000
MAX_WORKERS = 64
MIN_API_KEY_LENGTH = 16


#: The database of a service started without ``PHASEDNA_DATABASE_URL``.
DEFAULT_DATABASE_URL = "sqlite:///var/phasedna.db"

#: Nearest-neighbour search backends (``PHASEDNA_NEIGHBOR_BACKEND``).
NeighborBackend: TypeAlias = Literal["exact", "hnswlib", "faiss", "pgvector"]

#: Repair modes of the mesh loader (``PHASEDNA_REPAIR``): ``"on"`` repairs what has one sound
#: repair and records it, ``"strict"`` refuses every mesh that needs a repair.
RepairMode: TypeAlias = Literal["on", "strict"]

#: pydantic error types of a value outside a field's bounds, and of a value that is no number.
BOUND_ERRORS = frozenset({"greater_than", "greater_than_equal", "less_than_equal"})
NUMBER_ERRORS = frozenset({"int_parsing", "int_from_float", "float_parsing"})


def bounded(
    default: Any,
    *,
    ge: float | None = None,
    le: float | None = None,
    gt: float | None = None,
    unit: str = "",
    hint: str = "",
) -> Any:
    """A settings field with the bounds ``ge`` / ``gt`` .. ``le`` (pydantic's own constraints);
    ``unit`` and ``hint`` complete the message of a refused value (:func:`bound_message`)."""
    extra: dict[str, JsonValue] = {"unit": unit, "hint": hint}
    return Field(default, ge=ge, le=le, gt=gt, json_schema_extra=extra)


def _number(x: object) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def bound_message(name: str, value: object, field: FieldInfo, not_a_number: bool) -> str:
    """The refusal of ``value`` for the settings field ``name``: the variable, the value and the
    accepted range of ``field``'s bounds (e.g. ``PHASEDNA_PORT=0 is outside 1 .. 65535``), then
    the field's hint."""
    bounds = {k: getattr(m, k) for m in field.metadata for k in ("ge", "gt", "le") if hasattr(m, k)}
    extra = field.json_schema_extra if isinstance(field.json_schema_extra, dict) else {}
    unit = f" {extra['unit']}" if extra.get("unit") else ""
    lo, hi = bounds.get("ge"), bounds.get("le")
    if lo is not None and hi is not None:
        accepted = f"{_number(lo)} .. {_number(hi)}{unit}"
        refusal = f"is outside {accepted}"
    elif "gt" in bounds:
        accepted = f"greater than {_number(bounds['gt'])}{unit}"
        refusal = f"must be {accepted}"
    else:
        accepted = f"at least {_number(lo)}{unit}"
        refusal = f"is below {_number(lo)}{unit}"
    variable = f"PHASEDNA_{name.upper()}"
    if not_a_number:
        text = f"{variable}={value!r} is not a number; accepted: {accepted}"
    else:
        text = f"{variable}={value} {refusal}"
    return f"{text}; {extra['hint']}" if extra.get("hint") else text


class Settings(BaseSettings):
    """phasedna service settings.

    Environment variables are the upper-case field names with the prefix ``PHASEDNA_``, e.g.
    ``PHASEDNA_DATABASE_URL``, ``PHASEDNA_WORKERS``, ``PHASEDNA_API_KEY``.

    Attributes
    ----------
    database_url : str
        Any SQLAlchemy URL. The default is an SQLite file ``var/phasedna.db`` relative to the
        working directory (its folder is created on first use).
    max_upload_bytes : int
        Largest accepted mesh upload, bytes.
    max_vertices, max_faces : int
        Largest accepted mesh after parsing.
    workers : int
        Number of worker processes the server starts (0: none, run ``phasedna worker`` apart).
    http_processes : int
        HTTP processes ``phasedna serve`` answers requests from, on one port (1: the server's
        own process; more: :mod:`service.api.processes`).
    api_key : str or None
        When set, write endpoints require it. At least 16 characters, no whitespace.
    lease_seconds : float
        How long a worker's claim on a job lasts without a heartbeat, seconds. A killed worker's
        job is retried by another worker once its lease has expired.
    max_attempts : int
        Attempts per job (a hard crash of the computation counts as one) before it fails.
    search_max_bytes : int
        Largest accepted query mesh for search-by-upload, bytes (default: ``max_upload_bytes``).
    host, port : str, int
        Address the HTTP server binds to.
    job_timeout_seconds : float or None
        Wall-clock limit for one computation; the computing process is killed past it.
    job_memory_mb : int or None
        Address-space limit of the computing process, MiB (POSIX only); None: no limit.
    poll_seconds : float
        How often an idle worker looks for new jobs, seconds.
    descriptor_config : str or None
        JSON of a ``DescriptorConfig`` to use instead of the documented default.
    upload_slots : int
        Uploads parsed at the same time; one more waits for a slot.
    upload_queue_seconds : float
        How long an upload waits for a parsing slot before it is refused with 429 ``too_many_uploads``
        (``Retry-After`` set).
    header_timeout_seconds : float
        A connection that has not sent a complete request head within this time is closed.
    keep_alive_seconds : float
        An idle keep-alive connection is closed after this time.
    max_connections : int
        Connections and tasks the HTTP server serves at once; one more is answered 503.
    neighbor_backend : {"exact", "hnswlib", "faiss", "pgvector"}
        Nearest-neighbour search: exact (default), or an HNSW graph with exact re-rank
        (``service.retrieval.approximate``) for collections of 5000 vectors and more, saved
        beside an SQLite database file; or ``pgvector``: HNSW indexes inside PostgreSQL shared by
        every API process (``service.retrieval.pgvector``; PostgreSQL only). Only ``pgvector``
        touches the server's ``vector`` extension: its start-up checks that the extension runs
        on the server's CPU (``service.store.pgvector_probe``) and refuses in one line if not.
    hnsw_ef_search : int or None
        Search beam of the HNSW backends (``hnswlib`` / ``faiss`` / ``pgvector``): larger is
        slower with a higher recall before the exact re-rank; a search-time parameter (no
        rebuild). None: the backend's default (128 for the graphs, 150 for pgvector).
    index_dir : str or None
        Folder for saved neighbour-index files (HNSW graphs, snapshots of the exact search's
        matrices) that make a cold start fast; default: beside an SQLite database file
        (``<db>.graphs``, ``<db>.matrices``), none for PostgreSQL. Deleting it is always safe.
    repair : {"on", "strict"}
        ``on``: a mesh that is invalid as stored is repaired where one repair is sound, and the
        repairs are stored with it and shown; ``strict``: such a mesh is refused instead.
    solid_parse_memory_mb : int
        Address-space limit of the child process that reads a solid upload (Medit, Gmsh, legacy
        VTK) with meshio, MiB; a solid that needs more is refused with 413 ``too_large``.
    max_connections_per_peer : int
        Connections one client address may hold open at once; one more is answered 503 and
        closed, so one flooding client cannot take the server's ``max_connections`` from others.
    body_timeout_seconds : float
        A request body must arrive complete within this time of its head; otherwise the request
        is answered 408 ``request_timeout`` and the connection closed.
    render_queue : int
        Picture renders waiting for each of the two render slots (quick, heavy); one more is
        refused with 429 ``too_many_renders`` (``Retry-After`` set). Waiting holds no request
        thread.
    render_client_share : int
        Renders one client address may have waiting or running at once; one more is 429
        ``too_many_renders``. Above the six connections a browser opens to a host, so one page
        of thumbnails never reaches it.
    render_key_required : bool
        On a server with ``api_key``, the expensive renders (spectral-flow sweeps, characteristic
        cycles, pictures wider than 1024 pixels) need the key too (401 without it).
    compute_module : str or None
        Module whose ``compute`` (and ``render``) the computing processes run instead of
        :mod:`service.jobs.compute`'s (:func:`service.jobs.outcome.computing_module`). For the
        test suite's failing doubles only; leave unset.
    """

    model_config = SettingsConfigDict(
        env_prefix="PHASEDNA_", extra="ignore", frozen=True, hide_input_in_errors=True
    )

    database_url: str = DEFAULT_DATABASE_URL
    max_upload_bytes: int = bounded(
        32 * MIB, ge=1, le=MAX_UPLOAD_CEILING, unit="bytes", hint="the ceiling is 1 GiB"
    )
    max_vertices: int = bounded(500_000, ge=3, le=MAX_VERTICES_CEILING)
    max_faces: int = bounded(1_000_000, ge=1, le=MAX_FACES_CEILING)
    workers: int = bounded(
        2, ge=0, le=MAX_WORKERS, hint="use 0 to run workers separately with `phasedna worker`"
    )
    http_processes: int = bounded(
        1, ge=1, le=MAX_WORKERS, hint="about one per core is where throughput stops growing"
    )
    api_key: str | None = Field(default=None, repr=False)
    lease_seconds: float = bounded(60.0, ge=0.5, le=86_400, unit="seconds")
    max_attempts: int = bounded(3, ge=1, le=100)
    search_max_bytes: int | None = bounded(
        None, ge=1, le=MAX_UPLOAD_CEILING, unit="bytes", hint="the ceiling is 1 GiB"
    )
    host: str = "127.0.0.1"
    port: int = bounded(8000, ge=1, le=65535)
    job_timeout_seconds: float | None = bounded(
        3600.0, gt=0, unit="seconds", hint="unset it for no limit"
    )
    job_memory_mb: int | None = bounded(
        None, ge=256, unit="MiB", hint="less is too little to import the solver"
    )
    poll_seconds: float = bounded(0.5, ge=0.01, le=60, unit="seconds")
    descriptor_config: str | None = None
    upload_slots: int = bounded(2, ge=1, le=64)
    upload_queue_seconds: float = bounded(10.0, ge=0, le=600, unit="seconds")
    header_timeout_seconds: float = bounded(10.0, ge=0.1, le=600, unit="seconds")
    keep_alive_seconds: float = bounded(5.0, ge=0.1, le=600, unit="seconds")
    max_connections: int = bounded(256, ge=8, le=100_000)
    neighbor_backend: NeighborBackend = "exact"
    hnsw_ef_search: int | None = bounded(
        None, ge=10, le=1000, hint="pgvector's own limits: unset it for the backend's default"
    )
    index_dir: str | None = None
    solid_parse_memory_mb: int = bounded(
        1024,
        ge=512,
        le=1_048_576,
        unit="MiB",
        hint="the parsing process needs about 300 MiB of address space before it reads a byte",
    )
    max_connections_per_peer: int = bounded(32, ge=2, le=100_000)
    body_timeout_seconds: float = bounded(60.0, ge=0.1, le=3600, unit="seconds")
    render_queue: int = bounded(16, ge=1, le=10_000)
    render_client_share: int = bounded(8, ge=1, le=10_000)
    render_key_required: bool = False
    compute_module: str | None = None
    repair: RepairMode = "on"

    @field_validator("*", mode="wrap")
    @classmethod
    def _name_the_variable(
        cls, value: Any, handler: ValidatorFunctionWrapHandler, info: ValidationInfo
    ) -> Any:
        """A value outside a field's bounds (or not a number where one is bounded) is refused
        with the variable, the value and the accepted range."""
        try:
            return handler(value)
        except ValidationError as exc:
            name = str(info.field_name)
            types = {str(e["type"]) for e in exc.errors()}
            field = cls.model_fields[name]
            if not types & (BOUND_ERRORS | NUMBER_ERRORS) or not field.metadata:
                raise
            raise ValueError(bound_message(name, value, field, not types & BOUND_ERRORS)) from None

    @field_validator("database_url")
    @classmethod
    def _check_url(cls, v: str) -> str:
        if v == DEFAULT_DATABASE_URL:
            return v
        # imported here: a command that never opens the database (and leaves the default URL)
        # starts without SQLAlchemy
        from sqlalchemy.engine import make_url
        from sqlalchemy.exc import ArgumentError

        try:
            url = make_url(v)
        except ArgumentError as exc:
            raise ValueError(
                f"PHASEDNA_DATABASE_URL={v!r} is not a SQLAlchemy URL; "
                "use e.g. sqlite:///var/phasedna.db or postgresql+psycopg://user@host/db"
            ) from exc
        if not url.drivername:
            raise ValueError(f"PHASEDNA_DATABASE_URL={v!r} has no database driver")
        return v

    @field_validator("api_key")
    @classmethod
    def _check_api_key(cls, v: str | None) -> str | None:
        if v is None:
            return None
        if len(v) < MIN_API_KEY_LENGTH:
            raise ValueError(
                f"PHASEDNA_API_KEY is {len(v)} characters long; use at least "
                f"{MIN_API_KEY_LENGTH} random characters (e.g. `openssl rand -hex 16`) or leave "
                "it unset"
            )
        if any(c.isspace() for c in v) or not v.isprintable():
            raise ValueError(
                "PHASEDNA_API_KEY contains whitespace or control characters; "
                "use printable characters only"
            )
        return v

    @field_validator("host")
    @classmethod
    def _check_host(cls, v: str) -> str:
        if not v or any(c.isspace() for c in v) or "/" in v:
            raise ValueError(
                f"PHASEDNA_HOST={v!r} is not a host name or address; use e.g. 127.0.0.1"
            )
        return v

    @field_validator("descriptor_config")
    @classmethod
    def _check_config(cls, v: str | None) -> str | None:
        if v is None:
            return None
        try:
            parsed = json.loads(v)
        except json.JSONDecodeError as exc:
            raise ValueError(
                f"PHASEDNA_DESCRIPTOR_CONFIG is not valid JSON ({exc.msg} at {exc.pos}); "
                "give the output of DescriptorConfig.to_json()"
            ) from exc
        if not isinstance(parsed, dict):
            raise ValueError("PHASEDNA_DESCRIPTOR_CONFIG must be a JSON object")
        return v

    @model_validator(mode="after")
    def _fill_search_limit(self) -> Settings:
        if self.search_max_bytes is None:
            object.__setattr__(self, "search_max_bytes", self.max_upload_bytes)
        return self


def load_config(source: Settings | str | None = None) -> DescriptorConfig:
    """The descriptor configuration: of ``source`` settings (their ``descriptor_config``), of a
    ``DescriptorConfig.to_json()`` text (e.g. a stored row), or the documented default for None
    (or settings without one). The one place the service turns configuration JSON into a
    ``DescriptorConfig``; the solver is imported here, not with the settings."""
    from solver import DescriptorConfig

    text = source.descriptor_config if isinstance(source, Settings) else source
    return DescriptorConfig() if text is None else DescriptorConfig.from_json(text)


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process-wide settings, read once from the environment (a FastAPI dependency)."""
    return Settings()
