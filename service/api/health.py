"""What ``GET /healthz`` reports: can the service accept uploads right now?

Three facts, each cheap: the database answers a read, the database takes a write (a no-op
``UPDATE`` in a transaction that is rolled back, on a fresh connection so that a file made
read-only after start is seen as such, with a short lock wait), and the worker processes are
alive; plus the queue depth. The service can accept uploads when the database reads and writes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from sqlalchemy import Engine, event, text
from sqlalchemy.pool import NullPool

from service.store.db import is_sqlite, make_engine, write_engine

__all__ = [
    "PROBE_LOCK_WAIT_MS",
    "HealthReport",
    "describe_failure",
    "probe_engine",
    "probe_write",
    "report",
]

#: How long the write probe waits for SQLite's write lock, milliseconds: a writer holding it
#: longer than this counts as "cannot write now".
PROBE_LOCK_WAIT_MS = 2_000


@dataclass(frozen=True)
class HealthReport:
    """The facts behind ``/healthz``."""

    database_readable: bool
    database_writable: bool
    workers_expected: int
    workers_alive: int | None
    queued: int | None
    running: int | None
    problem: str | None

    @property
    def accepts_uploads(self) -> bool:
        """True when an upload can be stored now."""
        return self.database_readable and self.database_writable


def probe_engine(url: str) -> Engine:
    """An engine without a connection pool, for the write probe; SQLite waits at most
    :data:`PROBE_LOCK_WAIT_MS` for a lock."""
    engine = make_engine(url, poolclass=NullPool)
    if is_sqlite(engine.url):

        @event.listens_for(engine, "connect")
        def _short_lock_wait(dbapi_conn: Any, _record: Any) -> None:
            dbapi_conn.execute(f"PRAGMA busy_timeout = {PROBE_LOCK_WAIT_MS}")

    return engine


def probe_write(engine: Engine) -> None:
    """Raise unless ``engine``'s database takes a write now (nothing is changed)."""
    with write_engine(engine).connect() as conn, conn.begin() as tx:
        # BEGIN IMMEDIATE on SQLite: takes the write lock, or waits and fails
        conn.execute(text("UPDATE collection_state SET seq = seq WHERE 1 = 0"))
        if is_sqlite(engine.url):
            # writes the file (undone by the rollback): fails on a read-only file
            conn.exec_driver_sql("CREATE TABLE health_probe (x INTEGER)")
        tx.rollback()


def describe_failure(exc: BaseException) -> str:
    """One line naming a database failure."""
    message = (str(getattr(exc, "orig", None) or exc).splitlines() or [""])[0][:200]
    return f"{type(exc).__name__}: {message}"


def report(storage: Any, engine: Engine, workers_expected: int, pool: Any | None) -> HealthReport:
    """Check the database (read, write) and the workers; never raises."""
    readable = writable = False
    queued = running = None
    problem = None
    try:
        counts = storage.job_counts()
        queued, running = counts.get("queued", 0), counts.get("running", 0)
        readable = True
        probe_write(engine)
        writable = True
    except Exception as exc:  # noqa: BLE001 - any failure is reported, none escapes
        problem = describe_failure(exc)
    alive = pool.alive() if pool is not None else None
    return HealthReport(readable, writable, workers_expected, alive, queued, running, problem)
