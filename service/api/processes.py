"""Several HTTP processes on one port: ``phasedna serve --processes N``.

One Python process answers requests one bytecode at a time; past one client the API's throughput
is that process's. With ``N`` processes the parent binds the listening socket once and starts
``N`` children (spawned, restarted when one dies: a :class:`service.jobs.worker.WorkerPool`), each
running its own app and uvicorn server on the inherited socket; the kernel hands each new
connection to one of them.

Each process has its own database connections, compute slots for ``POST /v1/search``
(``PHASEDNA_UPLOAD_SLOTS`` each) and neighbour index. With the ``exact`` or graph backends every
process holds its own copy of the collection's matrix (memory times ``N``; the snapshots of
:mod:`service.retrieval.snapshot` make their cold starts short); with ``pgvector`` they share the
index inside PostgreSQL. The job workers stay in the parent's pool; ``/healthz`` in every
process reports how many of them are alive (a shared counter the parent keeps current).
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

from service.settings import Settings

__all__ = ["WorkersSeen", "bind_socket", "serve_processes"]

log = logging.getLogger("phasedna.http")


class WorkersSeen:
    """What an HTTP process knows of the parent's job workers: how many are configured and a
    shared counter of how many are alive (the ``pool`` that ``/healthz`` asks)."""

    def __init__(self, n: int, alive: Any) -> None:
        self.n, self._alive = n, alive

    def alive(self) -> int:
        """Number of job workers the parent saw alive at its last look (every 0.5 s)."""
        return int(self._alive.value)


def bind_socket(host: str, port: int) -> socket.socket:
    """A listening TCP socket on ``host``:``port`` (IPv6 when the host is an IPv6 address),
    inheritable by the HTTP processes."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    # proto IPPROTO_TCP, not 0: asyncio sets TCP_NODELAY only on sockets that say they are TCP
    # (without it a small response waits for the client's delayed ACK, some 40 ms)
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError:
        sock.close()
        raise
    sock.listen(2048)
    sock.set_inheritable(True)
    return sock


def _http_main(
    settings_dump: dict[str, Any],
    stop_event: Any,
    parent_pid: int,
    sock: socket.socket,
    log_level: str,
    workers_expected: int,
    workers_alive: Any,
) -> None:
    """Entry point of one HTTP process: the app and a uvicorn server on the parent's socket;
    returns after the parent asks it to stop (or dies), once in-flight requests are done."""
    from service.api.http_server import PhasednaServer, shutdown_hook, uvicorn_config
    from service.app import create_app

    # The parent decides when to stop: a Ctrl-C reaching the whole process group must not end
    # the children before the parent knows (it would restart them).
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    class Server(PhasednaServer):
        @contextlib.contextmanager
        def capture_signals(self) -> Iterator[None]:  # keep SIGINT ignored, SIGTERM default
            yield

    settings = Settings(**settings_dump)
    app = create_app(settings, migrate=False)  # the parent migrated before starting us
    if workers_expected:
        app.state.worker_pool = WorkersSeen(workers_expected, workers_alive)
    server = Server(uvicorn_config(app, settings, log_level), shutdown_hook(app))

    def watch() -> None:
        while not (stop_event.is_set() or os.getppid() != parent_pid):
            time.sleep(0.2)
        server.should_exit = True  # graceful: in-flight requests finish

    threading.Thread(target=watch, name="phasedna-http-stop", daemon=True).start()
    server.run(sockets=[sock])


def serve_processes(
    settings: Settings,
    n: int,
    log_level: str = "info",
    pool: Any | None = None,
    should_stop: Callable[[], bool] = lambda: False,
) -> None:
    """Serve the API from ``n`` processes until ``should_stop()`` (polled every 0.2 s; a plain
    flag a signal handler may set: no lock is taken there); job workers of ``pool`` are
    reported by every process.

    Raises
    ------
    OSError
        If ``settings.host``:``settings.port`` cannot be bound (in use, not an address here).
    """
    import multiprocessing as mp

    from service.jobs.worker import WorkerPool

    sock = bind_socket(settings.host, settings.port)
    alive = mp.get_context("spawn").Value("i", pool.alive() if pool is not None else 0)
    expected = int(pool.n) if pool is not None else 0
    http = WorkerPool(
        settings,
        n,
        target=_http_main,
        name="phasedna-http",
        extra_args=(sock, log_level, expected, alive),
    )
    http.start()
    log.info("serving on http://%s:%d from %d processes", settings.host, settings.port, n)
    try:
        while not should_stop():
            if pool is not None:
                alive.value = pool.alive()
            time.sleep(0.2)
    finally:
        http.stop()
        sock.close()
