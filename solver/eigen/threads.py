"""BLAS threading of the eigensolver: its dense steps run on one thread."""

from __future__ import annotations

import contextlib
from typing import Any

try:  # BLAS thread control (a declared dependency; optional for library users)
    from threadpoolctl import threadpool_limits as _threadpool_limits
except ImportError:  # pragma: no cover
    _threadpool_limits = None


def one_blas_thread() -> contextlib.AbstractContextManager[Any]:
    """Context in which BLAS runs on one thread.

    The Lanczos iteration's dense steps are products of the (j, n) basis with blocks of p <= 4
    vectors and p x p Cholesky factors: memory-bound, so extra BLAS threads add only their
    start-up and, on a busy machine, lose their time slices (bench/README.md, "Spectrum vs
    LaPy": with the default threads of a busy machine the eigensolver used to lose a third of
    its speed; pinned to one thread inside, it runs as with OPENBLAS_NUM_THREADS=1).
    """
    if _threadpool_limits is None:
        return contextlib.nullcontext()
    return _threadpool_limits(limits=1, user_api="blas")
