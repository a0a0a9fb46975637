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
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.linalg as sla

from . import eigen
from .cuts import Cut
from .discretize import BundleOperator
from .eigen import eigenpairs
from .mesh import SurfaceMesh
from .spectrum import check_k, rotate_to_reference

PLAN_KINDS = ("families", "lattice", "explicit")
#: Most characters a "lattice" plan may hold (m ** n_cuts).
LATTICE_CAP = 256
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
#: Eigenvalues below this fraction of the largest one of their row count as zero for relative
#: error bounds.
ZERO_SCALE = 1e-3


@dataclass(frozen=True)
class PhasePlan:
    """Which phase vectors to solve.

    Parameters
    ----------
    kind : {"families", "lattice", "explicit"}
        ``families`` (default): all phases 0, then for each of the first ``generators`` cuts
        (canonical shortest-first order) the phases ``s * pi / (steps - 1)``, s = 1 .. steps - 1,
        on that cut with the others 0. ``lattice``: every character with values in the ``roots``-th
        roots of unity, i.e. all phase vectors with entries in ``2 pi a / roots``; refused when
        ``roots ** n_cuts > cap``. ``explicit``: the rows of ``phases``.
    steps : int
        Phases per family including 0 (>= 2).
    generators : int
        G, number of families.
    roots : int
        m of the lattice plan (2 gives the real {0, pi}^n bundles).
    cap : int
        Largest lattice allowed.
    phases : tuple of tuples, optional
        The explicit (S, n_cuts) grid in radians.
    """

    kind: str = "families"
    steps: int = 9
    generators: int = 2
    roots: int = 2
    cap: int = LATTICE_CAP
    phases: tuple[tuple[float, ...], ...] | None = None

    def __post_init__(self) -> None:
        if self.kind not in PLAN_KINDS:
            raise ValueError(f"plan kind must be one of {PLAN_KINDS}, got {self.kind!r}")
        if self.kind == "families" and self.steps < 2:
            raise ValueError(f"a families plan needs steps >= 2 (0 and pi), got {self.steps}")
        if self.generators < 0:
            raise ValueError(f"generators must be >= 0, got {self.generators}")
        if self.kind == "lattice" and self.roots < 1:
            raise ValueError(f"lattice roots must be >= 1, got {self.roots}")
        if self.kind == "explicit":
            if self.phases is None:
                raise ValueError("an explicit plan needs phases: an (S, n_cuts) array in radians")
            object.__setattr__(
                self, "phases", tuple(tuple(float(x) for x in row) for row in self.phases)
            )

    def grid(self, n_cuts: int) -> tuple[np.ndarray, list[Family]]:
        """Phase vectors (S, n_cuts) and the families (rows of each one-parameter sweep)."""
        if self.kind == "families":
            g = min(self.generators, n_cuts)
            betas = np.arange(1, self.steps) * np.pi / (self.steps - 1)
            rows = [np.zeros(n_cuts)]
            fams = []
            for j in range(g):
                block = np.zeros((betas.size, n_cuts))
                block[:, j] = betas
                start = len(rows)
                rows.extend(block)
                fams.append(
                    Family(j, [0, *range(start, start + betas.size)], [0.0, *betas.tolist()])
                )
            return np.array(rows).reshape(len(rows), n_cuts), fams
        if self.kind == "lattice":
            size = self.roots**n_cuts
            if size > self.cap:
                raise ValueError(
                    f"a lattice plan with {self.roots} roots over {n_cuts} generators has "
                    f"{size} characters, more than the cap of {self.cap}; use the 'families' plan, "
                    "fewer roots, or raise the cap"
                )
            axes = np.arange(self.roots) * 2 * np.pi / self.roots
            mesh = np.meshgrid(*([axes] * n_cuts), indexing="ij")
            grid = np.stack([m.ravel() for m in mesh], axis=1) if n_cuts else np.zeros((1, 0))
            return grid.reshape(-1, n_cuts), []
        arr = np.asarray(self.phases, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] != n_cuts:
            raise ValueError(
                f"explicit phases have shape {arr.shape}; expected (S, {n_cuts}), one column per cut"
            )
        return arr, []


@dataclass(frozen=True)
class Family:
    """One phase sweep of a families plan: generator index, grid rows and their phases."""

    generator: int
    rows: list[int]
    betas: list[float]


@dataclass(frozen=True, eq=False)
class PhaseGrid:
    """Spectra of a phase grid.

    Attributes
    ----------
    phases : (S, n_cuts) float64, radians.
    eigenvalues : (S, k) float64, ascending per row.
    eigenvectors : (S, n_nodes, k) complex128 or None (rotated, see :func:`solver.spectrum`).
    error_bounds : (S, k) float64
        Certified relative error bound of every eigenvalue (see module docs); relative to
        max(|lambda|, ZERO_SCALE * max |lambda| of the row), so zero eigenvalues are measured
        against the row's scale.
    residuals : (S, k) float64
        Relative residuals ||A x - lambda B x|| / (||A x|| + |lambda| ||B x||).
    full_solve : (S,) bool
        True where the point was solved in the full space (an anchor or ``method="full"``).
    families : list of Family
    order, boundary : as in :class:`solver.Spectrum`.
    enrichments : int
        Block shift-invert enrichments of the reduced basis (reduced method).
    basis_size : int
        Columns of the final reduced basis (0 for the full method).
    solve_paths : tuple of str, one per grid point
        ``"reduced"`` for a point certified in the reduced basis, else the eigensolver's path
        of its full solve (:attr:`solver.EigenResult.path`, e.g. ``"lanczos"`` or
        ``"lanczos>cold-start"``; ``">kept"`` at the end where pairs were kept at their achieved
        residuals, ``">tighter"`` where a second solve at a tenth of the tolerance was kept).
    """

    phases: np.ndarray
    eigenvalues: np.ndarray
    eigenvectors: np.ndarray | None
    error_bounds: np.ndarray
    residuals: np.ndarray
    full_solve: np.ndarray
    families: list[Family] = field(default_factory=list)
    order: int = 1
    boundary: str = "neumann"
    enrichments: int = 0
    basis_size: int = 0
    solve_paths: tuple[str, ...] = ()

    @property
    def n_points(self) -> int:
        return int(self.phases.shape[0])


# --------------------------------------------------------------------------------------------------
# certification


def _column_sq_norms(x: np.ndarray) -> np.ndarray:
    """Squared 2-norms of the columns of real or complex x (n, k)."""
    xr = np.ascontiguousarray(x)
    if xr.dtype.kind == "c":
        v = xr.view(np.float64)  # (n, 2k): real and imaginary parts interleaved
        return np.einsum("ij,ij->j", v, v).reshape(-1, 2).sum(axis=1)
    return np.einsum("ij,ij->j", xr, xr)


def _norms_from(ax: np.ndarray, bx: np.ndarray, theta: np.ndarray, dinv: np.ndarray):
    """Relative residuals and ||r||_{B^-1} bounds from A x and B x (both overwritten)."""
    den = np.sqrt(_column_sq_norms(ax)) + np.abs(theta) * np.sqrt(_column_sq_norms(bx))
    np.multiply(bx, theta[None, :], out=bx)
    r = np.subtract(ax, bx, out=ax)
    rel = np.sqrt(_column_sq_norms(r)) / np.where(den > 0, den, 1.0)
    r *= np.sqrt(dinv)[:, None]
    eps = np.sqrt(_column_sq_norms(r))
    return rel, eps


def _residual_norms(A, B, x: np.ndarray, theta: np.ndarray, dlow: np.ndarray):
    """Relative residuals and ||r||_{B^-1} upper bounds for B-normalised columns x."""
    return _norms_from(np.asarray(A @ x), np.asarray(B @ x), theta, 1.0 / dlow)


class _PhaseMatrix:
    """``A(beta) x`` for many beta from the Fourier expansion: the real phase-independent part
    times x (real arithmetic on the real and imaginary parts), plus the few cut rows."""

    def __init__(self, expansion, free: np.ndarray, n_nodes: int) -> None:
        full = free.size == n_nodes
        c0 = expansion.constant
        self.const = c0 if full else c0[free][:, free].tocsr()
        self.terms = []
        for t in expansion.terms:
            if not full:
                t = t[free][:, free]
            t = t.tocsr()
            rows = np.flatnonzero(np.diff(t.indptr))
            cols = np.unique(t.indices)
            # compact (rows x cols) block: products touch only the cut rows of x
            self.terms.append((rows, cols, t[rows][:, cols].astype(np.complex128)))
        self.expansion = expansion

    def apply(self, phases: np.ndarray, x: np.ndarray) -> np.ndarray:
        """A(phases) @ x for x (n, q)."""
        out = _real_times(self.const, x)
        if self.terms:
            coef = self.expansion.coefficients(phases)
            for a, (rows, cols, t) in zip(coef, self.terms, strict=True):
                out[rows] += a * (t @ x[cols])
        return out


def _error_bounds(
    theta: np.ndarray, eps: np.ndarray, theta_next: float, floor: float | np.ndarray = 0.0
) -> np.ndarray:
    """Relative bounds from linear residual bounds, refined quadratically per Ritz cluster.

    ``floor`` is the absolute rounding level of the eigenvalues, one per eigenvalue or one for
    all (see :func:`rounding_floors`): no computed eigenvalue is closer to the exact one than
    that, whatever the residual says.
    """
    k = theta.size
    vals = np.append(theta, theta_next)
    e = np.append(eps, eps[-1] if k else 0.0)
    # Relative to |theta|, but a (numerically) zero eigenvalue is measured against 1e-3 of the
    # largest one: a relative error of a zero is meaningless.
    scale = np.maximum(np.abs(theta), ZERO_SCALE * np.abs(theta).max(initial=1e-300))
    # Clusters: consecutive Ritz values whose linear intervals overlap, or that are nearly equal.
    close = np.diff(vals) <= 2 * (e[:-1] + e[1:]) + 1e-6 * np.abs(vals[1:])
    starts = np.flatnonzero(np.r_[True, ~close])
    labels = np.cumsum(np.r_[True, ~close]) - 1
    out = np.empty(k)
    for c in range(starts.size):  # loops over clusters of the k Ritz values
        members = np.flatnonzero(labels == c)
        members = members[members < k]
        if members.size == 0:
            continue
        lo, hi = members[0], members[-1]
        left = vals[lo] - (vals[lo - 1] + e[lo - 1]) if lo > 0 else np.inf
        right = (vals[hi + 1] - e[hi + 1]) - vals[hi] if hi + 1 < vals.size else np.inf
        gap = min(left, right)
        eps_c = np.sqrt(np.sum(e[members] ** 2))
        lin = e[members]
        quad = eps_c**2 / gap if gap > 0 else np.inf
        out[members] = np.minimum(lin, quad)
    return (out + floor) / scale


def rounding_floors(abs_a, x: np.ndarray) -> np.ndarray:
    """Absolute rounding level of the Rayleigh quotients of B-normalised columns x (n, k):
    32 machine epsilons times ``|x|^T |A| |x|``, the size of the terms whose sum is x^H A x.

    ``abs_a`` is the entrywise modulus of the phase-0 stiffness matrix (a bundle's entries have
    the same modulus up to the few cut terms). A smooth low eigenvector weights the rows of |A|
    by their share of the mass, so a few sliver rows raise its level by their share only, not
    to the largest eigenvalue (32 eps max_i A_ii / B_ii, the worst case).
    """
    ax = np.abs(x)
    return 32.0 * np.finfo(np.float64).eps * np.einsum("ij,ij->j", ax, abs_a @ ax)


# --------------------------------------------------------------------------------------------------
# solver


def _gram_orthonormal(X: np.ndarray, floor: float) -> np.ndarray:
    """Orthonormal basis of span(X) from the eigen-decomposition of X^H X (BLAS-3, cheaper than a
    Householder QR for tall X), dropping directions with singular value below ``floor``.
    Real X gives a real basis."""
    w, U = np.linalg.eigh(X.conj().T @ X)
    keep = w > floor**2
    return X @ (U[:, keep] / np.sqrt(w[keep]))


class _Basis:
    """An orthonormal basis V = [R | C] of the reduced space: real columns R (from the real
    anchors, phases 0 and pi) kept in real arithmetic, complex columns C after them. Products
    with R cost half of complex ones."""

    def __init__(self, n: int) -> None:
        self.real = np.zeros((n, 0))
        self.cplx = np.zeros((n, 0), dtype=np.complex128)

    @property
    def m(self) -> int:
        return self.real.shape[1] + self.cplx.shape[1]

    def times(self, y: np.ndarray) -> np.ndarray:
        """V @ y for y (m, q) -> (n, q) complex."""
        r = self.real.shape[1]
        out = _real_times(self.real, np.asarray(y[:r], dtype=np.complex128))
        if self.cplx.shape[1]:
            out += self.cplx @ y[r:]
        return out

    def adjoint_times(self, X: np.ndarray) -> np.ndarray:
        """V^H X for X (n, q) real or complex -> (m, q) complex."""
        top = _real_times(self.real.T, X).astype(np.complex128, copy=False)
        return np.concatenate([top, self.cplx.conj().T @ X], axis=0)

    def rows(self, idx: np.ndarray, stop: int | None = None) -> np.ndarray:
        """V[idx, :stop] as a complex array."""
        out = np.concatenate([self.real[idx], self.cplx[idx]], axis=1).astype(np.complex128)
        return out if stop is None else out[:, :stop]

    def extend(self, X: np.ndarray) -> np.ndarray:
        """Append an orthonormal basis of the part of X orthogonal to V; returns the new columns.

        Two passes of block classical Gram-Schmidt against V first, so that only directions
        carrying less than 1e-12 of a column's norm are dropped (they are already in the span to
        rounding); then an orthonormalisation of the block, itself repeated once for
        orthogonality to rounding. Real X is kept real while V has no complex columns.
        """
        real = X.dtype.kind != "c" and not self.cplx.shape[1]
        X = np.asarray(X, dtype=np.float64 if real else np.complex128)
        floor = 1e-12 * float(np.linalg.norm(X, axis=0).max())
        for _ in range(2 if self.m else 0):
            X = X - self._project(X, real)
        q = _gram_orthonormal(X, floor)
        if self.m:
            q = q - self._project(q, real)
        q = _gram_orthonormal(q, 0.5)
        if real:
            self.real = np.concatenate([self.real, q], axis=1)
        else:
            self.cplx = np.concatenate([self.cplx, q], axis=1)
        return q

    def _project(self, X: np.ndarray, real: bool) -> np.ndarray:
        """V V^H X."""
        if real:
            return self.real @ (self.real.T @ X)
        return self.times(self.adjoint_times(X))


def _real_times(M, x: np.ndarray) -> np.ndarray:
    """Real M (sparse or dense) times x (n, q): real x directly, complex x as one real product on
    the interleaved real and imaginary parts."""
    if x.dtype.kind != "c":
        return np.asarray(M @ x)
    x = np.ascontiguousarray(x, dtype=np.complex128)
    return np.ascontiguousarray(M @ x.view(np.float64)).view(np.complex128)


class _Projector:
    """Projections V^H A(beta) V of the Fourier expansion of A onto a basis V that grows by
    blocks: extending V by q columns costs O(n m q), not O(n m^2)."""

    def __init__(self, matrix: _PhaseMatrix) -> None:
        self.matrix = matrix
        self.const = np.zeros((0, 0), dtype=np.complex128)
        self.terms = [np.zeros((0, 0), dtype=np.complex128) for _ in matrix.terms]
        self.m = 0

    def extend(self, V: _Basis, Q: np.ndarray) -> None:
        """Account for the columns Q (n, q), just appended to V (now m + q columns)."""
        m, mq = self.m, V.m
        # the phase-independent part is real symmetric: the lower block is the upper's adjoint
        up = V.adjoint_times(_real_times(self.matrix.const, Q))
        self.const = self._grown(self.const, up, up[:m].conj().T)
        for i, (rows, cols, t) in enumerate(self.matrix.terms):
            # a Fourier term alone is not symmetric: both off-diagonal blocks, on its rows only
            up = V.rows(rows).conj().T @ (t @ Q[cols])
            low = Q[rows].conj().T @ (t @ V.rows(cols, m))
            self.terms[i] = self._grown(self.terms[i], up, low)
        self.m = mq

    @staticmethod
    def _grown(block: np.ndarray, up: np.ndarray, low: np.ndarray) -> np.ndarray:
        m, mq = block.shape[0], up.shape[0]
        out = np.empty((mq, mq), dtype=np.complex128)
        out[:m, :m] = block
        out[:, m:] = up
        out[m:, :m] = low
        return out

    def project(self, phases: np.ndarray) -> np.ndarray:
        coef = self.matrix.expansion.coefficients(phases) if self.terms else np.zeros(0)
        out = self.const.copy()
        for a, t in zip(coef, self.terms, strict=True):
            out += a * t
        return 0.5 * (out + out.conj().T)


def _nearest_rows(grid: np.ndarray, targets: np.ndarray) -> list[int]:
    """Grid rows nearest (on the phase torus) to each target phase vector."""
    out = []
    for t in targets:
        d = np.angle(np.exp(1j * (grid - t[None, :])))
        out.append(int(np.argmin(np.sum(d * d, axis=1))))
    return out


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
        """How far a point's bounds are above their targets (<= 1: certified). The target of
        an eigenvalue is ``tol``, or twice the part of its bound that its rounding level alone
        gives where that is larger (a near-zero eigenvalue of a badly scaled or sliver-ridden
        mesh): no solve can certify below that, so a point is not refined past it."""
        target = np.maximum(tol, 2.0 * _error_bounds(theta, np.zeros_like(theta), nxt, floor))
        return float(np.max(bnd / target, initial=0.0))

    def full_solve(row: int, kk: int, v0=None, factor=None, sigma=None):
        A, B = op.matrices(grid[row])
        # To the eigensolver's residual tolerance (or tol, if tighter); the quadratic bounds then
        # lie far below tol. Should the certified bound of the k wanted pairs still exceed tol
        # (tight clusters), once more at a tenth of the residual tolerance from a fresh start
        # (a start block of converged eigenvectors spans an invariant subspace: the Krylov space
        # breaks down). The tighter solve is kept only where it certifies better; at the rounding
        # floor the first result stands, with its achieved bounds.
        def certify(res):
            """Relative residuals, bounds of the k wanted pairs, and their excess."""
            rel, eps = _residual_norms(A, B, res.vectors, res.values, op.mass_lower_bound)
            nxt = res.values[k] if res.values.size > k else np.inf
            floor = rounding_floors(abs_a0, res.vectors[:, :k])
            bnd = _error_bounds(res.values[:k], eps[:k], nxt, floor)
            return rel, bnd, _excess(bnd, res.values[:k], nxt, floor)

        res_tol = min(eigen.DEFAULT_TOL, tol)
        res = eigenpairs(A, B, kk, seed=seed, v0=v0, tol=res_tol, factor=factor, sigma=sigma)
        rel, bnd, excess = certify(res)
        if excess > 1.0 and res.converged:
            try:
                res2 = eigenpairs(A, B, kk, seed=seed + 1, tol=0.1 * res_tol, factor=factor,
                                  sigma=sigma)
            except eigen.EigenNoConvergence:
                res2 = None
            if res2 is not None:
                rel2, bnd2, _ = certify(res2)
                if bnd2.max() < bnd.max():
                    res, rel, bnd = replace(res2, path=res.path + ">tighter"), rel2, bnd2
        return res, rel, bnd

    def store_full(row: int, res, rel, bnd) -> None:
        paths[row] = res.path
        vals[row] = res.values[:k]
        resid[row] = rel[:k]
        bounds[row] = bnd
        full[row] = True
        if vecs is not None:
            vecs[row] = res.vectors[:, :k]

    if method == "full" or S <= 2:
        prev = None
        for row in range(S):
            res, rel, bnd = full_solve(row, k, v0=prev)
            store_full(row, res, rel, bnd)
            prev = res.vectors[:, 0]
        return _finish(grid, vals, vecs, bounds, resid, full, fams, op, paths=paths)

    kk = min(k + (buffer if buffer is not None else max(10, k // 4)), op.n_free - 1)
    groups = [f.rows for f in fams] if fams else [list(range(S))]
    # anchor eigenvectors by grid row: the phase-0 row is shared by every family
    basis_cache: dict[int, np.ndarray] = {}
    # The phase-0 factorisation: anchor solve at phase 0 and preconditioner of every enrichment.
    sigma = eigen.default_shift(A0, B0)
    base = eigen.factorize((A0 - sigma * B0).tocsr())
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
                res, rel, bnd = full_solve(a, kk, factor=base if not np.any(grid[a]) else None,
                                           sigma=sigma)
                store_full(a, res, rel, bnd)
                basis_cache[a] = res.vectors
            add(basis_cache[a])

        def evaluate(row: int, V: _Basis = V, pa: _Projector = pa, pb: _Projector = pb) -> float:
            """Ritz pairs of ``row`` in the current basis, certified; returns the worst bound."""
            a_r, b_r = pa.project(grid[row]), pb.project(grid[row])
            kr = min(k + 1, V.m)
            theta, y = sla.eigh(a_r, b_r, subset_by_index=(0, kr - 1))
            x = V.times(y[:, :k])
            rel, eps = _norms_from(amat.apply(grid[row], x), bmat.apply(grid[row], x),
                                   theta[:k], dinv)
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

        def improve(row: int, bound: float, V: _Basis = V, pa: _Projector = pa,
                    pb: _Projector = pb) -> None:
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
    return _finish(grid, vals, vecs, bounds, resid, full, fams, op, paths=paths,
                   enrichments=sum(enriched.values()), basis_size=max(sizes, default=0))


def _finish(grid, vals, vecs, bounds, resid, full, fams, op: BundleOperator, *,
            paths: list[str], enrichments: int = 0, basis_size: int = 0) -> PhaseGrid:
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
