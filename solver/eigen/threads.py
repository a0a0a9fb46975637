"""BLAS threading of the eigensolver: its dense steps run on one thread."""

from __future__ import annotations

import contextlib
import os
from functools import lru_cache
from typing import Any

#: The variables OpenBLAS reads for its thread count when it loads, first positive one wins.
OPENBLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")


def _threads_from_environment() -> int | None:
    """OpenBLAS's thread count as the environment sets it (None: not set)."""
    for name in OPENBLAS_THREAD_VARIABLES:
        try:
            value = int(os.environ.get(name, "").strip())
        except ValueError:
            continue
        if value > 0:
            return value
    return None


@lru_cache(maxsize=1)
def pinned_by_environment() -> bool:
    """Whether BLAS already runs on one thread: numpy and SciPy both link OpenBLAS and the
    environment set its thread count to 1 (e.g. ``OPENBLAS_NUM_THREADS=1``, as the service's
    compute processes and the benchmarks do). Then no thread limit is needed, and the scan of
    the loaded libraries that setting one costs (about 10 ms, once per process) is saved."""
    try:
        import numpy
        import scipy.__config__

        names = (
            numpy.__config__.CONFIG["Build Dependencies"]["blas"]["name"],
            scipy.__config__.CONFIG["Build Dependencies"]["blas"]["name"],
        )
    except (ImportError, AttributeError, KeyError, TypeError):
        return False
    if not all("openblas" in str(name).lower() for name in names):
        return False
    return _threads_from_environment() == 1


@lru_cache(maxsize=1)
def _controller() -> Any:
    """One controller for the process: building one scans the loaded libraries (milliseconds,
    several times per describe otherwise). The BLAS libraries are those numpy and scipy load at
    import, before any solve. None without threadpoolctl (a declared dependency; optional for
    library users)."""
    try:
        from threadpoolctl import ThreadpoolController
    except ImportError:  # pragma: no cover
        return None
    return ThreadpoolController()


def one_blas_thread() -> contextlib.AbstractContextManager[Any]:
    """Context in which BLAS runs on one thread.

    The Lanczos iteration's dense steps are products of the (j, n) basis with blocks of p <= 4
    vectors and p x p Cholesky factors: memory-bound, so extra BLAS threads add only their
    start-up and, on a busy machine, lose their time slices (bench/README.md, "Spectrum vs
    LaPy": with the default threads of a busy machine the eigensolver used to lose a third of
    its speed; pinned to one thread inside, it runs as with OPENBLAS_NUM_THREADS=1). Where the
    environment already pinned BLAS to one thread (:func:`pinned_by_environment`), nothing is
    changed.
    """
    if pinned_by_environment():
        return contextlib.nullcontext()
    controller = _controller()
    if controller is None:
        return contextlib.nullcontext()
    return controller.limit(limits=1, user_api="blas")
