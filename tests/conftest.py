"""Suite-wide settings and the database fixtures.

- One BLAS thread per process (the suite starts worker processes of its own, and oversubscribed
  BLAS threads on a small machine cost far more than they give).
- ``db_url``: a fresh, empty database for one test, parametrised over SQLite (a file under
  ``tmp_path``) and PostgreSQL (a new database on one real server per test session, started from
  Python by ``pgserver``; ``PHASEDNA_TEST_POSTGRES_URL`` points the suite at an existing server
  instead). Test ids end in ``[sqlite]`` / ``[postgresql]``. ``PHASEDNA_TEST_PGVECTOR=ud2``,
  ``wheel`` or ``absent`` runs that server from a private copy of pgserver's installation whose
  pgvector crashes or is missing (:mod:`tests.pg_scratch`): the PostgreSQL suites then show the
  exact backend unaffected and the pgvector suite the backend's refusal.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

BACKENDS = ("sqlite", "postgresql")


class PostgresAdmin:
    """One PostgreSQL server for the session: hands out empty databases and drops them."""

    def __init__(self, admin_url: str, server: Any = None) -> None:
        from sqlalchemy.engine import make_url

        self.admin_url = make_url(admin_url).set(drivername="postgresql+psycopg")
        self.server = server  # the pgserver handle that owns the process, if we started it

    def _execute(self, sql: str) -> None:
        import psycopg

        url = self.admin_url
        conninfo = url.set(drivername="postgresql").render_as_string(hide_password=False)
        with psycopg.connect(conninfo, autocommit=True) as conn:
            conn.execute(sql)  # type: ignore[arg-type]

    def create_database(self) -> str:
        """A new empty database; returns its SQLAlchemy URL (psycopg 3 driver)."""
        name = f"t_{uuid.uuid4().hex[:20]}"
        self._execute(f'CREATE DATABASE "{name}"')
        return self.admin_url.set(database=name).render_as_string(hide_password=False)

    def drop_database(self, url: str) -> None:
        """Drop the database of ``url``, closing the connections still open on it."""
        from sqlalchemy.engine import make_url

        name = make_url(url).database
        self._execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture(scope="session")
def postgres() -> Iterator[PostgresAdmin]:
    """The session's PostgreSQL server (started on first use, stopped and deleted at the end).

    Its data folder is a private temporary folder, not under pytest's base temp folder: pytest
    prunes old base folders when other sessions start, which would pull the data folder from
    under the running server.
    """
    external = os.environ.get("PHASEDNA_TEST_POSTGRES_URL")
    if external:
        yield PostgresAdmin(external)
        return
    mode = os.environ.get("PHASEDNA_TEST_PGVECTOR")
    if mode:
        from tests.pg_scratch import ScratchServer

        scratch = ScratchServer(mode)
        try:
            yield PostgresAdmin(scratch.url(), scratch)
        finally:
            scratch.stop()
        return
    import pgserver

    folder = Path(tempfile.mkdtemp(prefix="phasedna-pg-"))
    server = pgserver.get_server(folder / "data", cleanup_mode="delete")
    try:
        yield PostgresAdmin(server.get_uri("postgres"), server)
    finally:
        server.cleanup()
        shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture(params=BACKENDS)
def db_backend(request: pytest.FixtureRequest) -> str:
    """``"sqlite"`` or ``"postgresql"``: the database engine a test runs on."""
    return str(request.param)


@pytest.fixture
def db_url(db_backend: str, tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[str]:
    """A fresh empty database for this test on each backend, as a SQLAlchemy URL."""
    if db_backend == "sqlite":
        yield f"sqlite:///{tmp_path / 'test.db'}"
        return
    admin: PostgresAdmin = request.getfixturevalue("postgres")
    url = admin.create_database()
    try:
        yield url
    finally:
        admin.drop_database(url)
