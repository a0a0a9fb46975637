"""``phasedna bench`` and service.retrieval.benchmark on a real SQLite collection with designed vectors.

The descriptor vectors are written with ``Storage.store_computed`` (no solver run), placed so that
the leave-one-out metrics can be worked out by hand.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from service.cli import main as cli_main
from service.retrieval.benchmark import (
    BenchmarkError,
    evaluate,
    format_table,
    load_collection,
    pairwise_distances,
)
from service.retrieval.metrics import METRIC_NAMES, retrieval_metrics
from service.retrieval.report import validate_report
from service.settings import Settings
from service.store.storage import Storage

from .records import TOPO

ROOT = Path(__file__).resolve().parents[2]
# One eigenvalue, one phase step, one heat time, no quantiles: every kind has 1 or 2 values.
CONFIG = json.dumps(
    {
        "k": 1,
        "steps": 2,
        "generators": 1,
        "hks_times": [0.1],
        "hks_quantiles": [],
        "ext_kinds": True,
    }
)
# 1-D positions on a line. "shapedna" mixes the classes (a3 sits next to b1 and b2);
# "hks" separates them perfectly.
A = {"a1": 0.0, "a2": 1.0, "a3": 5.2}
B = {"b1": 5.0, "b2": 6.0, "b3": 7.0}


def _settings(db: Path) -> Settings:
    return Settings(database_url=f"sqlite:///{db}", workers=0, descriptor_config=CONFIG)


def _vectors_of(kind: str) -> list[float]:
    from solver import DescriptorConfig

    return [0.0] * DescriptorConfig.from_json(CONFIG).lengths()[kind]


def _store(st: Storage, name: str, label: str | None, x: float, collection: str) -> None:
    lengths = st.config.lengths()
    vectors = {
        "shapedna": [x],
        "ext_shapedna": [x, 2 * x],
        "hks": [0.0 if name.startswith("a") else 100.0],
        "ext_hks": [x] * lengths["ext_hks"],
        "canon_shapedna": [x] * lengths["canon_shapedna"],
        "canon_hks": [0.0 if name.startswith("a") else 100.0] * lengths["canon_hks"],
        "blocks": [x] * lengths["blocks"],
    }
    assert {k: len(v) for k, v in vectors.items()} == lengths
    st.store_computed(
        f"mesh {name}".encode(),
        "obj",
        name=name,
        label=label,
        collection=collection,
        topology=TOPO,
        vectors=vectors,
        spectrum={"eigenvalues": [[x]]},
    )


@pytest.fixture
def db(tmp_path: Path) -> Path:
    path = tmp_path / "bench.db"
    st = Storage(_settings(path), migrate=True)
    for name, x in {**A, **B}.items():
        _store(st, name, name[0], x, "lab")
    _store(st, "stray", None, 3.0, "lab")  # unlabelled: left out
    _store(st, "lonely", None, 1.0, "nolabels")
    st.close()
    return path


def _bench(db: Path, *extra: str, monkeypatch: pytest.MonkeyPatch) -> int:
    monkeypatch.setenv("PHASEDNA_DESCRIPTOR_CONFIG", CONFIG)
    return cli_main(["bench", "--db", f"sqlite:///{db}", *extra])


def test_bench_writes_a_valid_report_with_hand_computed_metrics(
    db, tmp_path, capsys, monkeypatch
) -> None:
    out = tmp_path / "rep"
    assert _bench(db, "--collection", "lab", "--out", str(out), monkeypatch=monkeypatch) == 0
    report = json.loads((out / "report.json").read_text())
    validate_report(report)
    assert report["collection"] == "lab" and report["n_meshes"] == 6 and report["n_classes"] == 2
    assert list(report["kinds"]) == [
        "shapedna",
        "ext_shapedna",
        "hks",
        "ext_hks",
        "canon_shapedna",
        "canon_hks",
        "blocks",
    ]
    # every kind's named blocks tile its vector; six meshes are too few to calibrate
    for kind, blocks in report["blocks"].items():
        assert blocks[0]["start"] == 0 and blocks[-1]["stop"] == len(_vectors_of(kind))
        assert all(a["stop"] == b["start"] for a, b in zip(blocks, blocks[1:], strict=False))
    assert report["calibrations"]["blocks"]["version"] == 0
    assert {b["scale"] for b in report["calibrations"]["blocks"]["blocks"]} == {1.0}
    for entry in report["kinds"].values():
        values = [entry[m] for m in METRIC_NAMES]
        values += [c[m] for c in entry["per_class"].values() for m in METRIC_NAMES]
        assert all(0.0 <= v <= 1.0 for v in values)
        assert set(entry["per_class"]) == {"a", "b"}
    dna = report["kinds"]["shapedna"]
    # nearest neighbours: a1->a2, a2->a1, a3->b1 (0.2), b1->a3, b2->a3 (0.8 < 1), b3->b2
    assert dna["nn"] == pytest.approx(3 / 6)
    # first tier (top 2, 2 relevant): a1 {a2,b1}, a2 {a1,b1}, a3 {b1,b2}, b1 {a3,b2},
    # b2 {a3, b1|b3}, b3 {b2,a3}
    assert dna["ft"] == pytest.approx((0.5 + 0.5 + 0 + 0.5 + 0.5 + 0.5) / 6)
    assert report["kinds"]["hks"]["nn"] == 1.0 and report["kinds"]["hks"]["map"] == 1.0
    assert (out / "report.md").read_text().startswith("#")
    assert (out / "pr.png").read_bytes().startswith(b"\x89PNG\r\n\x1a\n")
    config = json.loads((out / "config.json").read_text())
    assert config["config"]["k"] == 1 and len(config["config_hash"]) == 16
    printed = capsys.readouterr().out
    assert "6 labelled meshes in 2 classes" in printed
    assert "left out: 1 unlabelled" in printed
    assert "| shapedna | 0.500 | 0.417 |" in printed


def test_bench_kinds_option_selects_the_reported_kinds(db, tmp_path, monkeypatch) -> None:
    out = tmp_path / "two"
    assert (
        _bench(
            db,
            "--collection",
            "lab",
            "--kinds",
            "hks",
            "shapedna",
            "--out",
            str(out),
            monkeypatch=monkeypatch,
        )
        == 0
    )
    assert list(json.loads((out / "report.json").read_text())["kinds"]) == ["hks", "shapedna"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--collection", "lab", "--kinds", "nope"], "unknown descriptor kind(s) ['nope']"),
        (["--collection", "empty"], "collection 'empty' has no meshes"),
        (["--collection", "nolabels"], "cannot be benchmarked: no mesh has a label"),
        (["--collection", "bad name!"], "collection 'bad name!' is not valid"),
    ],
)
def test_bench_errors_are_usage_errors_with_a_reason(
    db, tmp_path, capsys, monkeypatch, args, message
) -> None:
    assert _bench(db, *args, "--out", str(tmp_path / "x"), monkeypatch=monkeypatch) == 2
    assert message in capsys.readouterr().err


def test_bench_refuses_a_missing_database(tmp_path, capsys, monkeypatch) -> None:
    missing = tmp_path / "none.db"
    assert _bench(missing, "--collection", "lab", monkeypatch=monkeypatch) == 1
    assert f"no database at {missing}" in capsys.readouterr().err
    assert not missing.exists()


def test_python_api_matches_the_metrics_module(db) -> None:
    st = Storage(_settings(db), migrate=True)
    try:
        data = load_collection(st, "lab")
        assert data.n_meshes == 6 and data.n_unlabelled == 1 and data.n_incomplete == 0
        assert data.names == ("a1", "a2", "a3", "b1", "b2", "b3")
        x = data.vectors["ext_shapedna"]
        brute = np.array([[np.linalg.norm(p.astype(float) - q) for q in x] for p in x])
        np.testing.assert_allclose(pairwise_distances(x), brute, rtol=1e-12, atol=1e-12)
        results = evaluate(data)
        direct = retrieval_metrics(brute, data.labels)
        assert results["ext_shapedna"].overall == direct.overall
        table = format_table(results)
        assert table.splitlines()[0] == "| kind | NN | FT | ST | E | DCG | mAP |"
        with pytest.raises(BenchmarkError, match="no meshes"):
            load_collection(st, "nothing-here")
    finally:
        st.close()


def test_pairwise_distances_large_input_uses_the_gram_form() -> None:
    rng = np.random.default_rng(0)
    x = rng.standard_normal((300, 200)).astype(np.float32)  # above the broadcast threshold
    d = pairwise_distances(x)
    i, j = 17, 211
    assert d[i, j] == pytest.approx(np.linalg.norm(x[i].astype(float) - x[j]), rel=1e-9)
    assert np.all(np.diag(d) == 0) and np.allclose(d, d.T)


def test_bench_console_entry_point(db, tmp_path) -> None:
    env = dict(os.environ, PHASEDNA_DESCRIPTOR_CONFIG=CONFIG)
    out = tmp_path / "cli"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "service.cli",
            "bench",
            "--db",
            f"sqlite:///{db}",
            "--collection",
            "lab",
            "--out",
            str(out),
        ],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads((out / "report.json").read_text())["kinds"]["hks"]["nn"] == 1.0
