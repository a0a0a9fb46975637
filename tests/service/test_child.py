"""The one child supervisor (:mod:`service.jobs.child`) and the one compute function
(:func:`service.jobs.compute.compute`) with real child processes: answers, described crashes,
timeouts that kill and restart, the ready handshake, the memory limit, the thread environment."""

from __future__ import annotations

import functools
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from service.ingest.loader import mesh_to_bytes
from service.jobs.child import (
    CHILD_ENV,
    COMPUTE_MODULES,
    ChildAborted,
    ChildCrashed,
    ChildFailed,
    ChildPool,
    ChildProcess,
    ChildStartError,
    ChildTimeout,
    describe_exit,
)
from service.jobs.compute import Computed, ComputeError, compute
from service.jobs.outcome import compute_with
from service.settings import load_config
from solver import shapes


@pytest.fixture()
def child():
    proc = ChildProcess(preload=COMPUTE_MODULES)
    yield proc
    proc.close()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    status = Path(f"/proc/{pid}/status")
    return not (status.exists() and "\nState:\tZ" in status.read_text())


def test_describe_exit_names_signals_and_statuses():
    assert describe_exit(-signal.SIGSEGV) == "was killed by SIGSEGV"
    assert describe_exit(-200) == "was killed by signal 200"
    assert describe_exit(0) == "exited with status 0"
    assert describe_exit(None) == "stopped responding"


def test_answers_and_errors_keep_the_child(child):
    assert child.call(divmod, 17, 5) == (3, 2)
    pid = child.pid
    with pytest.raises(ChildFailed) as failed:
        child.call(int, "not a number")
    assert failed.value.kind == "ValueError" and "not a number" in failed.value.message
    assert child.call(os.getpid) == pid and child.starts == 1


def test_a_crash_is_described_once_and_the_next_call_restarts(child):
    first = child.call(os.getpid)
    with pytest.raises(ChildCrashed) as crashed:
        child.call(os.kill, first, signal.SIGKILL)
    assert crashed.value.exitcode == -signal.SIGKILL
    assert str(crashed.value) == "the computing process was killed by SIGKILL"
    with pytest.raises(ChildCrashed) as exited:
        child.call(os._exit, 3)
    assert exited.value.description == "exited with status 3"
    second = child.call(os.getpid)
    assert second != first and child.starts == 3


def test_a_timeout_kills_the_child_and_the_next_call_restarts(child):
    first = child.call(os.getpid)
    start = time.monotonic()
    with pytest.raises(ChildTimeout):
        child.call(time.sleep, 60.0, timeout=1.0)
    assert time.monotonic() - start < 10
    assert not _alive(first)
    assert child.call(divmod, 9, 4) == (2, 1) and child.pid != first


def test_a_tick_returning_false_abandons_the_call(child):
    first = child.call(os.getpid)
    ticks: list[float] = []

    def tick() -> bool:
        ticks.append(time.monotonic())
        return len(ticks) < 3

    with pytest.raises(ChildAborted):
        child.call(time.sleep, 60.0, tick=tick, tick_seconds=0.05)
    assert len(ticks) == 3 and not _alive(first)


def test_a_child_that_cannot_start_is_described():
    broken = ChildProcess(start_method="spawn", preload=("service.no_such_module",))
    with pytest.raises(ChildStartError) as failed:
        broken.start()
    assert failed.value.exitcode == 1
    assert str(failed.value) == "the computing process could not start: it exited with status 1"
    assert not broken.alive


def test_children_run_one_blas_thread(child):
    child.start()
    environ = Path(f"/proc/{child.pid}/environ")
    if not environ.exists():
        pytest.skip("needs /proc")
    env = dict(item.split("=", 1) for item in environ.read_text().split("\0") if "=" in item)
    assert {k: env.get(k) for k in CHILD_ENV} == CHILD_ENV
    assert len(os.listdir(f"/proc/{child.pid}/task")) == 1


def test_the_memory_limit_turns_a_huge_allocation_into_out_of_memory():
    limited = ChildProcess(memory_mb=4096, preload=COMPUTE_MODULES)
    try:
        with pytest.raises(ChildFailed) as failed:
            limited.call(np.ones, 10**11)  # 800 GB
        assert "MemoryError" in failed.value.kind
        assert limited.call(divmod, 7, 2) == (3, 1)  # the child survives it
    finally:
        limited.close()


def test_compute_in_a_child_equals_compute_in_this_process(child):
    data = mesh_to_bytes(*shapes.torus(nu=12, nv=6), "obj")
    config = load_config(None)
    here = compute(data, config, name="ring.obj")
    there = child.call(functools.partial(compute, name="ring.obj"), data, config.to_json())
    assert isinstance(here, Computed) and isinstance(there, Computed)
    assert there.topology == here.topology and there.topology["genus"] == 1
    assert set(there.vectors) == set(here.vectors) == set(here.descriptor.kinds)
    for kind, vector in here.vectors.items():
        assert there.vectors[kind].dtype == np.float32
        np.testing.assert_allclose(there.vectors[kind], vector, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(
        there.spectrum["eigenvalues"], here.spectrum["eigenvalues"], rtol=1e-6, atol=1e-9
    )


def test_compute_answers_coded_errors_instead_of_raising(child):
    assert child.call(compute, b"not a mesh", None) == compute(b"not a mesh", None)
    assert compute(b"not a mesh", None).code == "unsupported_format"

    # a compute function that raises (the failing double) is classified by compute_with
    data = mesh_to_bytes(*shapes.sphere(subdivisions=1), "obj")
    failed = child.call(
        compute_with, "tests.service.faults", data, None, "ball[fault:raise=solver exploded].obj"
    )
    assert failed == ComputeError("compute_failed", "RuntimeError: solver exploded")


def test_a_pool_maps_calls_with_a_timeout_each_and_restarts_failed_children():
    pool = ChildPool(timeout_seconds=2.0, slots=2, queue_seconds=1.0)
    calls = iter(
        [("sum", (divmod, (7, 2))), ("hang", (time.sleep, (60,))), ("exit", (os._exit, (4,)))]
        + [(f"after{i}", (divmod, (i, 3))) for i in range(3)]
    )
    start = time.monotonic()
    got = dict(pool.map_unordered(_apply, ((k, a) for k, a in calls)))
    assert time.monotonic() - start < 30
    assert got["sum"] == (3, 1) and [got[f"after{i}"] for i in range(3)] == [(0, 0), (0, 1), (0, 2)]
    assert isinstance(got["hang"], ChildTimeout) and got["hang"].seconds == 2.0
    assert isinstance(got["exit"], ChildCrashed) and got["exit"].exitcode == 4


def _apply(fn, args):
    return fn(*args)


def test_a_pool_reuses_its_children_and_replaces_crashed_ones():
    pool = ChildPool(timeout_seconds=30.0, slots=1, queue_seconds=1.0)
    try:
        first = pool.run(os.getpid)
        assert pool.run(os.getpid) == first
        with pytest.raises(ChildCrashed):
            pool.run(os._exit, 5)
        assert pool.run(os.getpid) != first
    finally:
        pool.close()
