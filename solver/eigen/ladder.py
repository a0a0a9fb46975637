"""Eigenpairs that a valid mesh always gets: shift-invert Lanczos, then a ladder of fallbacks.

:func:`solver.eigen.shift_invert_eigsh` is strict: it raises :class:`~solver.EigenNoConvergence`
when fewer than k pairs reach ``tol``. Real meshes (slivers from marching cubes, scans with
triangles 1e-6 of the median area, coordinates far from unit scale) put the rounding floor of the
pencil residual near or above the default tolerance, and a start block that already spans an
(almost) invariant subspace makes the Krylov space break down. :func:`eigenpairs` degrades in steps
instead of failing:

1. ``lanczos``: the call as asked (warm start, reused factor and shift);
2. ``cold-start``: a fresh random start block with another seed (only when a warm start was given);
3. ``wide``: a Lanczos basis twice as large and twice the restarts (only when the iteration ran
   out of restarts: at the rounding floor more vectors cannot help);
4. ``shift``: a shift a whole typical eigenvalue below the spectrum (better conditioned
   A - sigma B, so a lower rounding floor) and a new factorisation;
5. ``superlu``: SciPy's SuperLU instead of CHOLMOD, and
6. ``dense``: ``scipy.linalg.eigh`` when n <= :data:`DENSE_FALLBACK_MAX`, both only while no
   step has given usable pairs.

The first step whose pairs all reach ``tol`` wins. If none does, the attempt whose worst residual
is smallest is kept, provided that residual is at most ``usable`` (default
:data:`USABLE_RESIDUAL`: the eigenvalues are then correct to about that relative accuracy, far
below what a descriptor distance resolves); the result says ``converged=False`` and its
``residuals`` are the achieved ones, so callers derive honest error bounds from them. Only when no
attempt has k usable pairs is :class:`~solver.EigenNoConvergence` raised, with every step's
outcome and what to do.

``path`` of the result lists the steps tried, e.g. ``"lanczos>cold-start"``; a plain success is
``"lanczos"`` (or ``"dense"`` for a small problem).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..profiling import staged
from ..tolerances import USABLE_RESIDUAL
from .eigsh import shift_invert_eigsh
from .factor import Factor
from .pencil import DEFAULT_TOL, typical_eigenvalue
from .result import EigenNoConvergence, EigenResult

#: The dense fallback step is tried up to this order (time ~ n^3: about 5 s at 4000 on one core).
DENSE_FALLBACK_MAX = 4000


def _short(exc: BaseException) -> str:
    text = str(exc)
    return text if len(text) <= 160 else text[:157] + "..."


@staged("eigensolve")
def eigenpairs(
    A: sp.spmatrix,
    B: sp.spmatrix,
    k: int,
    *,
    tol: float = DEFAULT_TOL,
    sigma: float | None = None,
    factor: Factor | None = None,
    v0: np.ndarray | None = None,
    seed: int = 0,
    ncv: int | None = None,
    block_size: int | None = None,
    usable: float = USABLE_RESIDUAL,
    null_space: np.ndarray | None = None,
) -> EigenResult:
    """The ``k`` smallest eigenpairs of A x = lambda B x; never fails on a solvable pencil.

    Parameters are those of :func:`solver.eigen.shift_invert_eigsh` (``factor`` needs ``sigma``;
    ``null_space`` is passed to every Lanczos step), plus ``usable``: the largest worst
    relative residual accepted when no step reaches ``tol``.

    Returns
    -------
    EigenResult
        ``converged`` is False when the pairs were kept at residuals above ``tol`` (each pair's
        achieved residual is in ``residuals``); ``path`` names the steps tried.

    Raises
    ------
    EigenNoConvergence
        No step gave k pairs with residuals <= ``usable``; the message lists each step.
    ValueError
        Bad arguments (as :func:`solver.eigen.shift_invert_eigsh`).
    """
    ladder = _Ladder(sp.csr_matrix(A), sp.csr_matrix(B), k, tol, usable)
    out = ladder.climb(sigma, factor, v0, seed, ncv, block_size, null_space)
    return out if out is not None else ladder.kept()


class _Ladder:
    """The steps of :func:`eigenpairs` tried so far, their notes and the best result yet."""

    def __init__(self, A: sp.csr_matrix, B: sp.csr_matrix, k: int, tol: float, usable: float):
        self.A, self.B, self.k, self.tol, self.usable = A, B, k, tol, usable
        self.steps: list[str] = []
        self.notes: list[str] = []
        self.best: EigenResult | None = None
        self.stuck = False  # the last Lanczos failure was at the rounding floor

    def attempt(self, name: str, **kw: Any) -> EigenResult | None:
        """Run step ``name`` (``kw`` for :func:`shift_invert_eigsh`); the result when every
        pair reaches tol, else None with the outcome noted and the best attempt kept."""
        tol = self.tol
        self.steps.append(name)
        try:
            res = shift_invert_eigsh(self.A, self.B, self.k, tol=tol, **kw)
        except EigenNoConvergence as exc:
            self.stuck = exc.stuck
            self.notes.append(f"{name}: {_short(exc)}")
            cand = exc.best
            if cand is not None and np.all(np.isfinite(cand.residuals)):
                self._offer(cand, float(cand.residuals.max()))
            return None
        except (ValueError, RuntimeError, np.linalg.LinAlgError, MemoryError) as exc:
            if name == "lanczos":
                raise  # the caller's own arguments are wrong: say so, do not mask it
            self.notes.append(f"{name}: {type(exc).__name__}: {_short(exc)}")
            return None
        worst = float(res.residuals.max(initial=0.0))
        if worst > tol:  # the dense step does not iterate to tol: judge it like the others
            self.notes.append(f"{name}: worst relative residual {worst:.2e} > tol={tol:.1e}")
            self._offer(res, worst)
            return None
        return replace(res, path=">".join(self.steps), converged=True)

    def _offer(self, res: EigenResult, worst: float) -> None:
        """Keep ``res`` (worst residual ``worst``) if it beats the best attempt so far."""
        if self.best is None or worst < self.best.residuals.max():
            self.best = res

    def usable_yet(self) -> bool:
        """Some attempt gave k pairs with residuals <= usable."""
        return self.best is not None and float(self.best.residuals.max()) <= self.usable

    def climb(
        self,
        sigma: float | None,
        factor: Factor | None,
        v0: np.ndarray | None,
        seed: int,
        ncv: int | None,
        block_size: int | None,
        null_space: np.ndarray | None,
    ) -> EigenResult | None:
        """Try the steps in order (module docs); the first converged result, or None."""
        common: dict[str, Any] = {"ncv": ncv, "block_size": block_size, "null_space": null_space}
        out = self.attempt("lanczos", sigma=sigma, factor=factor, v0=v0, seed=seed, **common)
        if out is not None:
            return out
        if v0 is not None:
            out = self.attempt("cold-start", sigma=sigma, factor=factor, seed=seed + 1, **common)
            if out is not None:
                return out
        n, k = self.A.shape[0], self.k
        p = block_size or 4
        wide = max(2 * k + 4 * p, k + 40, int(ncv or 0))
        if not self.stuck and wide + p < n:  # out of restarts, not at the floor: a larger basis
            out = self.attempt(
                "wide",
                sigma=sigma,
                factor=factor,
                seed=seed + 2,
                ncv=wide,
                maxiter=600,
                block_size=block_size,
                null_space=null_space,
            )
            if out is not None:
                return out
        # a better conditioned A - sigma B lowers the rounding floor of the residuals
        far = -max(abs(sigma) if sigma is not None else 0.0, typical_eigenvalue(self.A, self.B))
        out = self.attempt("shift", sigma=far, seed=seed + 3, **common)
        if out is not None:
            return out
        if not self.usable_yet():  # another factorisation, then dense, only while none usable
            out = self.attempt("superlu", sigma=far, seed=seed + 4, backend="superlu", **common)
            if out is not None:
                return out
        if not self.usable_yet() and n <= DENSE_FALLBACK_MAX:
            return self.attempt("dense", method="dense")
        return None

    def kept(self) -> EigenResult:
        """No step converged: the best usable attempt, marked not converged, or the error."""
        best, k, usable = self.best, self.k, self.usable
        if best is not None and self.usable_yet():
            return replace(best, path=">".join(self.steps) + ">kept", converged=False)
        achieved = f"{best.residuals.max():.1e}" if best is not None else "none"
        raise EigenNoConvergence(
            f"no eigensolver step gave {k} usable eigenpairs (best worst residual {achieved}, "
            f"usable <= {usable:.0e}); steps: " + " | ".join(self.notes) + ". The mesh is "
            "probably too badly conditioned (near-zero-area or needle triangles, or a huge "
            "spread of triangle sizes): remesh or decimate it, or ask for fewer eigenpairs",
            np.zeros(0),
            np.zeros((self.A.shape[0], 0)),
            np.zeros(0),
            best=best,
        )
