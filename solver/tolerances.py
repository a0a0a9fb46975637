"""Named numerical tolerances, in one place.

Tests and library code refer to these names instead of scattering literals.
"""

from __future__ import annotations

import math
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


# --------------------------------------------------------------------------------------------
# solver/eigen, solver/phase_grid

#: Lanczos: a Gram-Schmidt pass is repeated while a row keeps less than this fraction of its
#: B-norm (it lost too much to rounding; "twice is enough" with this threshold).
LANCZOS_REORTH_KEEP = 1.0 / math.sqrt(2.0)
#: Lanczos: a block is rank deficient for Cholesky QR when the smallest diagonal entry of its
#: Cholesky factor is below this fraction of the largest.
LANCZOS_BLOCK_RANK_RTOL = 1e-8
#: Lanczos: a row is numerically dependent on the earlier ones when its B-norm after
#: orthogonalisation is below this fraction of the block's largest norm (it is replaced).
LANCZOS_ROW_DEPENDENT_RTOL = 1e-10
#: Lanczos: the Krylov residuals are at the rounding floor when below this many machine epsilons
#: times the largest Ritz value (more iterations cannot lower the pencil residual).
LANCZOS_FLOOR_EPS = 10.0
#: Lanczos: the calibration of the cheap residual estimates against exact residuals is kept
#: within [1 / LANCZOS_CALIB_RANGE, LANCZOS_CALIB_RANGE].
LANCZOS_CALIB_RANGE = 1e2
#: Found eigenvalues closer than this (relative) count as one cluster for the multiplicity check.
CLUSTER_RTOL = 1e-4
#: Largest worst relative residual of pairs kept when no eigensolver step reaches the tolerance.
USABLE_RESIDUAL = 1e-5
#: Default relative eigenvalue tolerance that every reduced-basis point of a phase grid is
#: certified to.
GRID_TOL = 1e-8
#: A full solve whose certified bounds miss their target is repeated at this fraction of the
#: residual tolerance.
GRID_TIGHTER_FACTOR = 0.1
#: A grid point is certified where its bounds are below twice (this factor) the part of the
#: bound its rounding level alone gives, when that exceeds the tolerance.
GRID_ROUNDING_MARGIN = 2.0
#: Eigenvalues below this fraction of the largest one of their row count as zero for relative
#: error bounds.
ZERO_SCALE = 1e-3
#: Ritz values whose relative distance is below this count as one cluster for the quadratic
#: error bound (besides those whose linear intervals overlap).
RITZ_CLUSTER_RTOL = 1e-6
#: The rounding level of a Rayleigh quotient is this many machine epsilons times |x|^T |A| |x|.
ROUNDING_EPS = 32.0
#: Reduced basis: directions carrying less than this fraction of a new column's norm after
#: orthogonalisation to the basis are dropped (already in its span to rounding).
BASIS_DROP_RTOL = 1e-12
#: Reduced basis: after the second orthogonalisation pass, directions of an orthonormalised block
#: with a singular value below this are dropped (they were rounding left-overs).
BASIS_SECOND_PASS_FLOOR = 0.5
