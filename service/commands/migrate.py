"""``phasedna migrate [--db URL]``: bring the database schema to the newest migration.

Migrations run only at start-up: here, and at the start of ``serve``, ``index`` and ``worker``.
Reading commands (``phasedna query``) never migrate; on a database behind the code they say to
run this command. With ``PHASEDNA_NEIGHBOR_BACKEND=pgvector`` every start checks first that the
server's pgvector runs and refuses in one line when it cannot (:mod:`service.store.pgvector_probe`).
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

from service.commands import CliError, add_command, add_db_option, command_settings

if TYPE_CHECKING:
    from sqlalchemy.engine import Engine

    from service.settings import Settings
    from service.store.storage import Storage


def register(subparsers: Any) -> None:
    parser = add_command(
        subparsers,
        "migrate",
        run,
        "bring the database schema up to date",
        "Apply the database migrations shipped with this version (idempotent; "
        "safe while other processes use the database). serve, index and worker do this at "
        "start-up too.",
    )
    add_db_option(parser, required=False)


def _database_error(settings: Settings, exc: BaseException) -> CliError:
    from service.api.health import describe_failure

    return CliError(
        f"cannot open the database {settings.database_url}: {describe_failure(exc)}; check "
        "PHASEDNA_DATABASE_URL, the folder's permissions and the disk"
    )


@contextmanager
def command_engine(settings: Settings) -> Iterator[Engine]:
    """An engine on the database of ``settings`` for the ``with`` block, disposed after it; a
    pgvector that cannot run, or a database that cannot be reached, is a :class:`CliError` of
    one line (raised in the block or by the connection)."""
    from service.store.db import make_engine
    from service.store.pgvector_probe import PgvectorUnavailable

    try:
        engine = make_engine(settings.database_url)
        try:
            yield engine
        finally:
            engine.dispose()
    except PgvectorUnavailable as exc:
        raise CliError(str(exc)) from None
    except CliError:
        raise
    except Exception as exc:  # noqa: BLE001 - one line for the operator, not a traceback
        raise _database_error(settings, exc) from None


def migrate_database(settings: Settings) -> tuple[str | None, str]:
    """Migrate the database of ``settings`` to the newest schema; returns the revisions
    (before, after). :class:`CliError` with one readable line when it cannot be done."""
    from service.store.db import current_revision, upgrade_database

    with command_engine(settings) as engine:
        before = current_revision(engine)
        upgrade_database(engine, neighbor_backend=settings.neighbor_backend)
        after = current_revision(engine)
    return before, str(after)


def check_neighbor_backend(settings: Settings) -> None:
    """With the pgvector backend, the check that the server's pgvector runs
    (:func:`service.store.db.open_pgvector`), before a command says or starts anything; its
    refusal is a :class:`CliError` of one line. Nothing for the other backends."""
    if settings.neighbor_backend != "pgvector":
        return
    from service.store.db import open_pgvector

    with command_engine(settings) as engine:
        open_pgvector(engine)


def open_storage(settings: Settings, *, migrate: bool = False, read_only: bool = False) -> Storage:
    """A :class:`~service.store.storage.Storage` for a command; a database that cannot be opened
    or whose schema is behind the code is a :class:`CliError` (the latter naming
    ``phasedna migrate``)."""
    from service.retrieval.backends import make_neighbor_index
    from service.store.db import SchemaError
    from service.store.pgvector_probe import PgvectorUnavailable
    from service.store.storage import Storage

    try:
        return Storage(settings, migrate=migrate, read_only=read_only, index=make_neighbor_index)
    except (SchemaError, PgvectorUnavailable) as exc:
        raise CliError(str(exc)) from None
    except Exception as exc:  # noqa: BLE001 - one line for the operator, not a traceback
        raise _database_error(settings, exc) from None


def run(args: argparse.Namespace) -> int:
    settings = command_settings(database_url=args.db or None, workers=0)
    before, after = migrate_database(settings)
    if before == after:
        print(f"the database is up to date (schema revision {after})")
    else:
        print(f"migrated the database from schema revision {before or 'none'} to {after}")
    return 0
