"""Named numerical tolerances, in one place.

Tests and library code refer to these names instead of scattering literals. Each is relative to
the scale named in its comment; a module's public constant (e.g. :data:`solver.zeros.ZERO_TOL`)
is one of these under the name its callers know.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Tolerances:
    # ------------------------------------------------------------------ geometry
    #: A face whose area is not above ``area_rel * (mean edge length of its mesh)**2`` is
    #: degenerate (:func:`solver.checks.degenerate_faces`, the one rule of every site).
    area_rel: float = 1e-14
    #: A tetrahedron whose volume is at most ``volume_rel * (longest edge)**3`` is degenerate.
    volume_rel: float = 1e-13
    #: Two plane vectors are parallel when ``|a x b| <= collinear * |a| |b|``.
    collinear: float = 1e-14
    #: Floor of a norm before dividing by it (a zero vector stays zero instead of NaN).
    tiny_norm: float = 1e-300
    #: A sum of unit vectors shorter than this has no usable direction (opposite vectors).
    unit_direction: float = 1e-6
    #: Relative slack of a ceiling of a ratio of lengths (an exact integer ratio stays itself).
    ceil_slack: float = 1e-9
    #: Finite-difference step of a gradient, relative to the grid spacing.
    gradient_step: float = 1e-6

    # ------------------------------------------------------------------ eigenproblems
    #: Relative residual ||A x - lam B x|| / (|lam| ||B x|| + ||A x||) an eigenpair must reach.
    eig_residual: float = 1e-8
    #: Relative agreement expected between two exact solves of the same problem.
    eig_same: float = 1e-8
    #: Matrices are Hermitian up to this relative Frobenius error.
    hermitian: float = 1e-12
    #: Element mass matrices are one reference matrix times a size to this relative error; the
    #: reference's smallest eigenvalue is then lowered by as much, to stay a lower bound.
    uniform_mass: float = 1e-12
    #: A matrix row touches a removed (Dirichlet) node when ``|row sum| > touching_row * |A_ii|``.
    touching_row: float = 1e-9
    #: Relative eigenvalue tolerance the torus grid is certified to (``DescriptorConfig``).
    torus_eigenvalue: float = 1e-6

    # ------------------------------------------------------------------ phases and sections
    #: A phase beta is trivial (holonomy 1) when ``|cos(beta) - 1| <= trivial_phase``.
    trivial_phase: float = 1e-12
    #: A phase is a multiple of pi when ``|beta / pi - round(beta / pi)| <= pi_multiple``.
    pi_multiple: float = 1e-9
    #: ``exp(i theta)`` is snapped to exactly real ±1 when ``|Im| <= real_phase_ulps * eps *
    #: max(1, |theta|)`` (eps the float64 machine epsilon): below the rounding of theta.
    real_phase_ulps: float = 4.0
    #: A complex section is real when ``max|Im x| <= real_section * max|x|``.
    real_section: float = 1e-8
    #: A node value with ``|x| <= zero_value * max|x|`` is an exact zero of the section.
    zero_value: float = 1e-12
    #: Floor of a positive quantity before its logarithm (log of a vanishing heat kernel).
    log_floor: float = 1e-300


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

# --------------------------------------------------------------------------------------------
# service/ (scores, search bounds, file sniffing)

#: A cross-validated score beats the best so far only by more than this (ties keep the first,
#: simplest weights; mAP is exact to rounding at this level).
SCORE_TIE = 1e-12
#: Floor added to a float32 distance error bound so that an exact-zero bound still admits the
#: rows that equal the query.
DISTANCE_BOUND_FLOOR = 1e-300
#: Floor of the orthonormality defect of a pruning basis (an exactly orthonormal basis still
#: widens the pruning bound by rounding).
BASIS_DEFECT_FLOOR = 1e-12
#: A binary STL's first facet normal counts as unit (or zero) within this absolute error.
STL_UNIT_NORMAL = 1e-3
