"""What an eigensolve returns: the eigenpairs, or an error that carries the converged ones."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class EigenNoConvergence(RuntimeError):
    """The Lanczos iteration stopped before all requested eigenpairs converged.

    Attributes
    ----------
    eigenvalues : (c,) float64
        The eigenvalues that did converge, ascending.
    eigenvectors : (n, c) float64 or complex128
        Their B-orthonormal eigenvectors.
    residuals : (c,) float64
        Their relative residuals.
    best : EigenResult or None
        All k Ritz pairs of the last checkpoint with their achieved residuals (some above tol),
        when the iteration had k of them: what a caller that accepts a looser tolerance keeps
        (see :func:`solver.eigen.eigenpairs`).
    stuck : bool
        True when the residuals stopped at the rounding floor (more iterations cannot help),
        False when the iteration ran out of restarts.
    """

    def __init__(
        self,
        message: str,
        eigenvalues: np.ndarray,
        eigenvectors: np.ndarray,
        residuals: np.ndarray,
        best: EigenResult | None = None,
        stuck: bool = False,
    ) -> None:
        super().__init__(message)
        self.eigenvalues = eigenvalues
        self.eigenvectors = eigenvectors
        self.residuals = residuals
        self.best = best
        self.stuck = stuck


@dataclass(frozen=True)
class EigenResult:
    """Eigenpairs of A x = lambda B x.

    Attributes
    ----------
    values : (k,) float64
        Eigenvalues, ascending.
    vectors : (n, k) float64 or complex128
        Eigenvectors, B-orthonormal (``vectors^H B vectors = I``). Real for a real pencil.
    residuals : (k,) float64
        Relative residuals of the returned pairs, see :func:`relative_residuals`.
    iterations : int
        Lanczos restarts (0 for the dense path).
    n_solves : int
        Solves with A - sigma B (columns of right-hand sides).
    sigma : float
        The shift used.
    method : str
        ``"lanczos"`` or ``"dense"``.
    converged : bool
        Every pair reached the requested tolerance. False only for results of the fallback
        ladder (:func:`solver.eigen.eigenpairs`) that kept pairs at their achieved
        residuals.
    path : str
        How the result was obtained: the steps of the fallback ladder that were tried, joined by
        ``">"`` (e.g. ``"lanczos>cold-start"``); just ``method`` for a direct call.
    """

    values: np.ndarray
    vectors: np.ndarray
    residuals: np.ndarray
    iterations: int
    n_solves: int
    sigma: float
    method: str
    converged: bool = True
    path: str = ""
