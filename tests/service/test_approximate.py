"""Approximate nearest neighbours (HNSW graph + exact re-rank) against exact search, for both graph
libraries: recall, exact distances, incremental adds, recomputed vectors, deletes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from service.retrieval.approximate import ApproximateIndex, HnswParams
from service.retrieval.backends import storage_with_index
from service.settings import Settings
from service.store.bulk import bulk_add_descriptors
from service.store.storage import Storage

from .test_neighbors import brute_force


def store_vectors(st: Storage, vectors: dict[str, np.ndarray]) -> dict[str, str]:
    """Finished meshes of collection "c" with these "v" vectors; name -> mesh id."""
    names = list(vectors)
    ids = bulk_add_descriptors(
        st.engine, st.config_hash, "c", "v", np.stack([vectors[n] for n in names]), names
    )
    return dict(zip(names, ids, strict=True))


def clustered(
    rng: np.random.Generator, n: int, dim: int = 16, clusters: int = 12
) -> dict[str, np.ndarray]:
    """Vectors around a few centres (as descriptors of perturbed shapes are), not uniform noise."""
    centres = rng.normal(size=(clusters, dim)) * 3.0
    return {
        f"m{i:04d}": (centres[i % clusters] + 0.3 * rng.normal(size=dim)).astype(np.float32)
        for i in range(n)
    }


@pytest.fixture(params=["hnswlib", "faiss"])
def st(request: pytest.FixtureRequest) -> Storage:
    s = storage_with_index(
        Settings(database_url="sqlite://"), migrate=True
    )  # in memory: thousands of writes stay quick
    # every collection through the graph, however small
    s.index = ApproximateIndex(
        s.engine,
        s.config_hash,
        library=request.param,
        params=HnswParams(m=8, ef_construction=64, ef_search=32),
        exact_below=0,
    )
    yield s
    s.close()


def test_recall_and_exact_distances_against_brute_force(st: Storage) -> None:
    rng = np.random.default_rng(3)
    vectors = clustered(rng, 400)
    ids = store_vectors(st, vectors)
    name_of = {v: k for k, v in ids.items()}
    hits = 0
    probes = [f"m{i:04d}" for i in range(0, 400, 20)]
    for probe in probes:
        got = st.neighbors(ids[probe], 10, "v")
        want = brute_force(vectors, vectors[probe], ids, exclude=probe)
        assert ids[probe] not in {n.id for n in got} and len(got) == 10
        hits += len({name_of[n.id] for n in got} & {w[0] for w in want[:10]})
        exact = dict(want)
        # every distance returned is the exact float64 one, in ascending order
        np.testing.assert_allclose(
            [n.distance for n in got], [exact[name_of[n.id]] for n in got], rtol=1e-12
        )
        assert [n.distance for n in got] == sorted(n.distance for n in got)
    assert hits / (10 * len(probes)) >= 0.95
    assert st.index.graph_builds == 1  # type: ignore[attr-defined]


def test_new_descriptors_are_found_without_rebuilding_the_graph(st: Storage) -> None:
    rng = np.random.default_rng(5)
    vectors = clustered(rng, 200)
    store_vectors(st, vectors)
    st.search(vectors["m0000"], 5, "v", "c")  # builds the graph
    builds = st.index.graph_builds  # type: ignore[attr-defined]
    for round_ in range(3):
        new = {f"new{round_}": (rng.normal(size=16) * 10).astype(np.float32)}
        new_ids = store_vectors(st, new)
        got = st.search(new[f"new{round_}"], 3, "v", "c")
        assert got[0].id == new_ids[f"new{round_}"] and got[0].distance == 0.0
    assert st.index.graph_builds == builds  # type: ignore[attr-defined]
    assert st.index.graph_updates == 3  # type: ignore[attr-defined]


def test_recomputed_vectors_answer_with_their_new_value(st: Storage) -> None:
    from service.jobs import queue as jobs
    from service.store.db import write_session

    rng = np.random.default_rng(9)
    vectors = clustered(rng, 150)
    ids = store_vectors(st, vectors)
    old = vectors["m0007"]
    st.search(old, 5, "v", "c")
    moved = (old + 50.0).astype(np.float32)
    with write_session(st.engine) as s:
        jobs.enqueue(s, ids["m0007"], st.config_hash)
    job = jobs.claim_next(st.engine, "t", 60.0, 3)
    assert job is not None and jobs.complete_job(st.engine, job, {"v": moved}, {})
    got = st.search(old, 10, "v", "c")
    assert ids["m0007"] not in {n.id for n in got}  # the old vector is not answered any more
    again = st.search(moved, 1, "v", "c")
    assert again[0].id == ids["m0007"] and again[0].distance == 0.0


def test_deleted_meshes_never_come_back(st: Storage) -> None:
    rng = np.random.default_rng(13)
    vectors = clustered(rng, 300)
    ids = store_vectors(st, vectors)
    st.search(vectors["m0000"], 5, "v", "c")
    gone = [ids[f"m{i:04d}"] for i in range(0, 300, 7)]
    for mesh_id in gone:
        assert st.delete_mesh(mesh_id)
    remaining = {n: v for n, v in vectors.items() if ids[n] not in gone}
    for name in list(remaining)[:15] + [f"m{i:04d}" for i in range(0, 300, 35)]:
        got = st.search(vectors[name], 10, "v", "c")
        assert not set(gone) & {n.id for n in got}
        assert len(got) == 10
        want = [w[0] for w in brute_force(remaining, vectors[name], ids)[:10]]
        name_of = {v: k for k, v in ids.items()}
        assert len({name_of[n.id] for n in got} & set(want)) >= 9


def test_small_collections_and_the_setting_use_exact_search(tmp_path: Path) -> None:
    with storage_with_index(
        Settings(database_url=f"sqlite:///{tmp_path / 's.db'}", neighbor_backend="hnswlib"),
        migrate=True,
    ) as s:
        assert isinstance(s.index, ApproximateIndex) and s.index.exact_below > 100
        rng = np.random.default_rng(2)
        vectors = clustered(rng, 60)
        ids = store_vectors(s, vectors)
        got = s.neighbors(ids["m0001"], 5, "v")
        want = brute_force(vectors, vectors["m0001"], ids, exclude="m0001")[:5]
        name_of = {v: k for k, v in ids.items()}
        assert [name_of[n.id] for n in got] == [w[0] for w in want]
        assert s.index.graph_builds == 0


def _file_index(
    s: Storage, library: str, graph_dir: Path, params: HnswParams | None = None
) -> ApproximateIndex:
    s.index.close()
    s.index = ApproximateIndex(
        s.engine,
        s.config_hash,
        library=library,
        params=params or HnswParams(m=8, ef_construction=64, ef_search=32),
        exact_below=0,
        graph_dir=graph_dir,
    )
    return s.index


def test_search_parameters_do_not_invalidate_a_saved_graph(tmp_path: Path) -> None:
    # ef_search and overfetch are per query: a saved graph is reused when they change, and
    # rebuilt only when a parameter of the graph itself (degree, build beam) differs
    db, graphs = tmp_path / "g.db", tmp_path / "graphs"
    vectors = clustered(np.random.default_rng(3), 200)
    with storage_with_index(Settings(database_url=f"sqlite:///{db}"), migrate=True) as s:
        _file_index(s, "hnswlib", graphs)
        ids = store_vectors(s, vectors)
        s.search(vectors["m0001"], 5, "v", "c")
    wider = HnswParams(m=8, ef_construction=64, ef_search=150, overfetch=40)
    other = HnswParams(m=12, ef_construction=64, ef_search=150)
    for params, loads in ((wider, 1), (other, 0)):
        with storage_with_index(Settings(database_url=f"sqlite:///{db}")) as s:
            idx = _file_index(s, "hnswlib", graphs, params)
            got = s.search(vectors["m0001"], 5, "v", "c")
            assert (idx.graph_loads, idx.graph_builds) == (loads, 1 - loads)
            assert got[0].id == ids["m0001"]
            if not loads:
                assert "another configuration" in (idx.graph_rejected or "")


@pytest.mark.parametrize("library", ["hnswlib", "faiss"])
def test_saved_graph_is_loaded_and_only_later_rows_are_applied(
    tmp_path: Path, library: str
) -> None:
    db, graphs = tmp_path / "g.db", tmp_path / "graphs"
    rng = np.random.default_rng(17)
    vectors = clustered(rng, 300)
    with storage_with_index(Settings(database_url=f"sqlite:///{db}"), migrate=True) as s:
        idx = _file_index(s, library, graphs)
        ids = store_vectors(s, vectors)
        before = [n.id for n in s.search(vectors["m0003"], 10, "v", "c")]
        assert idx.graph_builds == 1 and len(list(graphs.glob("*.graph"))) == 1
    with storage_with_index(
        Settings(database_url=f"sqlite:///{db}"), migrate=True
    ) as s:  # written after the save
        new = {"late": (vectors["m0003"] + 1e-4).astype(np.float32)}
        late = store_vectors(s, new)["late"]
        assert s.delete_mesh(ids["m0010"])
    with storage_with_index(Settings(database_url=f"sqlite:///{db}"), migrate=True) as s:
        idx = _file_index(s, library, graphs)
        got = [n.id for n in s.search(vectors["m0003"], 11, "v", "c")]
        assert (idx.graph_loads, idx.graph_builds, idx.graph_rejected) == (1, 0, None)
        assert idx.graph_updates == 1  # the late row and the delete, applied on the loaded graph
        assert got[0] == ids["m0003"] and got[1] == late
        assert set(got[2:]) == set(before[1:]) - {ids["m0010"]} or len(set(got) & set(before)) >= 9
        for name in ("m0010", "m0011", "m0020"):  # the deleted mesh never comes back
            assert ids["m0010"] not in {n.id for n in s.search(vectors[name], 10, "v", "c")}


@pytest.mark.parametrize("damage", ["corrupt", "labels", "stale", "other_vectors"])
def test_a_damaged_or_stale_saved_graph_is_rebuilt(tmp_path: Path, damage: str) -> None:
    import json

    db, graphs = tmp_path / "g.db", tmp_path / "graphs"
    rng = np.random.default_rng(23)
    vectors = clustered(rng, 200)
    with storage_with_index(Settings(database_url=f"sqlite:///{db}"), migrate=True) as s:
        _file_index(s, "hnswlib", graphs)
        ids = store_vectors(s, vectors)
        s.search(vectors["m0001"], 5, "v", "c")
    graph = next(graphs.glob("*.graph"))
    meta = graph.with_suffix(".json")
    if damage == "corrupt":
        raw = bytearray(graph.read_bytes())
        raw[len(raw) // 2] ^= 0xFF
        graph.write_bytes(bytes(raw))
    elif damage == "labels":  # the label map of another save: its checksum differs
        labels = graph.with_suffix(".labels")
        raw = bytearray(labels.read_bytes())
        raw[3] ^= 0x01
        labels.write_bytes(bytes(raw))
    elif damage == "stale":  # saved from a database that has seen more writes than this one
        m = json.loads(meta.read_text())
        meta.write_text(json.dumps(m | {"seq": m["seq"] + 5}))
    else:  # a graph over other vectors, with a valid digest and stamp
        db.unlink()
        for p in tmp_path.glob("g.db-*"):
            p.unlink()
        with storage_with_index(Settings(database_url=f"sqlite:///{db}"), migrate=True) as s:
            ids = store_vectors(s, {n: (v + 1.0).astype(np.float32) for n, v in vectors.items()})
        vectors = {n: (v + 1.0).astype(np.float32) for n, v in vectors.items()}
    with storage_with_index(Settings(database_url=f"sqlite:///{db}"), migrate=True) as s:
        idx = _file_index(s, "hnswlib", graphs)
        got = s.search(vectors["m0001"], 5, "v", "c")
        assert idx.graph_loads == 0 and idx.graph_builds == 1
        assert idx.graph_rejected is not None
        if damage == "labels":
            assert "checksum" in idx.graph_rejected
        assert got[0].id == ids["m0001"] and got[0].distance == 0.0
    with storage_with_index(
        Settings(database_url=f"sqlite:///{db}"), migrate=True
    ) as s:  # the rebuilt one is trusted
        idx = _file_index(s, "hnswlib", graphs)
        s.search(vectors["m0001"], 5, "v", "c")
        assert (idx.graph_loads, idx.graph_builds) == (1, 0)


def test_the_setting_saves_graphs_beside_an_sqlite_file(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'd.db'}"
    with storage_with_index(
        Settings(database_url=url, neighbor_backend="hnswlib"), migrate=True
    ) as s:
        assert isinstance(s.index, ApproximateIndex)
        assert s.index.graph_dir == tmp_path / "d.db.graphs"


def test_the_search_beam_setting_reaches_the_graph_and_is_checked(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'd.db'}"
    settings = Settings(database_url=url, neighbor_backend="hnswlib", hnsw_ef_search=64)
    with storage_with_index(settings, migrate=True) as s:
        assert isinstance(s.index, ApproximateIndex) and s.index.params.ef_search == 64
        assert s.index.params.m == HnswParams().m  # the graph's own parameters stay
    with pytest.raises(ValueError, match="PHASEDNA_HNSW_EF_SEARCH=5 is outside 10 .. 1000"):
        Settings(database_url=url, hnsw_ef_search=5)


def test_a_graph_saved_with_its_label_map_in_the_stamp_is_still_loaded(tmp_path: Path) -> None:
    # layout 1 kept the label map as JSON lists in the stamp; rebuilding a 10^6 graph on upgrade
    # would cost a quarter of an hour, so it is read as it is
    import json

    from service.retrieval.snapshot import read_arrays, texts_of

    db, graphs = tmp_path / "g.db", tmp_path / "graphs"
    vectors = clustered(np.random.default_rng(29), 200)
    with storage_with_index(Settings(database_url=f"sqlite:///{db}"), migrate=True) as s:
        _file_index(s, "hnswlib", graphs)
        ids = store_vectors(s, vectors)
        s.search(vectors["m0001"], 5, "v", "c")
    graph = next(graphs.glob("*.graph"))
    meta_path, labels = graph.with_suffix(".json"), graph.with_suffix(".labels")
    meta = json.loads(meta_path.read_text())
    fields = read_arrays(labels, meta["labels"])
    old = {k: v for k, v in meta.items() if k not in ("format", "labels")}
    old |= {"id_of": texts_of(fields["id_of"], meta["count"]), "live": fields["live"].tolist()}
    meta_path.write_text(json.dumps(old))
    labels.unlink()
    with storage_with_index(Settings(database_url=f"sqlite:///{db}"), migrate=True) as s:
        idx = _file_index(s, "hnswlib", graphs)
        got = s.search(vectors["m0001"], 5, "v", "c")
        assert (idx.graph_loads, idx.graph_builds, idx.graph_rejected) == (1, 0, None)
        assert got[0].id == ids["m0001"] and got[0].distance == 0.0
    meta_path.write_text(json.dumps(old | {"format": 7}))  # a later layout is not guessed at
    with storage_with_index(Settings(database_url=f"sqlite:///{db}"), migrate=True) as s:
        idx = _file_index(s, "hnswlib", graphs)
        s.search(vectors["m0001"], 5, "v", "c")
        assert idx.graph_builds == 1 and "layout 7" in (idx.graph_rejected or "")
