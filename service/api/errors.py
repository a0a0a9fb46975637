"""Structured HTTP errors: every error the API returns is ``application/problem+json``.

One exception type, :class:`ApiError`, carries a stable machine-readable ``code`` (clients branch on
the code, never on the text), an HTTP status and a message a person understands. Handlers installed
by :func:`install_error_handlers` map every other failure onto the same body, the
:class:`service.api.schemas.Problem` model (RFC 9457 fields plus ``code`` and ``errors``):

- :class:`ApiError`, ``service.ingest.loader.MeshLoadError`` and ``service.store.storage.StorageError`` ->
  their own status and code;
- request validation (query, path, form fields) -> 422 ``invalid_request`` with the offending
  fields;
- routing errors (unknown path 404 ``not_found``, wrong method 405 ``method_not_allowed``, a body
  that cannot be parsed 400 ``bad_request``);
- a database failure (``OperationalError``: read-only file, full disk, lock held too long, server
  gone) -> 503 ``unavailable`` with ``Retry-After``;
- anything unexpected -> 500 ``internal_error`` (logged with its traceback, never echoed back).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from http import HTTPStatus
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from service.error_codes import ERRORS

logger = logging.getLogger("phasedna.api")

PROBLEM_MEDIA_TYPE = "application/problem+json"

#: Every stable code with its HTTP status, from the one table :mod:`service.error_codes`.
ERROR_CODES: dict[str, int] = {e.code: e.status for e in ERRORS.values()}

_CODE_BY_HTTP_STATUS = {
    400: "bad_request",
    401: "unauthorized",
    404: "not_found",
    405: "method_not_allowed",
    413: "too_large",
    415: "unsupported_media_type",
    422: "invalid_request",
}


class ApiError(StarletteHTTPException):
    """An error answered as ``application/problem+json`` with a stable ``code``.

    Parameters
    ----------
    status : int
        HTTP status code (4xx for the client's fault, 5xx for ours).
    code : str
        Stable machine-readable code, e.g. ``"not_found"``; see :data:`ERROR_CODES`.
    message : str
        Human-readable explanation naming the problem, the offending value and the fix.
    headers : mapping, optional
        Extra response headers (e.g. ``WWW-Authenticate`` for 401).
    errors : sequence of mapping, optional
        ``{"loc", "msg", "type"}`` entries naming the offending fields (as for validation errors).

    Notes
    -----
    It subclasses Starlette's ``HTTPException`` so that an ``ApiError`` raised while the framework
    reads the request body (the streaming size limit) passes through unchanged instead of being
    wrapped into a generic 400.
    """

    def __init__(
        self,
        status: int,
        code: str,
        message: str,
        *,
        headers: Mapping[str, str] | None = None,
        errors: Sequence[Mapping[str, Any]] = (),
    ) -> None:
        super().__init__(status_code=status, detail=message, headers=dict(headers or {}))
        self.status = status
        self.code = code
        self.message = message
        self.errors = [dict(e) for e in errors]

    def __str__(self) -> str:
        return f"{self.status} {self.code}: {self.message}"


def problem_body(
    status: int,
    code: str,
    detail: str,
    *,
    instance: str | None = None,
    errors: Sequence[Mapping[str, Any]] = (),
) -> dict[str, Any]:
    """The JSON body of a problem response (fields of :class:`service.api.schemas.Problem`)."""
    try:
        title = HTTPStatus(status).phrase
    except ValueError:
        title = "Error"
    return {
        "type": "about:blank",
        "title": title,
        "status": int(status),
        "code": code,
        "detail": detail,
        "instance": instance,
        "errors": [dict(e) for e in errors],
    }


def problem_response(
    status: int,
    code: str,
    detail: str,
    *,
    instance: str | None = None,
    errors: Sequence[Mapping[str, Any]] = (),
    headers: Mapping[str, str] | None = None,
) -> JSONResponse:
    """A ``JSONResponse`` with media type ``application/problem+json``."""
    return JSONResponse(
        problem_body(status, code, detail, instance=instance, errors=errors),
        status_code=status,
        media_type=PROBLEM_MEDIA_TYPE,
        headers=dict(headers or {}),
    )


def _location(loc: Sequence[Any]) -> str:
    parts = [str(p) for p in loc]
    where = {
        "query": "query parameter",
        "path": "path parameter",
        "body": "form field",
        "header": "header",
        "cookie": "cookie",
    }
    if parts and parts[0] in where and len(parts) > 1:
        return f"{where[parts[0]]} '{'.'.join(parts[1:])}'"
    return "'" + ".".join(parts) + "'" if parts else "request"


def validation_issues(exc: RequestValidationError) -> list[dict[str, Any]]:
    """Flatten pydantic/FastAPI validation errors to ``{"loc", "msg", "type"}`` dicts."""
    issues = []
    for err in exc.errors():
        loc = [p if isinstance(p, int) else str(p) for p in err.get("loc", ())]
        issues.append(
            {
                "loc": loc,
                "msg": str(err.get("msg", "invalid value")),
                "type": str(err.get("type", "value_error")),
            }
        )
    return issues


async def _api_error_handler(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, ApiError)
    return problem_response(
        exc.status,
        exc.code,
        exc.message,
        instance=request.url.path,
        errors=exc.errors,
        headers=exc.headers,
    )


async def _coded_error_handler(request: Request, exc: Exception) -> JSONResponse:
    # MeshLoadError and StorageError both carry (code, message, status).
    code = str(getattr(exc, "code", "invalid_request"))
    status = int(getattr(exc, "status", ERROR_CODES.get(code, 422)))
    message = str(getattr(exc, "message", None) or exc)
    return problem_response(status, code, message, instance=request.url.path)


async def _validation_error_handler(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    issues = validation_issues(exc)
    if issues:
        first = issues[0]
        detail = f"{_location(first['loc'])}: {first['msg']}"
        if len(issues) > 1:
            detail += f" (and {len(issues) - 1} more problem(s), see 'errors')"
    else:
        detail = "the request is invalid"
    return problem_response(
        422, "invalid_request", detail, instance=request.url.path, errors=issues
    )


async def _http_error_handler(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    status = exc.status_code
    code = _CODE_BY_HTTP_STATUS.get(status, "http_error")
    headers = dict(exc.headers or {})
    if status == 404:
        detail = f"no resource at {request.url.path}; see /docs for the available routes"
    elif status == 405:
        allowed = _allowed_methods(request) or headers.get("allow", "")
        headers["allow"] = allowed
        detail = f"method {request.method} is not allowed on {request.url.path}; allowed: {allowed}"
    else:
        detail = str(exc.detail)
    return problem_response(status, code, detail, instance=request.url.path, headers=headers)


def _allowed_methods(request: Request) -> str:
    """Every method routed for this path (the router itself reports only its first match)."""
    table = getattr(request.app.state, "route_methods", ())
    methods = {m for regex, ms in table if regex.match(request.url.path) for m in ms}
    return ", ".join(sorted(methods))


async def _database_error_handler(request: Request, exc: Exception) -> JSONResponse:
    from service.api.health import describe_failure

    logger.error(
        "database failure on %s %s: %s", request.method, request.url.path, describe_failure(exc)
    )
    return problem_response(
        503,
        "unavailable",
        f"the database failed ({describe_failure(exc)}); nothing was stored; "
        "retry later, and see GET /healthz",
        instance=request.url.path,
        headers={"Retry-After": "5"},
    )


async def _unexpected_error_handler(request: Request, exc: Exception) -> JSONResponse:
    logger.exception("unhandled error on %s %s", request.method, request.url.path)
    return problem_response(
        500,
        "internal_error",
        "the server failed to handle this request; the error was logged",
        instance=request.url.path,
    )


def install_error_handlers(app: FastAPI) -> None:
    """Register the problem+json handlers on ``app`` (see the module docstring)."""
    from sqlalchemy.exc import InterfaceError, OperationalError

    from service.ingest.loader import MeshLoadError
    from service.store.storage import StorageError

    app.add_exception_handler(ApiError, _api_error_handler)
    app.add_exception_handler(MeshLoadError, _coded_error_handler)
    app.add_exception_handler(StorageError, _coded_error_handler)
    # database failures (read-only file, full disk, lock held too long, server gone) are 503
    app.add_exception_handler(OperationalError, _database_error_handler)
    app.add_exception_handler(InterfaceError, _database_error_handler)
    app.add_exception_handler(RequestValidationError, _validation_error_handler)
    app.add_exception_handler(StarletteHTTPException, _http_error_handler)
    app.add_exception_handler(Exception, _unexpected_error_handler)
