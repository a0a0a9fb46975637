"""Authentication from the request head (pure ASGI middleware).

With ``PHASEDNA_API_KEY`` set, every POST (routed or not: ``POST /nonexistent`` too) and every
PUT, PATCH or DELETE that a route of the app serves, without the right
``Authorization: Bearer <key>``, is answered 401 before a single body byte is read, with
``Connection: close``: the server closes the connection instead of taking in the rest of an
unauthenticated body. Other unrouted writes are answered 404 / 405 by the app, and the server
closes the connection rather than read their bodies (:mod:`service.api.http_server`). The
routes keep their own dependency (:func:`service.api.deps.require_write_access`), which
applies the same rule.
"""

from __future__ import annotations

from starlette.datastructures import Headers
from starlette.types import ASGIApp, Receive, Scope, Send

from service.api.errors import problem_response

WRITE_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})

#: Header that makes the server close the connection after an early answer.
CLOSE = {"Connection": "close"}


class WriteAuthMiddleware:
    """Refuse unauthenticated writes from the headers alone.

    Parameters
    ----------
    app : ASGI app
        The wrapped application.
    api_key : str or None
        The key; None lets every request through.
    """

    def __init__(self, app: ASGIApp, api_key: str | None) -> None:
        self.app = app
        self.api_key = api_key

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if (
            self.api_key is None
            or scope["type"] != "http"
            or scope.get("method") not in WRITE_METHODS
            or (scope.get("method") != "POST" and not _is_routed(scope))
        ):
            await self.app(scope, receive, send)
            return
        from service.api.deps import write_access_error

        error = write_access_error(self.api_key, Headers(scope=scope).get("authorization"))
        if error is None:
            await self.app(scope, receive, send)
            return
        await problem_response(
            error.status,
            error.code,
            error.message,
            instance=scope.get("path"),
            headers={**(error.headers or {}), **CLOSE},
        )(scope, receive, send)


def _is_routed(scope: Scope) -> bool:
    """True when a route of the app serves this method on this path (otherwise the app answers
    404 or 405, which need no key)."""
    app = scope.get("app")
    table = getattr(getattr(app, "state", None), "route_methods", None)
    if table is None:
        return True
    path, method = scope.get("path", ""), scope.get("method")
    return any(method in methods and regex.match(path) for regex, methods in table)
