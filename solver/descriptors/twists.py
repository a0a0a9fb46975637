"""The spectra of the bundles twisted by pi across the cheapest handles (the canon kinds).

A twist by pi across a generator flips the sign of the matrix entries that cross its cut: the
twisted bundle is real, and its matrix ``A(beta) - sigma B(beta)`` differs from the phase-0 one
only on the s rows next to the twisted cuts. With the phase-0 factorisation of
``A_0 - sigma B_0`` at hand (:func:`solver.phase_grid.phase_zero`) each twisted matrix is
factored as a rank-s (Woodbury) update of it (:class:`SignFlipFactor`) instead of from scratch,
at the same shift: the spectra are those of a new factorisation up to rounding.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from .. import eigen
from ..cuts import Cut
from ..discretize import BundleOperator
from ..eigen.pencil import real_if_possible
from ..mesh import SurfaceMesh
from ..phase_grid import GRID_TOL, PhasePlan, ShiftedFactor, phase_grid
from ..phase_grid.sweep import anchor_size, certified_solve
from ..profiling import stage
from ..spectrum import check_k

#: A twisted matrix is factored as an update of the phase-0 factorisation when its sign flips
#: touch at most this fraction of the free nodes. Measured (update + eigensolve against a new
#: factorisation + eigensolve): 4.5k nodes, s = 32: 46 ms against 60 ms; 9.4k, s = 31: 85 ms
#: against 114 ms; 40k, s = 65: 0.54 s against 0.62 s; 3.6k, s = 69: 51 ms against 49 ms (each
#: solve pays a dense n x s product, and the build s solves).
TWIST_LOWRANK_MAX_FRACTION = 0.01
#: Largest n x s block ``M_0^-1 E`` (float64 entries, 32 MB) kept by :class:`SignFlipFactor`
#: so that a solve needs one solve with the base and a dense product; beyond it the update
#: keeps only the s x s block and pays a second base solve per solve
#: (:func:`solver.eigen.factorize` with ``base=``).
TWIST_UPDATE_MAX_ENTRIES = 2**22
#: Largest relative residual ``||M x - b|| / ||b||`` of a probe solve with an updated
#: factorisation (a new one reaches about 1e-13, an update about 1e-12: the near-null constants
#: of M_0 at a small shift cost digits); above it the twisted matrix is factored anew, so that
#: the eigensolver's residual tolerance (1e-8) stays far above the floor.
TWIST_UPDATE_MAX_RESIDUAL = 1e-10
#: Pairs solved beyond the k wanted ones: the (k+1)-th Ritz value is the neighbour the certified
#: bound of the k-th needs, and the longer Lanczos basis that comes with it converged in fewer
#: solves on every mesh measured (80 against 88-92 at 4.5k nodes, 100 against 116 at 3.6k;
#: 2-9 % less time on fertility, 3holes, kitten, 9handles and a torus of revolution).
TWIST_BUFFER = 1


class SignFlipFactor(eigen.Factor):
    """M = M_0 + E D E^T with a real factored M_0 (``base``), E the unit columns of ``rows``
    (s,) and D (s, s) real symmetric, by the Woodbury formula: ``M^-1 b = y - W D z`` with
    ``y = M_0^-1 b``, ``W = M_0^-1 E`` (n, s) and ``z = (I + G D)^-1 y[rows]``,
    ``G = E^T W``. W is made with s solves and kept, so that a solve costs one base solve and
    a dense product (where :func:`solver.eigen.factorize` with ``base=`` keeps only G and pays
    a second base solve)."""

    is_complex = False

    def __init__(self, M: sp.csr_matrix, base: eigen.Factor, rows: np.ndarray, D: np.ndarray):
        self.n = M.shape[0]
        self.matrix = M
        self.base = base
        self.backend = f"{base.backend}+signflip(s={rows.size})"
        self.rows = rows
        s = rows.size
        W = np.empty((self.n, s))
        chunk = 64  # unit right-hand sides per solve: small temporaries
        for j0 in range(0, s, chunk):
            j1 = min(s, j0 + chunk)
            E = np.zeros((self.n, j1 - j0))
            E[rows[j0:j1], np.arange(j1 - j0)] = 1.0
            W[:, j0:j1] = base.solve(E)
        G = W[rows]
        G = 0.5 * (G + G.T)
        # the capacitance matrix is factored, not inverted: an explicit (I + G D)^-1 loses
        # digits on the nearly singular M_0 of a small shift
        self._cap = sla.lu_factor(np.eye(s) + G @ D, check_finite=False)
        self._W = W
        self._D = D

    def _solve2(self, b: np.ndarray) -> np.ndarray:
        y = self.base.solve(b)
        z = sla.lu_solve(self._cap, y[self.rows], check_finite=False)
        return y - self._W @ (self._D @ z)


def twist_factor(
    op: BundleOperator, phases: np.ndarray, shifted: ShiftedFactor
) -> eigen.Factor | None:
    """A factorisation of ``A(phases) - sigma B(phases)`` (phases 0 or pi per cut) as an update
    of the phase-0 one ``shifted`` (same shift), or None when its sign flips touch more than
    :data:`TWIST_LOWRANK_MAX_FRACTION` of the free nodes (a new factorisation is then cheaper),
    when a probe solve misses :data:`TWIST_UPDATE_MAX_RESIDUAL`, or when the base is not a real
    factorisation of this operator."""
    base = shifted.factor
    if base.is_complex or base.n != op.n_free:
        return None
    A, B = op.matrices(phases)
    M = real_if_possible((A - shifted.sigma * B).tocsr())
    if M.dtype.kind == "c":
        return None
    D = (M - base.matrix).tocsr()
    D.eliminate_zeros()
    Dc = D.tocoo()
    rows = np.unique(np.concatenate([Dc.row, Dc.col])).astype(np.int64)
    if rows.size > TWIST_LOWRANK_MAX_FRACTION * op.n_free:
        return None
    if rows.size == 0:
        return base
    if op.n_free * rows.size > TWIST_UPDATE_MAX_ENTRIES:
        factor = eigen.factorize(M, base=base)
    else:
        with eigen.one_blas_thread(), stage("factorize (update)"):
            factor = SignFlipFactor(M, base, rows, D[rows][:, rows].toarray())
    probe = np.random.default_rng(0).uniform(-1.0, 1.0, op.n_free)
    resid = np.linalg.norm(M @ factor.solve(probe) - probe) / np.linalg.norm(probe)
    return factor if resid <= TWIST_UPDATE_MAX_RESIDUAL else None


def twisted_eigenvalues(
    mesh: SurfaceMesh,
    cuts: Sequence[Cut],
    op: BundleOperator,
    phases: np.ndarray,
    k: int,
    *,
    start: np.ndarray | None,
    shifted: ShiftedFactor | None,
    seed: int = 0,
) -> np.ndarray:
    """(t, k) float64: the k lowest eigenvalues of the real bundles twisted by ``phases`` (t,
    n_cuts) (0 or pi per cut) over ``op`` (the operator of ``mesh`` and ``cuts``), each a
    certified full solve to :data:`solver.phase_grid.GRID_TOL` (of :data:`TWIST_BUFFER` pairs
    more when ``shifted`` is given), the first started from
    ``start`` (n_free, j) and each later one from the previous one's lowest eigenvector (the
    ``"full"`` method of :func:`solver.phase_grid.phase_grid`).

    With the phase-0 factorisation ``shifted`` each twisted matrix is factored as an update of
    it (:func:`twist_factor`); without it, or where the update does not pay, each solve
    factors its own matrix."""
    if shifted is None:
        grid = phase_grid(
            mesh,
            k,
            cuts,
            PhasePlan("explicit", phases=tuple(map(tuple, phases))),
            order=op.order,
            boundary=op.boundary,
            seed=seed,
            operator=op,
            method="full",
            start=start,
        )
        return grid.eigenvalues[:, :k]
    k = check_k(k, op.n_free)
    kk = anchor_size(k, op.n_free, TWIST_BUFFER)
    abs_a0 = abs(op.matrices(np.zeros(op.n_cuts))[0]).tocsr()
    out = np.zeros((phases.shape[0], k))
    v0 = start
    with eigen.one_blas_thread():
        for row, ph in enumerate(phases):  # loops over the few twists
            factor = twist_factor(op, ph, shifted)
            res, _rel, _bnd = certified_solve(
                op,
                ph,
                k,
                kk,
                tol=GRID_TOL,
                seed=seed,
                abs_a0=abs_a0,
                v0=v0,
                factor=factor,
                sigma=None if factor is None else shifted.sigma,
            )
            out[row] = res.values[:k]
            v0 = res.vectors[:, 0]
    return out
