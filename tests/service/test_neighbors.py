"""Nearest neighbours: exact ranking against brute force, self exclusion, deletes, other writers."""

from __future__ import annotations

import multiprocessing as mp
from pathlib import Path

import numpy as np
import pytest

from service.jobs import queue as jobs
from service.retrieval.backends import storage_with_index
from service.settings import Settings
from service.store.storage import Storage, StorageError

from .records import TOPO


def _settings(path: Path) -> Settings:
    return Settings(database_url=f"sqlite:///{path}")


def store_vectors(
    st: Storage, vectors: dict[str, np.ndarray], collection: str = "c", kind: str = "v"
) -> dict[str, str]:
    """Add one mesh per entry and complete its job with the given vector; name -> mesh id."""
    ids = {}
    for name in vectors:
        rec, _, _ = st.add_mesh(
            f"{collection}/{name}".encode(),
            "obj",
            name=name,
            label=name[:1],
            collection=collection,
            topology=TOPO,
        )
        ids[rec.id] = name
    out = {}
    while (job := jobs.claim_next(st.engine, "test", 60.0, 3)) is not None:
        name = ids[job.mesh_id]
        assert jobs.complete_job(st.engine, job, {kind: vectors[name]}, {"n": name})
        out[name] = job.mesh_id
    assert len(out) == len(vectors)
    return out


def brute_force(
    vectors: dict[str, np.ndarray], q: np.ndarray, ids: dict[str, str], exclude: str | None = None
) -> list[tuple[str, float]]:
    """Names by float64 distance to ``q`` of the float32 vectors, ties broken by mesh id."""
    q64 = np.asarray(q, np.float32).astype(np.float64)
    d = {n: float(np.linalg.norm(v.astype(np.float64) - q64)) for n, v in vectors.items()}
    return sorted(((n, d[n]) for n in vectors if n != exclude), key=lambda t: (t[1], ids[t[0]]))


@pytest.fixture
def st(tmp_path: Path) -> Storage:
    s = storage_with_index(_settings(tmp_path / "nn.db"), migrate=True)
    yield s
    s.close()


def test_ranking_matches_brute_force_and_excludes_self(st: Storage) -> None:
    rng = np.random.default_rng(7)
    vectors = {f"m{i:03d}": rng.normal(size=24).astype(np.float32) for i in range(120)}
    ids = store_vectors(st, vectors)
    name_of = {v: k for k, v in ids.items()}
    for probe in ("m000", "m017", "m119"):
        got = st.neighbors(ids[probe], 10, "v")
        want = brute_force(vectors, vectors[probe], ids, exclude=probe)[:10]
        assert [name_of[n.id] for n in got] == [w[0] for w in want]
        np.testing.assert_allclose([n.distance for n in got], [w[1] for w in want], rtol=1e-12)
        assert ids[probe] not in {n.id for n in got}
        assert got[0].name == want[0][0] and got[0].label == want[0][0][:1]
    q = rng.normal(size=24)
    got = st.search(q, 7, "v", "c")
    assert [name_of[n.id] for n in got] == [w[0] for w in brute_force(vectors, q, ids)[:7]]


def test_exact_ranking_survives_float32_cancellation(st: Storage) -> None:
    # Large common offset, tiny differences: |x|^2 - 2 x.q + |q|^2 in float32 loses every digit
    # of the distances; the re-ranking must still order them exactly.
    rng = np.random.default_rng(3)
    base = np.full(64, 1000.0)
    vectors = {
        f"m{i:02d}": (base + rng.normal(scale=1e-3, size=64)).astype(np.float32) for i in range(60)
    }
    ids = store_vectors(st, vectors)
    name_of = {v: k for k, v in ids.items()}
    q = (base + rng.normal(scale=1e-3, size=64)).astype(np.float32)
    got = st.search(q, 15, "v", "c")
    want = brute_force(vectors, q, ids)[:15]
    assert [name_of[n.id] for n in got] == [w[0] for w in want]
    # the naive float32 expansion does get this order wrong, so the check above has teeth
    X = np.stack([vectors[n] for n in vectors])
    naive = (X * X).sum(1) - 2 * (X @ q) + q @ q
    naive_order = [list(vectors)[i] for i in np.argsort(naive, kind="stable")[:15]]
    assert naive_order != [w[0] for w in want]


def test_ties_are_broken_by_id_and_k_is_capped(st: Storage) -> None:
    same = np.ones(4, np.float32)
    ids = store_vectors(st, {f"t{i}": same for i in range(5)})
    got = st.search(same, 10, "v", "c")
    assert len(got) == 5
    assert [n.id for n in got] == sorted(ids.values())
    assert all(n.distance == 0.0 for n in got)


def test_collections_are_separate(st: Storage) -> None:
    a = store_vectors(st, {"x": np.zeros(3, np.float32)}, collection="A")
    b = store_vectors(st, {"y": np.zeros(3, np.float32)}, collection="B")
    assert [n.id for n in st.search(np.zeros(3), 5, "v", "A")] == [a["x"]]
    assert [n.id for n in st.search(np.zeros(3), 5, "v", "B")] == [b["y"]]
    assert st.neighbors(a["x"], 5, "v") == []  # alone in its collection
    assert st.search(np.zeros(3), 5, "v", "empty") == []


def test_correct_after_delete(st: Storage) -> None:
    rng = np.random.default_rng(11)
    vectors = {f"m{i}": rng.normal(size=8).astype(np.float32) for i in range(30)}
    ids = store_vectors(st, vectors)
    q = vectors["m0"]
    before = st.search(q, 5, "v", "c")
    assert before[0].id == ids["m0"]
    rebuilds = st.index.rebuilds
    assert st.delete_mesh(ids["m0"])
    assert st.delete_mesh(before[1].id)
    remaining = {n: v for n, v in vectors.items() if ids[n] not in (ids["m0"], before[1].id)}
    got = st.search(q, 5, "v", "c")
    name_of = {v: k for k, v in ids.items()}
    assert [name_of[n.id] for n in got] == [w[0] for w in brute_force(remaining, q, ids)[:5]]
    assert st.index.rebuilds == rebuilds + 1
    with pytest.raises(StorageError) as err:
        st.neighbors(ids["m0"], 3, "v")
    assert err.value.code == "not_found" and err.value.status == 404


def _writer(db: str, vectors: dict[str, list[float]], update_id: str, update: list[float]) -> None:
    from service.store.db import write_session

    with storage_with_index(Settings(database_url=f"sqlite:///{db}"), migrate=True) as other:
        with write_session(other.engine) as s:  # recompute an existing mesh ...
            jobs.enqueue(s, update_id, other.config_hash)
        job = jobs.claim_next(other.engine, "other", 60.0, 3)
        assert job is not None and job.mesh_id == update_id
        assert jobs.complete_job(other.engine, job, {"v": np.asarray(update, np.float32)}, {})
        store_vectors(other, {k: np.asarray(v, np.float32) for k, v in vectors.items()})  # ... add


def test_sees_descriptors_written_by_another_process(st: Storage, tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    vectors = {f"m{i}": rng.normal(size=6).astype(np.float32) for i in range(10)}
    ids = store_vectors(st, vectors)
    q = rng.normal(size=6).astype(np.float32)
    assert len(st.search(q, 50, "v", "c")) == 10  # cache is warm now
    rebuilds = st.index.rebuilds
    newcomer = {"new": (q + 1e-3).tolist()}  # nearer to q than anything stored
    moved = np.full(6, 50.0, np.float32)  # m3 recomputed far away from everything
    p = mp.get_context("spawn").Process(
        target=_writer, args=(str(tmp_path / "nn.db"), newcomer, ids["m3"], moved.tolist())
    )
    p.start()
    p.join(120)
    assert p.exitcode == 0
    got = st.search(q, 3, "v", "c")
    assert got[0].name == "new"
    everything = st.search(q, 50, "v", "c")
    assert len(everything) == 11 and everything[-1].id == ids["m3"]
    np.testing.assert_array_equal(st.index.vector_of("c", "v", ids["m3"]), moved)
    hit = st.search(moved, 1, "v", "c")[0]
    assert (hit.id, hit.distance) == (ids["m3"], 0.0)
    assert st.index.rebuilds == rebuilds  # incremental updates, not a rebuild
    assert st.index.updates >= 1


def test_errors_have_stable_codes(st: Storage) -> None:
    ids = store_vectors(st, {"a": np.zeros(3, np.float32), "b": np.ones(3, np.float32)})
    with pytest.raises(StorageError) as err:
        st.search(np.zeros(4), 2, "v", "c")
    assert (err.value.code, err.value.status) == ("dimension_mismatch", 422)
    assert "4 values" in err.value.message and "have 3" in err.value.message
    with pytest.raises(StorageError) as err:
        st.neighbors(ids["a"], 2, "nope")
    assert (err.value.code, err.value.status) == ("unknown_kind", 422)
    for bad_k in (0, -1, 10_001, True, 2.5):
        with pytest.raises(StorageError) as err:
            st.neighbors(ids["a"], bad_k, "v")  # type: ignore[arg-type]
        assert err.value.code == "invalid_request"
    with pytest.raises(StorageError) as err:
        st.search([np.nan, 0, 0], 2, "v", "c")
    assert err.value.code == "invalid_request"
    rec, _, _ = st.add_mesh(b"pending", "obj", name="p", collection="c", topology=TOPO)
    with pytest.raises(StorageError) as err:
        st.neighbors(rec.id, 2, "v")
    assert (err.value.code, err.value.status) == ("not_ready", 409)
    with pytest.raises(StorageError) as err:
        st.neighbors("not-an-id", 2, "v")
    assert err.value.code == "not_found"


def test_queries_from_threads_while_descriptors_are_written(st: Storage) -> None:
    import threading

    rng = np.random.default_rng(9)
    first = {f"a{i}": rng.normal(size=16).astype(np.float32) for i in range(40)}
    later = {f"b{i}": rng.normal(size=16).astype(np.float32) for i in range(40)}
    every = first | later
    store_vectors(st, first)
    problems: list[str] = []
    done = threading.Event()

    def reader(seed: int) -> None:
        r = np.random.default_rng(seed)
        while not done.is_set():
            q = r.normal(size=16).astype(np.float32)
            for hit in st.search(q, 5, "v", "c"):
                true = float(np.linalg.norm(every[hit.name].astype(np.float64) - q))
                if abs(hit.distance - true) > 1e-9:
                    problems.append(f"{hit.name}: {hit.distance} != {true}")

    threads = [threading.Thread(target=reader, args=(i,)) for i in range(3)]
    for t in threads:
        t.start()
    try:
        store_vectors(st, later)
    finally:
        done.set()
        for t in threads:
            t.join()
    assert problems == []
    assert len(st.search(np.zeros(16), 100, "v", "c")) == 80


def test_centred_bound_admits_few_candidates_under_a_large_offset(tmp_path: Path) -> None:
    # Descriptors share a large common part (norm ~ 10^4 against spreads of ~1): the rigorous
    # float32 bound on the uncentred product would admit the whole collection; centred on the
    # mean only a few rows are left for the exact re-rank, and the ranking is brute force's.
    from service.store.bulk import bulk_add_descriptors

    rng = np.random.default_rng(21)
    n, dim = 4000, 48
    offset = rng.uniform(1000.0, 3000.0, size=dim)
    centres = rng.normal(size=(20, dim)) * 3.0
    X = (offset + centres[np.arange(n) % 20] + rng.normal(size=(n, dim))).astype(np.float32)
    names = [f"m{i:04d}" for i in range(n)]
    with storage_with_index(_settings(tmp_path / "offset.db"), migrate=True) as s:
        ids = dict(
            zip(
                names,
                bulk_add_descriptors(s.engine, s.config_hash, "c", "v", X, names),
                strict=True,
            )
        )
        vectors = dict(zip(names, X, strict=True))
        name_of = {v: k for k, v in ids.items()}
        X64 = X.astype(np.float64)
        for j in range(12):
            q = (offset + centres[j] + rng.normal(size=dim)).astype(np.float32)
            got = s.search(q, 10, "v", "c")
            want = brute_force(vectors, q, ids)[:10]
            assert [name_of[h.id] for h in got] == [w[0] for w in want]
            np.testing.assert_allclose([h.distance for h in got], [w[1] for w in want], rtol=1e-12)
            assert 10 <= s.index.last_candidates <= 40 and not s.index.last_pruned
            # the uncentred bound (dim u |x| |q| per row) would have admitted everything
            norms = np.linalg.norm(X64, axis=1)
            d2 = ((X64 - q.astype(np.float64)) ** 2).sum(1)
            uncentred = 4.0 * dim * (np.finfo(np.float32).eps / 2) * norms * np.linalg.norm(q)
            assert np.sum(d2 - 2 * uncentred <= np.sort(d2)[9]) > n / 2


def test_pruned_exact_search_matches_brute_force_and_follows_writes(tmp_path: Path) -> None:
    # Descriptor-like data (most variance on a few axes, a common offset): lower bounds from
    # the projections on the leading principal axes leave a few hundred rows of 6000 to the
    # exact re-rank, and the ranking is still brute force's, also for rows added afterwards.
    from service.retrieval.neighbors import PRUNE_MIN_ROWS
    from service.store.bulk import bulk_add_descriptors

    rng = np.random.default_rng(31)
    n, dim = 6000, 64
    assert n >= PRUNE_MIN_ROWS
    mix = rng.normal(size=(6, dim))
    scales = 0.8 ** np.arange(dim)
    X = 50.0 + rng.normal(size=(n, 6)) @ mix + rng.normal(size=(n, dim)) * scales * 0.05
    X = X.astype(np.float32)
    names = [f"m{i:04d}" for i in range(n)]
    with storage_with_index(_settings(tmp_path / "pruned.db"), migrate=True) as s:
        ids = dict(
            zip(
                names,
                bulk_add_descriptors(s.engine, s.config_hash, "c", "v", X, names),
                strict=True,
            )
        )
        vectors = dict(zip(names, X, strict=True))
        name_of = {v: k for k, v in ids.items()}
        for j in range(10):
            probe = names[j * 97]
            got = s.neighbors(ids[probe], 10, "v")
            want = brute_force(vectors, vectors[probe], ids, exclude=probe)[:10]
            assert [name_of[h.id] for h in got] == [w[0] for w in want]
            np.testing.assert_allclose([h.distance for h in got], [w[1] for w in want], rtol=1e-12)
            assert s.index.last_pruned and s.index.last_candidates < n // 10
        extra = X[:50] + rng.normal(size=(50, dim)).astype(np.float32) * 1e-3
        extra_names = [f"x{i:02d}" for i in range(50)]
        ids |= dict(
            zip(
                extra_names,
                bulk_add_descriptors(s.engine, s.config_hash, "c", "v", extra, extra_names),
                strict=True,
            )
        )
        vectors |= dict(zip(extra_names, extra, strict=True))
        name_of = {v: k for k, v in ids.items()}
        rebuilds = s.index.rebuilds
        for j in range(5):
            q = X[j] + np.float32(2e-4)
            got = s.search(q, 8, "v", "c")
            assert [name_of[h.id] for h in got] == [w[0] for w in brute_force(vectors, q, ids)[:8]]
            assert s.index.last_pruned and s.index.last_candidates < n // 10
        assert s.index.rebuilds == rebuilds  # the new rows were projected, not the whole matrix
