"""Alembic environment for phasedna.

Run programmatically by :func:`service.store.db.upgrade_database` (which passes its engine in
``config.attributes["engine"]``) or from the command line with
``alembic -c service/alembic.ini upgrade head`` (engine built from ``PHASEDNA_DATABASE_URL``).
"""

from __future__ import annotations

from typing import cast

from alembic import context
from sqlalchemy import Engine, text

from service.store.db import is_sqlite, make_engine, write_engine
from service.store.models import Base

target_metadata = Base.metadata

#: Key of the PostgreSQL advisory lock that serialises concurrent upgrades of one database.
MIGRATION_LOCK_KEY = 0x70686173  # "phas"


def _engine() -> Engine:
    engine = context.config.attributes.get("engine")
    if engine is not None:
        return cast(Engine, engine)
    url = context.config.get_main_option("sqlalchemy.url")
    if not url:
        from service.settings import get_settings

        url = get_settings().database_url
    return make_engine(url)


def run_migrations_offline() -> None:
    url = context.config.get_main_option("sqlalchemy.url")
    if not url:
        from service.settings import get_settings

        url = get_settings().database_url
    context.configure(
        url=url,
        target_metadata=target_metadata,
        literal_binds=True,
        render_as_batch=is_sqlite(url),
        compare_type=True,
    )
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    engine = _engine()
    # One write transaction for the whole upgrade: a second process running the upgrade at the
    # same time waits for the lock (SQLite's write lock, PostgreSQL's advisory lock), then sees
    # the new revision and does nothing.
    with write_engine(engine).connect() as connection:
        context.configure(
            connection=connection,
            target_metadata=target_metadata,
            render_as_batch=is_sqlite(engine.url),
            compare_type=True,
            transaction_per_migration=False,
            # SQLite does run DDL inside a transaction when the BEGIN is ours (see service.store.db)
            transactional_ddl=True,
        )
        with context.begin_transaction():
            if connection.dialect.name == "postgresql":
                # PostgreSQL has no database-wide write lock: a transaction-scoped advisory lock
                # makes a second upgrader wait, then find the new revision and do nothing.
                connection.execute(
                    text("SELECT pg_advisory_xact_lock(:k)"), {"k": MIGRATION_LOCK_KEY}
                )
            context.run_migrations()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
