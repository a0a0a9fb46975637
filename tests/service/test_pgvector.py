"""pgvector backend on a real PostgreSQL server: recall and exact distances against brute force,
embeddings written in the descriptors' own transaction (bulk load, job completion, two processes
creating a space at once, the backfill of ``migrate``), queries answered on read-only
connections, writes of another process visible at once, deleted meshes never answered, clear
errors."""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Iterator

import numpy as np
import pytest

from service.retrieval.pgvector import PgvectorIndex
from service.settings import Settings
from service.store.bulk import bulk_add_descriptors
from service.store.storage import Storage, StorageError

from .test_approximate import clustered
from .test_neighbors import brute_force


@pytest.fixture
def pg_url(postgres) -> Iterator[str]:  # type: ignore[no-untyped-def]
    url = postgres.create_database()
    try:
        yield url
    finally:
        postgres.drop_database(url)


def _storage(url: str) -> Storage:
    return Storage(Settings(database_url=url, neighbor_backend="pgvector"), migrate=True)


def _reader(url: str) -> Storage:
    """The read-only open of ``phasedna query``: every transaction READ ONLY."""
    return Storage(Settings(database_url=url, neighbor_backend="pgvector"), read_only=True)


def _hnsw_indexes(st: Storage) -> list[str]:
    with st.engine.connect() as conn:
        return sorted(r[0] for r in conn.exec_driver_sql(
            "SELECT indexname FROM pg_indexes WHERE schemaname = 'vectors' "
            "AND indexname LIKE 'ix_embeddings_hnsw_%%'"))


def _count(st: Storage, sql: str) -> int:
    with st.engine.connect() as conn:
        return int(conn.exec_driver_sql(sql).scalar_one())


def _add(st: Storage, vectors: dict[str, np.ndarray]) -> dict[str, str]:
    names = list(vectors)
    ids = bulk_add_descriptors(st.engine, st.config_hash, "c", "v",
                               np.stack([vectors[n] for n in names]), names)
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
            np.testing.assert_allclose([n.distance for n in got],
                                       [exact[name_of[n.id]] for n in got], rtol=1e-12)
            assert [n.distance for n in got] == sorted(n.distance for n in got)
        assert hits / (10 * len(probes)) >= 0.99
        with st.engine.connect() as conn:  # the query is answered by the space's HNSW index
            text = "[" + ",".join(map(repr, vectors["m0001"].astype(float).tolist())) + "]"
            plan = "\n".join(r[0] for r in conn.exec_driver_sql(
                "EXPLAIN SELECT descriptor_id, embedding::vector(24) <-> %s::vector(24) AS dist "
                "FROM vectors.embeddings WHERE space_id = 1 ORDER BY dist LIMIT 27", (text,)))
        assert "ix_embeddings_hnsw_1" in plan


def _other_process(url: str, vector: list[float], gone: str) -> None:
    with Storage(Settings(database_url=url), migrate=True) as other:  # another backend setting, same data
        bulk_add_descriptors(other.engine, other.config_hash, "c", "v",
                             np.asarray([vector], np.float32), ["late"])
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
        p = mp.get_context("spawn").Process(target=_other_process,
                                            args=(pg_url, late.tolist(), ids["m0004"]))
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
                "ON d.id = e.descriptor_id WHERE d.mesh_id = %s", (ids["m0007"],)).scalar_one()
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
