"""``phasedna index --dask`` on a real ``distributed.LocalCluster`` with 2 worker processes.

200 small meshes built here (tori, spheres and ellipsoids of different sizes and resolutions,
every file distinct) are indexed into real SQLite files through the real command line:

- while the batch runs, one worker process of the cluster is SIGKILLed (the workers listed by
  the scheduler's info, their pids asked through the client) while it computes: the batch
  completes, every mesh is stored exactly once, with the descriptors this process computes for
  the same bytes;
- a run interrupted with SIGINT (as from a terminal) and started again computes only the meshes
  the first run did not store (counted on the scheduler), and its summary says how many it
  skipped;
- every worker killed at once during a resumed run that decimates (so the tasks depend on the
  indexed sha256 set scattered to the workers, which dies with them): the lost tasks are
  submitted again and the batch completes.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from service.batch.indexing import ComputeTask, compute_task
from service.cli import main as cli_main
from service.ingest.loader import mesh_to_bytes
from solver import DescriptorConfig, shapes
from tests.service.test_indexing import _interruptible, _stored

distributed = pytest.importorskip("distributed")
from distributed.diagnostics.plugin import SchedulerPlugin  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
CONFIG = json.dumps({"k": 8, "steps": 3, "generators": 2, "ext_kinds": True})
KINDS = DescriptorConfig.from_json(CONFIG).kinds
N_MESHES = 200
FORMATS = [("obj", False), ("ply", True), ("off", False), ("stl", True)]


def _meshes() -> Iterator[tuple[str, np.ndarray, np.ndarray]]:
    """(class, vertices, faces) of the batch: tori, spheres, ellipsoids of different sizes."""
    for i in range(70):
        r = 0.25 + 0.005 * i
        yield "torus", *shapes.torus(R=1.0, r=r, nu=10 + i % 5, nv=5 + i % 3)
    for i in range(65):
        v, f = (
            shapes.sphere(1, radius=0.5 + 0.02 * i)
            if i % 2
            else shapes.uv_sphere(5 + i % 4, 8 + i % 5, radius=0.5 + 0.02 * i)
        )
        yield "sphere", v, f
    for i in range(65):
        v, f = shapes.sphere(1) if i % 2 else shapes.uv_sphere(6, 10)
        axes = np.array([1.0 + 0.03 * i, 0.7 + 0.01 * (i % 7), 0.4 + 0.005 * (i % 11)])
        yield "ellipsoid", v * axes, f


def write_batch(folder: Path) -> dict[str, str]:
    """Write the batch as ``folder/<class>/<n>.<fmt>``; returns name -> sha256 of the bytes."""
    shas = {}
    for n, (label, v, f) in enumerate(_meshes()):
        fmt, binary = FORMATS[n % len(FORMATS)]
        data = mesh_to_bytes(shapes.rigid_motion(v, seed=n), f, fmt, binary=binary)
        (folder / label).mkdir(parents=True, exist_ok=True)
        (folder / label / f"{n:03d}.{fmt}").write_bytes(data)
        shas[f"{label}/{n:03d}.{fmt}"] = hashlib.sha256(data).hexdigest()
    assert len(shas) == N_MESHES and len(set(shas.values())) == N_MESHES
    return shas


@pytest.fixture(scope="module")
def batch(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, str]]:
    folder = tmp_path_factory.mktemp("dask_batch")
    return folder, write_batch(folder)


@pytest.fixture(scope="module")
def cluster() -> Iterator[Any]:
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as c:
        yield c


def _connect(db: Path) -> sqlite3.Connection:
    return sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=30)


def _rows(db: Path, sql: str) -> list[tuple[Any, ...]]:
    conn = _connect(db)
    try:
        return list(conn.execute(sql).fetchall())
    finally:
        conn.close()


def _check_indexed_once(db: Path, shas: dict[str, str]) -> None:
    """Every file stored exactly once, with every kind of descriptor once and one spectrum."""
    per_sha = dict(_rows(db, "SELECT sha256, count(*) FROM meshes GROUP BY sha256"))
    assert set(per_sha) == set(shas.values())
    assert set(per_sha.values()) == {1}, "a mesh was indexed twice"
    names = dict(_rows(db, "SELECT name, sha256 FROM meshes"))
    assert names == shas  # each name with its own bytes
    per_mesh = _rows(
        db, "SELECT mesh_id, count(*), count(DISTINCT kind) FROM descriptors GROUP BY mesh_id"
    )
    assert len(per_mesh) == N_MESHES
    assert {(c, d) for _m, c, d in per_mesh} == {(len(KINDS), len(KINDS))}
    (spectra,) = _rows(db, "SELECT count(*), count(DISTINCT mesh_id) FROM spectra")
    assert spectra == (N_MESHES, N_MESHES)


def _worker_pids(client: Any) -> dict[str, int]:
    """Worker address (as the scheduler lists them) -> pid of its process."""
    workers = list(client.scheduler_info()["workers"])
    return {addr: int(pid) for addr, pid in client.run(os.getpid, workers=workers).items()}


class _Started(SchedulerPlugin):
    """Scheduler plugin: the keys of the compute tasks that started on a worker."""

    name = "phasedna-started"

    def __init__(self) -> None:
        self.keys: set[str] = set()

    def transition(self, key: Any, start: str, finish: str, *args: Any, **kwargs: Any) -> None:
        if finish == "processing" and str(key).startswith("_compute_remote"):
            self.keys.add(str(key))


def _started(client: Any) -> int:
    def count(dask_scheduler: Any) -> int:
        return len(dask_scheduler.plugins["phasedna-started"].keys)

    return int(client.run_on_scheduler(count))


def _reset_started(client: Any) -> None:
    def reset(dask_scheduler: Any) -> None:
        if _Started.name in dask_scheduler.plugins:
            dask_scheduler.remove_plugin(name=_Started.name)
        dask_scheduler.add_plugin(_Started())

    client.run_on_scheduler(reset)


@pytest.mark.slow
def test_a_killed_worker_loses_no_mesh_and_duplicates_none(
    batch, cluster, tmp_path, capsys, monkeypatch
) -> None:
    folder, shas = batch
    db = tmp_path / "killed.db"
    killed: list[tuple[str, int, int]] = []  # (address, pid, tasks it was processing)
    with distributed.Client(cluster) as client:
        pids = _worker_pids(client)
        assert len(pids) == 2

        def kill_mid_batch() -> None:
            deadline = time.monotonic() + 300
            while time.monotonic() < deadline and not killed:
                if _stored(db) >= 40:
                    busy = {a: len(k) for a, k in client.processing().items() if k}
                    for addr, pid in _worker_pids(client).items():
                        if busy.get(addr):
                            os.kill(pid, signal.SIGKILL)
                            killed.append((addr, pid, busy[addr]))
                            return
                time.sleep(0.05)

        killer = threading.Thread(target=kill_mid_batch)
        killer.start()
        monkeypatch.setenv("PHASEDNA_DESCRIPTOR_CONFIG", CONFIG)
        try:
            status = cli_main(
                [
                    "index",
                    str(folder),
                    "--db",
                    f"sqlite:///{db}",
                    "--collection",
                    "dask",
                    "--dask",
                    cluster.scheduler_address,
                ]
            )
        finally:
            killer.join()
        out = capsys.readouterr().out
        assert killed, "no worker was busy to be killed"
        addr, pid, processing = killed[0]
        assert processing >= 1
        with pytest.raises(ProcessLookupError):  # it really died (and the nanny replaced it)
            os.kill(pid, 0)
        client.wait_for_workers(2, timeout=120)
        assert pid not in _worker_pids(client).values()
    assert status == 0, out
    assert "computed with Dask cluster tcp://" in out
    assert f"indexed {N_MESHES}, skipped 0 (already indexed), failed 0 of {N_MESHES} files" in out
    _check_indexed_once(db, shas)
    # whatever order the results came back in, each is stored with its own mesh's descriptor
    by_sha = {
        sha: (kind, bytes(blob))
        for sha, kind, blob in _rows(
            db,
            "SELECT m.sha256, d.kind, d.vector FROM meshes m JOIN descriptors d "
            "ON d.mesh_id = m.id WHERE d.kind = 'ext_shapedna'",
        )
    }
    for name in sorted(shas)[::40]:
        data = (folder / name).read_bytes()
        here = compute_task(ComputeTask(0, name, data, CONFIG, None, 10**6, 10**6))
        assert here.status == "ok", here.message
        kind, blob = by_sha[shas[name]]
        np.testing.assert_array_equal(np.frombuffer(blob, "<f4"), here.vectors[kind])


def _index_command(folder: Path, db: Path, address: str) -> subprocess.Popen[str]:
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
            "dask",
            "--dask",
            address,
        ],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_interruptible,
    )


@pytest.mark.slow
def test_an_interrupted_dask_run_resumes_computing_only_the_missing_meshes(
    batch, cluster, tmp_path
) -> None:
    folder, shas = batch
    db = tmp_path / "resumed.db"
    with distributed.Client(cluster) as client:
        proc = _index_command(folder, db, cluster.scheduler_address)
        deadline = time.monotonic() + 300
        while _stored(db) < 30:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "indexing made no progress"
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
        assert proc.returncode == 130, stderr
        first = _stored(db)
        assert 30 <= first < N_MESHES
        assert f"interrupted: indexed {first}, skipped 0 (already indexed), failed 0" in stdout
        assert "run the same command again to continue" in stdout
        kept = dict(_rows(db, "SELECT sha256, id FROM meshes"))

        _reset_started(client)
        again = _index_command(folder, db, cluster.scheduler_address)
        stdout, stderr = again.communicate(timeout=600)
        assert again.returncode == 0, stderr
        assert (
            f"indexed {N_MESHES - first}, skipped {first} (already indexed), failed 0 of "
            f"{N_MESHES} files"
        ) in stdout
        assert _started(client) == N_MESHES - first  # the cluster computed only the missing ones
    _check_indexed_once(db, shas)
    after = dict(_rows(db, "SELECT sha256, id FROM meshes"))
    assert all(after[sha] == mesh_id for sha, mesh_id in kept.items())  # untouched


@pytest.mark.slow
def test_losing_every_worker_at_once_resubmits_the_lost_tasks(
    batch, cluster, tmp_path, capsys, monkeypatch
) -> None:
    """A resumed run with decimation ships the indexed sha256 set to the workers; when every
    worker holding it dies, the scheduler cancels the tasks that need it: they are submitted
    again (with the set scattered again), and the batch still completes."""
    folder, shas = batch
    names = sorted(shas)[::2][:80]
    manifest = tmp_path / "manifest.csv"
    manifest.write_text("".join(f"{folder / n},,{n}\n" for n in names))
    head = tmp_path / "head.csv"
    head.write_text("".join(f"{folder / n},,{n}\n" for n in names[:20]))
    db = tmp_path / "every.db"
    monkeypatch.setenv("PHASEDNA_DESCRIPTOR_CONFIG", CONFIG)
    assert (
        cli_main(
            [
                "index",
                str(head),
                "--db",
                f"sqlite:///{db}",
                "--collection",
                "dask",
                "--workers",
                "1",
            ]
        )
        == 0
    )
    capsys.readouterr()
    killed: list[int] = []
    with distributed.Client(cluster) as client:
        client.wait_for_workers(2, timeout=120)

        def kill_every_worker() -> None:
            deadline = time.monotonic() + 300
            while time.monotonic() < deadline:
                if _stored(db) >= 30 and any(client.processing().values()):
                    for pid in _worker_pids(client).values():
                        os.kill(pid, signal.SIGKILL)
                        killed.append(pid)
                    return
                time.sleep(0.05)

        killer = threading.Thread(target=kill_every_worker)
        killer.start()
        try:
            status = cli_main(
                [
                    "index",
                    str(manifest),
                    "--db",
                    f"sqlite:///{db}",
                    "--collection",
                    "dask",
                    "--max-faces",
                    "100000",
                    "--dask",
                    cluster.scheduler_address,
                ]
            )
        finally:
            killer.join()
        out = capsys.readouterr().out
        assert len(killed) == 2
        client.wait_for_workers(2, timeout=120)
    assert status == 0, out
    assert "indexed 60, skipped 20 (already indexed), failed 0 of 80 files" in out
    per_sha = dict(_rows(db, "SELECT sha256, count(*) FROM meshes GROUP BY sha256"))
    assert per_sha == {shas[n]: 1 for n in names}
