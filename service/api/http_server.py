"""The uvicorn server of ``phasedna serve``, with limits on what a connection may hold.

- A request head (request line and headers) must arrive complete within
  ``PHASEDNA_HEADER_TIMEOUT_SECONDS`` of the connection opening, or of the previous response on a
  keep-alive connection; otherwise the connection is closed. uvicorn's own keep-alive timer
  stops at the first byte, so a client trickling an endless head would otherwise hold the
  connection forever.
- An idle keep-alive connection is closed after ``PHASEDNA_KEEP_ALIVE_SECONDS``.
- At most ``PHASEDNA_MAX_CONNECTIONS`` connections or requests are served at once (503 past it).
- A request head is at most :data:`MAX_HEAD_BYTES` (h11's limit: 400 past it).
"""

from __future__ import annotations

import asyncio
from typing import Any

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

__all__ = ["MAX_HEAD_BYTES", "guarded_h11_protocol", "uvicorn_config"]

#: Largest request head (request line and headers), bytes.
MAX_HEAD_BYTES = 16 * 1024


def guarded_h11_protocol(header_timeout: float) -> type[H11Protocol]:
    """An h11 protocol class that closes a connection whose request head is not complete within
    ``header_timeout`` seconds."""

    class HeadTimeoutH11Protocol(H11Protocol):
        _head_timer: asyncio.TimerHandle | None = None

        def _arm_head_timer(self) -> None:
            self._cancel_head_timer()
            self._head_timer = self.loop.call_later(header_timeout, self._head_timed_out)

        def _cancel_head_timer(self) -> None:
            if self._head_timer is not None:
                self._head_timer.cancel()
                self._head_timer = None

        def _head_timed_out(self) -> None:
            self._head_timer = None
            waiting_for_head = self.conn.their_state is h11.IDLE and (
                self.cycle is None or self.cycle.response_complete
            )
            if waiting_for_head and not self.transport.is_closing():
                self.logger.info(
                    "closing a connection that sent no complete request head within %g s",
                    header_timeout,
                )
                self.transport.close()

        def connection_made(self, transport: Any) -> None:  # type: ignore[override]
            super().connection_made(transport)
            self._arm_head_timer()

        def handle_events(self) -> None:
            super().handle_events()
            if self.conn.their_state is not h11.IDLE:
                self._cancel_head_timer()  # a complete head arrived

        def on_response_complete(self) -> None:
            super().on_response_complete()
            if not self.transport.is_closing() and self.conn.their_state is h11.IDLE:
                self._arm_head_timer()

        def connection_lost(self, exc: Exception | None) -> None:
            self._cancel_head_timer()
            super().connection_lost(exc)

    return HeadTimeoutH11Protocol


def uvicorn_config(app: Any, settings: Any, log_level: str = "info") -> Any:
    """The ``uvicorn.Config`` serving ``app`` with the connection limits of ``settings``."""
    import uvicorn

    return uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        log_level=log_level,
        lifespan="on",
        http=guarded_h11_protocol(settings.header_timeout_seconds),
        timeout_keep_alive=max(1, round(settings.keep_alive_seconds)),
        limit_concurrency=settings.max_connections,
        h11_max_incomplete_event_size=MAX_HEAD_BYTES,
    )
