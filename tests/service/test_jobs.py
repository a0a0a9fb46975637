"""Job queue on real databases (SQLite and PostgreSQL, through ``db_url``): leases, compare-and-set claims, retries, idempotent writes.

These drive :mod:`service.jobs.queue` directly (no worker processes; see test_worker.py for those).
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from sqlalchemy import func, select, update

from service.jobs import queue as jobs
from service.settings import Settings
from service.store.db import read_session, write_session
from service.store.models import DescriptorRow, Job, SpectrumRow, utcnow
from service.store.storage import Storage

from .records import TOPO


@pytest.fixture
def st(db_url: str) -> Storage:
    s = Storage(Settings(database_url=db_url, max_attempts=3), migrate=True)
    yield s
    s.close()


def _add(st: Storage, i: int, collection: str = "c") -> tuple[str, str]:
    rec, job_id, created = st.add_mesh(
        f"mesh {i}\n".encode(), "obj", name=f"m{i}", collection=collection, topology=TOPO
    )
    assert created
    return rec.id, job_id


def _vectors(seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {"a": rng.normal(size=5).astype(np.float32), "b": rng.normal(size=3).astype(np.float32)}


def _count(st: Storage, model: type, mesh_id: str) -> int:
    with read_session(st.engine) as s:
        return int(
            s.execute(
                select(func.count()).select_from(model).where(model.mesh_id == mesh_id)
            ).scalar_one()
        )


def test_claim_sets_lease_and_blocks_other_claimers(st: Storage) -> None:
    mesh_id, job_id = _add(st, 0)
    a = jobs.claim_next(st.engine, "A", 30.0, 3)
    assert a is not None and a.id == job_id and a.mesh_id == mesh_id
    assert a.attempts == 1 and a.data == b"mesh 0\n" and a.format == "obj"
    assert a.config_hash == st.config_hash
    assert jobs.claim_next(st.engine, "B", 30.0, 3) is None  # lease still valid
    rec = st.get_job(job_id)
    assert rec is not None and rec.status == "running" and rec.attempts == 1
    assert st.get_mesh(mesh_id).status == "running"  # type: ignore[union-attr]


def test_expired_lease_is_taken_over_and_the_old_holder_writes_nothing(st: Storage) -> None:
    mesh_id, job_id = _add(st, 0)
    a = jobs.claim_next(st.engine, "A", 0.3, 3)
    assert a is not None
    time.sleep(0.4)
    b = jobs.claim_next(st.engine, "B", 30.0, 3)
    assert b is not None and b.id == job_id and b.attempts == 2 and b.token != a.token
    # A comes back late: its heartbeat, completion and failure are all refused
    assert not jobs.extend_lease(st.engine, a, 30.0)
    assert not jobs.complete_job(st.engine, a, _vectors(1), {"x": 1})
    assert jobs.fail_attempt(st.engine, a, "compute_failed", "late", 3) is None
    assert _count(st, DescriptorRow, mesh_id) == 0
    assert jobs.complete_job(st.engine, b, _vectors(2), {"x": 2})
    assert _count(st, DescriptorRow, mesh_id) == 2  # one row per kind
    assert _count(st, SpectrumRow, mesh_id) == 1
    vec, h = st.get_descriptor(mesh_id, "a")  # type: ignore[misc]
    np.testing.assert_array_equal(vec, _vectors(2)["a"])
    assert h == st.config_hash
    assert st.get_spectrum(mesh_id) == {"x": 2}
    rec = st.get_job(job_id)
    assert rec is not None and rec.status == "done" and rec.attempts == 2
    assert rec.error_code is None


def test_heartbeat_keeps_the_lease(st: Storage) -> None:
    _add(st, 0)
    a = jobs.claim_next(st.engine, "A", 0.3, 3)
    assert a is not None
    for _ in range(4):
        time.sleep(0.15)
        assert jobs.extend_lease(st.engine, a, 0.3)
    assert jobs.claim_next(st.engine, "B", 0.3, 3) is None


def test_concurrent_claims_hand_out_each_job_once(st: Storage) -> None:
    ids = {_add(st, i)[1] for i in range(24)}
    claimed: list[str] = []
    errors: list[BaseException] = []
    lock = threading.Lock()

    def claimer(name: str) -> None:
        try:
            while (job := jobs.claim_next(st.engine, name, 60.0, 3)) is not None:
                with lock:
                    claimed.append(job.id)
        except BaseException as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=claimer, args=(f"w{i}",)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert sorted(claimed) == sorted(ids)  # all claimed, none twice


def test_failures_retry_then_fail_with_the_last_error(st: Storage) -> None:
    mesh_id, job_id = _add(st, 0)
    for attempt in (1, 2, 3):
        job = jobs.claim_next(st.engine, "A", 30.0, 3)
        assert job is not None and job.attempts == attempt
        status = jobs.fail_attempt(st.engine, job, "worker_crashed", f"boom {attempt}", 3)
        assert status == ("failed" if attempt == 3 else "queued")
    assert jobs.claim_next(st.engine, "A", 30.0, 3) is None
    rec = st.get_job(job_id)
    assert rec is not None
    assert (rec.status, rec.attempts, rec.error_code, rec.error_message) == (
        "failed",
        3,
        "worker_crashed",
        "boom 3",
    )
    assert st.get_mesh(mesh_id).status == "failed"  # type: ignore[union-attr]


def test_a_deterministic_failure_is_not_retried(st: Storage) -> None:
    mesh_id, job_id = _add(st, 0)
    job = jobs.claim_next(st.engine, "A", 30.0, 3)
    assert job is not None
    assert jobs.fail_attempt(st.engine, job, "compute_failed", "no pair usable", 3) == "failed"
    assert jobs.claim_next(st.engine, "A", 30.0, 3) is None
    rec = st.get_job(job_id)
    assert rec is not None and (rec.status, rec.attempts) == ("failed", 1)
    assert st.get_mesh(mesh_id).status == "failed"  # type: ignore[union-attr]


def test_permanent_error_fails_at_once(st: Storage) -> None:
    _, job_id = _add(st, 0)
    job = jobs.claim_next(st.engine, "A", 30.0, 3)
    assert job is not None
    assert jobs.fail_attempt(st.engine, job, "non_manifold", "edge 3-4 has 3 faces", 3) == "failed"
    rec = st.get_job(job_id)
    assert rec is not None and (rec.status, rec.attempts, rec.error_code) == (
        "failed",
        1,
        "non_manifold",
    )


def test_release_gives_the_job_back_uncounted(st: Storage) -> None:
    mesh_id, job_id = _add(st, 0)
    a = jobs.claim_next(st.engine, "A", 30.0, 3)
    assert a is not None and jobs.release_job(st.engine, a)
    rec = st.get_job(job_id)
    assert rec is not None and (rec.status, rec.attempts) == ("queued", 0)
    assert st.get_mesh(mesh_id).status == "queued"  # type: ignore[union-attr]
    b = jobs.claim_next(st.engine, "B", 30.0, 3)
    assert b is not None and b.attempts == 1


def test_last_attempt_lost_to_a_dead_worker_fails_the_job(st: Storage) -> None:
    mesh_id, job_id = _add(st, 0)
    for _ in range(3):  # three workers each die holding the job
        assert jobs.claim_next(st.engine, "A", 0.2, 3) is not None
        time.sleep(0.3)
    assert jobs.claim_next(st.engine, "B", 30.0, 3) is None
    rec = st.get_job(job_id)
    assert rec is not None and (rec.status, rec.attempts, rec.error_code) == (
        "failed",
        3,
        "worker_lost",
    )
    assert "3 of 3" in (rec.error_message or "")
    assert st.get_mesh(mesh_id).status == "failed"  # type: ignore[union-attr]


def test_recompute_upserts_instead_of_duplicating(st: Storage) -> None:
    mesh_id, _ = _add(st, 0)
    first = jobs.claim_next(st.engine, "A", 30.0, 3)
    assert first is not None and jobs.complete_job(st.engine, first, _vectors(1), {"v": 1})
    with write_session(st.engine) as s:
        jobs.enqueue(s, mesh_id, st.config_hash)
    second = jobs.claim_next(st.engine, "A", 30.0, 3)
    assert second is not None and second.id != first.id
    assert jobs.complete_job(st.engine, second, _vectors(2), {"v": 2})
    assert _count(st, DescriptorRow, mesh_id) == 2
    assert _count(st, SpectrumRow, mesh_id) == 1
    np.testing.assert_array_equal(st.get_descriptor(mesh_id, "b")[0], _vectors(2)["b"])  # type: ignore[index]
    assert st.get_spectrum(mesh_id) == {"v": 2}


def test_non_finite_results_are_refused(st: Storage) -> None:
    mesh_id, _ = _add(st, 0)
    job = jobs.claim_next(st.engine, "A", 30.0, 3)
    assert job is not None
    with pytest.raises(ValueError, match="non-finite"):
        jobs.complete_job(st.engine, job, {"a": np.array([1.0, np.nan])}, {})
    assert _count(st, DescriptorRow, mesh_id) == 0


def test_lowered_attempt_limit_fails_queued_jobs(st: Storage) -> None:
    _, job_id = _add(st, 0)
    with write_session(st.engine) as s:
        s.execute(update(Job).where(Job.id == job_id).values(attempts=2, updated_at=utcnow()))
    assert jobs.claim_next(st.engine, "A", 30.0, 2) is None
    rec = st.get_job(job_id)
    assert rec is not None and (rec.status, rec.error_code) == ("failed", "attempts_exhausted")
