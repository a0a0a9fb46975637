"""Named numerical tolerances, in one place.

Tests and library code refer to these names instead of scattering literals. Each is relative to
the scale named in its comment; a module's public constant (e.g. :data:`solver.zeros.ZERO_TOL`)
is one of these under the name its callers know.
"""

from __future__ import annotations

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
