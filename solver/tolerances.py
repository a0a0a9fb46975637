"""Named numerical tolerances, in one place.

Tests and library code refer to these names instead of scattering literals.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Tolerances:
    #: A face whose area is below ``area_rel * mean_edge_length**2`` is degenerate.
    area_rel: float = 1e-14
    #: Relative residual ||A x - lam B x|| / (|lam| ||B x|| + ||A x||) an eigenpair must reach.
    eig_residual: float = 1e-8
    #: Relative agreement expected between two exact solves of the same problem.
    eig_same: float = 1e-8
    #: Matrices are Hermitian up to this relative Frobenius error.
    hermitian: float = 1e-12


tol = Tolerances()
