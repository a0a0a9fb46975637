"""The one supervised child process: every heavy computation of the service runs in one.

A :class:`ChildProcess` is a long-lived process that imports the solver once, says it is ready,
then answers requests ``(function, args)`` received over a pipe with ``function(*args)``:

    supervisor --(fn, args)--> child (one BLAS thread, optional memory limit)
               <--("ok", result) | ("error", exception type, message)--

The supervisor starts it on demand (with :data:`CHILD_ENV`, so numpy's BLAS is single-threaded:
the parallelism comes from running several children), waits for the ready handshake, and owns
its death: a call past its timeout kills the child (:class:`ChildTimeout`), a child that dies
without an answer (signal, ``os._exit``, the out-of-memory killer) is described once
(:func:`describe_exit`, :class:`ChildCrashed`); the next call starts a fresh one.

Every computation of the service runs in one; :class:`ChildPool` bounds how many run at once
(a synchronous call that gets no slot within ``queue_seconds`` is refused as busy).

>>> describe_exit(-9), describe_exit(3), describe_exit(None)
('was killed by SIGKILL', 'exited with status 3', 'stopped responding')
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing as mp
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from multiprocessing.connection import wait as wait_connections
from typing import Any

__all__ = [
    "CHILD_ENV",
    "COMPUTE_MODULES",
    "PRELOAD_MODULES",
    "ChildAborted",
    "ChildCrashed",
    "ChildFailed",
    "ChildPool",
    "ChildProcess",
    "ChildStartError",
    "ChildTimeout",
    "RunnerBusy",
    "describe_exit",
]

#: Environment of every child: one thread per BLAS / OpenMP runtime (several threaded BLAS pools
#: on few cores are slower than one thread per process).
CHILD_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "VECLIB_MAXIMUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
}

#: Modules a fork server imports once, so that children forked from it start warm. (A spawned
#: child imports them before saying ready.)
PRELOAD_MODULES = (
    "numpy",
    "scipy.sparse",
    "scipy.sparse.linalg",
    "solver",
    "solver.mesh",
    "service.jobs.compute",
    "service.jobs.child",
    "service.ingest.loader",
    "service.render.tasks",
)

#: What a child that only computes descriptors needs (spawned workers import no more).
COMPUTE_MODULES = ("numpy", "scipy.sparse.linalg", "solver", "service.jobs.compute")

_START_TIMEOUT = 300.0  # seconds for a child to import the solver
_POLL_SECONDS = 0.2

# Process creation copies os.environ (a fork server is started with it, a spawned child too): it
# is set to CHILD_ENV only around starts, under this lock.
_START_LOCK = threading.Lock()


class ChildFailed(Exception):
    """The function raised in the child: ``kind`` is the exception type name, ``code`` the
    exception's stable error code when it carried one (``MeshLoadError``, ``solver.MeshError``)."""

    def __init__(self, kind: str, message: str, code: str | None = None) -> None:
        super().__init__(f"{kind}: {message}")
        self.kind = kind
        self.message = message
        self.code = code


class ChildCrashed(Exception):
    """The child died without an answer (signal, ``os._exit``, out of memory)."""

    def __init__(self, exitcode: int | None) -> None:
        self.exitcode = exitcode
        self.description = describe_exit(exitcode)
        super().__init__(f"the computing process {self.description}")


class ChildTimeout(Exception):
    """The child did not answer within the timeout and was killed."""

    def __init__(self, seconds: float) -> None:
        super().__init__(f"no answer within {seconds:g} s")
        self.seconds = seconds


class ChildAborted(Exception):
    """The caller's ``tick`` asked to abandon the call; the child was killed."""


class ChildStartError(RuntimeError):
    """The child could not start (it died or hung before importing the solver)."""

    def __init__(self, exitcode: int | None) -> None:
        self.exitcode = exitcode
        super().__init__(f"the computing process could not start: it {describe_exit(exitcode)}")


class RunnerBusy(Exception):
    """Every slot of a :class:`ChildPool` stayed taken for ``queue_seconds``."""

    def __init__(self, slots: int, seconds: float) -> None:
        super().__init__(f"all {slots} computation slots busy for {seconds:g} s")
        self.slots = slots
        self.seconds = seconds


def describe_exit(exitcode: int | None) -> str:
    """How a process ended, from its exit code (negative: the signal that killed it)."""
    if exitcode is None:
        return "stopped responding"
    if exitcode < 0:
        try:
            return f"was killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            return f"was killed by signal {-exitcode}"
    return f"exited with status {exitcode}"


@contextlib.contextmanager
def child_env() -> Iterator[None]:
    """Set :data:`CHILD_ENV` in ``os.environ`` (under a lock) while processes are started."""
    with _START_LOCK:
        saved = {k: os.environ.get(k) for k in CHILD_ENV}
        os.environ.update(CHILD_ENV)
        try:
            yield
        finally:
            for key, value in saved.items():
                if value is None:
                    os.environ.pop(key, None)
                else:
                    os.environ[key] = value


def _limit_memory(memory_mb: int | None) -> None:
    if not memory_mb:
        return
    try:
        import resource

        limit = int(memory_mb) * 1024 * 1024
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    except (ImportError, ValueError, OSError):  # pragma: no cover - platform
        pass


def _described(exc: BaseException) -> tuple[str, str, str | None]:
    """(type name, message, stable code or None) of an exception raised in the child."""
    code = getattr(exc, "code", None)
    message = getattr(exc, "message", None)
    return (
        type(exc).__name__,
        message if isinstance(message, str) else str(exc),
        code if isinstance(code, str) else None,
    )


def _child_main(conn: Any, preload: Sequence[str], memory_mb: int | None) -> None:
    """Entry point of a child: configure, import, say ready, answer requests until told to stop
    (``None``) or the supervisor is gone."""
    import importlib

    os.environ.update(CHILD_ENV)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the supervisor decides when to stop
    _limit_memory(memory_mb)
    for module in preload:
        importlib.import_module(module)
    conn.send(("ready", os.getpid()))
    while True:
        try:
            request = conn.recv()
        except (EOFError, OSError):
            return  # the supervisor is gone
        if request is None:
            return
        fn, args = request
        try:
            answer: tuple[Any, ...] = ("ok", fn(*args))
        except BaseException as exc:  # noqa: BLE001 - everything is reported to the supervisor
            answer = ("error", *_described(exc))
        try:
            conn.send(answer)
        except (BrokenPipeError, OSError):
            return


class ChildProcess:
    """One supervised child process, started on demand and restarted after a crash or kill.

    Parameters
    ----------
    start_method : {"forkserver", "spawn"}
        ``"forkserver"`` (default) forks each child from a server that has
        :data:`PRELOAD_MODULES` imported (a restart costs a fork); ``"spawn"`` starts a fresh
        interpreter.
    memory_mb : int, optional
        Address-space limit of the child (``RLIMIT_AS``), MiB; a computation past it raises
        ``MemoryError`` in the child.
    name : str
        Process name.
    preload : sequence of str
        Modules imported before the child says ready.
    """

    def __init__(
        self,
        *,
        start_method: str = "forkserver",
        memory_mb: int | None = None,
        name: str = "phasedna-compute",
        preload: Sequence[str] = PRELOAD_MODULES,
    ) -> None:
        self._ctx: Any = mp.get_context(start_method)
        if start_method == "forkserver":
            self._ctx.set_forkserver_preload(list(preload))
        self.memory_mb = memory_mb
        self.name = name
        self.preload = tuple(preload)
        self.process: Any = None
        self.connection: Any = None
        #: How many processes have been started (1 + restarts).
        self.starts = 0
        #: True while a request is sent and its answer not yet received.
        self.busy = False

    @property
    def alive(self) -> bool:
        """The child is running."""
        return self.process is not None and self.process.is_alive()

    @property
    def pid(self) -> int | None:
        """Process id of the current child (None before the first start)."""
        return None if self.process is None else self.process.pid

    @property
    def sentinel(self) -> Any:
        """Becomes ready when the child ends (for :func:`multiprocessing.connection.wait`)."""
        return self.process.sentinel

    def launch(self) -> None:
        """Start a child without waiting for it (:meth:`wait_ready` does)."""
        self.kill()
        parent, child = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(
            target=_child_main,
            args=(child, self.preload, self.memory_mb),
            daemon=True,
            name=self.name,
        )
        with child_env():
            proc.start()
        child.close()
        self.process, self.connection, self.busy = proc, parent, False
        self.starts += 1

    def wait_ready(self, timeout: float = _START_TIMEOUT) -> None:
        """Wait for the ready handshake of a launched child; :class:`ChildStartError` if it dies
        first or does not answer within ``timeout`` seconds (exit code None: killed)."""
        proc, conn = self.process, self.connection
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                self.kill()
                raise ChildStartError(None)
            if conn.poll(min(_POLL_SECONDS, left)):
                try:
                    message = conn.recv()
                except (EOFError, OSError):
                    break
                if message and message[0] == "ready":
                    return
            elif not proc.is_alive():
                break
        proc.join(5)
        code = proc.exitcode
        self.kill()
        raise ChildStartError(code)

    def start(self, timeout: float = _START_TIMEOUT) -> None:
        """Start the child and wait until it has imported the solver."""
        self.launch()
        self.wait_ready(timeout)

    def submit(self, fn: Callable[..., Any], *args: Any) -> None:
        """Send one request (the child must be started and idle); :class:`ChildCrashed` if the
        child is already gone."""
        try:
            self.connection.send((fn, tuple(args)))
        except (BrokenPipeError, OSError):
            raise self._crashed() from None
        self.busy = True

    def receive(self) -> Any:
        """The answer to the submitted request (blocking): its result, or :class:`ChildFailed`
        when the function raised, :class:`ChildCrashed` when the child died first."""
        try:
            message = self.connection.recv()
        except (EOFError, OSError):
            raise self._crashed() from None
        self.busy = False
        if message[0] == "ok":
            return message[1]
        raise ChildFailed(*message[1:])

    def answered(self) -> bool:
        """An answer is waiting to be received."""
        return bool(self.connection.poll(0))

    def _crashed(self) -> ChildCrashed:
        proc = self.process
        if proc is not None:
            proc.join(5)
        code = None if proc is None else proc.exitcode
        self.kill()
        return ChildCrashed(code)

    def call(
        self,
        fn: Callable[..., Any],
        *args: Any,
        timeout: float | None = None,
        tick: Callable[[], bool] | None = None,
        tick_seconds: float = 0.25,
    ) -> Any:
        """``fn(*args)`` in the child (started first if needed, within its own start limit),
        blocking.

        ``timeout`` (seconds from the submission: the computation's limit) kills the child past
        it; ``tick()`` is called every ``tick_seconds`` while waiting and returns False to
        abandon the call (the child is killed).

        Raises
        ------
        ChildFailed, ChildCrashed, ChildTimeout, ChildAborted, ChildStartError
        """
        if not self.alive:
            self.start()
        self.submit(fn, *args)
        started = time.monotonic()
        while True:
            wait = tick_seconds
            if timeout is not None:
                wait = max(0.0, min(wait, timeout - (time.monotonic() - started)))
            if self.connection.poll(wait):
                return self.receive()
            if not self.process.is_alive() and not self.answered():
                raise self._crashed()
            if timeout is not None and time.monotonic() - started >= timeout:
                self.kill()
                raise ChildTimeout(timeout)
            if tick is not None and not tick():
                self.kill()
                raise ChildAborted()

    def kill(self) -> None:
        """Stop the child at once (SIGKILL) and forget it."""
        proc, conn = self.process, self.connection
        self.process = self.connection = None
        self.busy = False
        if conn is not None:
            with contextlib.suppress(OSError):
                conn.close()
        if proc is not None:
            if proc.is_alive():
                proc.kill()
            proc.join(5)
            with contextlib.suppress(ValueError):
                proc.close()

    def close(self, timeout: float = 2.0) -> None:
        """Ask an idle child to exit (a busy one is killed), then make sure it has."""
        if self.connection is not None and self.alive and not self.busy:
            try:
                self.connection.send(None)
                self.process.join(timeout)
            except (BrokenPipeError, OSError):
                pass
        self.kill()


class ChildPool:
    """Up to ``slots`` children computing calls with a wall-clock limit each: the one pool of
    computing children (the synchronous endpoints call :meth:`run`, batch indexing streams its
    tasks through :meth:`map_unordered`). Each is a :class:`ChildProcess`, started, watched and
    restarted by the same code; a crashed or killed one is started afresh for the next call.
    (:class:`service.jobs.worker.WorkerPool`, the other pool, runs long-lived service processes
    that own leases or sockets and take no calls; it restarts them with a back-off.)

    Parameters
    ----------
    timeout_seconds : float or None
        Wall-clock limit of one call from its submission (a child's start has its own limit),
        seconds; None: no limit.
    slots : int
        Largest number of calls running at the same time.
    queue_seconds : float
        How long :meth:`run` waits for a free slot before :class:`RunnerBusy`.
    start_method : str
        ``"forkserver"`` (default, warm children) or ``"spawn"``.
    memory_mb : int, optional
        Address-space limit of each child, MiB (see :class:`ChildProcess`).
    name, preload
        Process name and modules imported before a child is ready (see :class:`ChildProcess`).
    """

    def __init__(
        self,
        timeout_seconds: float | None = 60.0,
        slots: int = 2,
        queue_seconds: float = 30.0,
        start_method: str = "forkserver",
        memory_mb: int | None = None,
        *,
        name: str = "phasedna-compute",
        preload: Sequence[str] = PRELOAD_MODULES,
    ) -> None:
        if timeout_seconds is not None and not timeout_seconds > 0:
            raise ValueError(f"timeout_seconds={timeout_seconds} must be positive")
        if slots < 1:
            raise ValueError(f"slots={slots} must be at least 1")
        self.timeout_seconds = None if timeout_seconds is None else float(timeout_seconds)
        self.slots = int(slots)
        self.queue_seconds = float(queue_seconds)
        self.start_method = start_method
        self.memory_mb = memory_mb
        self.name = name
        self.preload = tuple(preload)
        self._semaphore = threading.BoundedSemaphore(self.slots)
        self._lock = threading.Lock()
        self._idle: list[ChildProcess] = []

    def child(self) -> ChildProcess:
        """A new (not yet started) child of this pool's kind."""
        return ChildProcess(
            start_method=self.start_method,
            memory_mb=self.memory_mb,
            name=self.name,
            preload=self.preload,
        )

    def run(self, fn: Callable[..., Any], *args: Any) -> Any:
        """Call ``fn(*args)`` in a child and return its result (blocking).

        Raises
        ------
        RunnerBusy, ChildTimeout, ChildCrashed, ChildFailed
        """
        if not self._semaphore.acquire(timeout=self.queue_seconds):
            raise RunnerBusy(self.slots, self.queue_seconds)
        try:
            with self._lock:
                child = self._idle.pop() if self._idle else None
            if child is None:
                child = self.child()
            try:
                return child.call(fn, *args, timeout=self.timeout_seconds)
            except ChildStartError as exc:
                raise ChildCrashed(exc.exitcode) from exc
            finally:
                if child.alive:
                    with self._lock:
                        self._idle.append(child)
        finally:
            self._semaphore.release()

    def map_unordered(
        self, fn: Callable[..., Any], calls: Iterator[tuple[Any, tuple[Any, ...]]]
    ) -> Iterator[tuple[Any, Any]]:
        """``fn(*args)`` for each ``(key, args)`` of ``calls`` in ``slots`` children at once,
        yielding ``(key, result)`` as they finish, in any order, each once. A call that fails
        yields its exception as the result (:class:`ChildFailed`, :class:`ChildCrashed`, or
        :class:`ChildTimeout` past ``timeout_seconds`` from its submission); its child is
        started afresh and the other calls go on. ``calls`` is read only when a child is free.

        Raises
        ------
        ChildStartError
            A child could not start (before importing the solver); every child is stopped.
        """
        children = self._started(self.slots)
        running: dict[int, tuple[Any, float]] = {}  # slot -> (key, deadline)
        try:
            while True:
                self._fill(children, running, fn, calls)
                if not running:
                    return
                ready = self._wait(children, running)
                for i in list(running):
                    key, deadline = running[i]
                    outcome = self._collect(children[i], ready, deadline)
                    if outcome is not _PENDING:
                        del running[i]
                        yield key, outcome
        finally:
            for child in children:
                child.close(timeout=5.0)

    def _started(self, count: int) -> list[ChildProcess]:
        """``count`` children launched together, each waited for until it is ready."""
        children = [self.child() for _ in range(count)]
        for child in children:
            child.launch()
        try:
            for child in children:
                child.wait_ready()
        except ChildStartError:
            for child in children:
                child.kill()
            raise
        return children

    def _fill(
        self,
        children: list[ChildProcess],
        running: dict[int, tuple[Any, float]],
        fn: Callable[..., Any],
        calls: Iterator[tuple[Any, tuple[Any, ...]]],
    ) -> None:
        """Submit the next calls to the idle children (restarting dead ones first)."""
        for i, child in enumerate(children):
            if i in running:
                continue
            call = next(calls, None)
            if call is None:
                return
            key, args = call
            if not child.alive:
                child.start()
            try:
                child.submit(fn, *args)
            except ChildCrashed:  # died while idle: start it afresh, submit again
                child.start()
                child.submit(fn, *args)
            limit = math.inf if self.timeout_seconds is None else self.timeout_seconds
            running[i] = (key, time.monotonic() + limit)

    @staticmethod
    def _wait(children: list[ChildProcess], running: dict[int, tuple[Any, float]]) -> set[Any]:
        """Wait until an answer, a death or the nearest deadline (at most a poll interval)."""
        nearest = min(deadline for _key, deadline in running.values())
        wait = max(0.0, min(_POLL_SECONDS, nearest - time.monotonic()))
        waitables = [w for i in running for w in (children[i].connection, children[i].sentinel)]
        return set(wait_connections(waitables, timeout=wait))

    def _collect(self, child: ChildProcess, ready: set[Any], deadline: float) -> Any:
        """The outcome of ``child``'s call (its result or failure), or :data:`_PENDING`."""
        answer, died = child.connection in ready, child.sentinel in ready
        if died and not answer and child.answered():
            return _PENDING  # its answer arrived before the exit: read it next round
        if answer or died:
            try:
                return child.receive()
            except (ChildCrashed, ChildFailed) as exc:
                return exc
        if time.monotonic() >= deadline:
            child.kill()
            assert self.timeout_seconds is not None
            return ChildTimeout(self.timeout_seconds)
        return _PENDING

    def close(self) -> None:
        """Stop the idle children."""
        with self._lock:
            idle, self._idle = self._idle, []
        for child in idle:
            child.close()


#: What :meth:`ChildPool._collect` returns for a call still running.
_PENDING = object()
