"""How the routes that compute in a child process answer its failures: one mapping from
:mod:`service.jobs.child`'s exceptions to problem+json errors.

A full slot is ``busy`` (503, ``Retry-After``), a timeout ``compute_timeout`` (504), an
exception in the child or its crash ``compute_failed`` (422); exception types the caller names
as bad input become ``invalid_request`` (422) with the child's message.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from service.api.errors import ApiError
from service.jobs.child import ChildCrashed, ChildFailed, ChildTimeout, RunnerBusy

__all__ = ["child_problems"]


@contextmanager
def child_problems(
    computation: str,
    result: str,
    *,
    slot: str,
    timeout_hint: str,
    invalid_kinds: frozenset[str] = frozenset(),
) -> Iterator[None]:
    """Turn the child runner's exceptions raised inside the block into :class:`ApiError`.

    Parameters
    ----------
    computation : str
        What ran, for timeouts and crashes ("the eigenfunction computation").
    result : str
        What could not be computed ("the eigenfunction of this mesh").
    slot : str
        The slot that stayed busy; ``{slots}`` is replaced by the number of slots.
    timeout_hint : str
        How to ask for less after a timeout.
    invalid_kinds : frozenset of str
        Exception type names in the child that mean bad input (``invalid_request``).
    """
    try:
        yield
    except RunnerBusy as exc:
        raise ApiError(
            503,
            "busy",
            f"{slot.format(slots=exc.slots)} stayed busy for {exc.seconds:g} s; retry later",
            headers={"Retry-After": "10"},
        ) from exc
    except ChildTimeout as exc:
        raise ApiError(
            504,
            "compute_timeout",
            f"{computation} took longer than {exc.seconds:g} s and was stopped; {timeout_hint}",
        ) from exc
    except ChildFailed as exc:
        if exc.kind in invalid_kinds:
            raise ApiError(422, "invalid_request", exc.message) from exc
        raise ApiError(
            422, "compute_failed", f"{result} could not be computed: {exc.message} ({exc.kind})"
        ) from exc
    except ChildCrashed as exc:
        raise ApiError(
            422,
            "compute_failed",
            f"{computation} crashed (exit code {exc.exitcode}); the mesh may be too large for "
            "the server's memory",
        ) from exc
