"""Run one heavy computation in a child process with a wall-clock timeout.

``POST /v1/search`` computes a descriptor while the client waits. Doing it in the server process
would hold a request thread (and the GIL between numpy calls) for seconds and could not be
interrupted; a thread cannot be killed. Here each call runs in a fresh child process forked from a
forkserver that has the solver already imported (so a call costs a fork, not an interpreter start);
past the timeout the child is killed. A semaphore bounds how many such children run at once; a
request that cannot get a slot within ``queue_seconds`` is refused as busy instead of piling up.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

#: Modules the forkserver imports once, so that forked children start warm. (Each child also
#: re-runs the program's main script under the name "__mp_main__", as multiprocessing does; the
#: ``phasedna`` console script imports only the light :mod:`service.cli`.)
PRELOAD_MODULES = (
    "numpy",
    "scipy.sparse",
    "scipy.sparse.linalg",
    "solver",
    "solver.mesh",
    "service.jobs.compute",
    "service.api.isolated",
    "service.ingest.loader",
    "service.render.tasks",
)


#: Environment of the children: one BLAS/OpenMP thread each, like the job workers, so that a query
#: computation does not oversubscribe the cores the workers are using.
CHILD_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "VECLIB_MAXIMUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
}

# Process creation copies os.environ; it is set to CHILD_ENV only around starts, under this lock.
_START_LOCK = threading.Lock()


class ChildFailed(Exception):
    """The function raised in the child: ``kind`` is the exception type name."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(f"{kind}: {message}")
        self.kind = kind
        self.message = message


class ChildCrashed(Exception):
    """The child died without an answer (signal, os._exit, out of memory)."""

    def __init__(self, exitcode: int | None) -> None:
        super().__init__(f"the computing process exited with code {exitcode}")
        self.exitcode = exitcode


class ChildTimeout(Exception):
    """The child did not answer within the timeout and was killed."""

    def __init__(self, seconds: float) -> None:
        super().__init__(f"no answer within {seconds:g} s")
        self.seconds = seconds


class RunnerBusy(Exception):
    """Every slot stayed taken for ``queue_seconds``."""

    def __init__(self, slots: int, seconds: float) -> None:
        super().__init__(f"all {slots} computation slots busy for {seconds:g} s")
        self.slots = slots
        self.seconds = seconds


def _child_main(conn: Connection, fn: Callable[..., Any], args: Sequence[Any]) -> None:
    try:
        result = fn(*args)
    except BaseException as exc:  # noqa: BLE001 - everything is reported to the parent
        conn.send(("error", type(exc).__name__, str(exc)))
    else:
        conn.send(("ok", result))
    finally:
        conn.close()


@dataclass
class IsolatedRunner:
    """Run picklable module-level functions in killable child processes.

    Parameters
    ----------
    timeout_seconds : float
        Wall-clock limit of one call (child start included), seconds.
    slots : int
        Largest number of children running at the same time.
    queue_seconds : float
        How long a call waits for a free slot before :class:`RunnerBusy`.
    start_method : str
        ``"forkserver"`` (default, warm children) or ``"spawn"``.
    """

    timeout_seconds: float = 60.0
    slots: int = 2
    queue_seconds: float = 30.0
    start_method: str = "forkserver"

    def __post_init__(self) -> None:
        if not self.timeout_seconds > 0:
            raise ValueError(f"timeout_seconds={self.timeout_seconds} must be positive")
        if self.slots < 1:
            raise ValueError(f"slots={self.slots} must be at least 1")
        self._semaphore = threading.BoundedSemaphore(self.slots)
        self._context: Any = multiprocessing.get_context(self.start_method)
        if self.start_method == "forkserver":
            self._context.set_forkserver_preload(list(PRELOAD_MODULES))

    def run(self, fn: Callable[..., Any], *args: Any) -> Any:
        """Call ``fn(*args)`` in a child process and return its result (blocking).

        Raises
        ------
        RunnerBusy, ChildTimeout, ChildCrashed, ChildFailed
        """
        if not self._semaphore.acquire(timeout=self.queue_seconds):
            raise RunnerBusy(self.slots, self.queue_seconds)
        try:
            return self._run_one(fn, args)
        finally:
            self._semaphore.release()

    def _run_one(self, fn: Callable[..., Any], args: Sequence[Any]) -> Any:
        receiver, sender = self._context.Pipe(duplex=False)
        process = self._context.Process(
            target=_child_main, args=(sender, fn, tuple(args)), daemon=True
        )
        deadline = time.monotonic() + self.timeout_seconds
        _start_with_env(process)
        sender.close()
        try:
            if not receiver.poll(max(0.0, deadline - time.monotonic())):
                raise ChildTimeout(self.timeout_seconds)
            try:
                message = receiver.recv()
            except EOFError:
                process.join(5.0)
                raise ChildCrashed(process.exitcode) from None
        finally:
            receiver.close()
            if process.is_alive():
                process.kill()
            process.join(5.0)
            if process.exitcode is not None:
                process.close()
        if message[0] == "ok":
            return message[1]
        raise ChildFailed(message[1], message[2])


def _start_with_env(process: Any) -> None:
    """Start ``process`` (and, the first time, the forkserver it forks from) with CHILD_ENV."""
    with _START_LOCK:
        saved = {k: os.environ.get(k) for k in CHILD_ENV}
        os.environ.update(CHILD_ENV)
        try:
            process.start()
        finally:
            for key, value in saved.items():
                if value is None:
                    os.environ.pop(key, None)
                else:
                    os.environ[key] = value


def describe_arrays(vertices: Any, faces: Any, config_json: str) -> bytes:
    """Child-side computation of ``POST /v1/search``: ``Descriptor.to_bytes()`` of the mesh.

    Parameters
    ----------
    vertices : (n, d) float array
    faces : (m, 3) int array
    config_json : str
        ``DescriptorConfig.to_json()`` of the server's config.
    """
    from service.jobs.compute import describe_mesh, load_config
    from solver.mesh import SurfaceMesh

    mesh = SurfaceMesh(vertices, faces)
    return bytes(describe_mesh(mesh, load_config(config_json)).to_bytes())
