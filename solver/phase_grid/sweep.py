"""The phase-grid solver: anchors, projections, certification and enrichment over the grid."""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg as sla

from .. import eigen
from ..cuts import Cut
from ..discretize import BundleOperator
from ..eigen import eigenpairs
from ..mesh import SurfaceMesh
from ..spectrum import check_k, rotate_to_reference
from .certify import _error_bounds, _norms_from, _residual_norms, rounding_floors
from .matrices import _PhaseMatrix
from .plan import PhaseGrid, PhasePlan
from .reduced import _Basis, _Projector

#: Default relative eigenvalue tolerance that every reduced-basis point is certified to.
GRID_TOL = 1e-8
#: Enrichments (preconditioned block steps) of the reduced basis at one grid point before that
#: point is solved in full instead.
MAX_ENRICH = 3
#: Assumed factor by which one enrichment lowers a point's certified bound before one has been
#: measured there (measured on tori and genus-2/3 surfaces: 5x to 500x, typically 50x); with
#: MAX_ENRICH it decides whether enriching a point is expected to be cheaper than a full solve
#: (an enrichment costs a small fraction of a complex full solve).
ENRICH_RATE = 30.0


def _nearest_rows(grid: np.ndarray, targets: np.ndarray) -> list[int]:
    """Grid rows nearest (on the phase torus) to each target phase vector."""
    out = []
    for t in targets:
        d = np.angle(np.exp(1j * (grid - t[None, :])))
        out.append(int(np.argmin(np.sum(d * d, axis=1))))
    return out


@dataclass(frozen=True)
class ShiftedFactor:
    """A factorisation of the phase-0 matrix ``A_0 - sigma B_0`` with its shift: shared by the
    phase-0 spectrum, the enrichments of a grid and the harmonic Gram
    (:func:`solver.characters.harmonic_gram`)."""

    sigma: float
    factor: eigen.Factor


def phase_zero_factor(A0, B0) -> ShiftedFactor:
    """Factor ``A_0 - sigma B_0`` at the default shift (:func:`solver.eigen.default_shift`)."""
    sigma = eigen.default_shift(A0, B0)
    return ShiftedFactor(sigma, eigen.factorize((A0 - sigma * B0).tocsr()))


def excess_over_target(
    bnd: np.ndarray, theta: np.ndarray, nxt: float, floor: np.ndarray, tol: float
) -> float:
    """How far a point's bounds are above their targets (<= 1: certified). The target of
    an eigenvalue is ``tol``, or twice the part of its bound that its rounding level alone
    gives where that is larger (a near-zero eigenvalue of a badly scaled or sliver-ridden
    mesh): no solve can certify below that, so a point is not refined past it."""
    target = np.maximum(tol, 2.0 * _error_bounds(theta, np.zeros_like(theta), nxt, floor))
    return float(np.max(bnd / target, initial=0.0))


def certified_solve(
    op: BundleOperator,
    phases: np.ndarray,
    k: int,
    kk: int,
    *,
    tol: float,
    seed: int,
    abs_a0,
    v0=None,
    factor: eigen.Factor | None = None,
    sigma: float | None = None,
):
    """A full solve of ``kk >= k`` pairs at ``phases`` with certified bounds of the first k:
    returns (EigenResult, relative residuals (kk,), bounds (k,)).

    To the eigensolver's residual tolerance (or tol, if tighter); the quadratic bounds then
    lie far below tol. Should the certified bound of the k wanted pairs still exceed tol
    (tight clusters), once more at a tenth of the residual tolerance from a fresh start
    (a start block of converged eigenvectors spans an invariant subspace: the Krylov space
    breaks down). The tighter solve is kept only where it certifies better; at the rounding
    floor the first result stands, with its achieved bounds."""
    A, B = op.matrices(phases)

    def certify(res):
        """Relative residuals, bounds of the k wanted pairs, and their excess."""
        rel, eps = _residual_norms(A, B, res.vectors, res.values, op.mass_lower_bound)
        nxt = res.values[k] if res.values.size > k else np.inf
        floor = rounding_floors(abs_a0, res.vectors[:, :k])
        bnd = _error_bounds(res.values[:k], eps[:k], nxt, floor)
        return rel, bnd, excess_over_target(bnd, res.values[:k], nxt, floor, tol)

    res_tol = min(eigen.DEFAULT_TOL, tol)
    # Several zero modes (one per component with a trivial bundle) are known exactly: locked
    # from the start, they do not cost a multiplicity restart of the Lanczos iteration. A
    # single one is found at no extra cost.
    flat = getattr(op, "flat_sections", None)  # a solid's operator does not know them
    null = flat(phases) if flat is not None else np.zeros((op.n_free, 0))
    null_space = null if 2 <= null.shape[1] < kk else None
    res = eigenpairs(
        A, B, kk, seed=seed, v0=v0, tol=res_tol, factor=factor, sigma=sigma, null_space=null_space
    )
    rel, bnd, excess = certify(res)
    if excess > 1.0 and res.converged:
        try:
            res2 = eigenpairs(
                A,
                B,
                kk,
                seed=seed + 1,
                tol=0.1 * res_tol,
                factor=factor,
                sigma=sigma,
                null_space=null_space,
            )
        except eigen.EigenNoConvergence:
            res2 = None
        if res2 is not None:
            rel2, bnd2, _ = certify(res2)
            if bnd2.max() < bnd.max():
                res, rel, bnd = replace(res2, path=res.path + ">tighter"), rel2, bnd2
    return res, rel, bnd


def anchor_size(k: int, n_free: int, buffer: int | None = None) -> int:
    """Pairs of an anchor solve: k plus a buffer (default max(10, k // 4)), below n_free."""
    return min(k + (buffer if buffer is not None else max(10, k // 4)), n_free - 1)


def _one_blas_thread(fn):
    """Run ``fn`` with BLAS on one thread: the grid's dense steps (small projected pencils,
    (n, m) x (m, k) products with m ~ 100) lose more to thread start-up and, on a busy machine,
    to preempted threads than they gain (see :func:`solver.eigen.one_blas_thread`)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with eigen.one_blas_thread():
            return fn(*args, **kwargs)

    return wrapper


@_one_blas_thread
def phase_grid(
    mesh: SurfaceMesh,
    k: int,
    cuts: Sequence[Cut],
    plan: PhasePlan | None = None,
    order: int = 1,
    boundary: str = "neumann",
    vectors: bool = False,
    *,
    method: str = "reduced",
    tol: float = GRID_TOL,
    seed: int = 0,
    buffer: int | None = None,
    operator: BundleOperator | None = None,
    base_factor: ShiftedFactor | None = None,
    start: np.ndarray | None = None,
) -> PhaseGrid:
    """Eigenvalues (and optionally eigenvectors) at every phase vector of ``plan``.

    Parameters
    ----------
    mesh, k, cuts, order, boundary, vectors, seed
        As in :func:`solver.spectrum`.
    plan : PhasePlan
        The grid (default: families over the first 2 cuts, 9 phases in [0, pi] each).
    method : {"reduced", "full"}
        Certified reduced basis (default) or one full solve per point.
    tol : float
        Relative eigenvalue error every point is certified to (reduced method).
    buffer : int, optional
        Extra eigenvectors per anchor solve (default max(10, k // 4)); more buffer, fewer anchors.
    operator : BundleOperator, optional
        A prepared operator for (mesh, cuts, order, boundary), to share across calls.
    base_factor : ShiftedFactor, optional
        The factorisation of A_0 - sigma B_0 (:func:`phase_zero_factor`) to reuse for the
        phase-0 anchor and the enrichments (reduced method), e.g. from :func:`phase_zero`.
    start : (n_free, j) array, optional
        Start block of the first full solve of the full method (each later point starts from
        the previous point's lowest eigenvector), e.g. the phase-0 eigenvectors for bundles
        twisted away from it: fewer Lanczos steps than a random start.
    """
    plan = plan or PhasePlan()
    op = operator or BundleOperator(mesh, cuts, order=order, boundary=boundary)
    k = check_k(k, op.n_free)
    grid, fams = plan.grid(op.n_cuts)
    if method not in ("reduced", "full"):
        raise ValueError(f"method must be 'reduced' or 'full', got {method!r}")
    S = grid.shape[0]
    vals = np.zeros((S, k))
    bounds = np.zeros((S, k))
    resid = np.zeros((S, k))
    full = np.zeros(S, dtype=bool)
    paths = ["reduced"] * S
    vecs = np.zeros((S, op.n_free, k), dtype=np.complex128) if vectors else None

    A0, B0 = op.matrices(np.zeros(op.n_cuts))
    abs_a0 = abs(A0).tocsr()

    def _excess(bnd: np.ndarray, theta: np.ndarray, nxt: float, floor: np.ndarray) -> float:
        return excess_over_target(bnd, theta, nxt, floor, tol)

    def full_solve(row: int, kk: int, v0=None, factor=None, sigma=None):
        return certified_solve(
            op,
            grid[row],
            k,
            kk,
            tol=tol,
            seed=seed,
            abs_a0=abs_a0,
            v0=v0,
            factor=factor,
            sigma=sigma,
        )

    def store_full(row: int, res, rel, bnd) -> None:
        paths[row] = res.path
        vals[row] = res.values[:k]
        resid[row] = rel[:k]
        bounds[row] = bnd
        full[row] = True
        if vecs is not None:
            vecs[row] = res.vectors[:, :k]

    if method == "full" or S <= 2:
        prev = start
        for row in range(S):
            res, rel, bnd = full_solve(row, k, v0=prev)
            store_full(row, res, rel, bnd)
            prev = res.vectors[:, 0]
        return _finish(grid, vals, vecs, bounds, resid, full, fams, op, paths=paths)

    kk = anchor_size(k, op.n_free, buffer)
    groups = [f.rows for f in fams] if fams else [list(range(S))]
    # anchor eigenvectors by grid row: the phase-0 row is shared by every family
    basis_cache: dict[int, np.ndarray] = {}
    # The phase-0 factorisation: anchor solve at phase 0 and preconditioner of every enrichment.
    if base_factor is None:
        base_factor = phase_zero_factor(A0, B0)
    sigma, base = base_factor.sigma, base_factor.factor
    enriched: dict[int, int] = {}
    certified: set[int] = set()
    last_bound: dict[int, float] = {}
    sizes: list[int] = []

    amat = _PhaseMatrix(op.stiffness, op.free, op.n_nodes)
    bmat = _PhaseMatrix(op.mass, op.free, op.n_nodes)
    dinv = 1.0 / op.mass_lower_bound

    for rows in groups:
        rows_arr = np.asarray(rows)
        sub = grid[rows_arr]
        # Initial anchors: the ends of the sweep (for a family 0 and pi: real, cheaper solves);
        # the greedy loop below adds what is missing.
        if fams:
            targets = [sub[0], sub[-1]]
        else:
            targets = [sub[0]]
            far = np.argmax(np.sum(np.angle(np.exp(1j * (sub - sub[0]))) ** 2, axis=1))
            targets.append(sub[far])
        anchors = sorted({rows[i] for i in _nearest_rows(sub, np.array(targets))})
        V = _Basis(op.n_free)
        pa, pb = _Projector(amat), _Projector(bmat)

        def add(X: np.ndarray, V: _Basis = V, pa: _Projector = pa, pb: _Projector = pb) -> None:
            Q = V.extend(X)
            pa.extend(V, Q)
            pb.extend(V, Q)

        for a in anchors:
            if a not in basis_cache:
                res, rel, bnd = full_solve(
                    a, kk, factor=base if not np.any(grid[a]) else None, sigma=sigma
                )
                store_full(a, res, rel, bnd)
                basis_cache[a] = res.vectors
            add(basis_cache[a])

        def evaluate(row: int, V: _Basis = V, pa: _Projector = pa, pb: _Projector = pb) -> float:
            """Ritz pairs of ``row`` in the current basis, certified; returns the worst bound."""
            a_r, b_r = pa.project(grid[row]), pb.project(grid[row])
            kr = min(k + 1, V.m)
            theta, y = sla.eigh(a_r, b_r, subset_by_index=(0, kr - 1))
            x = V.times(y[:, :k])
            rel, eps = _norms_from(
                amat.apply(grid[row], x), bmat.apply(grid[row], x), theta[:k], dinv
            )
            nxt = theta[k] if theta.size > k else np.inf
            floor = rounding_floors(abs_a0, x)
            bnd = _error_bounds(theta[:k], eps, nxt, floor)
            vals[row], resid[row], bounds[row] = theta[:k], rel, bnd
            if vecs is not None:
                vecs[row] = x
            excess = _excess(bnd, theta[:k], nxt, floor)
            if excess <= 1.0:
                certified.add(row)  # a certified point stays certified as V grows
            return excess

        def improve(
            row: int, bound: float, V: _Basis = V, pa: _Projector = pa, pb: _Projector = pb
        ) -> None:
            """Enrich the basis at ``row`` or, when that is not expected to pay, solve it in full.

            ``bound`` is the point's excess over its target (> 1). Enrichment is chosen while
            the steps it is predicted to need (at the reduction rate measured at this point,
            else ENRICH_RATE) fit into MAX_ENRICH."""
            done = enriched.get(row, 0)
            rate = ENRICH_RATE
            if row in last_bound:
                rate = max(last_bound[row] / bound, 2.0)
            steps = int(np.ceil(np.log(bound) / np.log(rate)))
            if done + steps <= MAX_ENRICH:
                # a preconditioned block step from the point's Ritz vectors: one
                # multi-right-hand-side solve with the phase-0 factorisation
                enriched[row] = done + 1
                last_bound[row] = bound
                a_r, b_r = pa.project(grid[row]), pb.project(grid[row])
                _, y = sla.eigh(a_r, b_r, subset_by_index=(0, min(kk, V.m) - 1))
                add(base.solve(bmat.apply(grid[row], V.times(y))))
                return
            res, rel, bnd = full_solve(row, kk, sigma=sigma)
            store_full(row, res, rel, bnd)
            add(res.vectors)

        if fams and len(rows) > 2:
            # The middle of a sweep is the point farthest from both real anchors: settle it
            # first, so that the first pass over the sweep mostly certifies at once.
            mid = rows[len(rows) // 2]
            while not full[mid] and mid not in certified:
                improve(mid, evaluate(mid))
        while True:
            worst, worst_row = 0.0, -1
            for row in rows:  # loops over grid points only
                if full[row] or row in certified:
                    continue
                bound = evaluate(row)
                if bound > 1.0 and bound > worst:
                    worst, worst_row = bound, row
            if worst_row < 0:
                sizes.append(V.m)
                break
            improve(worst_row, worst)
    return _finish(
        grid,
        vals,
        vecs,
        bounds,
        resid,
        full,
        fams,
        op,
        paths=paths,
        enrichments=sum(enriched.values()),
        basis_size=max(sizes, default=0),
    )


def _finish(
    grid,
    vals,
    vecs,
    bounds,
    resid,
    full,
    fams,
    op: BundleOperator,
    *,
    paths: list[str],
    enrichments: int = 0,
    basis_size: int = 0,
) -> PhaseGrid:
    out_vecs = None
    if vecs is not None:
        lifted = np.stack([rotate_to_reference(op.lift(v)) for v in vecs])
        out_vecs = lifted
    return PhaseGrid(
        phases=grid,
        eigenvalues=vals,
        eigenvectors=out_vecs,
        error_bounds=bounds,
        residuals=resid,
        full_solve=full,
        families=fams,
        order=op.order,
        boundary=op.boundary,
        enrichments=enrichments,
        basis_size=basis_size,
        solve_paths=tuple(paths),
    )
