"""Worker processes on a real SQLite file (and, for the killed-worker and restart cases, on
PostgreSQL too): results, retries, crashes, killed workers, concurrency.

Meshes carry ``[fault:...]`` markers in their names, acted on by the failing compute double
:mod:`tests.service.faults` (installed with ``compute_module``) to make the computing process
sleep, raise or crash. Descriptors use a small configuration so a
job takes about a second.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import threading
import time
from collections.abc import Callable
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import func, select

from service.jobs import compute
from service.jobs import queue as jobs
from service.jobs.child import CHILD_ENV
from service.jobs.worker import ComputeProcess, run_worker, start_workers
from service.retrieval.backends import storage_with_index
from service.settings import Settings, load_config
from service.store.db import read_session
from service.store.models import DescriptorRow, Job, SpectrumRow
from service.store.storage import Storage
from solver.mesh import SurfaceMesh
from solver.shapes import torus
from tests.service.faults import faulty

FAST_CONFIG = compute.DescriptorConfig(k=6, steps=2, generators=1).to_json()


def settings_for(db: Path | str, **kw: object) -> Settings:
    """Worker settings on the SQLite file ``db``, or on the database URL ``db``."""
    base: dict[str, object] = {
        "database_url": db if isinstance(db, str) else f"sqlite:///{db}",
        "compute_module": "tests.service.faults",
        "poll_seconds": 0.05,
        "lease_seconds": 5.0,
        "max_attempts": 3,
        "descriptor_config": FAST_CONFIG,
    }
    return Settings(**(base | kw))


def torus_obj(i: int) -> tuple[bytes, SurfaceMesh]:
    v, f = torus(R=1.0 + 0.05 * i, r=0.4, nu=16, nv=8)
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in v.tolist()]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f.tolist()]
    return ("\n".join(lines) + "\n").encode(), SurfaceMesh(v, f)


def add_torus(st: Storage, i: int, faults: tuple[str, ...] = (), name: str | None = None) -> str:
    """Store torus ``i`` named ``name`` (default ``t<i>``) with the ``faults`` markers."""
    data, mesh = torus_obj(i)
    rec, _, created = st.add_mesh(
        data, "obj", name=faulty(name or f"t{i}", *faults), topology=mesh.topology()
    )
    assert created
    return rec.id


def wait_for(pred: Callable[[], bool], timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def job_of(st: Storage, mesh_id: str):
    rec = st.get_mesh(mesh_id)
    assert rec is not None and rec.job_id is not None
    job = st.get_job(rec.job_id)
    assert job is not None
    return job


def rows(st: Storage, model: type, mesh_id: str) -> int:
    with read_session(st.engine) as s:
        return int(
            s.execute(
                select(func.count()).select_from(model).where(model.mesh_id == mesh_id)
            ).scalar_one()
        )


def finished(st: Storage, ids: list[str]) -> Callable[[], bool]:
    return lambda: all(st.get_mesh(i).status in ("done", "failed") for i in ids)  # type: ignore[union-attr]


def test_worker_stores_exactly_what_the_solver_computes(tmp_path: Path) -> None:
    s = settings_for(tmp_path / "w.db")
    with Storage(s, migrate=True) as st:
        ids = [add_torus(st, 0), add_torus(st, 1)]
        assert run_worker(s, once=True) == 2
        data, mesh = torus_obj(1)
        expected = compute.describe_mesh(mesh, load_config(FAST_CONFIG))
        rec = st.get_mesh(ids[1])
        assert rec is not None and rec.status == "done"
        job = job_of(st, ids[1])
        assert (job.status, job.attempts, job.error_code) == ("done", 1, None)
        assert st.descriptor_kinds(ids[1]) == sorted(expected.kinds)
        for kind in expected.kinds:
            vec, h = st.get_descriptor(ids[1], kind)  # type: ignore[misc]
            assert vec.dtype == np.float32 and h == st.config_hash
            np.testing.assert_allclose(vec, expected.vector(kind), rtol=1e-5, atol=1e-7)
        spec = st.get_spectrum(ids[1])
        assert spec is not None
        # equal up to rounding (the zero eigenvalue is ~1e-14 either way)
        np.testing.assert_allclose(
            spec["eigenvalues"], expected.spectrum_json()["eigenvalues"], rtol=1e-6, atol=1e-9
        )


def test_deterministic_failures_fail_at_once_and_crashes_are_retried(tmp_path: Path) -> None:
    s = settings_for(tmp_path / "w.db", max_attempts=3)
    with Storage(s, migrate=True) as st:
        always = add_torus(st, 0, ("raise=solver exploded",))  # a solver failure: not retried
        crashing = add_torus(st, 1, ("exit=3",))  # a crash of the computing process: retried
        bad, _, _ = st.add_mesh(
            b"v 0 0 0\n", "obj", name="bad", topology=st.get_mesh(always).topology
        )  # type: ignore[union-attr]
        assert run_worker(s, once=True) == 1 + 3 + 1
        job = job_of(st, always)
        assert (job.status, job.attempts, job.error_code) == ("failed", 1, "compute_failed")
        assert job.error_message == "RuntimeError: solver exploded"
        assert st.get_mesh(always).status == "failed"  # type: ignore[union-attr]
        job = job_of(st, crashing)
        assert (job.status, job.attempts, job.error_code) == ("failed", 3, "worker_crashed")
        job = job_of(st, bad.id)  # bad input is not retried
        assert (job.status, job.attempts, job.error_code) == ("failed", 1, "empty_mesh")
        assert "no faces" in (job.error_message or "")


def test_timeout_stops_the_computation(tmp_path: Path) -> None:
    s = settings_for(tmp_path / "w.db", job_timeout_seconds=1.0)
    with Storage(s, migrate=True) as st:
        slow = add_torus(st, 0, ("sleep=60",))
        t0 = time.monotonic()
        assert run_worker(s, once=True) == 3
        assert time.monotonic() - t0 < 60
        job = job_of(st, slow)
        # a timeout may be load on the machine: retried up to max_attempts (3)
        assert (job.status, job.attempts, job.error_code) == ("failed", 3, "compute_timeout")


def test_crashing_meshes_do_not_take_the_pool_down(tmp_path: Path) -> None:
    s = settings_for(tmp_path / "w.db", max_attempts=2)
    with Storage(s, migrate=True) as st:
        segv = add_torus(st, 0, ("segv",))
        dies = add_torus(st, 1, ("exit=3",))
        oom = add_torus(st, 2, ("memory",))
        good = [add_torus(st, 3), add_torus(st, 4)]
        pool = start_workers(s, 2)
        try:
            pids = pool.pids
            wait_for(finished(st, [segv, dies, oom, *good]), 120, "all jobs to finish")
            assert pool.alive() == 2 and pool.restarts == 0 and pool.pids == pids
        finally:
            pool.stop()
        job = job_of(st, segv)
        assert (job.status, job.attempts, job.error_code) == ("failed", 2, "worker_crashed")
        assert "SIGSEGV" in (job.error_message or "")
        job = job_of(st, dies)
        assert (job.status, job.error_code) == ("failed", "worker_crashed")
        assert "exited with status 3" in (job.error_message or "")
        job = job_of(st, oom)
        # a MemoryError inside the computation recurs on retry: failed at once
        assert (job.status, job.attempts, job.error_code) == ("failed", 1, "out_of_memory")
        for g in good:
            assert job_of(st, g).status == "done"


def test_killed_worker_job_is_finished_by_another_after_lease_expiry(db_url: str) -> None:
    s = settings_for(db_url, lease_seconds=1.0)
    with Storage(s, migrate=True) as st:
        mesh_id = add_torus(st, 0, ("sleep=3",))
        ctx = mp.get_context("spawn")
        a = ctx.Process(target=run_worker, args=(s,))
        a.start()
        try:
            wait_for(lambda: job_of(st, mesh_id).status == "running", 60, "worker A to claim")
            time.sleep(1.5)  # longer than the lease: A's heartbeat must keep it
            with read_session(st.engine) as sess:
                owner = sess.execute(select(Job.lease_owner)).scalar_one()
            assert job_of(st, mesh_id).status == "running" and f":{a.pid}:" in owner
            os.kill(a.pid, signal.SIGKILL)  # type: ignore[arg-type]
            a.join(10)
        finally:
            if a.is_alive():
                a.kill()
        assert job_of(st, mesh_id).status == "running"  # still held by the dead worker
        assert job_of(st, mesh_id).attempts == 1
        with read_session(st.engine) as sess:
            expires = sess.execute(select(Job.lease_expires_at)).scalar_one()
        # nothing to take while the dead worker's lease is valid ...
        if expires > datetime.now(UTC) + timedelta(seconds=0.2):
            assert jobs.claim_next(st.engine, "probe", 1.0, 3) is None
        wait_for(lambda: datetime.now(UTC) > expires, 10, "the lease to expire")
        # ... then worker B (in this process) takes it over and finishes it
        assert run_worker(s, once=True) == 1
        job = job_of(st, mesh_id)
        assert (job.status, job.attempts, job.error_code) == ("done", 2, None)
        kinds = st.descriptor_kinds(mesh_id)
        assert len(kinds) >= 1
        assert rows(st, DescriptorRow, mesh_id) == len(kinds)  # one row per kind
        assert rows(st, SpectrumRow, mesh_id) == 1


def test_pool_restarts_a_dead_worker_and_resumes_queued_work(db_url: str) -> None:
    s = settings_for(db_url)
    with Storage(s, migrate=True) as st:
        queued = [add_torus(st, i) for i in range(2)]  # accepted before any worker runs
    pool = start_workers(s, 1)
    try:
        (pid,) = pool.pids
        os.kill(pid, signal.SIGKILL)
        wait_for(lambda: pool.restarts == 1 and pool.alive() == 1, 30, "the pool to restart")
        assert pool.pids != [pid]
        with Storage(s, migrate=True) as st:
            wait_for(finished(st, queued), 90, "queued jobs after the restart")
            assert all(st.get_mesh(i).status == "done" for i in queued)  # type: ignore[union-attr]
    finally:
        pool.stop()


def test_stopping_the_pool_gives_the_running_job_back(tmp_path: Path) -> None:
    s = settings_for(tmp_path / "w.db")
    with Storage(s, migrate=True) as st:
        mesh_id = add_torus(st, 0, ("sleep=60",))
        pool = start_workers(s, 1)
        try:
            wait_for(lambda: job_of(st, mesh_id).status == "running", 60, "the claim")
        finally:
            t0 = time.monotonic()
            pool.stop()
        assert time.monotonic() - t0 < 20
        job = job_of(st, mesh_id)
        assert (job.status, job.attempts) == ("queued", 0)
        assert st.get_mesh(mesh_id).status == "queued"  # type: ignore[union-attr]


def test_deleting_a_mesh_abandons_its_running_job(tmp_path: Path) -> None:
    s = settings_for(tmp_path / "w.db", lease_seconds=1.0)
    with Storage(s, migrate=True) as st:
        doomed = add_torus(st, 0, ("sleep=60",))
        stop = threading.Event()
        worker = threading.Thread(target=run_worker, args=(s, stop))
        worker.start()
        try:
            wait_for(lambda: job_of(st, doomed).status == "running", 60, "the claim")
            assert st.delete_mesh(doomed)
            nxt = add_torus(st, 1)
            # the worker notices at its next heartbeat, kills the computation (which would sleep
            # 60 s) and takes the next job
            wait_for(lambda: st.get_mesh(nxt).status == "done", 40, "the next job")  # type: ignore[union-attr]
        finally:
            stop.set()
            worker.join(30)
        assert not worker.is_alive()
        assert st.get_mesh(doomed) is None
        assert st.job_counts() == {"queued": 0, "running": 0, "done": 1, "failed": 0}


def test_computing_process_has_single_threaded_blas(tmp_path: Path) -> None:
    proc = ComputeProcess(settings_for(tmp_path / "w.db"))
    proc.start()
    try:
        environ = Path(f"/proc/{proc.pid}/environ")
        if not environ.exists():
            pytest.skip("needs /proc")
        env = dict(item.split("=", 1) for item in environ.read_text().split("\0") if "=" in item)
        for name, value in CHILD_ENV.items():
            assert env.get(name) == value
        # numpy and scipy are imported in it; with one BLAS thread it runs on one thread
        assert len(os.listdir(f"/proc/{proc.pid}/task")) == 1
    finally:
        proc.close()
    assert not proc.alive


def _add_from_threads(db: str, indices: list[int], barrier, out) -> None:
    with Storage(settings_for(Path(db)), migrate=True) as st:
        local = threading.Barrier(len(indices))
        results: list[object] = []

        def add(i: int) -> None:
            data, mesh = torus_obj(i)
            local.wait()
            try:
                rec, job_id, created = st.add_mesh(
                    data, "obj", name=f"t{i}", topology=mesh.topology()
                )
                results.append((rec.id, job_id, created))
            except Exception as exc:  # reported to the parent
                results.append(repr(exc))

        barrier.wait()
        threads = [threading.Thread(target=add, args=(i,)) for i in indices]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        for r in results:
            out.put(r)


@pytest.mark.slow
def test_twenty_concurrent_uploads_then_two_workers_finish_all(tmp_path: Path) -> None:
    db = tmp_path / "busy.db"  # fresh: the four processes also race to migrate it
    ctx = mp.get_context("spawn")
    barrier, out = ctx.Barrier(4), ctx.Queue()
    procs = [
        ctx.Process(target=_add_from_threads, args=(str(db), list(range(j, 20, 4)), barrier, out))
        for j in range(4)
    ]
    for p in procs:
        p.start()
    results = [out.get(timeout=180) for _ in range(20)]
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    errors = [r for r in results if isinstance(r, str)]
    assert errors == []  # in particular no "database is locked"
    assert all(created for _, _, created in results)  # type: ignore[misc]
    ids = [r[0] for r in results]  # type: ignore[index]
    assert len(set(ids)) == 20
    s = settings_for(db)
    with storage_with_index(s, migrate=True) as st:
        assert st.list_meshes(limit=100)[1] == 20
        assert st.job_counts()["queued"] == 20
        pool = start_workers(s, 2)
        try:
            wait_for(finished(st, ids), 300, "20 jobs with 2 workers")
        finally:
            pool.stop()
        assert st.job_counts() == {"queued": 0, "running": 0, "done": 20, "failed": 0}
        kinds = st.descriptor_kinds(ids[0])
        with read_session(st.engine) as sess:
            n = sess.execute(select(func.count()).select_from(DescriptorRow)).scalar_one()
        assert n == 20 * len(kinds)
        assert len(st.neighbors(ids[0], 50, kinds[0])) == 19


def test_a_worker_waits_out_an_unwritable_database(tmp_path: Path) -> None:
    """The database file made immutable (even root cannot write it) under a running worker: the
    worker neither exits nor spins; it claims the queued job once the file is writable again."""
    import shutil
    import subprocess

    if shutil.which("chattr") is None:
        pytest.skip("chattr is not available")
    db = tmp_path / "w.db"
    settings = settings_for(db)
    with Storage(settings, migrate=True) as st:
        mesh_id = add_torus(st, 0)
    files = [str(p) for p in (db, db.with_name(db.name + "-wal")) if p.exists()]
    if subprocess.run(["chattr", "+i", *files], capture_output=True).returncode != 0:
        pytest.skip("the file system does not support immutable files")
    stop = threading.Event()
    handled: list[int] = []
    worker = threading.Thread(target=lambda: handled.append(run_worker(settings, stop)))
    try:
        worker.start()
        time.sleep(3.0)
        assert worker.is_alive() and not handled
    finally:
        subprocess.run(["chattr", "-i", *files], check=True)
    try:
        with Storage(settings, migrate=True) as st:
            wait_for(finished(st, [mesh_id]), 120, "the job after the database is writable")
    finally:
        stop.set()
        worker.join(60)
    assert handled == [1]
