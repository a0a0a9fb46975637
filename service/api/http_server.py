"""The uvicorn server of ``phasedna serve``, with limits on what a connection may hold.

- A request head (request line and headers) must arrive complete within
  ``PHASEDNA_HEADER_TIMEOUT_SECONDS`` of the connection opening, or of the previous response on a
  keep-alive connection; otherwise the connection is closed. uvicorn's own keep-alive timer
  stops at the first byte, so a client trickling an endless head would otherwise hold the
  connection forever.
- A request head is at most :data:`MAX_HEAD_BYTES`, however it arrives (in one read or many):
  400 ``bad_request`` past it.
- A request body must arrive complete within ``PHASEDNA_BODY_TIMEOUT_SECONDS`` of its head
  (the time the server itself holds reading paused aside): 408 ``request_timeout`` (or a close,
  once the answer has started) past it, so a body sent at one byte a second does not hold the
  connection.
- One client address holds at most ``PHASEDNA_MAX_CONNECTIONS_PER_PEER`` connections: one more
  is answered 503 ``too_many_connections`` and closed at once, so a client that floods the
  server with idle connections is refused alone.
- At most ``PHASEDNA_MAX_CONNECTIONS`` connections or requests are served at once (503 past it).
- An answer sent before the request body is in (a 401 from the head, a 404) closes the
  connection instead of reading the rest of the body.
- An idle keep-alive connection is closed after ``PHASEDNA_KEEP_ALIVE_SECONDS``.

:class:`PhasednaServer` runs the app's ``on_shutdown`` hook as soon as a shutdown begins (before
uvicorn waits for in-flight requests), which is how queued renders are cancelled on SIGTERM.
"""

from __future__ import annotations

import asyncio
import json
import logging
import re
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import h11
import uvicorn
from uvicorn.protocols.http.h11_impl import H11Protocol

if TYPE_CHECKING:
    from fastapi import FastAPI

    from service.settings import Settings

__all__ = [
    "MAX_HEAD_BYTES",
    "ConnectionLimits",
    "GuardedH11Protocol",
    "HeadMeter",
    "PhasednaServer",
    "guarded_h11_protocol",
    "raw_problem",
    "shutdown_hook",
    "uvicorn_config",
]

#: Largest request head (request line and headers), bytes.
MAX_HEAD_BYTES = 16 * 1024

_HEAD_END = re.compile(rb"\r?\n\r?\n")
_REASONS = {400: "Bad Request", 408: "Request Timeout", 503: "Service Unavailable"}


def raw_problem(
    status: int, code: str, detail: str, headers: dict[str, str] | None = None
) -> bytes:
    """A complete ``application/problem+json`` HTTP/1.1 response that closes the connection, as
    bytes (for answers the protocol writes itself, outside any request cycle)."""
    body = json.dumps(
        {
            "type": "about:blank",
            "title": _REASONS[status],
            "status": status,
            "code": code,
            "detail": detail,
            "errors": [],
        },
        separators=(",", ":"),
    ).encode()
    lines = [
        f"HTTP/1.1 {status} {_REASONS[status]}",
        "content-type: application/problem+json",
        f"content-length: {len(body)}",
        "connection: close",
        *(f"{k}: {v}" for k, v in (headers or {}).items()),
    ]
    return ("\r\n".join(lines) + "\r\n\r\n").encode() + body


@dataclass(frozen=True)
class ConnectionLimits:
    """The limits one server's connections are held to: ``header_timeout`` and ``body_timeout``
    seconds, at most ``per_peer`` connections per client address (None: no cap)."""

    header_timeout: float
    body_timeout: float = 60.0
    per_peer: int | None = None


def too_many_connections_answer(per_peer: int) -> bytes:
    """The 503 to a client address that holds ``per_peer`` connections already."""
    return raw_problem(
        503,
        "too_many_connections",
        f"this client holds {per_peer} connections to the server already "
        "(setting PHASEDNA_MAX_CONNECTIONS_PER_PEER); reuse or close them",
        {"Retry-After": "1"},
    )


def head_too_large_answer() -> bytes:
    """The 400 to a request head longer than :data:`MAX_HEAD_BYTES`."""
    return raw_problem(
        400,
        "bad_request",
        f"the request head (request line and headers) is longer than {MAX_HEAD_BYTES} bytes",
    )


def body_timeout_answer(body_timeout: float) -> bytes:
    """The 408 to a request whose body did not arrive within ``body_timeout`` seconds."""
    return raw_problem(
        408,
        "request_timeout",
        f"the request body did not arrive within {body_timeout:g} s of its head "
        "(setting PHASEDNA_BODY_TIMEOUT_SECONDS); send it faster or smaller",
    )


def cancel(timer: asyncio.TimerHandle | None) -> None:
    """Cancel ``timer`` if it is set."""
    if timer is not None:
        timer.cancel()


class HeadMeter:
    """How much of a request head has arrived, however it is split across reads: the bytes
    counted so far and the last three (a head's end, ``\\r\\n\\r\\n``, may straddle two reads)."""

    def __init__(self) -> None:
        self.seen = 0
        self.tail = b""

    def too_large(self, data: bytes) -> bool:
        """Count ``data`` (bytes read while a head is expected): True once the head passes
        :data:`MAX_HEAD_BYTES`; a complete head starts the count again."""
        joined = self.tail + data
        end = _HEAD_END.search(joined)
        size = self.seen + (end.end() - len(self.tail) if end else len(data))
        if size > MAX_HEAD_BYTES:
            return True
        if end:
            self.seen, self.tail = 0, b""
        else:
            self.seen, self.tail = size, joined[-3:]
        return False


class GuardedH11Protocol(H11Protocol):
    """uvicorn's h11 protocol held to the limits of the module docstring; a server uses a
    subclass made by :func:`guarded_h11_protocol`, which sets ``limits`` and its own ``peers``
    (open connections per client address)."""

    limits: ClassVar[ConnectionLimits] = ConnectionLimits(10.0)
    peers: ClassVar[Counter[str]] = Counter()
    _head_timer: asyncio.TimerHandle | None = None
    _body_timer: asyncio.TimerHandle | None = None
    _peer: str | None = None
    _head: HeadMeter | None = None

    # -- the head timer ----------------------------------------------------------------------
    def _arm_head_timer(self) -> None:
        self._cancel_head_timer()
        self._head_timer = self.loop.call_later(self.limits.header_timeout, self._head_timed_out)

    def _cancel_head_timer(self) -> None:
        cancel(self._head_timer)
        self._head_timer = None

    def _head_timed_out(self) -> None:
        self._head_timer = None
        waiting_for_head = self.conn.their_state is h11.IDLE and (
            self.cycle is None or self.cycle.response_complete
        )
        if waiting_for_head and not self.transport.is_closing():
            self.logger.info(
                "closing a connection that sent no complete request head within %g s",
                self.limits.header_timeout,
            )
            self.transport.close()

    # -- the body timer ----------------------------------------------------------------------
    def _arm_body_timer(self) -> None:
        if self._body_timer is None and not self.transport.is_closing():
            self._body_timer = self.loop.call_later(self.limits.body_timeout, self._body_timed_out)

    def _cancel_body_timer(self) -> None:
        cancel(self._body_timer)
        self._body_timer = None

    def _body_timed_out(self) -> None:
        self._body_timer = None
        if self.conn.their_state is not h11.SEND_BODY or self.transport.is_closing():
            return
        if self.flow is not None and self.flow.read_paused:
            # the server stopped reading (the app has not taken the body yet): not the
            # client's delay; look again shortly
            self._body_timer = self.loop.call_later(0.5, self._body_timed_out)
            return
        self.logger.info(
            "closing a request whose body did not arrive within %g s", self.limits.body_timeout
        )
        cycle = self.cycle
        if cycle is not None and not cycle.response_started:
            self.transport.write(body_timeout_answer(self.limits.body_timeout))
        if cycle is not None:  # the app's reads end, its answer goes nowhere
            cycle.response_started = cycle.response_complete = cycle.disconnected = True
            cycle.message_event.set()
        self.transport.close()

    # -- the head size, however it arrives ---------------------------------------------------
    def _head_too_large(self, data: bytes) -> bool:
        if self.conn.their_state not in (h11.IDLE, h11.DONE):  # DONE: the next head
            return False
        if self._head is None:
            self._head = HeadMeter()
        return self._head.too_large(data)

    # -- connections per client address -------------------------------------------------------
    def _admit_peer(self, transport: Any) -> bool:
        """Count this connection for its client address, or answer 503 and close it when the
        address holds ``limits.per_peer`` already (False)."""
        peer = self.client[0] if self.client else None
        per_peer = self.limits.per_peer
        if per_peer is not None and peer is not None and self.peers[peer] >= per_peer:
            self.logger.info("refusing a connection of %s: it holds %d already", peer, per_peer)
            transport.write(too_many_connections_answer(per_peer))
            transport.close()
            return False
        if peer is not None:
            self.peers[peer] += 1
            self._peer = peer
        return True

    def _release_peer(self) -> None:
        if self._peer is not None:
            self.peers[self._peer] -= 1
            if self.peers[self._peer] <= 0:
                del self.peers[self._peer]
            self._peer = None

    # -- uvicorn's protocol ------------------------------------------------------------------
    def connection_made(self, transport: Any) -> None:  # type: ignore[override]
        super().connection_made(transport)
        if self._admit_peer(transport):
            self._arm_head_timer()

    def data_received(self, data: bytes) -> None:
        if self._head_too_large(data):
            self._cancel_head_timer()
            self.transport.write(head_too_large_answer())
            self.transport.close()
            return
        super().data_received(data)

    def handle_events(self) -> None:
        super().handle_events()
        state = self.conn.their_state
        if state is not h11.IDLE:
            self._cancel_head_timer()  # a complete head arrived
        if state is h11.SEND_BODY:
            self._arm_body_timer()
        else:
            self._cancel_body_timer()

    def on_response_complete(self) -> None:
        if self.conn.their_state is h11.SEND_BODY and not self.transport.is_closing():
            # answered before the body is in: close rather than read the rest of it
            self._cancel_body_timer()
            self.transport.close()
            return
        super().on_response_complete()
        if not self.transport.is_closing() and self.conn.their_state is h11.IDLE:
            self._arm_head_timer()

    def connection_lost(self, exc: Exception | None) -> None:
        self._cancel_head_timer()
        self._cancel_body_timer()
        self._release_peer()
        super().connection_lost(exc)


def guarded_h11_protocol(
    header_timeout: float, body_timeout: float = 60.0, per_peer: int | None = None
) -> type[H11Protocol]:
    """A :class:`GuardedH11Protocol` class for one server: ``header_timeout`` and
    ``body_timeout`` seconds, at most ``per_peer`` connections per client address (None: no
    cap), counted across the server's connections."""
    limits = ConnectionLimits(header_timeout, body_timeout, per_peer)
    return type("GuardedH11Protocol", (GuardedH11Protocol,), {"limits": limits, "peers": Counter()})


class PhasednaServer(uvicorn.Server):
    """A uvicorn server that calls ``on_shutdown()`` when its shutdown begins, before it waits
    for in-flight requests (queued renders are cancelled there)."""

    def __init__(
        self, config: uvicorn.Config, on_shutdown: Callable[[], None] | None = None
    ) -> None:
        super().__init__(config)
        self.on_shutdown = on_shutdown

    async def shutdown(self, sockets: Any = None) -> None:
        if self.on_shutdown is not None:
            try:
                self.on_shutdown()
            except Exception:  # noqa: BLE001 - the shutdown itself must go on
                logging.getLogger("uvicorn.error").exception("the shutdown hook failed")
        await super().shutdown(sockets=sockets)


def uvicorn_config(app: FastAPI, settings: Settings, log_level: str = "info") -> uvicorn.Config:
    """The ``uvicorn.Config`` serving ``app`` with the connection limits of ``settings``."""
    return uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        log_level=log_level,
        lifespan="on",
        http=guarded_h11_protocol(
            settings.header_timeout_seconds,
            settings.body_timeout_seconds,
            settings.max_connections_per_peer,
        ),
        timeout_keep_alive=max(1, round(settings.keep_alive_seconds)),
        limit_concurrency=settings.max_connections,
        h11_max_incomplete_event_size=MAX_HEAD_BYTES,
    )


def shutdown_hook(app: FastAPI) -> Callable[[], None]:
    """What :class:`PhasednaServer` calls for ``app`` when a shutdown begins: cancel its renders."""

    def hook() -> None:
        renders = getattr(app.state, "renders", None)
        if renders is not None:
            renders.shutdown()

    return hook
