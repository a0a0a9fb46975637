"""Streaming request-size limit for the upload routes (pure ASGI middleware).

The limit is enforced on the bytes actually received, chunk by chunk, so a body is never read past
``limit + one chunk`` whatever the client claims:

- a ``Content-Length`` above the limit is refused with 413 before a single body byte is read;
- every 413 carries ``Connection: close``: the server closes the connection rather than taking in
  the rest of the body;
- otherwise ``receive`` is wrapped and counts; the chunk that passes the limit raises
  :class:`BodyTooLarge` inside the framework's body reader (also for chunked bodies that carry no
  ``Content-Length``), which the error handlers answer with 413 ``too_large``.

Only the routes listed in ``limits`` (method POST) are counted; no other route reads a body.
:class:`CloseUnreadBodyMiddleware` closes the connection after any answer given before the body
was read, so the server never takes in the rest of it.
"""

from __future__ import annotations

from collections.abc import Mapping

from starlette.datastructures import Headers
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.api.errors import ApiError, problem_response


class BodyTooLarge(ApiError):
    """413 ``too_large``: the request body passed the size limit of its route."""

    def __init__(self, path: str, limit: int, received: int, *, declared: bool) -> None:
        how = "declares" if declared else "has at least"
        setting = (
            "PHASEDNA_SEARCH_MAX_BYTES"
            if path.endswith("/search")
            else ("PHASEDNA_MAX_UPLOAD_BYTES")
        )
        super().__init__(
            413,
            "too_large",
            f"the request body {how} {received} bytes, more than the {limit}-byte limit of "
            f"POST {path} (setting {setting}); upload a smaller or decimated mesh",
            headers={"Connection": "close"},  # the rest of the body is never read
        )
        self.limit = limit
        self.received = received


class BodySizeLimitMiddleware:
    """Refuse POST bodies above a per-path byte limit while they stream in.

    Parameters
    ----------
    app : ASGI app
        The wrapped application.
    limits : mapping of str to int
        Request path (exact, e.g. ``"/v1/meshes"``) -> largest accepted body, bytes.
    """

    def __init__(self, app: ASGIApp, limits: Mapping[str, int]) -> None:
        self.app = app
        self.limits = dict(limits)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope.get("method") != "POST":
            await self.app(scope, receive, send)
            return
        path = scope.get("path", "")
        limit = self.limits.get(path)
        if limit is None:
            await self.app(scope, receive, send)
            return

        declared = _content_length(scope)
        if declared is not None and declared > limit:
            error = BodyTooLarge(path, limit, declared, declared=True)
            await problem_response(
                error.status, error.code, error.message, instance=path, headers=error.headers
            )(scope, receive, send)
            return

        received = 0
        response_started = False

        async def counting_receive() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    raise BodyTooLarge(path, limit, received, declared=False)
            return message

        async def tracking_send(message: Message) -> None:
            nonlocal response_started
            if message["type"] == "http.response.start":
                response_started = True
            await send(message)

        try:
            await self.app(scope, counting_receive, tracking_send)
        except BodyTooLarge as error:
            # Normally the app's error handler answers; this is the fallback for a reader that let
            # the error escape before any response was started.
            if response_started:
                raise
            await problem_response(
                error.status, error.code, error.message, instance=path, headers=error.headers
            )(scope, receive, send)


def _content_length(scope: Scope) -> int | None:
    value = Headers(scope=scope).get("content-length")
    if value is None:
        return None
    try:
        length = int(value)
    except ValueError:
        return None
    return length if length >= 0 else None


class CloseUnreadBodyMiddleware:
    """Close the connection after an answer given before the request body was read.

    A route that answers without reading the body (a 404 on an unrouted path, a 415, an early
    401) would leave the server to take in the rest of it, however large, to keep the connection
    alive. This adds ``Connection: close`` to such an answer instead, so the client knows the
    connection ends with it and the server never reads the rest.
    """

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        headers = Headers(scope=scope) if scope["type"] == "http" else None
        if headers is None or not _has_body(headers):
            await self.app(scope, receive, send)
            return
        finished = False

        async def tracking_receive() -> Message:
            nonlocal finished
            message = await receive()
            if message["type"] != "http.request" or not message.get("more_body", False):
                finished = True
            return message

        async def closing_send(message: Message) -> None:
            if message["type"] == "http.response.start" and not finished:
                present = [k.lower() for k, _ in message.get("headers", [])]
                if b"connection" not in present:
                    message = {
                        **message,
                        "headers": [*message.get("headers", []), (b"connection", b"close")],
                    }
            await send(message)

        await self.app(scope, tracking_receive, closing_send)


def _has_body(headers: Headers) -> bool:
    if "transfer-encoding" in headers:
        return True
    length = headers.get("content-length")
    return length is not None and length.strip() not in ("", "0")
