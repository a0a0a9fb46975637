"""Worker processes: claim jobs, compute descriptors, store them.

Each worker is a supervisor that owns the database side of a job (claim, heartbeat, result,
failure) and hands the numerics to a long-lived *computing process* of its own (a
:class:`service.jobs.child.ChildProcess` running :func:`service.jobs.outcome.compute_with`), over a pipe:

    worker (DB, lease) --(mesh bytes, config)--> computing process (parse, solve)
                       <--(Computed | ComputeError: code + message)--

so a mesh that crashes the solver (segfault, ``os._exit``, the out-of-memory killer) only takes
down the computing process: the worker records the crash as a failed attempt (``worker_crashed``)
and starts a new computing process (forked from a per-worker fork server that has the solver
imported already, so a restart is cheap). While waiting for a result the worker's loop extends its
lease every ``lease_seconds / 3`` (the heartbeat needs no thread of its own: the worker only waits
on the pipe). A lost lease (the mesh was deleted, or the job was taken over) is noticed at the
next heartbeat and a stop request within a quarter second; either kills the computation. If
the worker itself dies, the lease runs out and another worker retries the job. Computing processes run with one BLAS/OpenMP thread
(``OMP_NUM_THREADS=1`` etc. in their environment before numpy is imported), since parallelism
comes from running several workers.

:func:`start_workers` runs ``n`` workers as separate processes and restarts any that die.

What becomes of a job is one :class:`Outcome`; every failure in it is a
:class:`service.jobs.outcome.ComputeError` of :func:`service.jobs.outcome.classify` (the codes of
every other path) under the one timeout policy (:func:`service.jobs.outcome.compute_timeout`).
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import multiprocessing.util as mp_util
import os
import signal
import socket
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

from sqlalchemy.exc import SQLAlchemyError

from service.jobs.child import (
    COMPUTE_MODULES,
    ChildAborted,
    ChildProcess,
    ChildStartError,
    describe_exit,
)
from service.jobs.outcome import (
    CHILD_FAILURES,
    ComputeError,
    classify,
    compute_timeout,
    compute_with,
)
from service.settings import Settings

if TYPE_CHECKING:
    from sqlalchemy import Engine

    from service.jobs.compute import Computed
    from service.jobs.queue import ClaimedJob

__all__ = [
    "ComputeProcess",
    "Outcome",
    "WorkerPool",
    "run_worker",
    "start_workers",
]

log = logging.getLogger("phasedna.worker")

_TICK_SECONDS = 0.25  # how often a waiting worker checks for a stop request
_QUICK_DEATH_SECONDS = 10.0  # a worker dying sooner than this after start is restarted later


class StopEvent(Protocol):
    def is_set(self) -> bool: ...


# -- the computing process -------------------------------------------------------------------
def ComputeProcess(settings: Settings) -> ChildProcess:  # noqa: N802 - the historical name
    """The computing process of one worker: a :class:`~service.jobs.child.ChildProcess` forked
    from a per-worker fork server with the solver preloaded (a restart after a crash is cheap),
    limited to ``settings.job_memory_mb``."""
    return ChildProcess(
        start_method="forkserver",
        memory_mb=settings.job_memory_mb or None,
        name="phasedna-compute",
        preload=COMPUTE_MODULES,
    )


@dataclass(frozen=True)
class Outcome:
    """What became of one job in the computing process: ``computed`` (its descriptors), or
    ``error`` (the classified failure), or neither (aborted: lease lost or stop requested)."""

    computed: Computed | None = None
    error: ComputeError | None = None


def run_job(
    executor: ChildProcess,
    job: ClaimedJob,
    settings: Settings,
    tick: Callable[[], bool],
    tick_seconds: float,
) -> Outcome:
    """Compute one claimed job in ``executor``, calling ``tick()`` while waiting (False
    abandons the job and kills the computation). A child that cannot start raises
    :class:`~service.jobs.child.ChildStartError` (nothing was computed)."""
    try:
        result = executor.call(
            compute_with,
            settings.compute_module,
            job.data,
            job.config_json,
            job.name,
            settings.max_vertices,
            settings.max_faces,
            timeout=compute_timeout(settings),
            tick=tick,
            tick_seconds=tick_seconds,
        )
    except ChildAborted:
        return Outcome()
    except ChildStartError:
        raise
    except CHILD_FAILURES as exc:
        return Outcome(error=classify(exc))
    if isinstance(result, ComputeError):
        return Outcome(error=result)
    return Outcome(computed=result)


# -- the worker loop ---------------------------------------------------------------------------
def _owner_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"


def _run(settings: Settings, should_stop: Callable[[], bool], once: bool) -> int:
    from service.jobs import queue as jobs
    from service.store.db import make_engine, upgrade_database

    owner = _owner_name()
    engine = make_engine(settings.database_url)
    upgrade_database(engine, neighbor_backend=settings.neighbor_backend)
    executor = ComputeProcess(settings)
    lease = settings.lease_seconds
    heartbeat = max(0.05, lease / 3.0)
    processed = 0
    backoff = db_backoff = 1.0
    log.info("worker %s started", owner)
    try:
        while not should_stop():
            if not executor.alive:
                try:
                    executor.start()
                    backoff = 1.0
                except RuntimeError as exc:  # nothing claimed yet: no attempt is lost
                    log.error("%s; retrying in %.0f s", exc, backoff)
                    _sleep_unless(should_stop, backoff)
                    backoff = min(backoff * 2, 60.0)
                    continue
            try:
                job = jobs.claim_next(engine, owner, lease, settings.max_attempts)
            except SQLAlchemyError as exc:  # the database cannot be written: wait, not exit
                log.error(
                    "cannot claim a job (%s); retrying in %.0f s",
                    exc.__class__.__name__,
                    db_backoff,
                )
                engine.dispose()  # a connection opened read-only stays so: start afresh
                _sleep_unless(should_stop, db_backoff)
                db_backoff = min(db_backoff * 2, 30.0)
                continue
            db_backoff = 1.0
            if job is None:
                if once:
                    break
                _sleep_unless(should_stop, settings.poll_seconds)
                continue
            log.info("job %s (mesh %s) attempt %d", job.id, job.mesh_id, job.attempts)
            started = time.monotonic()
            state = {"lost": False, "stopping": False}
            beat = {"last": time.monotonic()}

            def tick(
                job: jobs.ClaimedJob = job,
                state: dict[str, bool] = state,
                beat: dict[str, float] = beat,
            ) -> bool:
                if should_stop():
                    state["stopping"] = True
                    return False
                if time.monotonic() - beat["last"] >= heartbeat:
                    beat["last"] = time.monotonic()
                    if not jobs.extend_lease(engine, job, lease):
                        state["lost"] = True
                        return False
                return True

            try:
                outcome = run_job(executor, job, settings, tick, min(heartbeat, _TICK_SECONDS))
            except RuntimeError as exc:  # the computing process could not be restarted
                log.error("job %s: %s; giving it back to the queue", job.id, exc)
                jobs.release_job(engine, job)
                log_job_end(job, "given back to the queue", time.monotonic() - started, settings)
                continue
            processed += 1
            end = _finish(engine, job, outcome, state, settings)
            log_job_end(job, end, time.monotonic() - started, settings)
    finally:
        executor.close()
        engine.dispose()
        log.info("worker %s stopped after %d jobs", owner, processed)
    return processed


def log_job_end(job: Any, outcome: str, seconds: float, settings: Settings) -> None:
    """The one line that ends every claimed job: mesh name and id, outcome (``done``,
    ``failed (code: message)``, ``queued again (code: message)`` ...), duration in seconds and
    attempts; a warning unless the job is done."""
    level = logging.INFO if outcome == "done" else logging.WARNING
    log.log(
        level,
        "job %s end: mesh %r (%s) %s after %.1f s, attempt %d of %d",
        job.id,
        job.name,
        job.mesh_id,
        outcome,
        seconds,
        job.attempts,
        settings.max_attempts,
    )


def _finish(
    engine: Engine,
    job: ClaimedJob,
    outcome: Outcome,
    state: dict[str, bool],
    settings: Settings,
) -> str:
    """Record ``outcome`` of ``job``; returns what became of it, for :func:`log_job_end`."""
    from service.jobs import queue as jobs

    def failed(error: ComputeError) -> str:
        status = jobs.fail_attempt(engine, job, error.code, error.message, settings.max_attempts)
        if status is None:
            return f"abandoned: the lease was lost ({error.code}: {error.message})"
        what = "failed" if status == "failed" else "queued again"
        return f"{what} ({error.code}: {error.message})"

    if outcome.computed is not None:
        try:
            stored = jobs.complete_job(
                engine, job, outcome.computed.vectors, outcome.computed.spectrum
            )
        except ValueError as exc:  # non-finite descriptor values
            return failed(ComputeError("compute_failed", str(exc)))
        if not stored:
            log.warning("job %s: lease lost before completion; result discarded", job.id)
            return "abandoned: the lease was lost before completion, result discarded"
        return "done"
    if outcome.error is not None:
        error = outcome.error
        if error.code == "worker_crashed":
            where = f" while computing mesh {job.mesh_id} (attempt {job.attempts})"
            error = ComputeError(error.code, error.message + where)
            log.error("job %s: %s", job.id, error.message)
        return failed(error)
    if state["stopping"]:
        jobs.release_job(engine, job)
        return "given back to the queue (the worker is stopping)"
    log.warning("job %s: lease lost (job deleted or taken over); abandoned", job.id)
    return "abandoned: the lease was lost (the mesh was deleted or the job taken over)"


def _sleep_unless(should_stop: Callable[[], bool], seconds: float) -> None:
    end = time.monotonic() + seconds
    while not should_stop():
        left = end - time.monotonic()
        if left <= 0:
            return
        time.sleep(min(left, 0.1))


def run_worker(settings: Settings, stop_event: StopEvent | None = None, once: bool = False) -> int:
    """Run one worker in this process until ``stop_event`` is set.

    Parameters
    ----------
    settings : Settings
    stop_event : threading.Event or multiprocessing.Event, optional
        Set it to stop; a job being computed is then given back to the queue uncounted.
    once : bool
        Return as soon as no job is claimable (drain the queue) instead of polling.

    Returns
    -------
    int
        Number of jobs handled (completed or failed attempts).
    """

    def should_stop() -> bool:
        return stop_event is not None and stop_event.is_set()

    return _run(settings, should_stop, once)


def quiet_libraries() -> None:
    """Keep the libraries' routine INFO lines (alembic's plugin set-up and migration context at
    every start) out of the log; their warnings and errors still show."""
    for name in ("alembic",):
        logging.getLogger(name).setLevel(logging.WARNING)


def _worker_main(settings_dump: dict[str, Any], stop_event: Any, parent_pid: int) -> None:
    """Entry point of a pool worker process."""
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(levelname)s [%(name)s %(process)d] %(message)s"
    )
    quiet_libraries()
    terminated = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: terminated.set())
    signal.signal(signal.SIGINT, lambda *_: terminated.set())
    settings = Settings(**settings_dump)

    def should_stop() -> bool:
        # also stop when the process that started the pool has died
        return terminated.is_set() or stop_event.is_set() or os.getppid() != parent_pid

    _run(settings, should_stop, once=False)


class WorkerPool:
    """``n`` worker processes, restarted when one dies (job workers by default; ``phasedna
    serve --processes`` runs its HTTP processes in one too).

    Use :func:`start_workers`; stop with :meth:`stop` (or as a context manager).
    """

    def __init__(
        self,
        settings: Settings,
        n: int,
        monitor_seconds: float = 0.5,
        *,
        target: Callable[..., None] | None = None,
        name: str = "phasedna-worker",
        extra_args: tuple[Any, ...] = (),
    ) -> None:
        if n < 1:
            raise ValueError(f"a worker pool needs at least one worker, got n={n}")
        self.settings = settings
        self.n = n
        #: What each process runs: ``target(settings_dump, stop_event, parent_pid, *extra_args)``
        #: (default: a job worker); it must return soon after ``stop_event`` is set.
        self._target = target if target is not None else _worker_main
        self._name, self._extra_args = name, extra_args
        self._ctx = mp.get_context("spawn")
        self._stop = self._ctx.Event()
        self._procs: list[Any] = [None] * n
        self._started_at = [0.0] * n
        self._restart_at: list[float | None] = [None] * n
        self._backoff = [0.0] * n
        self._lock = threading.Lock()
        self._stopping = False
        self._monitor_seconds = monitor_seconds
        self._monitor: threading.Thread | None = None
        #: Number of workers restarted after they died.
        self.restarts = 0
        # Workers are not daemonic (they start computing processes), and at interpreter exit
        # multiprocessing joins such children: ask them to stop first, so exit cannot hang.
        mp_util.Finalize(self, self._stop.set, exitpriority=100)

    def _spawn(self, i: int) -> None:
        p = self._ctx.Process(
            target=self._target,
            args=(self.settings.model_dump(), self._stop, os.getpid(), *self._extra_args),
            name=f"{self._name}-{i}",
        )
        p.start()
        self._procs[i] = p
        self._started_at[i] = time.monotonic()

    def start(self) -> WorkerPool:
        """Start the workers and the thread that restarts dead ones."""
        with self._lock:
            for i in range(self.n):
                self._spawn(i)
        self._monitor = threading.Thread(target=self._watch, name="phasedna-pool", daemon=True)
        self._monitor.start()
        return self

    def _watch(self) -> None:
        while not (self._stopping or self._stop.is_set()):
            time.sleep(self._monitor_seconds)
            with self._lock:
                if self._stopping or self._stop.is_set():
                    return
                for i, p in enumerate(self._procs):
                    if p is not None and not p.is_alive():
                        self._handle_dead(i, p, time.monotonic())

    def _handle_dead(self, i: int, p: Any, now: float) -> None:
        if self._restart_at[i] is None:
            lived = now - self._started_at[i]
            # a worker dying right after starting (e.g. database unreachable) is restarted
            # with a growing delay instead of in a tight loop
            quick = lived < _QUICK_DEATH_SECONDS
            self._backoff[i] = min(max(2 * self._backoff[i], 1.0), 60.0) if quick else 0.0
            self._restart_at[i] = now + self._backoff[i]
            log.error(
                "worker %s (pid %s) %s after %.1f s; restarting it in %.0f s",
                p.name,
                p.pid,
                describe_exit(p.exitcode),
                lived,
                self._backoff[i],
            )
        if now >= self._restart_at[i]:  # type: ignore[operator]
            p.join(0)
            self._restart_at[i] = None
            self.restarts += 1
            self._spawn(i)

    @property
    def pids(self) -> list[int]:
        """Process ids of the current workers."""
        with self._lock:
            return [p.pid for p in self._procs if p is not None]

    def alive(self) -> int:
        """Number of workers currently running."""
        with self._lock:
            return sum(1 for p in self._procs if p is not None and p.is_alive())

    def stop(self, timeout: float = 30.0) -> None:
        """Stop all workers: ask, wait up to ``timeout`` seconds, then terminate."""
        with self._lock:
            self._stopping = True
            self._stop.set()
            procs = [p for p in self._procs if p is not None]
        deadline = time.monotonic() + timeout
        for p in procs:
            p.join(max(0.0, deadline - time.monotonic()))
        for p in procs:
            if p.is_alive():
                p.terminate()
                p.join(5)
            if p.is_alive():
                p.kill()
                p.join(5)
        if self._monitor is not None:
            self._monitor.join(5)

    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def start_workers(settings: Settings, n: int | None = None) -> WorkerPool:
    """Start ``n`` worker processes (default ``settings.workers``) and return the pool."""
    return WorkerPool(settings, settings.workers if n is None else n).start()
