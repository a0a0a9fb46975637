"""The phase-grid solver: anchors, projections, certification and enrichment over the grid.

:func:`phase_grid` plans the grid, then either solves every point in full (:func:`_solve_each`)
or runs :class:`_ReducedSweep` over each family: anchors solved in full, Ritz pairs of every
point in the reduced basis certified by their full-space residuals, the basis enriched at the
worst point, or that point solved in full as a fallback when enriching is not expected to pay.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import ParamSpec, TypeVar

import numpy as np
import scipy.linalg as sla

from .. import eigen
from ..cuts import Cut
from ..discretize import BundleOperator
from ..eigen import eigenpairs
from ..mesh import SurfaceMesh
from ..spectrum import check_k, rotate_to_reference
from ..tolerances import GRID_ROUNDING_MARGIN, GRID_TIGHTER_FACTOR, GRID_TOL
from .certify import error_bounds, norms_from, residual_norms, rounding_floors
from .matrices import PhaseMatrix
from .plan import Family, PhaseGrid, PhasePlan
from .reduced import Projector, ReducedBasis

#: Enrichments (preconditioned block steps) of the reduced basis at one grid point before that
#: point is solved in full instead.
MAX_ENRICH = 3
#: Assumed factor by which one enrichment lowers a point's certified bound before one has been
#: measured there (measured on tori and genus-2/3 surfaces: 5x to 500x, typically 50x); with
#: MAX_ENRICH it decides whether enriching a point is expected to be cheaper than a full solve
#: (an enrichment costs a small fraction of a complex full solve).
ENRICH_RATE = 30.0

P = ParamSpec("P")
R = TypeVar("R")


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
    margin = GRID_ROUNDING_MARGIN * error_bounds(theta, np.zeros_like(theta), nxt, floor)
    target = np.maximum(tol, margin)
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
        rel, eps = residual_norms(A, B, res.vectors, res.values, op.mass_lower_bound)
        nxt = res.values[k] if res.values.size > k else np.inf
        floor = rounding_floors(abs_a0, res.vectors[:, :k])
        bnd = error_bounds(res.values[:k], eps[:k], nxt, floor)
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
                tol=GRID_TIGHTER_FACTOR * res_tol,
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


def on_one_blas_thread(fn: Callable[P, R]) -> Callable[P, R]:
    """Run ``fn`` with BLAS on one thread: the grid's dense steps (small projected pencils,
    (n, m) x (m, k) products with m ~ 100) lose more to thread start-up and, on a busy machine,
    to preempted threads than they gain (see :func:`solver.eigen.one_blas_thread`)."""

    @functools.wraps(fn)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        with eigen.one_blas_thread():
            return fn(*args, **kwargs)

    return wrapper


class _GridRows:
    """The per-point results of a grid being filled: eigenvalues, bounds, residuals, which
    points were solved in full and how, and (optionally) the eigenvectors."""

    def __init__(self, S: int, n_free: int, k: int, vectors: bool) -> None:
        self.k = k
        self.vals = np.zeros((S, k))
        self.bounds = np.zeros((S, k))
        self.resid = np.zeros((S, k))
        self.full = np.zeros(S, dtype=bool)
        self.paths = ["reduced"] * S
        self.vecs = np.zeros((S, n_free, k), dtype=np.complex128) if vectors else None

    def store_full(self, row: int, res: eigen.EigenResult, rel: np.ndarray, bnd: np.ndarray):
        """Record the full solve ``res`` of ``row`` with its residuals and bounds."""
        k = self.k
        self.paths[row] = res.path
        self.vals[row] = res.values[:k]
        self.resid[row] = rel[:k]
        self.bounds[row] = bnd
        self.full[row] = True
        if self.vecs is not None:
            self.vecs[row] = res.vectors[:, :k]

    def result(
        self, grid: np.ndarray, fams: list[Family], op: BundleOperator, **kw: int
    ) -> PhaseGrid:
        """The finished :class:`PhaseGrid` (``kw``: enrichments, basis_size)."""
        return grid_result(
            grid,
            self.vals,
            self.vecs,
            self.bounds,
            self.resid,
            self.full,
            fams,
            op,
            paths=self.paths,
            **kw,
        )


class _ReducedSweep:
    """The certified reduced-basis method over a grid, one group of rows (a family sweep) at a
    time: anchors, certification of the Ritz pairs, enrichment or a full solve as fallback."""

    def __init__(
        self,
        op: BundleOperator,
        grid: np.ndarray,
        out: _GridRows,
        kk: int,
        *,
        tol: float,
        seed: int,
        abs_a0,
        base_factor: ShiftedFactor,
    ) -> None:
        self.op, self.grid, self.out, self.k, self.kk = op, grid, out, out.k, kk
        self.tol, self.seed, self.abs_a0 = tol, seed, abs_a0
        self.sigma, self.base = base_factor.sigma, base_factor.factor
        self.amat = PhaseMatrix(op.stiffness, op.free, op.n_nodes)
        self.bmat = PhaseMatrix(op.mass, op.free, op.n_nodes)
        self.dinv = 1.0 / op.mass_lower_bound
        # anchor eigenvectors by grid row: the phase-0 row is shared by every family
        self.basis_cache: dict[int, np.ndarray] = {}
        self.enriched: dict[int, int] = {}
        self.certified: set[int] = set()
        self.last_bound: dict[int, float] = {}
        self.sizes: list[int] = []
        self.V = ReducedBasis(op.n_free)
        self.pa, self.pb = Projector(self.amat), Projector(self.bmat)

    # -- plan -----------------------------------------------------------------------------

    def anchors(self, rows: list[int], family: bool) -> list[int]:
        """Initial anchors of a group: the ends of the sweep (for a family 0 and pi: real,
        cheaper solves), else its first point and the one farthest from it; the greedy loop
        of :meth:`settle` adds what is missing."""
        sub = self.grid[np.asarray(rows)]
        if family:
            targets = [sub[0], sub[-1]]
        else:
            targets = [sub[0]]
            far = np.argmax(np.sum(np.angle(np.exp(1j * (sub - sub[0]))) ** 2, axis=1))
            targets.append(sub[far])
        return sorted({rows[i] for i in _nearest_rows(sub, np.array(targets))})

    def full_solve(self, row: int, factor: eigen.Factor | None = None) -> eigen.EigenResult:
        """Solve ``row`` in full (kk pairs, the phase-0 shift) and record it."""
        res, rel, bnd = certified_solve(
            self.op,
            self.grid[row],
            self.k,
            self.kk,
            tol=self.tol,
            seed=self.seed,
            abs_a0=self.abs_a0,
            factor=factor,
            sigma=self.sigma,
        )
        self.out.store_full(row, res, rel, bnd)
        return res

    # -- reduce ---------------------------------------------------------------------------

    def start_group(self, rows: list[int], family: bool) -> None:
        """A fresh reduced basis for the group ``rows``, spanned by its anchors' eigenvectors
        (solved here unless another group solved them)."""
        self.V = ReducedBasis(self.op.n_free)
        self.pa, self.pb = Projector(self.amat), Projector(self.bmat)
        for a in self.anchors(rows, family):
            if a not in self.basis_cache:
                zero = not np.any(self.grid[a])
                self.basis_cache[a] = self.full_solve(a, self.base if zero else None).vectors
            self.add(self.basis_cache[a])

    def add(self, X: np.ndarray) -> None:
        """Extend the basis by span(X) and the projections by the new columns."""
        Q = self.V.extend(X)
        self.pa.extend(self.V, Q)
        self.pb.extend(self.V, Q)

    def ritz(self, row: int, count: int) -> tuple[np.ndarray, np.ndarray]:
        """The ``count`` lowest Ritz values and coefficient vectors (m, count) at ``row``."""
        a_r, b_r = self.pa.project(self.grid[row]), self.pb.project(self.grid[row])
        return sla.eigh(a_r, b_r, subset_by_index=(0, count - 1))

    # -- certify --------------------------------------------------------------------------

    def evaluate(self, row: int) -> float:
        """Ritz pairs of ``row`` in the current basis, certified and recorded; returns the
        excess of their bounds over the target (<= 1: certified)."""
        k, out, phases = self.k, self.out, self.grid[row]
        theta, y = self.ritz(row, min(k + 1, self.V.m))
        x = self.V.times(y[:, :k])
        ax, bx = self.amat.apply(phases, x), self.bmat.apply(phases, x)
        rel, eps = norms_from(ax, bx, theta[:k], self.dinv)
        nxt = theta[k] if theta.size > k else np.inf
        floor = rounding_floors(self.abs_a0, x)
        bnd = error_bounds(theta[:k], eps, nxt, floor)
        out.vals[row], out.resid[row], out.bounds[row] = theta[:k], rel, bnd
        if out.vecs is not None:
            out.vecs[row] = x
        excess = excess_over_target(bnd, theta[:k], nxt, floor, self.tol)
        if excess <= 1.0:
            self.certified.add(row)  # a certified point stays certified as V grows
        return excess

    def open_row(self, row: int) -> bool:
        """``row`` is neither solved in full nor certified yet."""
        return not self.out.full[row] and row not in self.certified

    # -- enrich or fall back --------------------------------------------------------------

    def improve(self, row: int, bound: float) -> None:
        """Enrich the basis at ``row`` or, when that is not expected to pay, solve it in full.

        ``bound`` is the point's excess over its target (> 1). Enrichment is chosen while
        the steps it is predicted to need (at the reduction rate measured at this point,
        else ENRICH_RATE) fit into MAX_ENRICH."""
        done = self.enriched.get(row, 0)
        rate = ENRICH_RATE
        if row in self.last_bound:
            rate = max(self.last_bound[row] / bound, 2.0)
        steps = int(np.ceil(np.log(bound) / np.log(rate)))
        if done + steps <= MAX_ENRICH:
            self.enriched[row] = done + 1
            self.last_bound[row] = bound
            self.enrich(row)
            return
        self.add(self.full_solve(row).vectors)

    def enrich(self, row: int) -> None:
        """A preconditioned block step from the point's Ritz vectors: one
        multi-right-hand-side solve with the phase-0 factorisation."""
        _, y = self.ritz(row, min(self.kk, self.V.m))
        self.add(self.base.solve(self.bmat.apply(self.grid[row], self.V.times(y))))

    def settle(self, rows: list[int], family: bool) -> None:
        """Certify every point of the group ``rows``: improve the worst open point until none
        is left. The middle of a family sweep, farthest from both real anchors, goes first, so
        that the first pass over the sweep mostly certifies at once."""
        self.start_group(rows, family)
        if family and len(rows) > 2:
            mid = rows[len(rows) // 2]
            while self.open_row(mid):
                self.improve(mid, self.evaluate(mid))
        while True:
            worst, worst_row = 0.0, -1
            for row in rows:  # loops over grid points only
                if not self.open_row(row):
                    continue
                bound = self.evaluate(row)
                if bound > 1.0 and bound > worst:
                    worst, worst_row = bound, row
            if worst_row < 0:
                self.sizes.append(self.V.m)
                return
            self.improve(worst_row, worst)


def _solve_each(
    op: BundleOperator,
    grid: np.ndarray,
    out: _GridRows,
    *,
    tol: float,
    seed: int,
    abs_a0,
    start: np.ndarray | None,
) -> None:
    """The full method: every point solved in full, each started from the previous point's
    lowest eigenvector (the first from ``start``)."""
    prev = start
    for row in range(grid.shape[0]):
        res, rel, bnd = certified_solve(
            op, grid[row], out.k, out.k, tol=tol, seed=seed, abs_a0=abs_a0, v0=prev
        )
        out.store_full(row, res, rel, bnd)
        prev = res.vectors[:, 0]


@on_one_blas_thread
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
    out = _GridRows(S, op.n_free, k, vectors)
    A0, B0 = op.matrices(np.zeros(op.n_cuts))
    abs_a0 = abs(A0).tocsr()
    if method == "full" or S <= 2:
        _solve_each(op, grid, out, tol=tol, seed=seed, abs_a0=abs_a0, start=start)
        return out.result(grid, fams, op)
    # The phase-0 factorisation: anchor solve at phase 0 and preconditioner of every enrichment.
    if base_factor is None:
        base_factor = phase_zero_factor(A0, B0)
    sweep = _ReducedSweep(
        op,
        grid,
        out,
        anchor_size(k, op.n_free, buffer),
        tol=tol,
        seed=seed,
        abs_a0=abs_a0,
        base_factor=base_factor,
    )
    groups = [f.rows for f in fams] if fams else [list(range(S))]
    for rows in groups:
        sweep.settle(rows, family=bool(fams))
    return out.result(
        grid,
        fams,
        op,
        enrichments=sum(sweep.enriched.values()),
        basis_size=max(sweep.sizes, default=0),
    )


def grid_result(
    grid: np.ndarray,
    vals: np.ndarray,
    vecs: np.ndarray | None,
    bounds: np.ndarray,
    resid: np.ndarray,
    full: np.ndarray,
    fams: list[Family],
    op: BundleOperator,
    *,
    paths: list[str],
    enrichments: int = 0,
    basis_size: int = 0,
) -> PhaseGrid:
    """A :class:`PhaseGrid` from per-point arrays; eigenvectors (S, n_free, k) of the free
    nodes are lifted to all nodes and rotated to the reference node."""
    out_vecs = None
    if vecs is not None:
        out_vecs = np.stack([rotate_to_reference(op.lift(v)) for v in vecs])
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
