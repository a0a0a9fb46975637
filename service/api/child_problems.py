"""How the routes that compute in a child process answer its failures: every failure is
classified once (:func:`service.jobs.outcome.classify`) and answered with its code's status.

A crash is ``worker_crashed`` (500), a timeout ``compute_timeout`` (504), ``MemoryError``
``out_of_memory`` (507), a coded exception its code, any other exception ``compute_failed``
(422) — the codes a job, a batch index and ``phasedna describe`` give the same failure. A full
slot is ``busy`` (503, ``Retry-After``); exception types the caller names as bad input (a render
parameter the child refused) become ``invalid_request`` (422) with the child's message.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from service.api.errors import ApiError
from service.jobs.child import ChildFailed, RunnerBusy
from service.jobs.outcome import CHILD_FAILURES, ComputeError, classify

__all__ = ["child_problems", "compute_problem"]


def compute_problem(error: ComputeError, result: str, timeout_hint: str = "") -> ApiError:
    """The problem answer of a failed computation of ``result`` ("the descriptor of the query
    mesh"): ``error``'s code and the table's status, ``timeout_hint`` (how to ask for less)
    after a timeout."""
    hint = f"; {timeout_hint}" if timeout_hint and error.code == "compute_timeout" else ""
    return ApiError(
        error.status, error.code, f"{result} could not be computed: {error.message}{hint}"
    )


@contextmanager
def child_problems(
    result: str,
    *,
    slot: str,
    timeout_hint: str,
    invalid_kinds: frozenset[str] = frozenset(),
) -> Iterator[None]:
    """Turn the child runner's exceptions raised inside the block into :class:`ApiError`.

    Parameters
    ----------
    result : str
        What could not be computed ("the eigenfunction of this mesh").
    slot : str
        The slot that stayed busy; ``{slots}`` is replaced by the number of slots.
    timeout_hint : str
        How to ask for less after a timeout.
    invalid_kinds : frozenset of str
        Exception type names in the child that mean bad input (``invalid_request``) when the
        exception carried no code of its own.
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
    except CHILD_FAILURES as exc:
        if isinstance(exc, ChildFailed) and exc.code is None and exc.kind in invalid_kinds:
            raise ApiError(422, "invalid_request", exc.message) from exc
        raise compute_problem(classify(exc), result, timeout_hint) from exc
