"""Admission of picture renders to their child processes, on the event loop.

A render waits for a slot as an ``asyncio`` future, never in a request thread, so any number of
queued renders leave the server's threads to uploads, searches and ``/healthz``. The
:class:`RenderScheduler`

- runs at most ``slots`` renders per lane at once (a lane for the quick renders, one for the
  heavy ones), each in a killable child process (:class:`service.jobs.child.ChildProcess`)
  driven from a thread of its own small pool;
- keeps at most ``queue`` renders waiting per lane: one more is :class:`RenderRefused`
  (429 with ``Retry-After``);
- gives each client at most ``share`` renders waiting or running, and gives a free slot to the
  waiting client served least recently, so one client's burst neither fills the queue for
  others nor runs ahead of them;
- computes identical concurrent requests once: a request whose key is being rendered awaits
  that render's result (:attr:`RenderScheduler.computed` counts the computations);
- on :meth:`shutdown` refuses what waits and aborts what runs (the child is killed within a
  quarter of a second): :class:`RenderShutdown`.

>>> s = RenderScheduler({"quick": 1, "heavy": 1}, queue=4, share=2, timeout_seconds=30)
>>> s.waiting("heavy"), s.computed
(0, 0)
"""

from __future__ import annotations

import asyncio
import functools
import math
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable, Hashable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

from service.jobs.child import ChildAborted, ChildCrashed, ChildProcess, ChildStartError

__all__ = ["RenderRefused", "RenderScheduler", "RenderShutdown"]


class RenderRefused(Exception):
    """The lane's queue, or the client's share, is full: retry after ``retry_after`` seconds."""

    def __init__(self, message: str, retry_after: int) -> None:
        super().__init__(message)
        self.message = message
        self.retry_after = retry_after


class RenderShutdown(Exception):
    """The server is stopping: the render was refused or aborted."""


@dataclass
class _Entry:
    lane: str
    key: Hashable
    client: str
    fn: Callable[..., Any]
    prepare: Callable[[], tuple[Any, ...]]
    future: asyncio.Future[Any]
    queued_at: float = field(default_factory=time.monotonic)


class _Lane:
    """One lane: its slots, the waiting renders per client, whose turn it is, idle children."""

    def __init__(self, slots: int) -> None:
        self.slots = slots
        self.running = 0
        self.waiting: OrderedDict[str, deque[_Entry]] = OrderedDict()
        self.n_waiting = 0
        self.idle: list[ChildProcess] = []
        self.seconds = 1.0  # moving average of one render, for Retry-After
        self._served: dict[str, int] = {}  # client -> when it last got a slot (a counter)
        self._turn = 0

    def push(self, entry: _Entry) -> None:
        self.waiting.setdefault(entry.client, deque()).append(entry)
        self.n_waiting += 1

    def pop(self) -> _Entry | None:
        """The first waiting render of the client served least recently (never served first;
        among equals, the one waiting longest)."""
        if not self.waiting:
            return None
        client = min(
            self.waiting,
            key=lambda c: (self._served.get(c, -1), self.waiting[c][0].queued_at),
        )
        entries = self.waiting[client]
        entry = entries.popleft()
        self.n_waiting -= 1
        if not entries:
            del self.waiting[client]
        self._turn += 1
        self._served[client] = self._turn
        if len(self._served) > 1024:  # only the waiting clients' turns matter
            self._served = {c: t for c, t in self._served.items() if c in self.waiting}
        return entry


def _retrieve(future: asyncio.Future[Any]) -> None:
    """Mark a render's exception as seen: its waiters may all have gone (no warning then)."""
    if not future.cancelled():
        future.exception()


class RenderScheduler:
    """Bounded, fair, coalescing admission of renders to child processes (see the module).

    Parameters
    ----------
    lanes : mapping of str to int
        Lane name -> renders it runs at once.
    queue : int
        Renders waiting per lane before one more is refused.
    share : int
        Renders one client may have waiting or running, all lanes together.
    timeout_seconds : float
        Wall-clock limit of one render (its child's start included), seconds.
    """

    def __init__(
        self, lanes: dict[str, int], *, queue: int, share: int, timeout_seconds: float
    ) -> None:
        self.lanes = {name: _Lane(int(slots)) for name, slots in lanes.items()}
        self.queue = int(queue)
        self.share = int(share)
        self.timeout_seconds = float(timeout_seconds)
        #: Renders computed (coalesced requests are not counted again).
        self.computed = 0
        self._inflight: dict[Hashable, asyncio.Future[Any]] = {}
        self._per_client: dict[str, int] = {}
        self._closing = threading.Event()
        self._executor: ThreadPoolExecutor | None = None
        self._lock = threading.Lock()  # the lanes' idle children, touched from render threads

    # -- what a request calls ----------------------------------------------------------------
    async def run(
        self,
        lane: str,
        key: Hashable,
        client: str,
        fn: Callable[..., Any],
        prepare: Callable[[], tuple[Any, ...]],
    ) -> tuple[Any, bool]:
        """``fn(*prepare())`` in a child of ``lane`` once a slot is free, or the result of a
        render of the same ``key`` already under way: ``(result, shared)``, ``shared`` True for
        the latter. ``prepare`` runs in the render thread when the slot is taken (so that a
        waiting render holds no input, e.g. mesh bytes, in memory).

        Raises
        ------
        RenderRefused, RenderShutdown
            Refused at admission; or the child runner's exceptions
            (:class:`service.jobs.child.ChildFailed`, ``ChildTimeout``, ``ChildCrashed``).
        """
        if self._closing.is_set():
            raise RenderShutdown("the server is stopping")
        shared = self._inflight.get(key)
        if shared is not None:
            return await asyncio.shield(shared), True
        state = self.lanes[lane]
        held = self._per_client.get(client, 0)
        if held >= self.share:
            raise RenderRefused(
                f"this client has {held} renders waiting or running, its share of the render "
                f"slots (setting PHASEDNA_RENDER_CLIENT_SHARE={self.share}); wait for them",
                self._retry_after(state),
            )
        if state.n_waiting >= self.queue:
            raise RenderRefused(
                f"{state.n_waiting} renders are waiting for the {lane} render slots, the "
                f"queue's limit (setting PHASEDNA_RENDER_QUEUE={self.queue}); retry later",
                self._retry_after(state),
            )
        loop = asyncio.get_running_loop()
        entry = _Entry(lane, key, client, fn, prepare, loop.create_future())
        self._inflight[key] = entry.future
        self._per_client[client] = held + 1
        entry.future.add_done_callback(lambda _f: self._finished(entry))
        entry.future.add_done_callback(_retrieve)
        state.push(entry)
        self._dispatch(state)
        return await asyncio.shield(entry.future), False

    def pending(self, key: Hashable) -> bool:
        """A render of ``key`` is waiting or running."""
        return key in self._inflight

    def shutdown(self) -> None:
        """Refuse every waiting render and abort the running ones (:class:`RenderShutdown`);
        new renders are refused. Call on the event loop."""
        self._closing.set()
        for state in self.lanes.values():
            while (entry := state.pop()) is not None:
                if not entry.future.done():
                    entry.future.set_exception(RenderShutdown("the server is stopping"))

    def close(self) -> None:
        """Stop the idle children and the render threads (after :meth:`shutdown`)."""
        self._closing.set()
        with self._lock:
            idle = [child for state in self.lanes.values() for child in state.idle]
            for state in self.lanes.values():
                state.idle.clear()
        for child in idle:
            child.close()
        if self._executor is not None:
            self._executor.shutdown(wait=False, cancel_futures=True)

    def waiting(self, lane: str) -> int:
        """Renders waiting in ``lane``."""
        return self.lanes[lane].n_waiting

    # -- inside ------------------------------------------------------------------------------
    def _retry_after(self, state: _Lane) -> int:
        ahead = state.n_waiting + state.running + 1
        return max(1, math.ceil(state.seconds * ahead / state.slots))

    def _finished(self, entry: _Entry) -> None:
        if self._inflight.get(entry.key) is entry.future:
            del self._inflight[entry.key]
        left = self._per_client.get(entry.client, 1) - 1
        if left > 0:
            self._per_client[entry.client] = left
        else:
            self._per_client.pop(entry.client, None)

    def _dispatch(self, state: _Lane) -> None:
        loop = asyncio.get_running_loop()
        while state.running < state.slots and not self._closing.is_set():
            entry = state.pop()
            if entry is None:
                return
            if entry.future.done():
                continue
            state.running += 1
            self.computed += 1
            if self._executor is None:
                total = sum(lane.slots for lane in self.lanes.values())
                self._executor = ThreadPoolExecutor(total, thread_name_prefix="phasedna-render")
            work = loop.run_in_executor(self._executor, self._compute, state, entry)
            work.add_done_callback(functools.partial(self._settle, state, entry))

    def _settle(self, state: _Lane, entry: _Entry, done: asyncio.Future[Any]) -> None:
        state.running -= 1
        if not entry.future.done():
            if done.cancelled():
                entry.future.set_exception(RenderShutdown("the server is stopping"))
            elif done.exception() is not None:
                entry.future.set_exception(done.exception())  # type: ignore[arg-type]
            else:
                entry.future.set_result(done.result())
        self._dispatch(state)

    def _compute(self, state: _Lane, entry: _Entry) -> Any:
        """In a render thread: the call in an idle (or new) child of the lane."""
        with self._lock:
            child = state.idle.pop() if state.idle else None
        if child is None:
            child = ChildProcess(name="phasedna-render")
        started = time.monotonic()
        try:
            if self._closing.is_set():
                raise RenderShutdown("the server is stopping")
            args = entry.prepare()
            return child.call(
                entry.fn,
                *args,
                timeout=self.timeout_seconds,
                tick=lambda: not self._closing.is_set(),
            )
        except ChildAborted:
            raise RenderShutdown("the server is stopping; the render was stopped") from None
        except ChildStartError as exc:
            raise ChildCrashed(exc.exitcode) from exc
        finally:
            state.seconds = 0.7 * state.seconds + 0.3 * (time.monotonic() - started)
            if child.alive and not self._closing.is_set():
                with self._lock:
                    state.idle.append(child)
            else:
                child.close()
