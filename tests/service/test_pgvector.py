"""pgvector backend on a real PostgreSQL server: recall and exact distances against brute force,
embeddings written in the descriptors' own transaction (bulk load, job completion, two processes
creating a space at once, the backfill of ``migrate``), queries answered on read-only
connections, writes of another process visible at once, deleted meshes never answered, clear
errors."""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from service.retrieval.backends import storage_with_index
from service.retrieval.pgvector import EF_SEARCH, PgvectorIndex
from service.settings import Settings
from service.store.bulk import bulk_add_descriptors
from service.store.db import make_engine
from service.store.pgvector_probe import PgvectorUnavailable, check_pgvector
from service.store.storage import Storage, StorageError

from .records import TOPO
from .test_approximate import clustered
from .test_neighbors import brute_force


@pytest.fixture(scope="module")
def refusal(postgres) -> str | None:  # type: ignore[no-untyped-def]
    """None when the session server's pgvector runs on this CPU (the portable build of
    ``make test``), else the service's refusal of it."""
    url = postgres.create_database()
    engine = make_engine(url)
    try:
        check_pgvector(engine)
        return None
    except PgvectorUnavailable as exc:
        return str(exc)
    finally:
        engine.dispose()
        postgres.drop_database(url)


@pytest.fixture
def pg_url(postgres, refusal: str | None) -> Iterator[str]:  # type: ignore[no-untyped-def]
    if refusal is not None:
        pytest.skip(
            f"the server's pgvector cannot run here (the refusal test checks it): {refusal}"
        )
    url = postgres.create_database()
    try:
        yield url
    finally:
        postgres.drop_database(url)


def _storage(url: str) -> Storage:
    return storage_with_index(Settings(database_url=url, neighbor_backend="pgvector"), migrate=True)


def _reader(url: str) -> Storage:
    """The read-only open of ``phasedna query``: every transaction READ ONLY."""
    return storage_with_index(
        Settings(database_url=url, neighbor_backend="pgvector"), read_only=True
    )


def _hnsw_indexes(st: Storage) -> list[str]:
    with st.engine.connect() as conn:
        return sorted(
            r[0]
            for r in conn.exec_driver_sql(
                "SELECT indexname FROM pg_indexes WHERE schemaname = 'vectors' "
                "AND indexname LIKE 'ix_embeddings_hnsw_%%'"
            )
        )


def _count(st: Storage, sql: str) -> int:
    with st.engine.connect() as conn:
        return int(conn.exec_driver_sql(sql).scalar_one())


def _add(st: Storage, vectors: dict[str, np.ndarray]) -> dict[str, str]:
    names = list(vectors)
    ids = bulk_add_descriptors(
        st.engine, st.config_hash, "c", "v", np.stack([vectors[n] for n in names]), names
    )
    return dict(zip(names, ids, strict=True))


def test_recall_and_exact_distances_against_brute_force(pg_url: str) -> None:
    rng = np.random.default_rng(3)
    vectors = clustered(rng, 2000, dim=24)
    with _storage(pg_url) as st:
        assert isinstance(st.index, PgvectorIndex)
        ids = _add(st, vectors)
        # the load wrote the embeddings and built the space's index, before any query
        assert _count(st, "SELECT count(*) FROM vectors.embeddings") == 2000
        assert _hnsw_indexes(st) == ["ix_embeddings_hnsw_1"]
    name_of = {v: k for k, v in ids.items()}
    with _reader(pg_url) as st:
        assert isinstance(st.index, PgvectorIndex)
        hits, probes = 0, [f"m{i:04d}" for i in range(0, 2000, 50)]
        for probe in probes:
            got = st.neighbors(ids[probe], 10, "v")
            want = brute_force(vectors, vectors[probe], ids, exclude=probe)
            assert len(got) == 10 and ids[probe] not in {n.id for n in got}
            hits += len({name_of[n.id] for n in got} & {w[0] for w in want[:10]})
            exact = dict(want)
            np.testing.assert_allclose(
                [n.distance for n in got], [exact[name_of[n.id]] for n in got], rtol=1e-12
            )
            assert [n.distance for n in got] == sorted(n.distance for n in got)
        assert hits / (10 * len(probes)) >= 0.99
        with st.engine.connect() as conn:  # the query is answered by the space's HNSW index
            text = "[" + ",".join(map(repr, vectors["m0001"].astype(float).tolist())) + "]"
            plan = "\n".join(
                r[0]
                for r in conn.exec_driver_sql(
                    "EXPLAIN SELECT descriptor_id, embedding::vector(24) <-> %s::vector(24) AS dist "
                    "FROM vectors.embeddings WHERE space_id = 1 ORDER BY dist LIMIT 27",
                    (text,),
                )
            )
        assert "ix_embeddings_hnsw_1" in plan


def _other_process(url: str, vector: list[float], gone: str) -> None:
    with _storage(url) as other:  # another process of the deployment, same data
        bulk_add_descriptors(
            other.engine, other.config_hash, "c", "v", np.asarray([vector], np.float32), ["late"]
        )
        assert other.delete_mesh(gone)


def test_writes_of_another_process_are_seen_and_deletes_never_answered(pg_url: str) -> None:
    rng = np.random.default_rng(5)
    vectors = clustered(rng, 600, dim=16)
    with _storage(pg_url) as st:
        ids = _add(st, vectors)
        q = vectors["m0004"]
        first = st.search(q, 5, "v", "c")
        assert first[0].id == ids["m0004"]
        late = (q + 1e-3).astype(np.float32)
        p = mp.get_context("spawn").Process(
            target=_other_process, args=(pg_url, late.tolist(), ids["m0004"])
        )
        p.start()
        p.join(120)
        assert p.exitcode == 0
        got = st.search(q, 5, "v", "c")
        assert got[0].name == "late" and ids["m0004"] not in {n.id for n in got}
        with pytest.raises(StorageError) as err:
            st.neighbors(ids["m0004"], 3, "v")
        assert err.value.code == "not_found"
        with st.engine.connect() as conn:  # the embedding went with the descriptor
            n = conn.exec_driver_sql("SELECT count(*) FROM vectors.embeddings").scalar()
        assert n == 600
        assert _hnsw_indexes(st) == ["ix_embeddings_hnsw_1"]  # the late row joined that index
    with _reader(pg_url) as again:  # a second, read-only process shares the index
        got = again.search(q, 5, "v", "c")
        assert got[0].name == "late" and ids["m0004"] not in {n.id for n in got}


def test_recomputed_vector_answers_with_its_new_value(pg_url: str) -> None:
    from service.jobs import queue as jobs
    from service.store.db import write_session

    rng = np.random.default_rng(9)
    vectors = clustered(rng, 300, dim=8)
    with _storage(pg_url) as st:
        ids = _add(st, vectors)
        old = vectors["m0007"]
        st.search(old, 5, "v", "c")
        moved = (old + 50.0).astype(np.float32)
        with write_session(st.engine) as s:
            jobs.enqueue(s, ids["m0007"], st.config_hash)
        job = jobs.claim_next(st.engine, "t", 60.0, 3)
        assert job is not None and jobs.complete_job(st.engine, job, {"v": moved}, {})
        assert ids["m0007"] not in {n.id for n in st.search(old, 10, "v", "c")}
        hit = st.search(moved, 1, "v", "c")[0]
        assert (hit.id, hit.distance) == (ids["m0007"], 0.0)
        # replaced in place: one embedding per descriptor, holding the new value
        assert _count(st, "SELECT count(*) FROM vectors.embeddings") == 300
        with st.engine.connect() as conn:
            stored = conn.exec_driver_sql(
                "SELECT e.embedding::text FROM vectors.embeddings e JOIN descriptors d "
                "ON d.id = e.descriptor_id WHERE d.mesh_id = %s",
                (ids["m0007"],),
            ).scalar_one()
        assert np.array_equal(np.array(stored.strip("[]").split(","), np.float32), moved)
    with _reader(pg_url) as ro:
        hit = ro.search(moved, 1, "v", "c")[0]
        assert (hit.id, hit.distance) == (ids["m0007"], 0.0)
        assert ids["m0007"] not in {n.id for n in ro.search(old, 10, "v", "c")}


def test_errors_and_the_sqlite_refusal(pg_url: str, tmp_path) -> None:  # type: ignore[no-untyped-def]
    with _storage(pg_url) as st:
        assert st.search(np.zeros(3), 3, "v", "c") == []  # nothing stored yet
        _add(st, {"a": np.zeros(3, np.float32), "b": np.ones(3, np.float32)})
        with pytest.raises(StorageError) as err:
            st.search(np.zeros(4), 2, "v", "c")
        assert (err.value.code, err.value.status) == ("dimension_mismatch", 422)
        assert [n.name for n in st.search(np.zeros(3), 5, "v", "c")] == ["a", "b"]
    with pytest.raises(RuntimeError, match="needs a PostgreSQL database"):
        _storage(f"sqlite:///{tmp_path / 'x.db'}")


def _queue_meshes(st: Storage, collections: list[str]) -> list[str]:
    """One queued mesh per entry of ``collections`` (placeholder bytes); their ids."""
    return [
        st.add_mesh(f"mesh {i}".encode(), "obj", name=f"n{i}", collection=c, topology=TOPO)[0].id
        for i, c in enumerate(collections)
    ]


def test_a_completed_job_is_answered_on_a_read_only_connection(pg_url: str) -> None:
    from service.jobs import queue as jobs

    rng = np.random.default_rng(11)
    with _storage(pg_url) as st:
        mesh_ids = _queue_meshes(st, ["c"] * 3)
        vecs = {}
        for _ in mesh_ids:
            job = jobs.claim_next(st.engine, "w", 60.0, 3)
            assert job is not None
            vecs[job.mesh_id] = rng.standard_normal(6).astype(np.float32)
            assert jobs.complete_job(st.engine, job, {"v": vecs[job.mesh_id]}, {})
        # the completion wrote the embeddings and created the space with its index
        assert _count(st, "SELECT count(*) FROM vectors.embeddings") == 3
        assert len(_hnsw_indexes(st)) == 1
        with _reader(pg_url) as ro:
            with pytest.raises(Exception, match="read-only transaction"):
                ro.delete_mesh(mesh_ids[0])  # the reader really cannot write
            for mesh_id, v in vecs.items():
                got = ro.search(v, 3, "v", "c")
                assert (got[0].id, got[0].distance) == (mesh_id, 0.0) and len(got) == 3
            assert st.delete_mesh(mesh_ids[0])
            got = ro.search(vecs[mesh_ids[0]], 3, "v", "c")
            assert mesh_ids[0] not in {n.id for n in got} and len(got) == 2
            assert [n.id for n in ro.neighbors(mesh_ids[1], 5, "v")] == [mesh_ids[2]]
        assert _count(st, "SELECT count(*) FROM vectors.embeddings") == 2


def _complete_two(url: str, vectors: dict[str, list[float]], barrier: Any) -> None:
    from service.jobs import queue as jobs

    with storage_with_index(Settings(database_url=url, neighbor_backend="pgvector")) as st:
        claimed = [
            jobs.claim_next(st.engine, f"p{mp.current_process().pid}", 60.0, 3) for _ in range(2)
        ]
        barrier.wait(60)
        for job in claimed:
            assert job is not None
            assert jobs.complete_job(st.engine, job, {"v": np.asarray(vectors[job.mesh_id])}, {})


def test_two_processes_creating_the_first_spaces_at_once_both_succeed(pg_url: str) -> None:
    rng = np.random.default_rng(13)
    with _storage(pg_url) as st:
        collections = ["c", "d", "c", "d"]
        mesh_ids = _queue_meshes(st, collections)
        vectors = {m: rng.standard_normal(5).astype(np.float32) for m in mesh_ids}
        ctx = mp.get_context("spawn")
        barrier = ctx.Barrier(2)
        procs = [
            ctx.Process(
                target=_complete_two,
                args=(pg_url, {m: v.tolist() for m, v in vectors.items()}, barrier),
            )
            for _ in range(2)
        ]
        for p in procs:
            p.start()
        for p in procs:
            p.join(120)
        assert [p.exitcode for p in procs] == [0, 0]
        # the space creators queued on the table lock instead of deadlocking and retrying
        assert (
            _count(st, "SELECT deadlocks FROM pg_stat_database WHERE datname = current_database()")
            == 0
        )
        with st.engine.connect() as conn:
            spaces = dict(
                conn.exec_driver_sql(
                    "SELECT collection, id FROM vectors.spaces WHERE kind = 'v'"
                ).all()
            )
        assert sorted(spaces) == ["c", "d"]  # one space each, one index each
        with st.engine.connect() as conn:  # 0005 dropped the sync counter of an earlier design
            columns = {
                r[0]
                for r in conn.exec_driver_sql(
                    "SELECT column_name FROM information_schema.columns "
                    "WHERE table_schema = 'vectors' AND table_name = 'spaces'"
                )
            }
        assert columns == {"id", "collection", "kind", "config_hash", "dim", "indexed"}
        assert _hnsw_indexes(st) == sorted(f"ix_embeddings_hnsw_{i}" for i in spaces.values())
        assert _count(st, "SELECT count(*) FROM vectors.embeddings") == 4
    with _reader(pg_url) as ro:
        for m, c in zip(mesh_ids, collections, strict=True):
            got = ro.search(vectors[m], 2, "v", c)
            assert (got[0].id, got[0].distance) == (m, 0.0) and len(got) == 2


def test_migrate_backfills_embeddings_written_before_and_queries_stay_read_only(
    pg_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    from service.cli import main
    from service.store.embeddings import backfill_embeddings

    rng = np.random.default_rng(17)
    data = {c: clustered(rng, 400, dim=12) for c in ("c", "d")}
    with _storage(pg_url) as st:
        ids = {
            c: dict(
                zip(
                    list(v),
                    bulk_add_descriptors(
                        st.engine, st.config_hash, c, "v", np.stack(list(v.values())), list(v)
                    ),
                    strict=True,
                )
            )
            for c, v in data.items()
        }
        old_d = _count(st, "SELECT id FROM vectors.spaces WHERE collection = 'd'")
        # as a database populated before the store wrote embeddings: none of them, c without
        # its space (and index), d with its space and index but no rows
        with st.engine.begin() as conn:
            conn.exec_driver_sql("DELETE FROM vectors.embeddings")
            conn.exec_driver_sql("DELETE FROM vectors.spaces WHERE collection = 'c'")
            conn.exec_driver_sql("DROP INDEX IF EXISTS vectors.ix_embeddings_hnsw_1")
        assert _hnsw_indexes(st) == [f"ix_embeddings_hnsw_{old_d}"]
    with _reader(pg_url) as ro:  # a query copies nothing: it only reads
        assert ro.search(data["c"]["m0001"], 3, "v", "c") == []
        assert ro.search(data["d"]["m0001"], 3, "v", "d") == []
    monkeypatch.setenv("PHASEDNA_NEIGHBOR_BACKEND", "exact")
    assert main(["migrate", "--db", pg_url]) == 0  # another backend copies nothing
    with _reader(pg_url) as ro:
        assert _count(ro, "SELECT count(*) FROM vectors.embeddings") == 0
    monkeypatch.setenv("PHASEDNA_NEIGHBOR_BACKEND", "pgvector")
    assert main(["migrate", "--db", pg_url]) == 0
    with _reader(pg_url) as ro:
        assert _count(ro, "SELECT count(*) FROM vectors.embeddings") == 800
        new_c = _count(ro, "SELECT id FROM vectors.spaces WHERE collection = 'c'")
        assert _hnsw_indexes(ro) == sorted(f"ix_embeddings_hnsw_{i}" for i in (new_c, old_d))
        for c, vectors in data.items():
            name_of = {v: k for k, v in ids[c].items()}
            hits, probes = 0, [f"m{i:04d}" for i in range(0, 400, 20)]
            for probe in probes:
                got = ro.neighbors(ids[c][probe], 10, "v")
                want = brute_force(vectors, vectors[probe], ids[c], exclude=probe)
                hits += len({name_of[n.id] for n in got} & {w[0] for w in want[:10]})
                exact = dict(want)
                np.testing.assert_allclose(
                    [n.distance for n in got], [exact[name_of[n.id]] for n in got], rtol=1e-12
                )
            assert hits / (10 * len(probes)) >= 0.99
    with _storage(pg_url) as st:  # migrated again: nothing left to copy
        assert backfill_embeddings(st.engine) == 0


def test_without_the_vectors_schema_writes_and_migrate_leave_postgresql_alone(pg_url: str) -> None:
    from service.jobs import queue as jobs
    from service.store.embeddings import backfill_embeddings

    with _storage(pg_url) as st:
        with st.engine.begin() as conn:  # as a server without the extension: 0004 did nothing
            conn.exec_driver_sql("DROP SCHEMA vectors CASCADE")
    with storage_with_index(Settings(database_url=pg_url), migrate=True) as st:
        (mesh_id,) = _queue_meshes(st, ["c"])
        job = jobs.claim_next(st.engine, "w", 60.0, 3)
        assert job is not None and jobs.complete_job(st.engine, job, {"v": np.ones(3)}, {})
        _add(st, {"a": np.zeros(3, np.float32)})
        assert [n.name for n in st.search(np.ones(3), 2, "v", "c")] == ["n0", "a"]
        assert backfill_embeddings(st.engine) == 0
        with pytest.raises(
            PgvectorUnavailable,
            match="run `phasedna migrate` with PHASEDNA_NEIGHBOR_BACKEND=pgvector",
        ):
            PgvectorIndex(st.engine, st.config_hash)


def test_space_creators_queue_and_share_one_space(pg_url: str) -> None:
    import threading
    import time

    from service.store.embeddings import ensure_space

    with _storage(pg_url) as st:
        a, b, watch = st.engine.connect(), st.engine.connect(), st.engine.connect()
        try:
            b_pid = b.exec_driver_sql("SELECT pg_backend_pid()").scalar_one()
            b.rollback()
            space_c, created = ensure_space(a, "c", "v", st.config_hash, 4)  # not committed
            assert created
            got: dict[str, tuple[int, bool]] = {}

            def second_writer() -> None:  # another space first, then the first writer's
                got["d"] = ensure_space(b, "d", "v", st.config_hash, 4)
                got["c"] = ensure_space(b, "c", "v", st.config_hash, 4)
                b.commit()

            t = threading.Thread(target=second_writer)
            t.start()
            deadline, waiting = time.monotonic() + 30, None
            while waiting != "Lock" and time.monotonic() < deadline:
                time.sleep(0.05)
                waiting = watch.exec_driver_sql(
                    "SELECT wait_event_type FROM pg_stat_activity WHERE pid = %s", (b_pid,)
                ).scalar_one()
                watch.rollback()
            # the second creator waits for the first's transaction before creating any space
            # (two index builds holding SHARE locks, then row writes, would deadlock)
            assert waiting == "Lock" and got == {}
            a.commit()
            t.join(30)
            assert got["c"] == (space_c, False)  # it found the first writer's space
            assert got["d"][1] and got["d"][0] != space_c
        finally:
            for conn in (a, b, watch):
                conn.close()
        assert _count(st, "SELECT count(*) FROM vectors.spaces") == 2
        assert _hnsw_indexes(st) == sorted(
            f"ix_embeddings_hnsw_{i}" for i in (space_c, got["d"][0])
        )


def test_the_search_beam_setting_reaches_the_session(pg_url: str) -> None:
    vectors = clustered(np.random.default_rng(5), 200, dim=8)
    with _storage(pg_url) as st:
        ids = _add(st, vectors)
    for ef, want in ((None, EF_SEARCH), (40, 40)):
        settings = Settings(database_url=pg_url, neighbor_backend="pgvector", hnsw_ef_search=ef)
        with storage_with_index(settings, read_only=True) as st:
            assert st.neighbors(ids["m0003"], 5, "v")[0].distance >= 0
            assert st.index._fetch("SHOW hnsw.ef_search", ())[0][0] == str(want)


def _server_started(url: str) -> Any:
    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            return conn.exec_driver_sql("SELECT pg_postmaster_start_time()").scalar_one()
    finally:
        engine.dispose()


def _vector_objects(url: str) -> tuple[int, Any]:
    """(``vector`` rows in pg_extension, ``vectors.embeddings`` or None) of ``url``."""
    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            ext = conn.exec_driver_sql(
                "SELECT count(*) FROM pg_extension WHERE extname = 'vector'"
            ).scalar_one()
            return int(ext), conn.exec_driver_sql(
                "SELECT to_regclass('vectors.embeddings')"
            ).scalar()
    finally:
        engine.dispose()


def test_the_session_server_serves_pgvector_or_refuses_it_in_one_line(
    postgres, refusal: str | None
) -> None:  # type: ignore[no-untyped-def]
    import os
    import subprocess
    import sys

    url = postgres.create_database()
    try:
        started = _server_started(url)
        env = dict(os.environ, PHASEDNA_NEIGHBOR_BACKEND="pgvector")
        out = subprocess.run(
            [sys.executable, "-m", "service.cli", "migrate", "--db", url],
            capture_output=True,
            text=True,
            env=env,
            timeout=300,
        )
        if refusal is None:  # the portable build: the start-up creates the schema
            assert out.returncode == 0, out.stderr
            assert _vector_objects(url)[0] == 1 and _vector_objects(url)[1] is not None
        else:  # the wheel's library on a CPU it cannot run on: refused, nothing created
            assert out.returncode == 1
            assert out.stderr.strip().splitlines() == [f"phasedna migrate: error: {refusal}"]
            assert "PHASEDNA_NEIGHBOR_BACKEND=exact" in refusal
            assert _vector_objects(url) == (0, None)
        assert _server_started(url) == started  # the server never went through recovery
    finally:
        postgres.drop_database(url)


def test_a_database_migrated_for_another_backend_gets_pgvector_later(pg_url: str) -> None:
    vectors = clustered(np.random.default_rng(21), 300, dim=10)
    with storage_with_index(Settings(database_url=pg_url), migrate=True) as st:  # exact
        ids = _add(st, vectors)
        # no statement used the vector type: neither the extension nor the schema exists
        assert _vector_objects(pg_url) == (0, None)
    with _storage(pg_url) as st:  # switching the backend creates the schema and backfills
        assert _count(st, "SELECT count(*) FROM vectors.embeddings") == 300
        assert len(_hnsw_indexes(st)) == 1
        got = st.neighbors(ids["m0003"], 5, "v")
        want = brute_force(vectors, vectors["m0003"], ids, exclude="m0003")
        assert [n.name for n in got][:3] == [w[0] for w in want[:3]]


def test_writes_of_another_backend_are_caught_up_by_the_next_pgvector_start(pg_url: str) -> None:
    from service.jobs import queue as jobs
    from service.store.db import write_session

    vectors = clustered(np.random.default_rng(23), 200, dim=8)
    with _storage(pg_url) as st:
        ids = _add(st, vectors)
    old = vectors["m0005"]
    moved = (old + 40.0).astype(np.float32)
    with storage_with_index(
        Settings(database_url=pg_url), migrate=True
    ) as ex:  # exact, same database
        with write_session(ex.engine) as s:
            jobs.enqueue(s, ids["m0005"], ex.config_hash)
        job = jobs.claim_next(ex.engine, "x", 60.0, 3)
        assert job is not None and jobs.complete_job(ex.engine, job, {"v": moved}, {})
        late = bulk_add_descriptors(
            ex.engine, ex.config_hash, "c", "v", (moved + 1e-3)[None, :], ["late"]
        )
        # the recomputed descriptor's embedding went with its old value; the new row has none
        assert _count(ex, "SELECT count(*) FROM vectors.embeddings") == 199
    with _reader(pg_url) as ro:  # until a pgvector start-up: never the stale value
        assert ids["m0005"] not in {n.id for n in ro.search(old, 10, "v", "c")}
    with _storage(pg_url) as st:  # the next start-up backfills both
        assert _count(st, "SELECT count(*) FROM vectors.embeddings") == 201
        got = st.search(moved, 2, "v", "c")
        assert [(n.id, n.distance == 0.0) for n in got] == [(ids["m0005"], True), (late[0], False)]


def test_a_running_process_of_another_backend_sees_a_schema_created_meanwhile(pg_url: str) -> None:
    from service.jobs import queue as jobs
    from service.store.db import write_session

    with storage_with_index(
        Settings(database_url=pg_url), migrate=True
    ) as ex:  # exact, keeps running
        (mesh_id,) = _queue_meshes(ex, ["c"])
        job = jobs.claim_next(ex.engine, "x", 60.0, 3)
        assert job is not None and jobs.complete_job(ex.engine, job, {"v": np.zeros(4)}, {})
        with _storage(pg_url) as st:  # another process starts with pgvector: schema, backfill
            assert [n.id for n in st.search(np.zeros(4), 1, "v", "c")] == [mesh_id]
        with write_session(ex.engine) as s:  # the exact process recomputes the mesh
            jobs.enqueue(s, mesh_id, ex.config_hash)
        job = jobs.claim_next(ex.engine, "x", 60.0, 3)
        assert job is not None and jobs.complete_job(ex.engine, job, {"v": np.ones(4)}, {})
        assert _count(ex, "SELECT count(*) FROM vectors.embeddings") == 0  # not left stale
    with _storage(pg_url) as st:
        hit = st.search(np.ones(4), 1, "v", "c")[0]
        assert (hit.id, hit.distance) == (mesh_id, 0.0)
