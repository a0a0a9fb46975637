"""Where a batch computes: in this process (:class:`InlineBackend`), a local pool of supervised
child processes (:class:`LocalBackend`) or the workers of a Dask cluster (:class:`DaskBackend`).
Each yields :class:`service.batch.tasks.ComputeResult` s as they complete."""

import contextlib
import itertools
import threading
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any, Protocol

from service.batch.discover import IndexingError
from service.batch.tasks import ComputeResult, ComputeTask, compute_task, failed_result
from service.jobs.child import COMPUTE_MODULES, ChildPool, ChildStartError
from service.jobs.outcome import CHILD_FAILURES, ComputeError, classify

_DASK_RESUBMITS = 3  # times a task the Dask cluster lost is submitted again
_DASK_WINDOW_SECONDS = 2.0  # how often the in-flight window follows the cluster's size


# -- backends ----------------------------------------------------------------------------------
class Backend(Protocol):
    """Computes tasks somewhere and yields their results as they complete."""

    description: str

    def run(self, tasks: Iterator[ComputeTask]) -> Iterator[ComputeResult]: ...

    def close(self) -> None: ...


class InlineBackend:
    """Computes the tasks one by one in this process (``--workers 0``; for debugging)."""

    def __init__(self, known: Iterable[str] = ()) -> None:
        self.known = frozenset(known)
        self.description = "in this process"

    def run(self, tasks: Iterator[ComputeTask]) -> Iterator[ComputeResult]:
        for task in tasks:
            yield compute_task(task, self.known)

    def close(self) -> None:
        pass


class LocalBackend:
    """A pool of ``n`` worker processes on this machine, one task in flight per process.

    The processes are a :class:`service.jobs.child.ChildPool` (spawned, not forked, with one
    BLAS thread each). A task that crashes its process (segfault, out-of-memory killer) or runs
    past ``timeout_seconds`` (:func:`service.jobs.outcome.compute_timeout`) fails exactly its
    own task, with the code :func:`service.jobs.outcome.classify` gives it (``worker_crashed``,
    ``compute_timeout``), and the process is started afresh; the other tasks go on.
    """

    def __init__(
        self, n: int, known: Iterable[str] = (), timeout_seconds: float | None = None
    ) -> None:
        if n < 1:
            raise ValueError(f"a local pool needs at least 1 worker, got {n}")
        self.n = int(n)
        self.known = frozenset(known)
        self.description = f"{self.n} local worker process{'es' if self.n != 1 else ''}"
        self.pool = ChildPool(
            timeout_seconds,
            slots=self.n,
            start_method="spawn",
            name="phasedna-index",
            preload=COMPUTE_MODULES,
        )
        self._running: Iterator[tuple[Any, Any]] | None = None

    def run(self, tasks: Iterator[ComputeTask]) -> Iterator[ComputeResult]:
        first = next(tasks, None)
        if first is None:
            return
        calls = ((t.index, (t, self.known)) for t in itertools.chain([first], tasks))
        self._running = self.pool.map_unordered(compute_task, calls)
        try:
            for index, result in self._running:
                if isinstance(result, BaseException):
                    yield failed_result(index, classify(result))
                else:
                    yield result
        except ChildStartError as exc:
            raise IndexingError(
                f"a local worker process could not start: {exc}; it failed before "
                "importing the solver (see its error output above); when calling "
                "index_collection from a script, guard the call with "
                "`if __name__ == '__main__':`"
            ) from exc

    def close(self) -> None:
        """Stop the workers: idle ones are asked to exit, busy ones are killed at once."""
        running, self._running = self._running, None
        if running is not None:
            running.close()  # type: ignore[attr-defined]


class DaskBackend:
    """The workers of an existing Dask distributed cluster.

    Tasks are submitted with :meth:`distributed.Client.submit` (file bytes travel with the task,
    so the workers need no access to this machine's files); at most two tasks per worker thread
    are in flight, and the results come back to this process, the single database writer. A task
    whose worker dies is computed again by the cluster (its retries); one whose worker died more
    often than the cluster allows (``KilledWorker``) fails with code ``worker_crashed``. A task
    the cluster lost (its future cancelled: every worker holding the indexed sha256 set died,
    the scheduler restarted) is submitted again, up to three times. Results are yielded as
    they finish, in any order, each once. The workers need phasedna installed (the same version
    as here). On a worker that may start processes (a non-daemonic Dask worker:
    ``DASK_DISTRIBUTED__WORKER__DAEMON=False``, or ``dask worker --no-nanny``) each task runs in a
    :class:`service.jobs.child.ChildPool` child of the worker, so a crash or a task past
    ``timeout_seconds`` fails that task alone (``worker_crashed``, ``compute_timeout``) and the
    worker goes on; on a daemonic worker the task runs in the worker's thread (a crash is then
    the cluster's ``KilledWorker``, ``worker_crashed`` too, and no time limit applies). Dask's nanny starts worker processes with one BLAS thread (``OMP_NUM_THREADS=1``
    etc.) by default; use one thread per worker process (``dask worker --nthreads 1``) for the
    same reason as the local pool.

    Parameters
    ----------
    address : str or distributed.Client
        Scheduler address (``tcp://host:8786``) or an existing client (not closed by
        :meth:`close`).
    known : iterable of str
        sha256 of the meshes already indexed.
    timeout_seconds : float, optional
        Wall-clock limit of one task (:func:`service.jobs.outcome.compute_timeout`).
    """

    def __init__(
        self, address: Any, known: Iterable[str] = (), timeout_seconds: float | None = None
    ) -> None:
        try:
            from distributed import Client
        except ImportError as exc:  # pragma: no cover - optional extra
            raise IndexingError(
                "--dask needs the 'distributed' package: pip install 'phasedna[dask]'"
            ) from exc
        if isinstance(address, Client):
            self.client, self._own = address, False
        else:
            try:
                self.client, self._own = Client(address, timeout=30), True
            except (OSError, TimeoutError) as exc:
                raise IndexingError(
                    f"cannot reach the Dask scheduler at {address}: {exc}; start it "
                    "(dask scheduler / dask worker) or fix the address"
                ) from exc
        threads = sum(self.client.nthreads().values())
        self.window = max(2, 2 * threads)
        self.description = f"Dask cluster {self.client.scheduler.address} ({threads} threads)"
        self._shas = frozenset(known)
        self._known: Any = None  # the scattered sha256 set, once a task needs it
        self._pending: dict[Any, ComputeTask] = {}
        self._lost: dict[int, int] = {}  # task index -> times its future was lost
        self._window_at = time.monotonic()
        self.timeout_seconds = timeout_seconds

    def _known_future(self) -> Any:
        """The sha256 set on the cluster, scattered again if the workers holding it died."""
        if self._known is None or self._known.status != "finished":
            for attempt in range(_DASK_RESUBMITS + 1):
                try:
                    self._known = self.client.scatter(
                        _Known(self._shas), broadcast=True, hash=False
                    )
                    break
                except OSError:  # a worker it was sent to died meanwhile: send it again
                    if attempt == _DASK_RESUBMITS:
                        raise
                    time.sleep(1.0)
        return self._known

    def _submit(self, task: ComputeTask) -> None:
        # Only a decimated mesh is compared with the indexed ones; other tasks depend on nothing
        # that a dying worker could take with it.
        known = self._known_future() if task.max_faces is not None and self._shas else None
        fut = self.client.submit(_compute_remote, task, known, self.timeout_seconds, pure=False)
        self._pending[fut] = task

    def _refresh_window(self) -> None:
        """Follow the cluster's size (workers joining or leaving during the batch)."""
        now = time.monotonic()
        if now - self._window_at >= _DASK_WINDOW_SECONDS:
            self._window_at = now
            with contextlib.suppress(Exception):
                self.window = max(2, 2 * sum(self.client.nthreads().values()))

    def _outcome(self, fut: Any, task: ComputeTask) -> ComputeResult | None:
        """The result of a finished future, or None when the task was resubmitted."""
        try:
            return fut.result()  # type: ignore[no-any-return]
        except Exception as exc:
            name = type(exc).__name__
            if fut.cancelled() or "Cancelled" in name:
                # Lost, not failed: the scheduler forgot it (every worker holding the known
                # set died, or the scheduler restarted). Compute it again, a few times.
                lost = self._lost[task.index] = self._lost.get(task.index, 0) + 1
                if lost <= _DASK_RESUBMITS:
                    self._submit(task)
                    return None
                why = f"the cluster lost this task {lost} times ({name}: {exc})"
                return failed_result(task.index, ComputeError("worker_crashed", why))
            if name == "KilledWorker":
                why = f"the worker processes computing this mesh died ({name}: {exc})"
                return failed_result(task.index, ComputeError("worker_crashed", why))
            return failed_result(task.index, classify(exc))

    def run(self, tasks: Iterator[ComputeTask]) -> Iterator[ComputeResult]:
        """Submit the tasks, at most ``window`` in flight, and yield results as they finish
        (in any order; each task's result exactly once)."""
        exhausted = False
        while True:
            self._refresh_window()
            while not exhausted and len(self._pending) < self.window:
                task = next(tasks, None)
                if task is None:
                    exhausted = True
                    break
                self._submit(task)
            if not self._pending:
                return
            done = [f for f in self._pending if f.done()]
            if not done:
                time.sleep(0.05)
                continue
            for fut in done:
                task = self._pending.pop(fut)
                result = self._outcome(fut, task)
                fut.release()
                if result is not None:
                    self._lost.pop(task.index, None)
                    yield result

    def close(self) -> None:
        """Cancel what is still in flight; close the client if this backend opened it."""
        pending, self._pending = list(self._pending), {}
        with contextlib.suppress(Exception):
            if pending:
                self.client.cancel(pending)
        if self._own:
            with contextlib.suppress(Exception):
                self.client.close()


@dataclass(frozen=True)
class _Known:
    """sha256 set shipped once to every Dask worker."""

    shas: frozenset[str]


def _compute_remote(
    task: ComputeTask, known: _Known | None, timeout_seconds: float | None
) -> ComputeResult:
    """A task on a Dask worker: in a child of the worker when it may start one."""
    shas = known.shas if known is not None else frozenset()
    pool = _worker_pool(timeout_seconds)
    if pool is None:
        return compute_task(task, shas)
    try:
        return pool.run(compute_task, task, shas)  # type: ignore[no-any-return]
    except CHILD_FAILURES as exc:
        return failed_result(task.index, classify(exc))


_POOLS: dict[float | None, ChildPool] = {}
_POOLS_LOCK = threading.Lock()


def _worker_pool(timeout_seconds: float | None) -> ChildPool | None:
    """This Dask worker process's children (one per worker thread), or None when the worker is
    daemonic (it may not start processes)."""
    import multiprocessing

    if multiprocessing.current_process().daemon:
        return None
    with _POOLS_LOCK:
        pool = _POOLS.get(timeout_seconds)
        if pool is None:
            pool = _POOLS[timeout_seconds] = ChildPool(
                timeout_seconds,
                slots=64,
                queue_seconds=3600.0,
                start_method="spawn",
                name="phasedna-dask-task",
                preload=COMPUTE_MODULES,
            )
    return pool
