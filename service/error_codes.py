"""The one table of error codes: code -> HTTP status, whether a retry can help, what it means.

The loader (:class:`service.ingest.loader.MeshLoadError`), the one exception -> code mapping
(:func:`service.jobs.outcome.classify`), the job queue (:data:`service.jobs.queue.PERMANENT_ERRORS`),
batch indexing and the API (:data:`service.api.errors.ERROR_CODES`) all read this table, so one
failure has one code and one HTTP status everywhere: a mesh the solver cannot describe is
``compute_failed`` in a job, in a batch index and in a search alike, a crashed computing process
``worker_crashed`` and a computation past its time limit ``compute_timeout``.

Retry policy: a failure that the same input would produce again (bad mesh, solver failure, out
of memory inside the computation) fails its job at once; only a crash or kill of the computing
process (``worker_crashed``) and a timeout are retried, up to the configured number of attempts.

An *alias* is a former code kept in the table (with the status of the code it became) because
stored jobs and clients may carry it; no path produces it any more.

>>> ERRORS["compute_failed"].status, ERRORS["compute_failed"].retryable
(422, False)
>>> ERRORS["worker_crashed"].retryable, ERRORS["timeout"].alias_of
(True, 'compute_timeout')
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ErrorCode:
    """One stable error code: its HTTP status, whether retrying can help, and its meaning."""

    code: str
    status: int
    retryable: bool
    meaning: str
    alias_of: str | None = None


_TABLE = (
    # request and routing
    ErrorCode("bad_request", 400, False, "the request body could not be parsed"),
    ErrorCode("unauthorized", 401, False, "a valid API key is required"),
    ErrorCode("not_found", 404, False, "no such resource"),
    ErrorCode("method_not_allowed", 405, False, "the method is not allowed on this path"),
    ErrorCode("not_ready", 409, False, "the mesh has no descriptors yet"),
    ErrorCode("invalid_request", 422, False, "a parameter or form field is invalid"),
    ErrorCode("unsupported_media_type", 415, False, "the request's content type is not accepted"),
    # mesh input (the loader and solver.MeshError)
    ErrorCode("too_large", 413, False, "the upload exceeds a size, vertex or face limit"),
    ErrorCode("unsupported_format", 415, False, "not an OBJ, OFF, PLY or STL mesh"),
    ErrorCode("empty_mesh", 422, False, "the mesh has no vertices or no faces"),
    ErrorCode("invalid_mesh", 422, False, "the mesh cannot be read or is inconsistent"),
    ErrorCode("non_manifold", 422, False, "an edge or vertex is not manifold"),
    ErrorCode("degenerate_faces", 422, False, "faces of zero area"),
    ErrorCode(
        "decimation_changes_topology",
        422,
        False,
        "decimating to the face limit would change the topology",
    ),
    ErrorCode(
        "bad_line_structure",
        422,
        False,
        "a text mesh that is mostly blank or comment lines, or has an overlong line",
    ),
    ErrorCode(
        "too_few_nodes",
        422,
        False,
        "the mesh has too few free nodes for the eigenpairs the descriptor config needs",
    ),
    # computation
    ErrorCode("compute_failed", 422, False, "the solver could not describe the mesh"),
    ErrorCode("out_of_memory", 507, False, "the computation ran out of memory"),
    ErrorCode("worker_crashed", 500, True, "the computing process crashed or was killed"),
    ErrorCode(
        "compute_timeout",
        504,
        True,
        "the computation exceeded its time limit (PHASEDNA_JOB_TIMEOUT_SECONDS) and was stopped",
    ),
    ErrorCode("timeout", 504, True, "former code of a job past its time limit", "compute_timeout"),
    # batch indexing (``phasedna index``; never an HTTP answer)
    ErrorCode("unreadable", 422, False, "a file of the batch could not be read"),
    ErrorCode("store_failed", 422, False, "the store refused the computed mesh"),
    # descriptors and search
    ErrorCode("unknown_kind", 422, False, "no descriptor of that kind"),
    ErrorCode("dimension_mismatch", 422, False, "descriptor lengths differ"),
    # the service itself
    ErrorCode("internal_error", 500, False, "an unexpected server error"),
    ErrorCode("busy", 503, False, "every computing slot is taken; try again shortly"),
    ErrorCode(
        "too_many_uploads",
        429,
        False,
        "every upload parsing slot is taken; retry after the Retry-After seconds",
    ),
    ErrorCode("unavailable", 503, False, "a dependency (database) is unavailable"),
    ErrorCode(
        "too_many_renders",
        429,
        False,
        "the render queue, or this client's share of it, is full; retry after Retry-After",
    ),
    ErrorCode("request_timeout", 408, False, "the request body did not arrive in time"),
    ErrorCode("shutting_down", 503, False, "the server is stopping; retry on another one"),
    ErrorCode("too_many_connections", 503, False, "this client holds too many connections"),
)

#: code -> ErrorCode
ERRORS: dict[str, ErrorCode] = {e.code: e for e in _TABLE}

#: Codes of mesh-input problems (raised by the loader and by ``solver.MeshError``).
MESH_CODES = frozenset(
    {
        "too_large",
        "unsupported_format",
        "empty_mesh",
        "invalid_mesh",
        "non_manifold",
        "degenerate_faces",
        "decimation_changes_topology",
        "bad_line_structure",
        "too_few_nodes",
    }
)

#: Codes whose failures a retry cannot mend.
PERMANENT = frozenset(e.code for e in _TABLE if not e.retryable)
