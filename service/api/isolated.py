"""Heavy computations of the synchronous endpoints, in killable child processes.

``POST /v1/search`` and the picture endpoints compute while the client waits. Doing it in the
server process would hold a request thread (and the GIL between numpy calls) for seconds and could
not be interrupted; a thread cannot be killed. They run in the children of a
:class:`service.jobs.child.ChildPool` (here under its older name :data:`IsolatedRunner`): forked
from a forkserver that has the solver already imported, killed past the timeout, bounded in
number (a request that cannot get a slot within ``queue_seconds`` is refused as busy).

This module only names those parts for the API; the supervisor is :mod:`service.jobs.child`.
"""

from __future__ import annotations

from typing import Any

from service.jobs.child import (
    CHILD_ENV,
    PRELOAD_MODULES,
    ChildCrashed,
    ChildFailed,
    ChildPool,
    ChildTimeout,
    RunnerBusy,
)

__all__ = [
    "CHILD_ENV",
    "PRELOAD_MODULES",
    "ChildCrashed",
    "ChildFailed",
    "ChildTimeout",
    "IsolatedRunner",
    "RunnerBusy",
    "describe_arrays",
]

#: The pool of killable children of the synchronous endpoints.
IsolatedRunner = ChildPool


def describe_arrays(vertices: Any, faces: Any, config_json: str) -> bytes:
    """``Descriptor.to_bytes()`` of the surface ``(vertices, faces)``, by
    :func:`service.jobs.compute.compute`; a failure raises ``ValueError("code: message")``."""
    from service.jobs.compute import ComputeError, compute
    from solver.mesh import SurfaceMesh

    result = compute(SurfaceMesh(vertices, faces), config_json)
    if isinstance(result, ComputeError):
        raise ValueError(f"{result.code}: {result.message}")
    return bytes(result.descriptor.to_bytes())
