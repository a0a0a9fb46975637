"""Batch indexing on real SQLite files with real worker processes (local pool and Dask).

The collection is built here: five classes (thin tori, fat tori, open cylinders, spheres,
genus-2 surfaces), each member a different triangulation under a rigid motion and a scale,
written in all four formats. A small descriptor configuration keeps the file fast.
"""

from __future__ import annotations

import io
import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import func, select

from service.batch.indexing import (
    ComputeTask,
    IndexingError,
    LocalBackend,
    Progress,
    discover,
    index_collection,
)
from service.cli import main as cli_main
from service.ingest.loader import mesh_to_bytes, parse_mesh
from service.retrieval.backends import storage_with_index
from service.settings import Settings
from service.store.db import read_session
from service.store.models import DescriptorRow, Job, Mesh, SpectrumRow
from service.store.storage import Storage
from solver import DescriptorConfig, shapes
from tests.service.faults import faulty

ROOT = Path(__file__).resolve().parents[2]
CONFIG = json.dumps({"k": 8, "steps": 3, "generators": 2, "ext_kinds": True})
KINDS = DescriptorConfig.from_json(CONFIG).kinds
GENUS = {"torus_thin": 1, "torus_fat": 1, "cylinder": 0, "sphere": 0, "genus2": 2}
BOUNDARIES = {"cylinder": 2}


def _members() -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    """Three meshes per class: different triangulations, rigid motions and scales."""
    g2 = shapes.genus_surface(2, resolution=3)
    sub_v, sub_f = shapes.subdivide(
        *shapes.torus(R=1.0, r=0.3, nu=12, nv=5), project=shapes.torus_projection(1.0, 0.3)
    )
    return {
        "torus_thin": [
            shapes.torus(R=1.0, r=0.3, nu=24, nv=8),
            shapes.torus(R=1.0, r=0.3, nu=28, nv=9, diagonal="alternate"),
            (sub_v, sub_f),
        ],
        "torus_fat": [
            shapes.torus(R=1.0, r=0.6, nu=20, nv=10),
            shapes.torus(R=1.0, r=0.6, nu=24, nv=12, diagonal="alternate"),
            shapes.torus(R=1.0, r=0.6, nu=18, nv=9),
        ],
        "cylinder": [
            shapes.cylinder(R=1.0, h=2.0, nu=12),
            shapes.cylinder(R=1.0, h=2.0, nu=16, diagonal="alternate"),
            shapes.cylinder(R=1.0, h=2.0, nu=14),
        ],
        "sphere": [shapes.sphere(2), shapes.uv_sphere(10, 18), shapes.uv_sphere(12, 16)],
        "genus2": [g2, (shapes.deform(g2[0], amplitude=0.005, seed=3), g2[1]), g2],
    }


FORMATS = [("obj", False), ("ply", True), ("off", False), ("stl", True)]


def write_collection(folder: Path) -> dict[str, str]:
    """Write the collection as ``folder/<class>/<i>.<fmt>``; returns name -> class."""
    names = {}
    n = 0
    for label, meshes in _members().items():
        (folder / label).mkdir(parents=True, exist_ok=True)
        for i, (v, f) in enumerate(meshes):
            fmt, binary = FORMATS[n % len(FORMATS)]
            n += 1
            moved = shapes.rigid_motion(v, seed=10 * n + i, scale=(1.0, 2.5, 0.6)[i])
            (folder / label / f"m{i}.{fmt}").write_bytes(
                mesh_to_bytes(moved, f, fmt, binary=binary)
            )
            names[f"{label}/m{i}.{fmt}"] = label
    return names


def _settings(db: Path) -> Settings:
    return Settings(database_url=f"sqlite:///{db}", workers=0, descriptor_config=CONFIG)


def _count(storage: Storage, model: type, *where: object) -> int:
    with read_session(storage.engine) as s:
        return int(s.execute(select(func.count()).select_from(model).where(*where)).scalar_one())


def _vectors(db: Path, collection: str) -> dict[str, dict[str, np.ndarray]]:
    """sha256 -> kind -> vector of every stored descriptor of the collection."""
    st = Storage(_settings(db), migrate=True)
    try:
        with read_session(st.engine) as s:
            rows = s.execute(
                select(Mesh.sha256, DescriptorRow.kind, DescriptorRow.vector)
                .join(DescriptorRow, DescriptorRow.mesh_id == Mesh.id)
                .where(Mesh.collection == collection)
            ).all()
    finally:
        st.close()
    out: dict[str, dict[str, np.ndarray]] = {}
    for sha, kind, blob in rows:
        out.setdefault(sha, {})[kind] = np.frombuffer(bytes(blob), dtype="<f4")
    return out


@pytest.fixture(scope="module")
def collection_dir(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, str]]:
    folder = tmp_path_factory.mktemp("meshes")
    return folder, write_collection(folder)


@pytest.fixture(scope="module")
def indexed(collection_dir, tmp_path_factory):
    """The collection indexed once with a local pool of 2 worker processes."""
    folder, names = collection_dir
    db = tmp_path_factory.mktemp("db") / "index.db"
    summary = index_collection(folder, _settings(db), collection="shapes", workers=2)
    return db, summary, names


# -- discovery -----------------------------------------------------------------------------------
def test_discover_folder_labels_by_parent_folder(tmp_path: Path) -> None:
    (tmp_path / "cat" / "deep").mkdir(parents=True)
    (tmp_path / ".hidden").mkdir()
    for rel in ["cat/a.OBJ", "cat/deep/b.ply", "top.off", ".hidden/c.obj", "cat/notes.txt"]:
        (tmp_path / rel).write_bytes(b"x")
    items = discover(tmp_path)
    assert [(i.name, i.label) for i in items] == [
        ("cat/a.OBJ", "cat"),
        ("cat/deep/b.ply", "deep"),
        ("top.off", None),
    ]
    assert [i.label for i in discover(tmp_path, "none")] == [None, None, None]


def test_discover_label_csv_and_manifest(tmp_path: Path) -> None:
    (tmp_path / "m").mkdir()
    for rel in ["m/a.obj", "m/b.obj"]:
        (tmp_path / rel).write_bytes(b"x")
    (tmp_path / "labels.csv").write_text("path,label\nm/a.obj,chair\n")
    items = discover(tmp_path / "m", str(tmp_path / "labels.csv"))
    assert [(i.name, i.label) for i in items] == [("a.obj", "chair"), ("b.obj", None)]
    (tmp_path / "list.csv").write_text("path,label,name\nm/b.obj,table,my table\nm/a.obj,,\n")
    items = discover(tmp_path / "list.csv")
    assert [(i.path, i.name, i.label) for i in items] == [
        (tmp_path / "m/b.obj", "my table", "table"),
        (tmp_path / "m/a.obj", "m/a.obj", None),
    ]


def test_discover_errors_name_the_problem(tmp_path: Path) -> None:
    with pytest.raises(IndexingError, match="does not exist"):
        discover(tmp_path / "nope")
    (tmp_path / "bad.csv").write_text("path,label\nonly-a-path\n")
    with pytest.raises(
        IndexingError, match=r"row 1 \['only-a-path'\] is not 'path,label\[,name\]'"
    ):
        discover(tmp_path / "bad.csv")
    (tmp_path / "mesh.obj").write_bytes(b"x")
    with pytest.raises(IndexingError, match="not a .csv manifest"):
        discover(tmp_path / "mesh.obj")
    with pytest.raises(IndexingError, match="cannot be combined with a manifest"):
        discover(tmp_path / "bad.csv", "dirname")


# -- progress ------------------------------------------------------------------------------------
def test_progress_plain_lines_and_terminal_bar() -> None:
    now = [100.0]
    out = io.StringIO()
    p = Progress(5, out, tty=False, clock=lambda: now[0])
    p.update("a.obj", "skipped", computed=False)
    p.begin_computing(4)
    now[0] += 8.0
    p.update("b.obj", "ok (1.0s)")
    now[0] += 2.0
    p.update("c.obj", "failed: non_manifold")
    lines = out.getvalue().splitlines()
    # skipped files do not count in the rate: 1 computed in 8 s with 3 left, then 2 in 10 s
    assert lines == [
        "[1/5  20%] skipped: a.obj",
        "[2/5  40%] ok (1.0s): b.obj (0.12 meshes/s, ETA 24s)",
        "[3/5  60%] failed: non_manifold: c.obj (0.20 meshes/s, ETA 10s)",
    ]
    assert p.rate() == pytest.approx(0.2) and p.eta() == pytest.approx(10.0)
    # a terminal gets tqdm's bar, redrawn in place, with the same rate and ETA and the item
    tty = io.StringIO()
    now[0] = 0.0
    q = Progress(2, tty, tty=True, clock=lambda: now[0])
    now[0] = 4.0
    q.update("a.obj", "ok")
    q.finish()
    text = tty.getvalue()
    last = text.rstrip("\n").split("\r")[-1]
    assert text.startswith("\r") and text.endswith("\n") and "\n" not in text[:-1]
    assert last.startswith(" 50%|") and "| 1/2" in last
    assert last.endswith("0.25 meshes/s, ETA 4s  ok: a.obj")
    assert q.rate() == pytest.approx(0.25)


# -- the local pool ------------------------------------------------------------------------------
def test_local_pool_stores_every_descriptor_once(indexed) -> None:
    db, summary, names = indexed
    assert summary.ok and not summary.failed and not summary.skipped
    assert sorted(summary.indexed) == sorted(names)
    st = storage_with_index(_settings(db), migrate=True)
    try:
        n = len(names)
        assert _count(st, Mesh, Mesh.collection == "shapes") == n
        assert _count(st, DescriptorRow) == n * len(KINDS)
        assert _count(st, SpectrumRow) == n
        assert _count(st, Job, Job.status == "done") == n and _count(st, Job) == n
        meshes, total = st.list_meshes(collection="shapes", limit=100)
        assert total == n
        for m in meshes:
            label = names[m.name]
            assert m.label == label and m.status == "done"
            assert m.topology["genus"] == GENUS[label]
            assert m.topology["n_boundaries"] == BOUNDARIES.get(label, 0)
            assert st.descriptor_kinds(m.id) == sorted(KINDS)
            lengths = st.config.lengths()
            for kind in KINDS:
                vec, config_hash = st.get_descriptor(m.id, kind)
                assert vec.shape == (lengths[kind],) and config_hash == st.config_hash
            spectrum = st.get_spectrum(m.id)
            assert np.asarray(spectrum["eigenvalues"]).shape[1] >= st.config.k
        # the service's nearest-neighbour search sees the indexed meshes
        some = next(m for m in meshes if m.label == "genus2")
        hits = st.neighbors(some.id, 2, "ext_shapedna")
        assert [h.label for h in hits] == ["genus2", "genus2"]
    finally:
        st.close()


def test_rerun_indexes_nothing_and_rewrites_nothing(indexed, collection_dir) -> None:
    db, _summary, names = indexed
    folder, _ = collection_dir
    before = _vectors(db, "shapes")
    st = Storage(_settings(db), migrate=True)
    with read_session(st.engine) as s:
        rows_before = sorted(s.execute(select(DescriptorRow.id, DescriptorRow.seq)).all())
    again = index_collection(folder, _settings(db), collection="shapes", workers=2)
    assert again.ok and again.indexed == [] and sorted(again.skipped) == sorted(names)
    assert again.backend == ""  # nothing to compute: no worker was started
    with read_session(st.engine) as s:
        assert sorted(s.execute(select(DescriptorRow.id, DescriptorRow.seq)).all()) == rows_before
    st.close()
    assert _vectors(db, "shapes").keys() == before.keys()


def test_bench_gives_perfect_nearest_neighbour_for_ext_shapedna(indexed, tmp_path, capsys) -> None:
    db, _summary, names = indexed
    out = tmp_path / "report"
    env = {"PHASEDNA_DESCRIPTOR_CONFIG": CONFIG}
    with pytest.MonkeyPatch.context() as mp:
        for k, v in env.items():
            mp.setenv(k, v)
        status = cli_main(
            ["bench", "--db", f"sqlite:///{db}", "--collection", "shapes", "--out", str(out)]
        )
    assert status == 0
    report = json.loads((out / "report.json").read_text())
    assert report["n_meshes"] == len(names) and report["n_classes"] == len(GENUS)
    assert report["kinds"]["ext_shapedna"]["nn"] == 1.0
    assert set(report["kinds"]) == set(KINDS)
    printed = capsys.readouterr().out
    assert "| ext_shapedna | 1.000 |" in printed


# -- interruption --------------------------------------------------------------------------------
def _stored(db: Path) -> int:
    """Meshes committed so far, read without disturbing the writer."""
    if not db.exists():
        return 0
    try:
        conn = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=30)
        try:
            return int(conn.execute("SELECT count(*) FROM meshes").fetchone()[0])
        finally:
            conn.close()
    except sqlite3.OperationalError:  # schema not created yet
        return 0


def _interruptible() -> None:
    # as from a terminal: a test runner's worker may ignore SIGINT, which a child inherits
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start_index(folder: Path, db: Path) -> subprocess.Popen[str]:
    env = dict(os.environ, PHASEDNA_DESCRIPTOR_CONFIG=CONFIG)
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "service.cli",
            "index",
            str(folder),
            "--db",
            f"sqlite:///{db}",
            "--collection",
            "shapes",
            "--workers",
            "1",
        ],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_interruptible,
    )


def _interrupt_after(proc: subprocess.Popen[str], db: Path, at_least: int, sig: int) -> int:
    deadline = time.monotonic() + 240
    while _stored(db) < at_least:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "indexing made no progress"
        time.sleep(0.05)
    proc.send_signal(sig)
    proc.communicate(timeout=60)
    return proc.returncode


def test_interrupted_runs_resume_without_loss_or_duplicates(
    collection_dir, indexed, tmp_path
) -> None:
    folder, names = collection_dir
    db = tmp_path / "interrupted.db"
    total = len(names)
    assert _interrupt_after(_start_index(folder, db), db, 1, signal.SIGINT) == 130
    first = _stored(db)
    assert 1 <= first < total
    kept = _vectors(db, "shapes")
    assert _interrupt_after(_start_index(folder, db), db, first + 1, signal.SIGTERM) == 143
    second = _stored(db)
    assert first < second < total
    final = _start_index(folder, db)
    stdout, stderr = final.communicate(timeout=300)
    assert final.returncode == 0, stderr
    assert f"indexed {total - second}, skipped {second} (already indexed), failed 0" in stdout
    st = Storage(_settings(db), migrate=True)
    try:
        assert _count(st, Mesh) == total
        assert _count(st, DescriptorRow) == total * len(KINDS)
        assert _count(st, SpectrumRow) == total
        with read_session(st.engine) as s:
            per_mesh = s.execute(
                select(DescriptorRow.mesh_id, func.count()).group_by(DescriptorRow.mesh_id)
            ).all()
        assert {c for _m, c in per_mesh} == {len(KINDS)}
    finally:
        st.close()
    vectors = _vectors(db, "shapes")
    for sha, kinds in kept.items():  # what the first run finished is still there, unchanged
        for kind, vec in kinds.items():
            np.testing.assert_array_equal(vectors[sha][kind], vec)
    # the interrupted runs compute exactly what an uninterrupted run does
    reference = _vectors(indexed[0], "shapes")
    assert vectors.keys() == reference.keys()
    for sha in reference:
        for kind in KINDS:
            np.testing.assert_array_equal(vectors[sha][kind], reference[sha][kind])


# -- failures ------------------------------------------------------------------------------------
def test_broken_and_non_manifold_files_are_reported_and_the_rest_indexed(tmp_path, capsys):
    folder = tmp_path / "mixed"
    (folder / "good").mkdir(parents=True)
    v, f = shapes.torus(nu=16, nv=6)
    (folder / "good" / "torus.obj").write_bytes(mesh_to_bytes(v, f, "obj"))
    v, f = shapes.cylinder(nu=10, h=1.5)
    (folder / "good" / "cylinder.ply").write_bytes(mesh_to_bytes(v, f, "ply"))
    (folder / "bad").mkdir()
    (folder / "bad" / "truncated.off").write_bytes(b"OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n")
    fin = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1.0]])
    (folder / "bad" / "fin.obj").write_bytes(
        mesh_to_bytes(fin, [[0, 1, 2], [1, 0, 3], [0, 1, 4]], "obj")
    )
    db = tmp_path / "mixed.db"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PHASEDNA_DESCRIPTOR_CONFIG", CONFIG)
        status = cli_main(
            [
                "index",
                str(folder),
                "--db",
                f"sqlite:///{db}",
                "--workers",
                "1",
                "--collection",
                "mixed",
            ]
        )
    out = capsys.readouterr().out
    assert status == 1
    assert "indexed 2, skipped 0 (already indexed), failed 2 of 4 files" in out
    assert "bad/truncated.off: invalid_mesh: " in out
    assert "bad/fin.obj: non_manifold: edge (0, 1) is shared by 3 faces" in out
    st = Storage(_settings(db), migrate=True)
    try:
        meshes, total = st.list_meshes(collection="mixed")
        assert total == 2 and {m.name for m in meshes} == {"good/torus.obj", "good/cylinder.ply"}
        assert all(st.descriptor_kinds(m.id) == sorted(KINDS) for m in meshes)
    finally:
        st.close()


def test_decimation_keeps_topology_or_is_refused(tmp_path) -> None:
    folder = tmp_path / "big"
    folder.mkdir()
    v, f = shapes.torus(nu=40, nv=16)  # 1280 faces
    (folder / "torus.ply").write_bytes(mesh_to_bytes(v, f, "ply", binary=True))
    db = tmp_path / "big.db"
    summary = index_collection(folder, _settings(db), collection="big", workers=1, max_faces=400)
    assert summary.ok and summary.indexed == ["torus.ply"]
    before, after = summary.decimated["torus.ply"]
    assert before == 1280 and after <= 400
    st = Storage(_settings(db), migrate=True)
    try:
        (mesh,), _ = st.list_meshes(collection="big")
        assert mesh.topology["n_faces"] == after and mesh.topology["genus"] == 1
        # the stored bytes are the decimated surface, so a recomputation sees the same mesh
        with read_session(st.engine) as s:
            from service.store.models import Blob

            data = s.execute(select(Blob.data).where(Blob.sha256 == mesh.sha256)).scalar_one()
        assert parse_mesh(bytes(data)).mesh.n_faces == after
    finally:
        st.close()
    again = index_collection(folder, _settings(db), collection="big", workers=1, max_faces=400)
    assert again.indexed == [] and again.skipped == ["torus.ply"]
    refused = index_collection(
        folder, _settings(tmp_path / "r.db"), collection="big", workers=1, max_faces=8
    )
    assert [(x.name, x.code) for x in refused.failed] == [
        ("torus.ply", "decimation_changes_topology")
    ]


def _fault_tasks(fault: str) -> list[ComputeTask]:
    """A mesh whose computation meets ``fault`` (the failing double of tests.service.faults),
    then a sound one."""
    slow_v, slow_f = shapes.genus_surface(2, resolution=6)
    fast_v, fast_f = shapes.cylinder(nu=10, h=1.0)
    return [
        ComputeTask(
            0,
            faulty("slow.ply", fault),
            mesh_to_bytes(slow_v, slow_f, "ply", binary=True),
            CONFIG,
            None,
            10**6,
            10**6,
            compute_module="tests.service.faults",
        ),
        ComputeTask(
            1,
            "fast.obj",
            mesh_to_bytes(fast_v, fast_f, "obj"),
            CONFIG,
            None,
            10**6,
            10**6,
            compute_module="tests.service.faults",
        ),
    ]


def test_a_crashed_worker_fails_only_its_own_mesh(tmp_path) -> None:
    backend = LocalBackend(1)
    try:
        results = {r.index: r for r in backend.run(iter(_fault_tasks("segv")))}
    finally:
        backend.close()
    assert results[0].status == "failed" and results[0].code == "worker_crashed"
    assert results[0].message == "the computing process was killed by SIGSEGV"
    assert results[1].status == "ok" and set(results[1].vectors) == set(KINDS)


def test_a_hanging_mesh_times_out_alone_and_the_batch_goes_on(tmp_path) -> None:
    backend = LocalBackend(1, timeout_seconds=3.0)
    start = time.monotonic()
    try:
        results = {r.index: r for r in backend.run(iter(_fault_tasks("sleep=600")))}
    finally:
        backend.close()
    assert time.monotonic() - start < 120
    assert (results[0].status, results[0].code) == ("failed", "compute_timeout")
    assert "longer than 3 s" in (results[0].message or "")
    assert results[1].status == "ok" and set(results[1].vectors) == set(KINDS)


# -- Dask ----------------------------------------------------------------------------------------
def test_dask_cluster_gives_the_same_descriptors_as_the_local_pool(
    indexed, collection_dir, tmp_path
) -> None:
    distributed = pytest.importorskip("distributed")
    folder, names = collection_dir
    db = tmp_path / "dask.db"
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        summary = index_collection(
            folder, _settings(db), collection="shapes", dask=cluster.scheduler_address
        )
    assert summary.ok and sorted(summary.indexed) == sorted(names)
    assert summary.backend.startswith("Dask cluster tcp://")
    local, remote = _vectors(indexed[0], "shapes"), _vectors(db, "shapes")
    assert remote.keys() == local.keys() and len(remote) == len(names)
    for sha in local:
        assert remote[sha].keys() == set(KINDS)
        for kind in KINDS:  # same code, same inputs, one BLAS thread: the same bits
            np.testing.assert_array_equal(remote[sha][kind], local[sha][kind])


# -- the storage side of indexing --------------------------------------------------------------
def test_store_computed_closes_the_queued_job_of_an_uploaded_mesh(tmp_path) -> None:
    from service.store.storage import StorageError

    st = Storage(_settings(tmp_path / "s.db"), migrate=True)
    try:
        v, f = shapes.cylinder(nu=8, h=1.0)
        data = mesh_to_bytes(v, f, "obj")
        topo = parse_mesh(data).mesh.topology()
        rec, job_id, created = st.add_mesh(
            data, "obj", name="up.obj", collection="c", topology=topo
        )
        assert created and st.get_job(job_id).status == "queued"
        assert st.indexed_sha256s("c") == set()
        vectors = {k: np.full(n, 0.5) for k, n in st.config.lengths().items()}
        with pytest.raises(StorageError, match=r"vectors lack the kinds \['ext_hks'\]"):
            st.store_computed(
                data,
                "obj",
                name="up.obj",
                collection="c",
                topology=topo,
                vectors={k: x for k, x in vectors.items() if k != "ext_hks"},
                spectrum={},
            )
        again, created = st.store_computed(
            data,
            "obj",
            name="other.obj",
            label="x",
            collection="c",
            topology=topo,
            vectors=vectors,
            spectrum={"eigenvalues": [[0.0]]},
        )
        assert not created and again.id == rec.id and again.name == "up.obj"
        assert again.status == "done" and again.job_id != job_id
        assert st.get_job(job_id).status == "done"  # a worker will not compute it again
        assert st.job_counts() == {"queued": 0, "running": 0, "done": 2, "failed": 0}
        assert st.indexed_sha256s("c") == {rec.sha256}
        assert st.indexed_sha256s("elsewhere") == set()
        np.testing.assert_array_equal(
            st.get_descriptor(rec.id, "hks")[0],
            np.full(st.config.lengths()["hks"], 0.5, np.float32),
        )
    finally:
        st.close()


def test_an_interrupt_waits_until_a_stored_mesh_is_counted() -> None:
    """Ctrl-C while a result is stored and counted takes effect right after, not between the
    store's commit and the count (the summary would report one mesh fewer than were kept). In
    a fresh interpreter: the run's main thread, as under ``phasedna index``, beside a second
    thread that the process-directed signal may be delivered to (as a Dask client's)."""
    code = (
        "import os, signal, threading, time\n"
        "from service.batch.indexing import signals_deferred\n"
        "threading.Thread(target=time.sleep, args=(30,), daemon=True).start()  # may take it\n"
        "try:\n"
        "    with signals_deferred():\n"
        "        os.kill(os.getpid(), signal.SIGINT)\n"
        "        time.sleep(0.2)  # a delivered signal would have interrupted by now\n"
        "        print('stored and counted', flush=True)\n"
        "    print('not interrupted', flush=True)\n"
        "except KeyboardInterrupt:\n"
        "    print('interrupted after the block', flush=True)\n"
    )
    run = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT
    )
    assert run.stdout.split("\n")[:2] == ["stored and counted", "interrupted after the block"], (
        run.stdout + run.stderr
    )
