"""Declarations of error responses for the ``responses=`` of the routes (so openapi.yaml lists
every status a route can answer)."""

from __future__ import annotations

from typing import Any

from service.api.schemas import Problem

_DESCRIPTIONS = {
    400: "The request body could not be parsed (code bad_request).",
    401: "API key missing or wrong (code unauthorized).",
    404: "No such mesh or job; also for a malformed id (code not_found).",
    409: "The descriptors are not computed yet, or their computation failed (code not_ready).",
    413: "Body or mesh above the limits (code too_large).",
    415: "Not a supported mesh format (unsupported_format) or the body is not multipart/form-data "
    "(unsupported_media_type).",
    422: "Invalid parameters (invalid_request) or a mesh that is not a valid surface "
    "(invalid_mesh, non_manifold, degenerate_faces, empty_mesh, ...) or whose descriptor "
    "cannot be computed (compute_failed, too_few_nodes, bad_line_structure).",
    429: "Every upload parsing slot stayed busy (too_many_uploads); retry after the seconds of "
    "the Retry-After header.",
    503: "Every query computation slot is busy (busy) or the database is unreachable or cannot "
    "be written (unavailable); retry later.",
    500: "The computing process crashed or was killed while computing (worker_crashed); a "
    "retry may succeed.",
    504: "The computation took longer than its time limit and was stopped (compute_timeout).",
    507: "The computation ran out of memory (out_of_memory).",
}


def problems(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """``responses=`` entries declaring :class:`Problem` bodies for ``statuses``."""
    return {s: {"model": Problem, "description": _DESCRIPTIONS[s]} for s in statuses}
