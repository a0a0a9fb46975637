"""The one mapping of a child computation's failures to problem codes (by
:func:`service.jobs.outcome.classify`, the statuses of the table), with a real
:class:`~service.jobs.child.ChildPool` (its children really raise, exit and time out)."""

from __future__ import annotations

import os
import threading
import time

import pytest

from service.api.child_problems import child_problems
from service.api.errors import ApiError
from service.error_codes import ERRORS
from service.jobs.child import ChildPool


def _problems(**kwargs):
    return child_problems(
        "the test result",
        slot="every test slot ({slots})",
        timeout_hint="ask for less",
        **kwargs,
    )


def _raised(runner: ChildPool, fn, *args, **kwargs) -> ApiError:
    with pytest.raises(ApiError) as info, _problems(**kwargs):
        runner.run(fn, *args)
    return info.value


@pytest.fixture(scope="module")
def runner() -> ChildPool:
    # generous: the first call also starts the forkserver, which imports the solver
    return ChildPool(timeout_seconds=120.0, slots=2, queue_seconds=60.0)


def test_an_exception_in_the_child_is_compute_failed_or_invalid_request(runner):
    failed = _raised(runner, int, "not a number")
    assert (failed.status, failed.code) == (422, "compute_failed")
    assert failed.message.startswith("the test result could not be computed")
    assert "ValueError: invalid literal" in failed.message and "not a number" in failed.message
    bad_input = _raised(runner, int, "not a number", invalid_kinds=frozenset({"ValueError"}))
    assert (bad_input.status, bad_input.code) == (422, "invalid_request")
    # another type than the named ones stays a computation failure
    other = _raised(runner, divmod, 1, 0, invalid_kinds=frozenset({"ValueError"}))
    assert other.code == "compute_failed" and "ZeroDivisionError" in other.message


def test_a_crash_and_a_timeout(runner):
    crashed = _raised(runner, os._exit, 7)
    assert (crashed.status, crashed.code) == (500, "worker_crashed")
    assert crashed.message == (
        "the test result could not be computed: the computing process exited with status 7"
    )
    slow = ChildPool(timeout_seconds=0.3)
    timed_out = _raised(slow, time.sleep, 30.0)
    assert (timed_out.status, timed_out.code) == (504, "compute_timeout")
    assert timed_out.message.endswith("was stopped (PHASEDNA_JOB_TIMEOUT_SECONDS); ask for less")


def test_memory_and_coded_exceptions_keep_their_codes(runner):
    from service.ingest.errors import MeshLoadError

    oom = _raised(runner, bytearray, 2**50)
    assert (oom.status, oom.code) == (507, "out_of_memory")
    coded = _raised(runner, _refuse, invalid_kinds=frozenset({"MeshLoadError"}))
    assert (coded.status, coded.code) == (422, "non_manifold")
    assert coded.message.endswith("edge 3-4 has three faces")
    assert isinstance(MeshLoadError("non_manifold", "x"), ValueError)


def _refuse() -> None:
    from service.ingest.errors import MeshLoadError

    raise MeshLoadError("non_manifold", "edge 3-4 has three faces")


def test_a_full_runner_is_busy_with_retry_after():
    one = ChildPool(timeout_seconds=10.0, slots=1, queue_seconds=0.2)
    holder = threading.Thread(target=one.run, args=(time.sleep, 2.0))
    holder.start()
    time.sleep(0.3)
    busy = _raised(one, divmod, 1, 1)
    holder.join()
    assert (busy.status, busy.code) == (503, "busy")
    assert busy.message.startswith("every test slot (1) stayed busy for 0.2 s")
    assert busy.headers == {"Retry-After": "10"}


def test_the_codes_are_in_the_table():
    for code in ("busy", "compute_timeout", "compute_failed", "invalid_request", "worker_crashed"):
        assert code in ERRORS
    assert ERRORS["timeout"].alias_of == "compute_timeout"
    assert ERRORS["timeout"].status == ERRORS["compute_timeout"].status


def test_a_block_that_succeeds_passes_its_result(runner):
    with _problems():
        assert runner.run(divmod, 17, 5) == (3, 2)
