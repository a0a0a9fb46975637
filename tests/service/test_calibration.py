"""The calibrated metric (service.store.calibrated_metric, service.store.calibrations): per-block
scales measured on the collection, stored and versioned, frozen, and searched alike by the exact
index, hnswlib and faiss; the HTTP view; ``phasedna calibrate``; ``bench --ablation --fit``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.cli import main as cli_main
from service.retrieval.ablation import ablation, class_folds, fit_weights
from service.retrieval.approximate import ApproximateIndex, HnswParams
from service.retrieval.backends import storage_with_index
from service.settings import Settings
from service.store import calibrated_metric as cal_mod
from service.store.calibrated_metric import MIN_MESHES, mean_pairwise_distance, measure
from service.store.storage import Storage
from solver import DescriptorConfig
from solver.blocks import BLOCK_FLOORS, kind_blocks

from .records import TOPO

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

CONFIG = json.dumps(
    {
        "k": 3,
        "steps": 2,
        "generators": 1,
        "hks_times": [0.1, 0.2],
        "hks_quantiles": [0.5],
        "canon_slots": 2,
        "canon_twists": 1,
        "canon_bands": 2,
    }
)
CFG = DescriptorConfig.from_json(CONFIG)
BLOCKS = kind_blocks(CFG, "blocks")


def _raw(rng: np.random.Generator, n: int) -> tuple[np.ndarray, list[str]]:
    """Raw ``blocks`` vectors of n meshes in 4 classes; the blocks in very different units
    (spectrum ~1, heat ~100, conductances ~0.2, twisted spectra ~2, handle count ~0.7)."""
    units = {
        "spectrum": 1.0,
        "heat": 100.0,
        "conductance": 0.2,
        "twisted_spectra": 2.0,
        "handles": 0.7,
    }
    centres = rng.normal(size=(4, BLOCKS[-1].stop))
    labels = [f"c{i % 4}" for i in range(n)]
    x = centres[[i % 4 for i in range(n)]] + 0.3 * rng.normal(size=(n, BLOCKS[-1].stop))
    for b in BLOCKS:
        x[:, b.slice] = np.abs(x[:, b.slice]) * units[b.name]
    return x.astype(np.float32), labels


def _pairwise_mean(x: np.ndarray) -> float:
    n = len(x)
    return sum(np.linalg.norm(x[i] - x[j]) for i in range(n) for j in range(i + 1, n)) / (
        n * (n - 1) / 2
    )


def test_each_block_is_divided_by_its_mean_pairwise_distance_above_its_floor() -> None:
    rng = np.random.default_rng(0)
    x, _ = _raw(rng, 24)
    x[:, BLOCKS[2].slice] *= 1e-4  # conductances far below one substantial handle
    c = measure("c", "blocks", "h", BLOCKS, x, 3)
    assert (c.version, c.n_meshes, c.frozen) == (3, 24, False)
    for b, s in zip(BLOCKS, c.blocks, strict=True):
        mpd = _pairwise_mean(x[:, b.slice].astype(np.float64))
        assert s.mean_distance == pytest.approx(mpd, rel=1e-9)
        assert s.scale == pytest.approx(1.0 / max(mpd, BLOCK_FLOORS.get(b.name, 0.0)))
    assert c.blocks[2].scale == pytest.approx(1.0 / BLOCK_FLOORS["conductance"])
    # in the calibrated metric every unfloored block has mean pairwise distance 1
    y = c.apply(x)
    unfloored = [b for b, s in zip(BLOCKS, c.blocks, strict=True) if s.mean_distance > s.floor]
    assert {b.name for b in unfloored} >= {"spectrum", "heat"}
    for b in unfloored:
        assert mean_pairwise_distance(y[:, b.slice]) == pytest.approx(1.0, rel=1e-5)
    # too few meshes, or a kind searched as it is: scale 1 everywhere
    assert measure("c", "blocks", "h", BLOCKS, x[: MIN_MESHES - 1], 1).is_identity
    plain = kind_blocks(CFG, "shapedna")
    assert measure("c", "shapedna", "h", plain, x[:, :3], 1).is_identity
    with pytest.raises(ValueError, match="do not match the blocks"):
        measure("c", "blocks", "h", BLOCKS, x[:, :5], 1)
    with pytest.raises(ValueError, match="same configuration"):
        c.apply(x[0, :5])


def test_the_calibrated_metric_does_not_depend_on_the_units_of_a_block() -> None:
    """Rescaling a block of every raw vector (heat 1000x, spectrum 0.01x) leaves the calibrated
    vectors, hence every ranking, unchanged."""
    x, _ = _raw(np.random.default_rng(1), 30)
    y = x.astype(np.float64).copy()
    y[:, BLOCKS[1].slice] *= 1000.0
    y[:, BLOCKS[0].slice] *= 0.01
    a = measure("c", "blocks", "h", BLOCKS, x, 1).apply(x)
    b = measure("c", "blocks", "h", BLOCKS, y, 1).apply(y)
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)


def _vectors(raw: np.ndarray) -> dict[str, list[float]]:
    lengths = CFG.lengths()
    out = {k: [float(raw[0])] * n for k, n in lengths.items() if k != "blocks"}
    out["blocks"] = [float(v) for v in raw]
    return out


def _store_all(st: Storage, x: np.ndarray, labels: list[str], start: int = 0) -> dict[str, str]:
    ids = {}
    for i, (row, label) in enumerate(zip(x, labels, strict=True)):
        name = f"m{start + i:03d}"
        rec, _ = st.store_computed(
            f"mesh {name}".encode(),
            "obj",
            name=name,
            label=label,
            collection="c",
            topology=TOPO,
            vectors=_vectors(row),
            spectrum={"eigenvalues": [[0.0]]},
        )
        ids[name] = rec.id
    return ids


def _brute(y: dict[str, np.ndarray], q: np.ndarray, exclude: str, k: int) -> list[str]:
    d = {
        n: float(np.linalg.norm(v.astype(np.float64) - q.astype(np.float64)))
        for n, v in y.items()
        if n != exclude
    }
    return sorted(d, key=d.get)[:k]  # type: ignore[arg-type]


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    return Settings(
        database_url=f"sqlite:///{tmp_path / 'cal.db'}", workers=0, descriptor_config=CONFIG
    )


def test_a_growing_collection_is_calibrated_and_every_backend_searches_that_metric(
    settings: Settings, tmp_path: Path
) -> None:
    rng = np.random.default_rng(2)
    x, labels = _raw(rng, 40)
    with storage_with_index(settings, migrate=True) as st:
        ids = _store_all(st, x[: MIN_MESHES - 1], labels[: MIN_MESHES - 1])
        (c,) = st.calibrations("c")
        assert c.version == 0 and c.is_identity  # too few meshes: the raw vectors
        ids |= _store_all(st, x[MIN_MESHES - 1 :], labels[MIN_MESHES - 1 :], MIN_MESHES - 1)
        (c,) = st.calibrations("c")
        # measured again with every write from MIN_MESHES on, on the whole collection
        assert c.n_meshes == 40 and c.version == 40 - MIN_MESHES + 1 and not c.frozen
        np.testing.assert_allclose(
            c.scales(), measure("c", "blocks", st.config_hash, BLOCKS, x, 1).scales()
        )
        names = {v: k for k, v in ids.items()}
        y = dict(zip(ids, c.apply(x), strict=True))
        for probe in ("m000", "m017", "m039"):
            want = _brute(y, y[probe], probe, 10)
            got = [names[n.id] for n in st.neighbors(ids[probe], 10, "blocks")]
            assert got == want
            # a raw query vector is searched in the same metric
            hits = st.search(x[int(probe[1:])], 10, "blocks", collection="c")
            assert [names[n.id] for n in hits][1:] == want[:9]
        exact = {p: [n.id for n in st.neighbors(ids[p], 10, "blocks")] for p in ids}
        for library in ("hnswlib", "faiss"):
            ann = ApproximateIndex(
                st.engine,
                st.config_hash,
                library=library,
                params=HnswParams(m=8, ef_construction=64, ef_search=64),
                exact_below=0,
                graph_dir=tmp_path / library,
            )
            try:
                for p in ids:
                    vec = ann.vector_of("c", "blocks", ids[p])
                    assert vec is not None
                    got = [n.id for n in ann.query("c", "blocks", vec, 10, exclude=ids[p])]
                    assert got == exact[p], (library, p)
            finally:
                ann.close()
        # phasedna calibrate: measured again and frozen; later writes leave it alone
        (f,) = st.calibrate("c")
        assert f.frozen and f.version == c.version + 1
        np.testing.assert_array_equal(f.scales(), c.scales())  # the same metric, now frozen
        more, more_labels = _raw(np.random.default_rng(9), 5)
        _store_all(st, more * 50.0, more_labels, 40)
        (after,) = st.calibrations("c")
        assert after.frozen and after.version == f.version
        np.testing.assert_array_equal(after.scales(), f.scales())


def test_a_new_calibration_rebuilds_the_graph_and_changes_the_exact_ranking(
    settings: Settings, tmp_path: Path
) -> None:
    rng = np.random.default_rng(4)
    x, labels = _raw(rng, 20)
    with storage_with_index(settings, migrate=True) as st:
        ids = _store_all(st, x, labels)
        (c,) = st.calibrate("c")
        ann = ApproximateIndex(
            st.engine,
            st.config_hash,
            library="hnswlib",
            params=HnswParams(m=8, ef_construction=64, ef_search=64),
            exact_below=0,
            graph_dir=tmp_path / "g",
        )
        try:
            v0 = ann.vector_of("c", "blocks", ids["m000"])
            ann.query("c", "blocks", v0, 5)
            builds = ann.graph_builds
            # 20 more meshes far out in the heat block: calibrate measures a new metric
            far, far_labels = _raw(np.random.default_rng(5), 20)
            far[:, BLOCKS[1].slice] *= 30.0
            _store_all(st, far, far_labels, 20)
            (d,) = st.calibrate("c")
            assert d.version == c.version + 1 and not np.allclose(d.scales(), c.scales())
            v1 = ann.vector_of("c", "blocks", ids["m000"])
            np.testing.assert_allclose(v1, d.apply(x[0]), rtol=1e-6)
            ann.query("c", "blocks", v1, 5)
            assert ann.graph_builds == builds + 1  # the rescaled vectors got a new graph
        finally:
            ann.close()


def test_the_calibration_over_http_and_the_descriptor_blocks(settings: Settings) -> None:
    x, labels = _raw(np.random.default_rng(6), 12)
    with storage_with_index(settings, migrate=True) as st:
        ids = _store_all(st, x, labels)
    with TestClient(create_app(settings)) as client:
        r = client.get("/v1/collections/c/calibration")
        assert r.status_code == 200
        body = r.json()
        assert body["collection"] == "c" and body["min_meshes"] == MIN_MESHES
        (cal,) = body["calibrations"]
        assert cal["kind"] == "blocks" and cal["n_meshes"] == 12 and cal["version"] >= 1
        assert [b["name"] for b in cal["blocks"]] == [b.name for b in BLOCKS]
        empty = client.get("/v1/collections/nothing-here/calibration").json()
        assert empty["calibrations"][0]["version"] == 0
        assert {b["scale"] for b in empty["calibrations"][0]["blocks"]} == {1.0}
        bad = client.get("/v1/collections/-bad/calibration")
        assert bad.status_code == 422 and bad.json()["code"] == "invalid_request"
        d = client.get(f"/v1/meshes/{ids['m003']}/descriptor").json()  # the default kind
        assert d["kind"] == "blocks" and d["length"] == BLOCKS[-1].stop
        assert [(b["name"], b["start"], b["stop"]) for b in d["blocks"]] == [
            (b.name, b.start, b.stop) for b in BLOCKS
        ]
        np.testing.assert_allclose(d["vector"], x[3], rtol=1e-6)  # raw, as computed


def test_calibrate_and_bench_ablation_fit_commands(
    settings: Settings,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    x, labels = _raw(np.random.default_rng(7), 24)
    with storage_with_index(settings, migrate=True) as st:
        _store_all(st, x, labels)
    monkeypatch.setenv("PHASEDNA_DESCRIPTOR_CONFIG", CONFIG)
    assert cli_main(["calibrate", "--db", settings.database_url, "--collection", "c"]) == 0
    out = capsys.readouterr().out
    assert "c / blocks: version" in out and "frozen" in out and "twisted_spectra" in out
    rep = tmp_path / "rep"
    assert (
        cli_main(
            [
                "bench",
                "--db",
                settings.database_url,
                "--collection",
                "c",
                "--out",
                str(rep),
                "--ablation",
                "--fit",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "spectrum + heat + conductance + twisted_spectra + handles" in out
    assert "held-out mAP" in out
    report = json.loads((rep / "report.json").read_text())
    assert len(report["ablation"]["rows"]) == 2 ** len(BLOCKS) - 1
    assert report["calibrations"]["blocks"]["frozen"]
    fit = report["fit"]
    assert 0 <= fit["cv_map"] <= 1 and len(fit["fold_weights"]) == len(fit["folds"])


def test_fit_keeps_whole_classes_out_and_reports_held_out_map_only() -> None:
    """Block 0 separates the classes, block 1 is noise that dominates unweighted: the folds
    choose to drop the noise, and the held-out mAP beats equal weights."""
    rng = np.random.default_rng(8)
    labels = [f"c{i % 6}" for i in range(60)]
    signal = np.array([[float(i % 6)] for i in range(60)]) + 0.05 * rng.normal(size=(60, 1))
    noise = 3.0 * rng.normal(size=(60, 2))
    x = np.hstack([signal, noise])
    from solver.blocks import Block

    blocks = (Block("a", 0, 1, "signal"), Block("b", 1, 3, "noise"))
    folds = class_folds(labels, 3)
    assert sorted(c for f in folds for c in f) == sorted(set(labels))
    fit = fit_weights(x, blocks, labels, folds=3)
    assert all(w["b"] < w["a"] for w in fit.fold_weights)
    assert fit.cv_map > fit.equal_map + 0.2
    rows = dict(ablation(x, blocks, labels))
    assert rows[("a",)] == pytest.approx(1.0) and rows[("a",)] > rows[("a", "b")]
    with pytest.raises(ValueError, match="at least 4 classes"):
        fit_weights(x[:6], blocks, labels[:6])
    assert cal_mod.FREEZE_MESHES > MIN_MESHES


@pytest.fixture
def pg_url(postgres) -> object:  # type: ignore[no-untyped-def]
    url = postgres.create_database()
    try:
        yield url
    finally:
        postgres.drop_database(url)


def test_pgvector_searches_the_calibrated_metric_and_follows_a_new_one(pg_url: str) -> None:
    """Embeddings are written calibrated; a recalibration rewrites them and rebuilds the space's
    HNSW index in its own transaction; pgvector's top 10 equals exact search throughout."""
    settings = Settings(
        database_url=pg_url, workers=0, descriptor_config=CONFIG, neighbor_backend="pgvector"
    )
    exact_settings = Settings(database_url=pg_url, workers=0, descriptor_config=CONFIG)
    x, labels = _raw(np.random.default_rng(10), 30)
    with storage_with_index(settings, migrate=True) as pg, storage_with_index(exact_settings) as ex:
        ids = _store_all(pg, x, labels)

        def same_top10() -> None:
            for p in ("m000", "m011", "m029"):
                want = [n.id for n in ex.neighbors(ids[p], 10, "blocks")]
                assert [n.id for n in pg.neighbors(ids[p], 10, "blocks")] == want
                hits = pg.search(x[int(p[1:])], 10, "blocks", collection="c")
                assert [n.id for n in hits][1:] == want[:9]

        (c,) = pg.calibrations("c")
        assert c.version >= 1
        stored = pg.index.vector_of("c", "blocks", ids["m005"])
        np.testing.assert_allclose(stored, c.apply(x[5]), rtol=1e-6)
        same_top10()
        far, far_labels = _raw(np.random.default_rng(11), 10)
        far[:, BLOCKS[0].slice] *= 40.0
        _store_all(pg, far, far_labels, 30)
        (d,) = pg.calibrate("c")
        assert d.version > c.version and not np.allclose(d.scales(), c.scales())
        np.testing.assert_allclose(
            pg.index.vector_of("c", "blocks", ids["m005"]), d.apply(x[5]), rtol=1e-6
        )
        same_top10()
        with pg.engine.connect() as conn:
            n_index = conn.exec_driver_sql(
                "SELECT count(*) FROM pg_indexes WHERE schemaname = 'vectors' "
                "AND indexname LIKE 'ix_embeddings_hnsw_%%'"
            ).scalar_one()
        assert int(n_index) == len(CFG.kinds)  # every space keeps its index
