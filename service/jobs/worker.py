"""Worker processes: claim jobs, compute descriptors, store them.

Each worker is a supervisor that owns the database side of a job (claim, heartbeat, result,
failure) and hands the numerics to a long-lived *computing process* of its own, over a pipe:

    worker (DB, lease) --(mesh bytes, config)--> computing process (parse, solve)
                       <--(vectors, spectrum | error code + message)--

so a mesh that crashes the solver (segfault, ``os._exit``, the out-of-memory killer) only takes
down the computing process: the worker records the crash as a failed attempt (``worker_crashed``)
and starts a new computing process (forked from a per-worker fork server that has the solver
imported already, so a restart is cheap). While waiting for a result the worker's loop extends its
lease every ``lease_seconds / 3`` (the heartbeat needs no thread of its own: the worker only waits
on the pipe). A lost lease (the mesh was deleted, or the job was taken over) is noticed at the
next heartbeat and a stop request within a quarter second; either kills the computation. If the worker itself dies, the lease
runs out and another worker retries the job. Computing processes run with one BLAS/OpenMP thread
(``OMP_NUM_THREADS=1`` etc. in their environment before numpy is imported), since parallelism
comes from running several workers.

:func:`start_workers` runs ``n`` workers as separate processes and restarts any that die.

Test hooks
----------
With ``Settings.test_hooks`` on (``PHASEDNA_TEST_HOOKS=1``; tests only), a line
``# phasedna-test-hook: <action>`` in the uploaded bytes makes the computing process act before
parsing: ``sleep=<seconds>``, ``raise=<message>`` (a ``RuntimeError``), ``memory`` (a
``MemoryError``), ``exit=<status>`` (``os._exit``), ``segv`` (``SIGSEGV`` to itself), or
``fail_before_attempt=<n>`` (raise on attempts below ``n``). Several lines combine in order.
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
from typing import Any, Protocol

from sqlalchemy.exc import SQLAlchemyError

from service.error_codes import classify
from service.settings import Settings

log = logging.getLogger("phasedna.worker")

#: Environment of the computing process: one thread per BLAS / OpenMP runtime.
BLAS_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "VECLIB_MAXIMUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
}

HOOK_MARK = b"# phasedna-test-hook:"
_START_TIMEOUT = 300.0  # seconds for a computing process to import the solver
_TICK_SECONDS = 0.25  # how often a waiting worker checks for a stop request
_QUICK_DEATH_SECONDS = 10.0  # a worker dying sooner than this after start is restarted later


class StopEvent(Protocol):
    def is_set(self) -> bool: ...


# -- the computing process -------------------------------------------------------------------
def _run_hooks(data: bytes, attempt: int) -> None:
    for line in data.splitlines():
        pos = line.find(HOOK_MARK)
        if pos < 0:
            continue
        action = line[pos + len(HOOK_MARK) :].strip().decode("utf-8", "replace")
        name, _, arg = action.partition("=")
        if name == "sleep":
            time.sleep(float(arg))
        elif name == "raise":
            raise RuntimeError(arg or "test hook failure")
        elif name == "memory":
            raise MemoryError("test hook: out of memory")
        elif name == "exit":
            os._exit(int(arg or 1))
        elif name == "segv":
            os.kill(os.getpid(), signal.SIGSEGV)
            time.sleep(10)  # the signal is delivered asynchronously
        elif name == "fail_before_attempt":
            if attempt < int(arg):
                raise RuntimeError(f"test hook: failing attempt {attempt} (< {arg})")


def _parse_mesh(data: bytes, name: str, settings: Settings) -> Any:
    """Bytes -> validated SurfaceMesh (or TetMesh for a solid), through the service ingest."""
    from service.ingest import parse_upload

    loaded = parse_upload(
        data, name, max_vertices=settings.max_vertices, max_faces=settings.max_faces
    )
    return loaded.mesh


def _compute_one(req: tuple[Any, ...], settings: Settings) -> tuple[Any, ...]:
    """One job inside the computing process; never raises."""
    _job_id, data, name, config_json, attempt = req
    try:
        import numpy as np

        from service.jobs import compute

        if settings.test_hooks:
            _run_hooks(data, attempt)
        mesh = _parse_mesh(data, name, settings)
        config = compute.load_config(config_json)
        d = compute.describe_mesh(mesh, config)
        vectors = {str(k): np.asarray(d.vector(k), dtype=np.float32) for k in d.kinds}
        return ("ok", vectors, d.spectrum_json())
    except Exception as exc:  # every failure becomes a stored error, never a dead worker
        return ("error", *classify(exc))


def serve_requests(conn: Any, ready: Any, handle: Callable[[Any], Any]) -> None:
    """Request loop of a computing child process: send ``ready`` over the pipe ``conn``, then
    answer each request received with ``handle(request)`` until ``None`` arrives or the pipe
    closes (the parent is gone)."""
    conn.send(ready)
    while True:
        try:
            req = conn.recv()
        except (EOFError, OSError):
            return  # the parent is gone
        if req is None:
            return
        result = handle(req)
        try:
            conn.send(result)
        except (BrokenPipeError, OSError):
            return


def _compute_main(conn: Any, settings_dump: dict[str, Any]) -> None:
    """Entry point of the computing process."""
    os.environ.update(BLAS_ENV)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the worker decides when to stop
    settings = Settings(**settings_dump)
    if settings.job_memory_mb:
        try:
            import resource

            limit = int(settings.job_memory_mb) * 1024 * 1024
            resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
        except (ImportError, ValueError, OSError) as exc:  # pragma: no cover - platform
            log.warning("cannot limit the computing process memory: %s", exc)
    from service.jobs import compute  # noqa: F401  (import the solver before saying ready)

    serve_requests(conn, ("ready", os.getpid()), lambda req: _compute_one(req, settings))


@dataclass(frozen=True)
class Outcome:
    """What became of one job in the computing process.

    ``kind`` is ``"ok"`` (``vectors``, ``spectrum``), ``"error"`` (``code``, ``message``),
    ``"crashed"`` (``message``), ``"timeout"`` or ``"aborted"`` (lease lost or stop requested).
    """

    kind: str
    vectors: dict[str, Any] | None = None
    spectrum: dict[str, Any] | None = None
    code: str | None = None
    message: str | None = None


def _describe_exit(exitcode: int | None) -> str:
    if exitcode is None:
        return "stopped responding"
    if exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        return f"was killed by {name}"
    return f"exited with status {exitcode}"


class ComputeProcess:
    """The computing process of one worker (started on demand, restarted after a crash)."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self._dump = settings.model_dump()
        # A fork server started once per worker (with the solver preloaded and the BLAS
        # environment below) makes restarting a crashed computing process cheap; each child is
        # forked from that single-threaded server, never from the worker with its threads.
        self._ctx = mp.get_context("forkserver")
        self._ctx.set_forkserver_preload(["service.jobs.worker", "service.jobs.compute"])
        self._proc: Any = None
        self._conn: Any = None
        #: How many computing processes have been started (1 + restarts).
        self.starts = 0

    @property
    def alive(self) -> bool:
        return self._proc is not None and self._proc.is_alive()

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    def start(self) -> None:
        """Start the computing process and wait until it has imported the solver."""
        self.kill()
        parent, child = self._ctx.Pipe(duplex=True)
        # The fork server inherits os.environ when it starts: set the BLAS thread count first,
        # so numpy's BLAS is configured single-threaded at its first import there.
        os.environ.update(BLAS_ENV)
        proc = self._ctx.Process(
            target=_compute_main,
            args=(child, self._dump),
            daemon=True,
            name="phasedna-compute",
        )
        proc.start()
        child.close()
        self._proc, self._conn = proc, parent
        self.starts += 1
        deadline = time.monotonic() + _START_TIMEOUT
        while time.monotonic() < deadline:
            if parent.poll(0.2):
                try:
                    msg = parent.recv()
                except (EOFError, OSError):
                    break
                if msg and msg[0] == "ready":
                    return
            if not proc.is_alive():
                break
        code = proc.exitcode
        self.kill()
        raise RuntimeError(f"the computing process could not start: it {_describe_exit(code)}")

    def kill(self) -> None:
        """Stop the computing process at once (SIGKILL) and forget it."""
        proc, conn = self._proc, self._conn
        self._proc = self._conn = None
        if conn is not None:
            conn.close()
        if proc is not None:
            if proc.is_alive():
                proc.kill()
            proc.join(5)

    def close(self) -> None:
        """Ask the computing process to exit, then make sure it has."""
        if self._conn is not None and self.alive:
            try:
                self._conn.send(None)
                self._proc.join(2)
            except (BrokenPipeError, OSError):
                pass
        self.kill()

    def run(
        self,
        request: tuple[Any, ...],
        tick: Callable[[], bool],
        tick_seconds: float,
        timeout: float | None,
    ) -> Outcome:
        """Compute one request, calling ``tick()`` every ``tick_seconds`` while waiting.

        ``tick`` returns False to abandon the job (the computing process is then killed).
        """
        if not self.alive:
            self.start()
        assert self._conn is not None and self._proc is not None
        try:
            self._conn.send(request)
        except (BrokenPipeError, OSError):
            code = self._proc.exitcode
            self.kill()
            return Outcome("crashed", message=f"the computing process {_describe_exit(code)}")
        started = time.monotonic()
        while True:
            wait = tick_seconds
            if timeout is not None:
                wait = max(0.0, min(wait, timeout - (time.monotonic() - started)))
            ready = self._conn.poll(wait)
            if ready:
                try:
                    result = self._conn.recv()
                except (EOFError, OSError):
                    self._proc.join(5)
                    code = self._proc.exitcode
                    self.kill()
                    return Outcome(
                        "crashed", message=f"the computing process {_describe_exit(code)}"
                    )
                if result[0] == "ok":
                    return Outcome("ok", vectors=result[1], spectrum=result[2])
                return Outcome("error", code=result[1], message=result[2])
            if not self._proc.is_alive() and not self._conn.poll(0):
                code = self._proc.exitcode
                self.kill()
                return Outcome("crashed", message=f"the computing process {_describe_exit(code)}")
            if timeout is not None and time.monotonic() - started >= timeout:
                self.kill()
                return Outcome(
                    "timeout",
                    code="timeout",
                    message=f"the computation took longer than {timeout:g} s and was stopped "
                    "(PHASEDNA_JOB_TIMEOUT_SECONDS)",
                )
            if not tick():
                self.kill()
                return Outcome("aborted")


# -- the worker loop ---------------------------------------------------------------------------
def _owner_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"


def _run(settings: Settings, should_stop: Callable[[], bool], once: bool) -> int:
    from service.jobs import queue as jobs
    from service.store.db import make_engine, upgrade_database

    owner = _owner_name()
    engine = make_engine(settings.database_url)
    upgrade_database(engine)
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

            request = (job.id, job.data, job.name, job.config_json, job.attempts)
            try:
                outcome = executor.run(
                    request, tick, min(heartbeat, _TICK_SECONDS), settings.job_timeout_seconds
                )
            except RuntimeError as exc:  # the computing process could not be restarted
                log.error("job %s: %s; giving it back to the queue", job.id, exc)
                jobs.release_job(engine, job)
                continue
            processed += 1
            _finish(engine, job, outcome, state, settings)
    finally:
        executor.close()
        engine.dispose()
        log.info("worker %s stopped after %d jobs", owner, processed)
    return processed


def _finish(
    engine: Any, job: Any, outcome: Outcome, state: dict[str, bool], settings: Settings
) -> None:
    from service.jobs import queue as jobs

    if outcome.kind == "ok":
        assert outcome.vectors is not None and outcome.spectrum is not None
        try:
            stored = jobs.complete_job(engine, job, outcome.vectors, outcome.spectrum)
        except ValueError as exc:  # non-finite descriptor values
            jobs.fail_attempt(engine, job, "compute_failed", str(exc), settings.max_attempts)
            return
        if not stored:
            log.warning("job %s: lease lost before completion; result discarded", job.id)
    elif outcome.kind == "aborted":
        if state["stopping"]:
            jobs.release_job(engine, job)
        else:
            log.warning("job %s: lease lost (job deleted or taken over); abandoned", job.id)
    elif outcome.kind == "crashed":
        msg = f"{outcome.message} while computing mesh {job.mesh_id} (attempt {job.attempts})"
        log.error("job %s: %s", job.id, msg)
        jobs.fail_attempt(engine, job, "worker_crashed", msg, settings.max_attempts)
    else:  # "error" or "timeout"
        status = jobs.fail_attempt(
            engine,
            job,
            outcome.code or "compute_failed",
            outcome.message or "",
            settings.max_attempts,
        )
        log.warning("job %s: %s: %s -> %s", job.id, outcome.code, outcome.message, status)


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


def _worker_main(settings_dump: dict[str, Any], stop_event: Any, parent_pid: int) -> None:
    """Entry point of a pool worker process."""
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(levelname)s [%(name)s %(process)d] %(message)s"
    )
    terminated = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: terminated.set())
    signal.signal(signal.SIGINT, lambda *_: terminated.set())
    settings = Settings(**settings_dump)

    def should_stop() -> bool:
        # also stop when the process that started the pool has died
        return terminated.is_set() or stop_event.is_set() or os.getppid() != parent_pid

    _run(settings, should_stop, once=False)


class WorkerPool:
    """``n`` worker processes, restarted when one dies.

    Use :func:`start_workers`; stop with :meth:`stop` (or as a context manager).
    """

    def __init__(self, settings: Settings, n: int, monitor_seconds: float = 0.5) -> None:
        if n < 1:
            raise ValueError(f"a worker pool needs at least one worker, got n={n}")
        self.settings = settings
        self.n = n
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
            target=_worker_main,
            args=(self.settings.model_dump(), self._stop, os.getpid()),
            name=f"phasedna-worker-{i}",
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
                _describe_exit(p.exitcode),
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
