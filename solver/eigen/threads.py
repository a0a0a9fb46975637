"""BLAS threading of the eigensolver: its dense steps run on one thread."""

from __future__ import annotations

import contextlib
from functools import lru_cache
from typing import Any

try:  # BLAS thread control (a declared dependency; optional for library users)
    from threadpoolctl import ThreadpoolController as _ThreadpoolController
except ImportError:  # pragma: no cover
    _ThreadpoolController = None


@lru_cache(maxsize=1)
def _controller() -> Any:
    """One controller for the process: building one scans the loaded libraries (milliseconds,
    several times per describe otherwise). The BLAS libraries are those numpy and scipy load at
    import, before any solve."""
    return _ThreadpoolController() if _ThreadpoolController is not None else None


def one_blas_thread() -> contextlib.AbstractContextManager[Any]:
    """Context in which BLAS runs on one thread.

    The Lanczos iteration's dense steps are products of the (j, n) basis with blocks of p <= 4
    vectors and p x p Cholesky factors: memory-bound, so extra BLAS threads add only their
    start-up and, on a busy machine, lose their time slices (bench/README.md, "Spectrum vs
    LaPy": with the default threads of a busy machine the eigensolver used to lose a third of
    its speed; pinned to one thread inside, it runs as with OPENBLAS_NUM_THREADS=1).
    """
    controller = _controller()
    if controller is None:
        return contextlib.nullcontext()
    return controller.limit(limits=1, user_api="blas")
