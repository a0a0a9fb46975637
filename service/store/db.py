"""Database engine, sessions and migrations.

Any SQLAlchemy URL works. For SQLite the engine is tuned for several processes sharing one file:

- WAL journal (readers never block the writer), ``busy_timeout`` so a writer waits for the lock
  instead of failing, and ``foreign_keys=ON`` so deletes cascade;
- the driver's own transaction handling is switched off and SQLAlchemy emits ``BEGIN`` itself, so a
  read transaction sees one snapshot; a session from :func:`write_session` starts with
  ``BEGIN IMMEDIATE``, taking the write lock up front. A deferred transaction that reads first
  and writes later can fail with "database is locked" when another process committed in between
  (SQLite cannot upgrade a stale snapshot, and ``busy_timeout`` does not help there); taking the
  lock first makes concurrent writers queue instead.

The schema is only ever changed by the Alembic migrations shipped in ``service/store/alembic/``,
and only at start-up (:func:`upgrade_database`, run by ``phasedna migrate``, ``serve``, ``index`` and
``worker``); every other open checks the revision (:func:`check_schema`) and refuses a database
behind the code with :class:`SchemaError`. A start-up with the pgvector neighbour backend then
checks that the server's extension runs, creates the ``vectors`` schema where it is missing and
backfills the embeddings of descriptors written without them; with any other backend nothing
touches the ``vector`` extension.

A read-only engine (``make_engine(url, read_only=True)``) writes nothing: SQLite opens the file
with ``mode=ro`` (``immutable=1`` when even the WAL index cannot be opened, e.g. a read-only
folder), PostgreSQL runs every transaction ``READ ONLY``.
"""

from __future__ import annotations

import contextlib
import logging
import sqlite3
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import URL, make_url
from sqlalchemy.orm import Session
from sqlalchemy.pool import StaticPool

from service.store.embeddings import backfill_embeddings, create_schema, enable, forget

log = logging.getLogger(__name__)

#: Directory holding ``env.py`` and ``versions/``; found from this file, never from the CWD.
ALEMBIC_DIR = Path(__file__).resolve().parent / "alembic"

#: Milliseconds an SQLite connection waits for a lock before giving up.
SQLITE_BUSY_TIMEOUT_MS = 60_000

#: Execution option that makes SQLAlchemy open the transaction with ``BEGIN IMMEDIATE`` on SQLite.
WRITE_OPTION = "phasedna_write"


def is_sqlite(url: str | URL) -> bool:
    """True when ``url`` names an SQLite database."""
    return make_url(url).get_backend_name() == "sqlite"


def _sqlite_is_memory(url: URL) -> bool:
    db = url.database or ""
    return db in ("", ":memory:") or "mode=memory" in str(url)


def _sqlite_read_only_url(u: URL) -> URL:
    """The ``file:`` URI form of a file SQLite URL, opened read-only.

    ``mode=ro`` when the database can be read that way (WAL readers need its ``-shm`` index);
    else ``immutable=1``, for a file in a folder nobody can write, where no writer can exist.
    """
    path = Path(u.database or "").expanduser().resolve()
    if not path.exists():
        raise FileNotFoundError(f"no database at {path}")
    mode = "ro"
    try:
        probe = sqlite3.connect(f"{path.as_uri()}?mode=ro", uri=True)
        try:
            probe.execute("SELECT 1 FROM sqlite_master LIMIT 1").fetchall()
        finally:
            probe.close()
    except sqlite3.OperationalError:
        mode = "ro&immutable=1"
    return u.set(database=f"{path.as_uri()}?mode={mode}", query={"uri": "true"})


def make_engine(url: str | URL, *, read_only: bool = False, **kwargs: Any) -> Engine:
    """Create an engine for ``url`` (any SQLAlchemy URL).

    For a file SQLite URL the parent folder is created if missing. An in-memory SQLite database
    uses a single shared connection (it cannot be shared with worker processes).

    Parameters
    ----------
    url : str or sqlalchemy URL
    read_only : bool
        Open the database for reading only (see the module docstring); the file or database
        must exist.
    **kwargs
        Passed to :func:`sqlalchemy.create_engine`.
    """
    u = make_url(url)
    if u.get_backend_name() != "sqlite":
        kwargs.setdefault("pool_pre_ping", True)
        if read_only and u.get_backend_name() == "postgresql":
            connect_args = dict(kwargs.pop("connect_args", {}))
            options = connect_args.get("options", "")
            connect_args["options"] = f"{options} -c default_transaction_read_only=on".strip()
            kwargs["connect_args"] = connect_args
        return create_engine(u, **kwargs)

    connect_args = dict(kwargs.pop("connect_args", {}))
    connect_args.setdefault("timeout", SQLITE_BUSY_TIMEOUT_MS / 1000)
    connect_args.setdefault("check_same_thread", False)
    memory = _sqlite_is_memory(u)
    if memory:
        kwargs.setdefault("poolclass", StaticPool)
    elif read_only:
        u = _sqlite_read_only_url(u)
    else:
        Path(u.database or "").expanduser().resolve().parent.mkdir(parents=True, exist_ok=True)
    engine = create_engine(u, connect_args=connect_args, **kwargs)

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn: Any, _record: Any) -> None:
        # SQLAlchemy, not the driver, decides where transactions begin (see module docstring).
        dbapi_conn.isolation_level = None
        cur = dbapi_conn.cursor()
        try:
            cur.execute(f"PRAGMA busy_timeout = {SQLITE_BUSY_TIMEOUT_MS}")
            if read_only:
                cur.execute("PRAGMA query_only = ON")
            elif not memory:
                cur.execute("PRAGMA journal_mode = WAL")
                cur.execute("PRAGMA synchronous = NORMAL")
            cur.execute("PRAGMA foreign_keys = ON")
        finally:
            cur.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: Any) -> None:
        if conn.get_execution_options().get(WRITE_OPTION):
            conn.exec_driver_sql("BEGIN IMMEDIATE")
        else:
            conn.exec_driver_sql("BEGIN")

    return engine


def write_engine(engine: Engine) -> Engine:
    """A view of ``engine`` whose transactions take the SQLite write lock at ``BEGIN``.

    On other databases the option is ignored.
    """
    return engine.execution_options(**{WRITE_OPTION: True})


@contextlib.contextmanager
def write_session(engine: Engine) -> Iterator[Session]:
    """A session in one write transaction: committed on success, rolled back on error.

    >>> eng = make_engine("sqlite://")
    >>> with write_session(eng) as s:
    ...     _ = s.execute(__import__("sqlalchemy").text("select 1"))
    """
    with Session(bind=write_engine(engine), expire_on_commit=False) as session:
        with session.begin():
            yield session


@contextlib.contextmanager
def read_session(engine: Engine) -> Iterator[Session]:
    """A session in one read transaction (a consistent snapshot on SQLite)."""
    with Session(bind=engine, expire_on_commit=False) as session:
        with session.begin():
            yield session


def alembic_config(engine: Engine | None = None) -> Any:
    """An Alembic ``Config`` for the migrations shipped with the package.

    When ``engine`` is given, migrations run on it (``config.attributes["engine"]``) instead of
    an engine built from the settings.
    """
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(ALEMBIC_DIR))
    if engine is not None:
        cfg.attributes["engine"] = engine
        cfg.set_main_option(
            "sqlalchemy.url", engine.url.render_as_string(hide_password=False).replace("%", "%%")
        )
    return cfg


def open_pgvector(engine: Engine) -> None:
    """Prepare ``engine`` for the pgvector backend without migrating: check that the server's
    extension runs (:func:`service.store.pgvector_probe.check_pgvector`, which raises
    ``PgvectorUnavailable``) and let the engine write embeddings."""
    from service.store.pgvector_probe import check_pgvector

    check_pgvector(engine)
    enable(engine)


def upgrade_database(
    engine: Engine, revision: str = "head", *, neighbor_backend: str = "exact"
) -> None:
    """Bring the schema of ``engine``'s database to ``revision`` (default: the newest).

    Safe to call from several processes at once on SQLite: the migration runs in one
    ``BEGIN IMMEDIATE`` transaction, so a second process waits and then finds nothing to do.
    With ``neighbor_backend="pgvector"`` the server's extension is checked first
    (:func:`open_pgvector`; ``PgvectorUnavailable`` before anything is changed), then the
    ``vectors`` schema is created where missing, the descriptors without an embedding are
    copied and missing space indexes built (:func:`service.store.embeddings.backfill_embeddings`).
    Any other backend runs the migrations only, none of which uses the ``vector`` type.
    """
    from alembic import command

    pgvector = neighbor_backend == "pgvector"
    if pgvector:
        open_pgvector(engine)
    command.upgrade(alembic_config(engine), revision)
    forget(engine)
    if pgvector and revision == "head":
        create_schema(engine)
        copied = backfill_embeddings(engine)
        if copied:
            log.info(
                "pgvector: copied %d descriptors written without an embedding (before this "
                "backend was chosen, or by a process with another backend)",
                copied,
            )


def current_revision(engine: Engine) -> str | None:
    """The Alembic revision the database is at, or None for an empty database."""
    from alembic.runtime.migration import MigrationContext

    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def head_revision() -> str:
    """The newest migration shipped with the code."""
    from alembic.script import ScriptDirectory

    head = ScriptDirectory.from_config(alembic_config()).get_current_head()
    if head is None:
        raise RuntimeError(f"no migrations under {ALEMBIC_DIR}")
    return str(head)


def _is_known_revision(revision: str) -> bool:
    from alembic.script import ScriptDirectory
    from alembic.util import CommandError

    try:
        return ScriptDirectory.from_config(alembic_config()).get_revision(revision) is not None
    except CommandError:
        return False


class SchemaError(RuntimeError):
    """The database's schema is not the one this code reads and writes (``phasedna migrate``
    brings it up to date)."""

    def __init__(self, message: str, current: str | None, head: str) -> None:
        super().__init__(message)
        self.current = current
        self.head = head


def check_schema(engine: Engine) -> None:
    """Raise :class:`SchemaError` unless the database is at the newest migration.

    Reads the revision only: never migrates.
    """
    current, head = current_revision(engine), head_revision()
    if current == head:
        return
    url = engine.url.render_as_string(hide_password=True)
    if current is None:
        state = "has no phasedna schema (empty, or not a phasedna database)"
    elif not _is_known_revision(current):
        raise SchemaError(
            f"the database {url} is at schema revision {current}, newer than this code knows "
            f"(its newest is {head}); run a phasedna version that ships that migration",
            current,
            head,
        )
    else:
        state = f"is at schema revision {current}, this code needs {head}"
    raise SchemaError(
        f"the database {url} {state}; run `phasedna migrate --db URL` first "
        "(serve, index and worker also migrate at start-up)",
        current,
        head,
    )
