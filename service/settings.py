"""Service configuration, read from the environment (prefix ``PHASEDNA_``).

Every value is checked when the settings are built; an unsafe or meaningless value is refused
with a message that names the variable, the value and the accepted range, so a misconfigured
deployment fails at start-up rather than at the first upload.

>>> s = Settings(database_url="sqlite:///:memory:", workers=0)
>>> s.search_max_bytes == s.max_upload_bytes
True
"""

from __future__ import annotations

import json
from functools import lru_cache
from typing import Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

MIB = 1024 * 1024

#: Hard ceilings: values above these are refused as unsafe, not merely large.
MAX_UPLOAD_CEILING = 1024 * MIB
MAX_VERTICES_CEILING = 20_000_000
MAX_FACES_CEILING = 40_000_000
MAX_WORKERS = 64
MIN_API_KEY_LENGTH = 16


#: The database of a service started without ``PHASEDNA_DATABASE_URL``.
DEFAULT_DATABASE_URL = "sqlite:///var/phasedna.db"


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
    max_upload_bytes: int = 32 * MIB
    max_vertices: int = 500_000
    max_faces: int = 1_000_000
    workers: int = 2
    http_processes: int = 1
    api_key: str | None = Field(default=None, repr=False)
    lease_seconds: float = 60.0
    max_attempts: int = 3
    search_max_bytes: int | None = None
    host: str = "127.0.0.1"
    port: int = 8000
    job_timeout_seconds: float | None = 3600.0
    job_memory_mb: int | None = None
    poll_seconds: float = 0.5
    descriptor_config: str | None = None
    upload_slots: int = 2
    upload_queue_seconds: float = 10.0
    header_timeout_seconds: float = 10.0
    keep_alive_seconds: float = 5.0
    max_connections: int = 256
    neighbor_backend: Literal["exact", "hnswlib", "faiss", "pgvector"] = "exact"
    hnsw_ef_search: int | None = None
    index_dir: str | None = None
    solid_parse_memory_mb: int = 1024
    max_connections_per_peer: int = 32
    body_timeout_seconds: float = 60.0
    render_queue: int = 16
    render_client_share: int = 8
    render_key_required: bool = False
    compute_module: str | None = None
    repair: Literal["on", "strict"] = "on"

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

    @field_validator("max_upload_bytes", "search_max_bytes")
    @classmethod
    def _check_bytes(cls, v: int | None) -> int | None:
        if v is not None and not 1 <= v <= MAX_UPLOAD_CEILING:
            raise ValueError(
                f"upload limit {v} bytes is outside 1 .. {MAX_UPLOAD_CEILING} (1 GiB); "
                "set PHASEDNA_MAX_UPLOAD_BYTES / PHASEDNA_SEARCH_MAX_BYTES within that range"
            )
        return v

    @field_validator("max_vertices")
    @classmethod
    def _check_vertices(cls, v: int) -> int:
        if not 3 <= v <= MAX_VERTICES_CEILING:
            raise ValueError(f"PHASEDNA_MAX_VERTICES={v} is outside 3 .. {MAX_VERTICES_CEILING}")
        return v

    @field_validator("max_faces")
    @classmethod
    def _check_faces(cls, v: int) -> int:
        if not 1 <= v <= MAX_FACES_CEILING:
            raise ValueError(f"PHASEDNA_MAX_FACES={v} is outside 1 .. {MAX_FACES_CEILING}")
        return v

    @field_validator("workers")
    @classmethod
    def _check_workers(cls, v: int) -> int:
        if not 0 <= v <= MAX_WORKERS:
            raise ValueError(
                f"PHASEDNA_WORKERS={v} is outside 0 .. {MAX_WORKERS}; "
                "use 0 to run workers separately with `phasedna worker`"
            )
        return v

    @field_validator("http_processes")
    @classmethod
    def _check_http_processes(cls, v: int) -> int:
        if not 1 <= v <= MAX_WORKERS:
            raise ValueError(
                f"PHASEDNA_HTTP_PROCESSES={v} is outside 1 .. {MAX_WORKERS}; about one per core "
                "is where throughput stops growing"
            )
        return v

    @field_validator("hnsw_ef_search")
    @classmethod
    def _check_ef_search(cls, v: int | None) -> int | None:
        if v is not None and not 10 <= v <= 1000:
            raise ValueError(
                f"PHASEDNA_HNSW_EF_SEARCH={v} is outside 10 .. 1000 (pgvector's own limits); "
                "unset it for the backend's default"
            )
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

    @field_validator("lease_seconds")
    @classmethod
    def _check_lease(cls, v: float) -> float:
        if not 0.5 <= v <= 86_400:
            raise ValueError(f"PHASEDNA_LEASE_SECONDS={v} is outside 0.5 .. 86400 seconds")
        return v

    @field_validator("max_attempts")
    @classmethod
    def _check_attempts(cls, v: int) -> int:
        if not 1 <= v <= 100:
            raise ValueError(f"PHASEDNA_MAX_ATTEMPTS={v} is outside 1 .. 100")
        return v

    @field_validator("port")
    @classmethod
    def _check_port(cls, v: int) -> int:
        if not 1 <= v <= 65535:
            raise ValueError(f"PHASEDNA_PORT={v} is outside 1 .. 65535")
        return v

    @field_validator("host")
    @classmethod
    def _check_host(cls, v: str) -> str:
        if not v or any(c.isspace() for c in v) or "/" in v:
            raise ValueError(
                f"PHASEDNA_HOST={v!r} is not a host name or address; use e.g. 127.0.0.1"
            )
        return v

    @field_validator("job_timeout_seconds")
    @classmethod
    def _check_timeout(cls, v: float | None) -> float | None:
        if v is not None and not v > 0:
            raise ValueError(
                f"PHASEDNA_JOB_TIMEOUT_SECONDS={v} must be positive (or unset for no limit)"
            )
        return v

    @field_validator("job_memory_mb")
    @classmethod
    def _check_memory(cls, v: int | None) -> int | None:
        if v is not None and v < 256:
            raise ValueError(
                f"PHASEDNA_JOB_MEMORY_MB={v} is below 256 MiB, too little to import the solver"
            )
        return v

    @field_validator("poll_seconds")
    @classmethod
    def _check_poll(cls, v: float) -> float:
        if not 0.01 <= v <= 60:
            raise ValueError(f"PHASEDNA_POLL_SECONDS={v} is outside 0.01 .. 60 seconds")
        return v

    @field_validator("upload_slots")
    @classmethod
    def _check_upload_slots(cls, v: int) -> int:
        if not 1 <= v <= 64:
            raise ValueError(f"PHASEDNA_UPLOAD_SLOTS={v} is outside 1 .. 64")
        return v

    @field_validator("upload_queue_seconds")
    @classmethod
    def _check_upload_queue(cls, v: float) -> float:
        if not 0 <= v <= 600:
            raise ValueError(f"PHASEDNA_UPLOAD_QUEUE_SECONDS={v} is outside 0 .. 600 seconds")
        return v

    @field_validator("header_timeout_seconds", "keep_alive_seconds")
    @classmethod
    def _check_connection_timeout(cls, v: float) -> float:
        if not 0.1 <= v <= 600:
            raise ValueError(
                f"connection timeout {v} s is outside 0.1 .. 600 seconds; set "
                "PHASEDNA_HEADER_TIMEOUT_SECONDS / PHASEDNA_KEEP_ALIVE_SECONDS within that range"
            )
        return v

    @field_validator("max_connections")
    @classmethod
    def _check_max_connections(cls, v: int) -> int:
        if not 8 <= v <= 100_000:
            raise ValueError(f"PHASEDNA_MAX_CONNECTIONS={v} is outside 8 .. 100000")
        return v

    @field_validator("solid_parse_memory_mb")
    @classmethod
    def _check_solid_memory(cls, v: int) -> int:
        if not 512 <= v <= 1_048_576:
            raise ValueError(
                f"PHASEDNA_SOLID_PARSE_MEMORY_MB={v} is outside 512 .. 1048576 MiB (the parsing "
                "process needs about 300 MiB of address space before it reads a byte)"
            )
        return v

    @field_validator("max_connections_per_peer")
    @classmethod
    def _check_per_peer(cls, v: int) -> int:
        if not 2 <= v <= 100_000:
            raise ValueError(f"PHASEDNA_MAX_CONNECTIONS_PER_PEER={v} is outside 2 .. 100000")
        return v

    @field_validator("body_timeout_seconds")
    @classmethod
    def _check_body_timeout(cls, v: float) -> float:
        if not 0.1 <= v <= 3600:
            raise ValueError(f"PHASEDNA_BODY_TIMEOUT_SECONDS={v} is outside 0.1 .. 3600 seconds")
        return v

    @field_validator("render_queue", "render_client_share")
    @classmethod
    def _check_render_queue(cls, v: int) -> int:
        if not 1 <= v <= 10_000:
            raise ValueError(
                f"render limit {v} is outside 1 .. 10000; set PHASEDNA_RENDER_QUEUE / "
                "PHASEDNA_RENDER_CLIENT_SHARE within that range"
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


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process-wide settings, read once from the environment (a FastAPI dependency)."""
    return Settings()
