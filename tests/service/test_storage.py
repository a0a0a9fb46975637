"""Storage on real databases (an SQLite file and a PostgreSQL server, through ``db_url``):
migrations, pragmas, dedup, listing, cascading deletes, settings."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from pydantic import ValidationError
from sqlalchemy import func, inspect, select

from service.jobs import queue as jobs
from service.settings import Settings
from service.store.db import (
    alembic_config,
    current_revision,
    make_engine,
    read_session,
    upgrade_database,
)
from service.store.models import Base, Blob, DescriptorRow, Job, SpectrumRow
from service.store.storage import Storage, StorageError

from . import records
from .records import race

TOPO = {**records.TOPO, "area": 1.5}
TABLES = {
    "blobs",
    "meshes",
    "descriptor_configs",
    "descriptors",
    "spectra",
    "jobs",
    "collection_state",
    "calibrations",
    "alembic_version",
}


@pytest.fixture
def st(db_url: str) -> Storage:
    s = Storage(Settings(database_url=db_url), migrate=True)
    yield s
    s.close()


def _count(st: Storage, model: type, *where: object) -> int:
    with read_session(st.engine) as s:
        return int(s.execute(select(func.count()).select_from(model).where(*where)).scalar_one())


# -- migrations and engine -----------------------------------------------------------------------
def test_sqlite_file_folder_is_created(tmp_path: Path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'sub' / 'fresh.db'}")
    upgrade_database(engine)
    assert (tmp_path / "sub" / "fresh.db").is_file()
    engine.dispose()


def test_upgrade_head_on_empty_db_creates_all_tables(db_url: str) -> None:
    engine = make_engine(db_url)
    assert current_revision(engine) is None
    upgrade_database(engine)
    head = ScriptDirectory.from_config(alembic_config()).get_current_head()
    assert current_revision(engine) == head
    assert set(inspect(engine).get_table_names()) == TABLES
    upgrade_database(engine)  # idempotent
    assert current_revision(engine) == head
    engine.dispose()


def _upgrade_after(db_url: str, barrier: object) -> None:
    engine = make_engine(db_url)
    barrier.wait()  # type: ignore[attr-defined]
    upgrade_database(engine)
    engine.dispose()


def test_concurrent_upgrades_of_an_empty_db(db_url: str) -> None:
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    barrier = ctx.Barrier(3)
    procs = [ctx.Process(target=_upgrade_after, args=(db_url, barrier)) for _ in range(3)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
    assert [p.exitcode for p in procs] == [0, 0, 0]
    engine = make_engine(db_url)
    assert set(inspect(engine).get_table_names()) == TABLES
    with engine.connect() as conn:
        assert conn.exec_driver_sql("SELECT count(*) FROM alembic_version").scalar() == 1
    engine.dispose()


def test_models_match_the_migrations(db_url: str) -> None:
    engine = make_engine(db_url)
    upgrade_database(engine)
    with engine.connect() as conn:
        ctx = MigrationContext.configure(conn, opts={"compare_type": True})
        assert compare_metadata(ctx, Base.metadata) == []
    engine.dispose()


def test_constraint_and_index_names_match_the_models(db_url: str) -> None:
    # compare_metadata ignores constraint names; batch migrations on SQLite need them right
    engine = make_engine(db_url)
    upgrade_database(engine)
    insp = inspect(engine)
    for table in Base.metadata.sorted_tables:
        t = table.name
        assert {c["name"] for c in insp.get_unique_constraints(t)} == {
            c.name for c in table.constraints if c.__class__.__name__ == "UniqueConstraint"
        }
        assert {c["name"] for c in insp.get_foreign_keys(t)} == {
            c.name for c in table.foreign_key_constraints
        }
        assert {c["name"] for c in insp.get_check_constraints(t)} == {
            c.name for c in table.constraints if c.__class__.__name__ == "CheckConstraint"
        }
        # PostgreSQL also lists the unique index behind each unique constraint
        indexes = {i["name"] for i in insp.get_indexes(t) if "duplicates_constraint" not in i}
        assert indexes == {i.name for i in table.indexes}
        assert insp.get_pk_constraint(t)["name"] == table.primary_key.name
    engine.dispose()


def test_migrations_run_from_any_working_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)  # no alembic.ini or migrations here
    engine = make_engine(f"sqlite:///{tmp_path / 'cwd.db'}")
    upgrade_database(engine)
    assert "jobs" in inspect(engine).get_table_names()
    engine.dispose()


def test_downgrade_to_base_and_back(db_url: str) -> None:
    from alembic import command

    engine = make_engine(db_url)
    upgrade_database(engine)
    command.downgrade(alembic_config(engine), "base")
    assert set(inspect(engine).get_table_names()) == {"alembic_version"}
    upgrade_database(engine)
    assert set(inspect(engine).get_table_names()) == TABLES
    engine.dispose()


def test_sqlite_pragmas(tmp_path: Path) -> None:
    st = Storage(Settings(database_url=f"sqlite:///{tmp_path / 'pragmas.db'}"), migrate=True)
    with st.engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
        assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() >= 10_000
    st.close()


def test_in_memory_database_works_for_one_process() -> None:
    with Storage(Settings(database_url="sqlite://"), migrate=True) as mem:
        rec, _, created = mem.add_mesh(b"x", "obj", name="x", topology=TOPO)
        assert created and mem.get_mesh(rec.id) == rec


# -- meshes ----------------------------------------------------------------------------------------
def test_add_mesh_dedups_per_collection(st: Storage) -> None:
    data = b"v 0 0 0\n"
    rec, job_id, created = st.add_mesh(
        data, "obj", name="a", label="cat", collection="c1", topology=TOPO
    )
    assert created and rec.status == "queued" and rec.job_id == job_id
    assert rec.size_bytes == len(data) and rec.format == "obj" and rec.topology == TOPO
    assert len(rec.id) == 32 and len(rec.sha256) == 64
    again, job2, created2 = st.add_mesh(data, "obj", name="renamed", collection="c1", topology=TOPO)
    assert not created2 and again.id == rec.id and job2 == job_id and again.name == "a"
    assert _count(st, Job) == 1  # no second job
    other, job3, created3 = st.add_mesh(data, "obj", name="a", collection="c2", topology=TOPO)
    assert created3 and other.id != rec.id and job3 != job_id and other.sha256 == rec.sha256
    assert _count(st, Job) == 2
    assert _count(st, Blob) == 1  # bytes stored once
    assert st.get_mesh_bytes(other.id) == data
    job = st.get_job(job_id)
    assert job is not None and (job.mesh_id, job.status, job.attempts) == (rec.id, "queued", 0)


def test_duplicate_uploads_racing_store_one_record_and_one_job(open_stores) -> None:
    # separate Storage objects (own engines and connections), as separate API processes have
    stores = open_stores(8)
    same = race(
        lambda i: stores[i].add_mesh(
            b"v 1 2 3\n", "obj", name=f"n{i}", collection="race", topology=TOPO
        ),
        8,
    )
    assert not [r for r in same if isinstance(r, BaseException)], same
    assert sorted(r[2] for r in same) == [False] * 7 + [True]  # type: ignore[index]
    assert len({r[0].id for r in same}) == 1 and len({r[1] for r in same}) == 1  # type: ignore[index]
    # equal bytes into eight collections: eight records sharing one blob
    spread = race(
        lambda i: stores[i].add_mesh(
            b"v 4 5 6\n", "obj", name="s", collection=f"c{i}", topology=TOPO
        ),
        8,
    )
    assert not [r for r in spread if isinstance(r, BaseException)], spread
    assert all(r[2] for r in spread)  # type: ignore[index]
    st = stores[0]
    assert _count(st, Job) == 9 and _count(st, Blob) == 2
    assert st.list_meshes(collection="race")[1] == 1


def test_get_mesh_and_job_with_bad_ids(st: Storage) -> None:
    for bad in ("", "x", "../etc", "0" * 31, "G" * 32, "0" * 33, None, 5):
        assert st.get_mesh(bad) is None  # type: ignore[arg-type]
        assert st.get_job(bad) is None  # type: ignore[arg-type]
        assert st.delete_mesh(bad) is False  # type: ignore[arg-type]
        assert st.get_descriptor(bad, "x") is None  # type: ignore[arg-type]
    assert st.get_mesh("0" * 32) is None


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"fmt": "zip"}, "format"),
        ({"collection": "../x"}, "collection"),
        ({"collection": ""}, "collection"),
        ({"name": ""}, "name"),
        ({"name": "x" * 256}, "name"),
        ({"label": "\x00"}, "label"),
        ({"topology": {"n_vertices": 3}}, "topology"),
        ({"data": b""}, "bytes"),
    ],
)
def test_add_mesh_validation(st: Storage, kwargs: dict, fragment: str) -> None:
    args = {"data": b"x", "fmt": "obj", "name": "n", "topology": TOPO} | kwargs
    data, fmt = args.pop("data"), args.pop("fmt")
    with pytest.raises(StorageError) as err:
        st.add_mesh(data, fmt, **args)
    assert err.value.code == "invalid_request" and err.value.status == 422
    assert fragment in err.value.message


def test_list_meshes_filters_and_pages(st: Storage) -> None:
    made = []
    for i in range(7):
        rec, _, _ = st.add_mesh(
            f"{i}".encode(),
            "off",
            name=f"m{i}",
            label="even" if i % 2 == 0 else "odd",
            collection="a" if i < 5 else "b",
            topology=TOPO,
        )
        made.append(rec)
    page, total = st.list_meshes(limit=3)
    assert total == 7 and [m.id for m in page] == [m.id for m in made[:3]]
    page, total = st.list_meshes(offset=6, limit=3)
    assert total == 7 and [m.id for m in page] == [made[6].id]
    page, total = st.list_meshes(collection="a", label="even")
    assert total == 3 and [m.name for m in page] == ["m0", "m2", "m4"]
    assert st.list_meshes(collection="zzz") == ([], 0)
    for bad in ({"limit": 0}, {"limit": 1001}, {"offset": -1}):
        with pytest.raises(StorageError):
            st.list_meshes(**bad)


def _complete(st: Storage, mesh_id: str) -> None:
    job = jobs.claim_next(st.engine, "t", 60.0, 3)
    assert job is not None and job.mesh_id == mesh_id
    vecs = {"k1": np.arange(4, dtype=np.float32), "k2": np.ones(2, np.float32)}
    assert jobs.complete_job(st.engine, job, vecs, {"eigenvalues": [[0.0, 1.0]]})


def test_delete_cascades_and_drops_unreferenced_blob(st: Storage) -> None:
    data = b"shared bytes"
    a, _, _ = st.add_mesh(data, "obj", name="a", collection="c1", topology=TOPO)
    _complete(st, a.id)
    b, _, _ = st.add_mesh(data, "obj", name="b", collection="c2", topology=TOPO)
    _complete(st, b.id)
    assert st.get_mesh(a.id).status == "done"  # type: ignore[union-attr]
    vec, h = st.get_descriptor(a.id, "k1")  # type: ignore[misc]
    np.testing.assert_array_equal(vec, np.arange(4, dtype=np.float32))
    assert vec.dtype == np.float32 and h == st.config_hash
    assert st.get_spectrum(a.id) == {"eigenvalues": [[0.0, 1.0]]}
    assert st.descriptor_kinds(a.id) == ["k1", "k2"]

    assert st.delete_mesh(a.id) is True
    assert st.get_mesh(a.id) is None and st.delete_mesh(a.id) is False
    for model in (DescriptorRow, SpectrumRow, Job):
        assert _count(st, model, model.mesh_id == a.id) == 0
    assert _count(st, Blob) == 1  # still used by b
    assert st.get_mesh_bytes(b.id) == data
    assert st.delete_mesh(b.id) is True
    assert _count(st, Blob) == 0
    assert _count(st, DescriptorRow) == 0 and _count(st, Job) == 0


def test_reupload_after_delete_gets_a_new_record(st: Storage) -> None:
    a, _, _ = st.add_mesh(b"same", "obj", name="a", topology=TOPO)
    assert st.delete_mesh(a.id)
    b, _, created = st.add_mesh(b"same", "obj", name="a", topology=TOPO)
    assert created and b.id != a.id


def test_requeue_missing(st: Storage) -> None:
    a, _, _ = st.add_mesh(b"1", "obj", name="a", topology=TOPO)
    _complete(st, a.id)
    b, job_b, _ = st.add_mesh(b"2", "obj", name="b", topology=TOPO)
    assert st.requeue_missing() == 0  # b already has a queued job, a is done
    job = jobs.claim_next(st.engine, "t", 60.0, 3)
    assert job is not None and jobs.fail_attempt(st.engine, job, "non_manifold", "bad", 3)
    assert st.get_mesh(b.id).status == "failed"  # type: ignore[union-attr]
    assert st.requeue_missing() == 1
    rec = st.get_mesh(b.id)
    assert rec is not None and rec.status == "queued" and rec.job_id != job_b
    assert st.job_counts() == {"queued": 1, "running": 0, "done": 1, "failed": 1}


def test_a_store_opened_without_an_index_stores_but_does_not_search(st: Storage) -> None:
    rec, _, _ = st.add_mesh(b"alone", "obj", name="a", topology=TOPO)
    assert st.get_mesh(rec.id) == rec and st.count_descriptors("default", "v") == 0
    with pytest.raises(RuntimeError, match="index=service.retrieval.backends.make_neighbor_index"):
        st.search(np.zeros(3), 1, "v")
    with pytest.raises(RuntimeError, match="without a neighbour index"):
        st.neighbors(rec.id, 1, "v")
    with pytest.raises(StorageError, match="k=0"):  # the arguments are still checked first
        st.search(np.zeros(3), 0, "v")


def test_the_index_is_made_for_the_open_store_and_closed_with_it(db_url: str) -> None:
    from service.retrieval.backends import make_neighbor_index
    from service.retrieval.neighbors import NeighborIndex

    given: list[Storage] = []
    closed: list[bool] = []

    class Recording(NeighborIndex):
        def close(self) -> None:
            closed.append(True)
            super().close()

    def factory(store: Storage) -> NeighborIndex:
        given.append(store)
        assert store.get_mesh("0" * 32) is None  # the database is open and current already
        return Recording(store.engine, store.config_hash)

    with Storage(Settings(database_url=db_url), migrate=True, index=factory) as store:
        assert given == [store] and isinstance(store.index, Recording)
        assert store.search(np.zeros(3), 1, "v", "empty") == []
    assert closed == [True]
    with Storage(Settings(database_url=db_url), index=make_neighbor_index) as store:
        assert type(store.index) is NeighborIndex  # the exact backend of the settings


def test_records_survive_reopening(db_url: str) -> None:
    url = db_url
    with Storage(Settings(database_url=url), migrate=True) as first:
        rec, job_id, _ = first.add_mesh(b"keep", "ply", name="k", topology=TOPO)
    with Storage(Settings(database_url=url), migrate=True) as second:
        assert second.get_mesh(rec.id) == rec
        assert second.get_job(job_id).status == "queued"  # type: ignore[union-attr]
        assert second.get_mesh_bytes(rec.id) == b"keep"


# -- settings ----------------------------------------------------------------------------------
def test_settings_defaults_and_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    for name in [k for k in os.environ if k.startswith("PHASEDNA_")]:
        monkeypatch.delenv(name)
    s = Settings()
    assert s.database_url == "sqlite:///var/phasedna.db" and s.max_upload_bytes == 32 * 2**20
    assert (s.max_vertices, s.max_faces, s.workers, s.api_key) == (500_000, 1_000_000, 2, None)
    assert (s.lease_seconds, s.max_attempts, s.search_max_bytes) == (60.0, 3, 32 * 2**20)
    monkeypatch.setenv("PHASEDNA_WORKERS", "5")
    monkeypatch.setenv("PHASEDNA_MAX_UPLOAD_BYTES", "1000")
    s = Settings()
    assert s.workers == 5 and s.search_max_bytes == 1000


@pytest.mark.parametrize(
    ("field", "value", "fragment"),
    [
        ("workers", -1, "PHASEDNA_WORKERS=-1"),
        ("workers", 1000, "outside 0 .. 64"),
        ("max_upload_bytes", 0, "PHASEDNA_MAX_UPLOAD_BYTES=0 is outside 1 .."),
        ("max_upload_bytes", 2**40, "1 GiB"),
        ("api_key", "short", "at least 16"),
        ("api_key", "has a space in it!!", "whitespace"),
        ("lease_seconds", 0.01, "PHASEDNA_LEASE_SECONDS"),
        ("max_attempts", 0, "PHASEDNA_MAX_ATTEMPTS=0"),
        ("port", 70000, "PHASEDNA_PORT"),
        ("database_url", "not a url", "not a SQLAlchemy URL"),
        ("descriptor_config", "{oops", "not valid JSON"),
        ("job_memory_mb", 10, "256 MiB"),
    ],
)
def test_settings_refuse_unsafe_values(field: str, value: object, fragment: str) -> None:
    with pytest.raises(ValidationError) as err:
        Settings(**{field: value})
    assert fragment in str(err.value)
    if field == "api_key":
        assert str(value) not in str(err.value)  # the secret is not echoed


@pytest.mark.parametrize("collection", [None, "c1"])
def test_listing_pages_are_read_in_index_order(tmp_path: Path, collection: str | None) -> None:
    # the page query of list_meshes, as SQLite plans it: no sort of the whole table
    from sqlalchemy import event

    with Storage(Settings(database_url=f"sqlite:///{tmp_path / 'plan.db'}"), migrate=True) as st:
        st.add_mesh(b"x", "obj", name="x", collection="c1", topology=TOPO)
        seen: list[tuple[str, object]] = []

        def capture(conn, cursor, statement, params, context, executemany):  # noqa: ANN001
            if "ORDER BY" in statement and "FROM meshes" in statement:
                seen.append((statement, params))

        event.listen(st.engine, "before_cursor_execute", capture)
        st.list_meshes(collection=collection, limit=50)
        event.remove(st.engine, "before_cursor_execute", capture)
        ((statement, params),) = seen
        with st.engine.connect() as conn:
            rows = conn.exec_driver_sql("EXPLAIN QUERY PLAN " + statement, params).all()  # type: ignore[arg-type]
        # the steps of the outer query (parent 0); the latest-job subquery sorts its few jobs
        plan = " | ".join(str(r[-1]) for r in rows if r[1] == 0)
        index = (
            "ix_meshes_created_at_id"
            if collection is None
            else "ix_meshes_collection_created_at_id"
        )
        assert index in plan, plan
        assert "TEMP B-TREE FOR ORDER BY" not in plan, plan
