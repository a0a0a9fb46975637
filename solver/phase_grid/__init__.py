"""Spectra over a grid of phases, with work shared across grid points.

A grid of phase vectors (a :class:`PhasePlan`) is solved either point by point (``method="full"``:
one shift-invert solve per point, each started from the previous point's eigenvectors) or by a
certified reduced basis (``method="reduced"``, the default):

1. full solves at a few *anchor* points give eigenvectors ``X_a`` (k + buffer columns each): for a
   families plan the two real bundles of each sweep, phases 0 and pi (real arithmetic);
2. ``V = orth([X_a ...])`` (its real columns kept real); for every grid point the small dense
   pencil ``V^H A(beta) V y = theta V^H B(beta) V y`` is solved. Only the few cut terms of A(beta),
   B(beta) change with beta (:class:`solver.fem.FourierExpansion`), so a projection costs
   O(#cut entries) plus a dense eigensolve, and V grows by blocks without re-projecting;
3. every Ritz pair is checked by its full-space residual ``r = A x - theta B x``. Certified points
   are final; at the worst remaining point the basis is *enriched* by one preconditioned block
   step ``(A_0 - sigma B_0)^{-1} B(beta) X`` from that point's Ritz vectors X, with the phase-0
   factorisation (one multi-right-hand-side solve, a small fraction of a full complex solve; it
   differs from the exact shift-invert step ``(A(beta) - sigma B(beta))^{-1} B(beta) X`` by
   solves with right-hand sides on the cut rows, the directions the jump across the cut needs,
   and was measured to enrich as well at less cost). An enrichment lowers a bound by a factor measured at 5x-500x, so it is
   chosen only while the steps predicted to reach ``tol`` fit into ``MAX_ENRICH``; otherwise the
   point is solved in full and becomes an anchor. The middle of a family sweep, farthest from
   both real anchors, is settled first. Repeat until every point is certified.

Error bounds (:attr:`PhaseGrid.error_bounds`, relative to the eigenvalue):
``eps_j = ||r_j||_{B^-1}`` for a B-normalised Ritz vector, bounded above without a factorisation of
B by ``B >= diag(d)`` (d from the element mass matrices). There is an eigenvalue within ``eps_j`` of
``theta_j`` (Bauer–Fike for Hermitian definite pencils); the reported bound is the quadratic
(Kato–Temple / Davis–Kahan) refinement ``eps_cluster^2 / gap`` applied to clusters of nearly equal
Ritz values, with the gap to the neighbouring Ritz values, capped by the linear bound, plus the
rounding level of each eigenvalue (32 machine epsilons times ``|x|^T |A| |x|``, see
:func:`rounding_floors`). A point is certified when every bound is below ``tol`` or, where the
rounding level alone exceeds it (sliver triangles), below twice that level: no solve gets closer.

Modules: :mod:`.plan` (plans and results), :mod:`.matrices` (A(beta) x from the Fourier terms),
:mod:`.certify` (error bounds), :mod:`.reduced` (the reduced basis and projections) and
:mod:`.sweep` (:func:`phase_grid`), :mod:`.zero` (:func:`phase_zero`: the phase-0 row alone, with
its factorisation for reuse).
"""

from __future__ import annotations

from .certify import ZERO_SCALE, rounding_floors
from .plan import LATTICE_CAP, PLAN_KINDS, Family, PhaseGrid, PhasePlan
from .sweep import (
    ENRICH_RATE,
    GRID_TOL,
    MAX_ENRICH,
    ShiftedFactor,
    phase_grid,
    phase_zero_factor,
)
from .zero import phase_zero

__all__ = [
    "ENRICH_RATE",
    "GRID_TOL",
    "LATTICE_CAP",
    "MAX_ENRICH",
    "PLAN_KINDS",
    "ZERO_SCALE",
    "Family",
    "PhaseGrid",
    "PhasePlan",
    "ShiftedFactor",
    "phase_grid",
    "phase_zero",
    "phase_zero_factor",
    "rounding_floors",
]
