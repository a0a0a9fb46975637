"""The store's schema and counters on both engines (``db_url``): migrations run only when asked
(start-up), a read-only Storage writes nothing, and each collection's mesh counter equals
``COUNT(*)`` after racing uploads, duplicates, deletes, batch stores and bulk loads."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select, text
from sqlalchemy.exc import DBAPIError

from service.app import create_app
from service.settings import Settings
from service.store.bulk import bulk_add_descriptors
from service.store.db import (
    SchemaError,
    current_revision,
    head_revision,
    make_engine,
    read_session,
    upgrade_database,
)
from service.store.models import CollectionState, DescriptorConfigRow, Mesh
from service.store.rows import count_meshes
from service.store.storage import Storage

from . import records
from .records import race

TOPO = {**records.TOPO, "area": 1.5}


def _revision(url: str) -> str | None:
    engine = make_engine(url)
    try:
        return current_revision(engine)
    finally:
        engine.dispose()


def _upgrade(url: str, revision: str = "head") -> None:
    engine = make_engine(url)
    try:
        upgrade_database(engine, revision)
    finally:
        engine.dispose()


# -- migrations only at start-up -----------------------------------------------------------------
def test_storage_refuses_an_empty_or_old_schema_and_leaves_it(db_url: str) -> None:
    settings = Settings(database_url=db_url, workers=0)
    with pytest.raises(SchemaError, match="phasedna migrate") as empty:
        Storage(settings)
    assert empty.value.current is None and empty.value.head == head_revision()
    assert _revision(db_url) is None
    _upgrade(db_url, "0002")
    with pytest.raises(SchemaError, match="at schema revision 0002.*phasedna migrate"):
        Storage(settings)
    assert _revision(db_url) == "0002"
    with Storage(settings, migrate=True) as st:
        assert st.list_meshes() == ([], 0)
    assert _revision(db_url) == head_revision()
    with pytest.raises(ValueError, match="read-only"):
        Storage(settings, migrate=True, read_only=True)
    engine = make_engine(db_url)  # a database migrated by a newer version of the code
    try:
        with engine.begin() as conn:
            conn.execute(text("UPDATE alembic_version SET version_num = '9999'"))
    finally:
        engine.dispose()
    with pytest.raises(SchemaError, match="9999, newer than this code knows"):
        Storage(settings, read_only=True)


def test_read_only_storage_reads_and_writes_nothing(db_url: str) -> None:
    settings = Settings(database_url=db_url, workers=0)
    with Storage(settings, migrate=True) as st:
        record, _, _ = st.add_mesh(b"v 1 2 3\n", "obj", name="m", topology=TOPO)
    other_config = Settings(database_url=db_url, workers=0, descriptor_config='{"k": 12}')
    with Storage(other_config, read_only=True) as ro:
        assert ro.read_only
        meshes, total = ro.list_meshes()
        assert total == 1 and meshes[0].id == record.id
        assert ro.get_mesh_bytes(record.id) == b"v 1 2 3\n"
        with pytest.raises(DBAPIError):
            ro.add_mesh(b"v 4 5 6\n", "obj", name="n", topology=TOPO)
        with pytest.raises(DBAPIError):
            ro.delete_mesh(record.id)
        with read_session(ro.engine) as s:  # its configuration was not recorded
            hashes = set(s.execute(select(DescriptorConfigRow.config_hash)).scalars())
        assert ro.config_hash not in hashes
    with Storage(settings) as st:
        assert st.list_meshes()[1] == 1 and st.get_mesh(record.id) is not None
    assert _revision(db_url) == head_revision()


def test_the_app_migrates_at_start_up_only_when_told(db_url: str) -> None:
    _upgrade(db_url, "0002")
    settings = Settings(database_url=db_url, workers=0)
    with TestClient(create_app(settings, migrate=False), raise_server_exceptions=False) as c:
        r = c.get("/v1/meshes")
        assert r.status_code == 503 and r.json()["code"] == "unavailable"
        assert "phasedna migrate" in r.json()["detail"]
    assert _revision(db_url) == "0002"
    with TestClient(create_app(settings)) as c:
        assert _revision(db_url) == head_revision()  # at start-up, before any request
        r = c.get("/v1/meshes")
        assert r.status_code == 200 and r.json()["total"] == 0


# -- the mesh counter ----------------------------------------------------------------------------
def _true_counts(st: Storage) -> dict[str, int]:
    with read_session(st.engine) as s:
        rows = s.execute(select(Mesh.collection, func.count()).group_by(Mesh.collection)).all()
    return {str(c): int(n) for c, n in rows}


def _counters(st: Storage) -> dict[str, int]:
    with read_session(st.engine) as s:
        rows = s.execute(select(CollectionState.collection, CollectionState.n_meshes)).all()
    return {str(c): int(n) for c, n in rows if n}


def _check_counters(st: Storage) -> None:
    truth = _true_counts(st)
    assert _counters(st) == truth
    for collection, n in truth.items():
        assert st.list_meshes(collection=collection, limit=1)[1] == n
    assert st.list_meshes(limit=1)[1] == sum(truth.values())
    with read_session(st.engine) as s:
        assert count_meshes(s) == sum(truth.values())


def test_mesh_counter_equals_count_after_races_deletes_and_bulk_loads(open_stores) -> None:
    stores = open_stores(6)
    st = stores[0]
    distinct = race(
        lambda i: [
            stores[i].add_mesh(
                f"v {i} {j} 0\n".encode(),
                "obj",
                name=f"m{i}.{j}",
                topology=TOPO,
                collection="ab"[j % 2],
            )
            for j in range(4)
        ],
        6,
    )
    assert not [r for r in distinct if isinstance(r, BaseException)], distinct
    dupes = race(
        lambda i: stores[i].add_mesh(
            b"v 9 9 9\n", "obj", name=f"d{i}", topology=TOPO, collection="a"
        ),
        6,
    )
    assert not [r for r in dupes if isinstance(r, BaseException)], dupes
    assert sum(bool(r[2]) for r in dupes) == 1  # type: ignore[index]
    _check_counters(st)
    assert _true_counts(st) == {"a": 13, "b": 12}
    # racing deletes, each mesh deleted by two stores at once
    victims = [r[0].id for row in distinct[:3] for r in row]  # type: ignore[union-attr]
    gone = race(lambda i: [stores[i].delete_mesh(v) for v in victims[i % 3 :: 3]], 6)
    assert not [r for r in gone if isinstance(r, BaseException)], gone
    assert sum(sum(r) for r in gone) == len(victims)  # type: ignore[arg-type]
    _check_counters(st)
    vectors = {kind: np.ones(4) for kind in st.config.kinds}
    for _ in range(2):  # the second call finds the row and does not count it again
        st.store_computed(
            b"v 7 7 7\n",
            "obj",
            name="batch",
            collection="b",
            topology=TOPO,
            vectors=vectors,
            spectrum={"eigenvalues": []},
        )
    ids = bulk_add_descriptors(st.engine, st.config_hash, "c", "ext_shapedna", np.ones((7, 3)))
    bulk_add_descriptors(st.engine, st.config_hash, "a", "ext_shapedna", np.ones((2, 3)))
    _check_counters(st)
    assert _true_counts(st) == {"a": 9, "b": 7, "c": 7}
    for mesh_id in ids[:3]:
        assert st.delete_mesh(mesh_id)
    _check_counters(st)
    assert st.list_meshes(collection="c")[1] == 4
    assert st.list_meshes(collection="none-such")[1] == 0
    # a label filter counts the rows themselves
    assert st.list_meshes(collection="a", label="x")[1] == 0


def test_migration_0003_counts_the_existing_meshes(db_url: str) -> None:
    with Storage(Settings(database_url=db_url, workers=0), migrate=True) as st:
        for i in range(5):
            st.add_mesh(
                f"v {i} 0 0\n".encode(), "obj", name=f"m{i}", topology=TOPO, collection="xy"[i % 2]
            )
    engine = make_engine(db_url)
    try:
        from alembic import command

        from service.store.db import alembic_config

        command.downgrade(alembic_config(engine), "0002")
        assert current_revision(engine) == "0002"
        upgrade_database(engine)
    finally:
        engine.dispose()
    with Storage(Settings(database_url=db_url, workers=0)) as st:
        assert _counters(st) == {"x": 3, "y": 2} == _true_counts(st)
        _check_counters(st)
