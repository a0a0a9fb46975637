"""Smallest eigenpairs of a Hermitian pencil A x = lambda B x by shift-invert Lanczos.

A is Hermitian positive semi-definite (a bundle Laplacian stiffness matrix), B Hermitian positive
definite (its mass matrix). With a shift ``sigma`` below the spectrum, M = A - sigma B is positive
definite and the operator C = M^{-1} B is self-adjoint in the B inner product <x, y>_B = x^H B y;
its largest eigenvalues theta = 1 / (lambda - sigma) belong to the smallest lambda. A thick-restart
block Lanczos iteration on C in that inner product (block classical Gram-Schmidt against the whole
basis, repeated when a vector loses too much norm; Cholesky QR within a block) gives the
eigenpairs; convergence is judged on the residuals in the original pencil (see
:func:`relative_residuals`), cheaply estimated between restarts and computed exactly for the result.
Real pencils (phases 0 or pi) run in real arithmetic, complex ones in complex arithmetic.

The solves with M come from :func:`factorize`:

* real M: a sparse Cholesky factorisation (CHOLMOD through ``cholespy``), or SciPy's SuperLU when
  ``cholespy`` is not importable.
* complex Hermitian M: M = Re(M) + i Im(M) where Re(M) is real symmetric positive definite
  (x^T Re(M) x = x^H M x for real x) and Im(M) only touches the few rows next to the cuts. Re(M) is
  factored by CHOLMOD and the imaginary part, supported on s rows, is added exactly by the
  Sherman-Morrison-Woodbury formula with an s x s dense capacitance matrix. One complex solve costs
  two real solves with two right-hand sides each. When s is large (the imaginary part is spread over
  the mesh) SuperLU factors the complex matrix directly.

Neither backend exposes a reusable symbolic factorisation through SciPy or cholespy, so every
:func:`factorize` call orders and factors from scratch; a phase sweep instead reuses a real base
factorisation through ``factorize(M, base=...)``, which only needs the s x s capacitance matrix per
phase (and one block of s solves per set of touched rows, cached on the base).

>>> import numpy as np, scipy.sparse as sp
>>> n = 200
>>> A = sp.diags([-np.ones(n - 1), 2 * np.ones(n), -np.ones(n - 1)], [-1, 0, 1], format="csr")
>>> B = sp.identity(n, format="csr")
>>> res = shift_invert_eigsh(A, B, 3)
>>> bool(np.allclose(res.values, 2 - 2 * np.cos(np.pi * np.arange(1, 4) / (n + 1))))
True
"""

from __future__ import annotations

from .eigsh import DENSE_MAX, DENSE_MAX_AUTO, Method, shift_invert_eigsh
from .factor import (
    HAVE_CHOLMOD,
    LOWRANK_MAX_FRACTION,
    LOWRANK_MAX_ROWS,
    Backend,
    Factor,
    factorize,
)
from .ladder import DENSE_FALLBACK_MAX, USABLE_RESIDUAL, eigenpairs
from .pencil import (
    DEFAULT_TOL,
    SHIFT_FRACTION,
    default_shift,
    relative_residuals,
    typical_eigenvalue,
)
from .result import EigenNoConvergence, EigenResult
from .threads import one_blas_thread

__all__ = [
    "DEFAULT_TOL",
    "DENSE_FALLBACK_MAX",
    "DENSE_MAX",
    "DENSE_MAX_AUTO",
    "HAVE_CHOLMOD",
    "LOWRANK_MAX_FRACTION",
    "LOWRANK_MAX_ROWS",
    "SHIFT_FRACTION",
    "USABLE_RESIDUAL",
    "Backend",
    "EigenNoConvergence",
    "EigenResult",
    "Factor",
    "Method",
    "default_shift",
    "eigenpairs",
    "factorize",
    "one_blas_thread",
    "relative_residuals",
    "shift_invert_eigsh",
    "typical_eigenvalue",
]
