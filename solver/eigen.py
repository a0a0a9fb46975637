"""Smallest eigenpairs of a Hermitian pencil A x = lambda B x by shift-invert Lanczos.

A is Hermitian positive semi-definite (a bundle Laplacian stiffness matrix), B Hermitian positive
definite (its mass matrix). With a shift ``sigma`` below the spectrum, M = A - sigma B is positive
definite and the operator C = M^{-1} B is self-adjoint in the B inner product <x, y>_B = x^H B y;
its largest eigenvalues theta = 1 / (lambda - sigma) belong to the smallest lambda. A thick-restart
block Lanczos iteration on C in that inner product (block classical Gram-Schmidt against the whole
basis, repeated when a vector loses too much norm; Cholesky QR within a block) gives the
eigenpairs; convergence is judged on the residuals in the original pencil (see
:func:`relative_residuals`), cheaply estimated between restarts and computed exactly for the result.
Real pencils (phases 0 or pi) run in real arithmetic, complex ones in complex arithmetic.

The solves with M come from :func:`factorize`:

* real M: a sparse Cholesky factorisation (CHOLMOD through ``cholespy``), or SciPy's SuperLU when
  ``cholespy`` is not importable.
* complex Hermitian M: M = Re(M) + i Im(M) where Re(M) is real symmetric positive definite
  (x^T Re(M) x = x^H M x for real x) and Im(M) only touches the few rows next to the cuts. Re(M) is
  factored by CHOLMOD and the imaginary part, supported on s rows, is added exactly by the
  Sherman-Morrison-Woodbury formula with an s x s dense capacitance matrix. One complex solve costs
  two real solves with two right-hand sides each. When s is large (the imaginary part is spread over
  the mesh) SuperLU factors the complex matrix directly.

Neither backend exposes a reusable symbolic factorisation through SciPy or cholespy, so every
:func:`factorize` call orders and factors from scratch; a phase sweep instead reuses a real base
factorisation through ``factorize(M, base=...)``, which only needs the s x s capacitance matrix per
phase (and one block of s solves per set of touched rows, cached on the base).

>>> import numpy as np, scipy.sparse as sp
>>> n = 200
>>> A = sp.diags([-np.ones(n - 1), 2 * np.ones(n), -np.ones(n - 1)], [-1, 0, 1], format="csr")
>>> B = sp.identity(n, format="csr")
>>> res = shift_invert_eigsh(A, B, 3)
>>> bool(np.allclose(res.values, 2 - 2 * np.cos(np.pi * np.arange(1, 4) / (n + 1))))
True
"""

from __future__ import annotations

import abc
import contextlib
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .tolerances import tol as _tol

try:  # CHOLMOD through cholespy; SciPy's SuperLU is the fallback.
    import cholespy as _cholespy
except ImportError:  # pragma: no cover - exercised only where cholespy is missing
    _cholespy = None

try:  # BLAS thread control (a declared dependency; optional for library users)
    from threadpoolctl import threadpool_limits as _threadpool_limits
except ImportError:  # pragma: no cover
    _threadpool_limits = None


def one_blas_thread() -> contextlib.AbstractContextManager[Any]:
    """Context in which BLAS runs on one thread.

    The Lanczos iteration's dense steps are products of the (j, n) basis with blocks of p <= 4
    vectors and p x p Cholesky factors: memory-bound, so extra BLAS threads add only their
    start-up and, on a busy machine, lose their time slices (bench/README.md, "Spectrum vs
    LaPy": with the default threads of a busy machine the eigensolver used to lose a third of
    its speed; pinned to one thread inside, it runs as with OPENBLAS_NUM_THREADS=1).
    """
    if _threadpool_limits is None:
        return contextlib.nullcontext()
    return _threadpool_limits(limits=1, user_api="blas")


Backend = Literal["auto", "cholmod", "superlu"]
Method = Literal["auto", "lanczos", "dense"]

#: Problems with at most this many unknowns are solved densely by ``method="auto"``.
DENSE_MAX_AUTO = 1000
#: Largest problem the dense path accepts at all (memory ~ 2 * 16 * n^2 bytes).
DENSE_MAX = 6000
#: The default shift is ``-SHIFT_FRACTION * trace(A) / (n * trace(B))``.
SHIFT_FRACTION = 1e-2
#: A complex matrix whose imaginary part touches more than
#: ``min(LOWRANK_MAX_ROWS, LOWRANK_MAX_FRACTION * n)`` rows is factored directly, not by a
#: low-rank update of its real part.
LOWRANK_MAX_ROWS = 4000
LOWRANK_MAX_FRACTION = 0.1
#: Default convergence tolerance on the relative residual (see :func:`relative_residuals`).
DEFAULT_TOL = _tol.eig_residual

HAVE_CHOLMOD = _cholespy is not None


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
        (see :func:`solver.eigenpairs.eigenpairs`).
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
        ladder (:func:`solver.eigenpairs.eigenpairs`) that kept pairs at their achieved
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


# --------------------------------------------------------------------------------------------
# input checks and small helpers


def _as_csr(M: object, name: str) -> sp.csr_matrix:
    if not sp.issparse(M):
        arr = np.asarray(M)
        if arr.ndim != 2:
            raise ValueError(f"{name} must be a square 2-D matrix, got an array of shape {arr.shape}")
        M = sp.csr_matrix(arr)
    out = sp.csr_matrix(M)
    if out.shape[0] != out.shape[1]:
        raise ValueError(f"{name} must be square, got shape {out.shape}")
    if out.dtype.kind not in "fc":
        out = out.astype(np.float64)
    elif out.dtype not in (np.float64, np.complex128):
        out = out.astype(np.complex128 if out.dtype.kind == "c" else np.float64)
    return out


def _real_if_possible(M: sp.csr_matrix) -> sp.csr_matrix:
    """The real part of ``M`` when its imaginary part is exactly zero, else ``M``."""
    if M.dtype.kind == "c" and not np.any(M.data.imag):
        return sp.csr_matrix((M.data.real.copy(), M.indices, M.indptr), shape=M.shape)
    return M


def _part(M: sp.csr_matrix, imag: bool) -> sp.csr_matrix:
    """Real or imaginary part as a new CSR matrix (no arrays shared with M), zeros dropped."""
    data = M.data.imag if imag else M.data.real
    out = sp.csr_matrix((data.copy(), M.indices.copy(), M.indptr.copy()), shape=M.shape)
    out.eliminate_zeros()
    return out


def typical_eigenvalue(A: sp.spmatrix, B: sp.spmatrix) -> float:
    """Scale of the low eigenvalues of the pencil: ``trace(A) / (n * trace(B))``.

    For P1 elements on a surface of area ``S`` this is about ``7 / S``; it scales like the
    eigenvalues under a change of units, so shifts and residual floors built on it do too.
    Returns 1.0 for a zero ``A``.
    """
    n = A.shape[0]
    ta = float(np.real(A.diagonal().sum()))
    tb = float(np.real(B.diagonal().sum()))
    if not (np.isfinite(ta) and np.isfinite(tb)) or ta <= 0.0 or tb <= 0.0:
        return 1.0
    return ta / (n * tb)


def default_shift(A: sp.spmatrix, B: sp.spmatrix) -> float:
    """Default shift ``sigma = -SHIFT_FRACTION * typical_eigenvalue(A, B)`` (negative)."""
    return -SHIFT_FRACTION * typical_eigenvalue(A, B)


def relative_residuals(
    A: sp.spmatrix,
    B: sp.spmatrix,
    values: np.ndarray,
    vectors: np.ndarray,
    scale: float | None = None,
) -> np.ndarray:
    """Relative residuals of approximate eigenpairs.

    ``||A x - lam B x|| / (||A x|| + max(|lam|, scale) ||B x||)`` per column, 2-norms. The floor
    ``scale`` (default :func:`typical_eigenvalue`) keeps the measure meaningful for a zero
    eigenvalue, where the textbook denominator ``||A x|| + |lam| ||B x||`` vanishes.

    Parameters
    ----------
    A, B : (n, n) sparse
    values : (k,) float
    vectors : (n, k) float or complex
    scale : float, optional

    Returns
    -------
    (k,) float64
    """
    X = np.asarray(vectors)
    if X.ndim == 1:
        X = X[:, None]
    lam = np.asarray(values, dtype=np.float64).reshape(-1)
    if lam.size != X.shape[1]:
        raise ValueError(f"{lam.size} eigenvalues for {X.shape[1]} eigenvectors")
    if scale is None:
        scale = typical_eigenvalue(A, B)
    return _residual_parts(A, B, lam, X, scale)[0]


def _residual_parts(
    A: sp.spmatrix, B: sp.spmatrix, lam: np.ndarray, X: np.ndarray, scale: float
) -> tuple[np.ndarray, np.ndarray]:
    """Relative residuals and ||B x||_2 per column, one column at a time (small temporaries;
    a column of a row-major block, e.g. the transpose of the Lanczos basis, is contiguous)."""
    res = np.empty(lam.size)
    nb_all = np.empty(lam.size)
    cplx = X.dtype.kind == "c"

    def sq(v: np.ndarray) -> float:
        w = v.view(np.float64) if cplx else v
        return float(w @ w)

    for c in range(lam.size):  # loops over the k eigenpairs
        x = np.ascontiguousarray(X[:, c])
        ax = A @ x
        bx = B @ x
        na, nb = np.sqrt(sq(ax)), np.sqrt(sq(bx))
        ax -= lam[c] * bx
        den = na + max(abs(lam[c]), scale) * nb
        res[c] = np.sqrt(sq(ax)) / den if den > 0 else np.sqrt(sq(ax))
        nb_all[c] = nb
    return res, nb_all


# --------------------------------------------------------------------------------------------
# factorisations


class Factor(abc.ABC):
    """A factorisation of a Hermitian positive definite sparse matrix M, for solves M x = b.

    Attributes
    ----------
    n : int
        Order of M.
    is_complex : bool
        M has a non-zero imaginary part.
    backend : str
        What does the work, e.g. ``"cholmod"``, ``"superlu"``, ``"cholmod+lowrank(s=126)"``.
    matrix : scipy.sparse.csr_matrix
        The factored matrix M (kept for low-rank updates and diagnostics).
    """

    n: int
    is_complex: bool
    backend: str
    matrix: sp.csr_matrix

    def solve(self, b: np.ndarray) -> np.ndarray:
        """Solve M x = b for b of shape (n,) or (n, r), real or complex; returns x like b."""
        b = np.asarray(b)
        if b.ndim not in (1, 2) or b.shape[0] != self.n:
            raise ValueError(
                f"right-hand side must have shape ({self.n},) or ({self.n}, r), got {b.shape}"
            )
        if b.ndim == 1:
            return self._solve2(b[:, None])[:, 0]
        return self._solve2(b)

    @abc.abstractmethod
    def _solve2(self, b: np.ndarray) -> np.ndarray:
        """Solve for a 2-D right-hand side (n, r)."""


class _RealFactor(Factor):
    """A factorisation of a real M; complex right-hand sides are split into real and imaginary."""

    is_complex = False

    def _solve2(self, b: np.ndarray) -> np.ndarray:
        if b.dtype.kind == "c":
            # a C-contiguous complex (n, r) array is the real (n, 2r) array of interleaved real
            # and imaginary parts: solve for all 2r columns at once, without copies
            bc = np.ascontiguousarray(b, dtype=np.complex128)
            x = self._solve_real(bc.view(np.float64))
            return x.view(np.complex128)
        return self._solve_real(np.ascontiguousarray(b, dtype=np.float64))

    @abc.abstractmethod
    def _solve_real(self, b: np.ndarray) -> np.ndarray:
        """Solve for a real C-contiguous (n, r) float64 right-hand side."""


class _CholmodFactor(_RealFactor):
    backend = "cholmod"

    def __init__(self, M: sp.csr_matrix) -> None:
        if _cholespy is None:  # pragma: no cover
            raise RuntimeError("cholespy is not installed; use backend='superlu'")
        n = M.shape[0]
        self.n = n
        self.matrix = M
        if n >= 2**31 - 1 or M.nnz >= 2**31 - 1:
            raise ValueError(f"matrix with n={n}, nnz={M.nnz} exceeds CHOLMOD's 32-bit indices")
        # cholespy re-sorts CSC input arrays in place but copies CSR input; a symmetric matrix
        # has the same arrays in both layouts, and CHOLMOD reads only its lower triangle.
        try:
            self._chol = _cholespy.CholeskySolverD(
                n,
                M.indptr.astype(np.int32),
                M.indices.astype(np.int32),
                np.ascontiguousarray(M.data, dtype=np.float64),
                _cholespy.MatrixType.CSR,
            )
        except ValueError as exc:
            if "positive definite" in str(exc):
                raise ValueError(
                    "the matrix to factor is not positive definite; for A - sigma B the shift "
                    "sigma must lie below the smallest eigenvalue (use a more negative sigma)"
                ) from None
            raise

    def _solve_real(self, b: np.ndarray) -> np.ndarray:
        x = np.empty_like(b)
        self._chol.solve(b if b.shape[1] > 1 else b[:, 0], x if b.shape[1] > 1 else x[:, 0])
        return x


class _SuperLUFactor(Factor):
    """SuperLU on a real or complex M with the symmetric-mode options suited to an HPD matrix."""

    def __init__(self, M: sp.csr_matrix) -> None:
        self.n = M.shape[0]
        self.matrix = M
        self.is_complex = M.dtype.kind == "c"
        self.backend = "superlu"
        # A Hermitian positive definite matrix needs no pivoting; the minimum degree ordering of
        # A^T + A keeps the fill of a symmetric pattern far below COLAMD's.
        self._lu = spla.splu(
            M.tocsc(),
            permc_spec="MMD_AT_PLUS_A",
            diag_pivot_thresh=0.0,
            options={"SymmetricMode": True},
        )

    def _solve2(self, b: np.ndarray) -> np.ndarray:
        if self.is_complex or b.dtype.kind != "c":
            dt = np.complex128 if (self.is_complex or b.dtype.kind == "c") else np.float64
            return self._lu.solve(np.asarray(b, dtype=dt))
        return self._lu.solve(b.real) + 1j * self._lu.solve(np.ascontiguousarray(b.imag))


class _SuperLURealFactor(_RealFactor):
    backend = "superlu"

    def __init__(self, M: sp.csr_matrix) -> None:
        self._inner = _SuperLUFactor(M)
        self.n = self._inner.n
        self.matrix = M

    def _solve_real(self, b: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(self._inner._lu.solve(b))


class _LowRankFactor(Factor):
    """M = M0 + U D U^T with a real factored M0 and a dense Hermitian D on s rows (Woodbury).

    M^{-1} = M0^{-1} - M0^{-1} U D (I + G D)^{-1} U^T M0^{-1}, G = U^T M0^{-1} U = (M0^{-1})[S, S].
    Real when D is real (e.g. phase pi on a phase-0 base).
    """

    def __init__(self, M: sp.csr_matrix, base: _RealFactor, rows: np.ndarray, D: np.ndarray,
                 G: np.ndarray) -> None:
        self.n = M.shape[0]
        self.matrix = M
        self.base = base
        self.rows = rows
        self.D = D
        self.is_complex = D.dtype.kind == "c"
        self.backend = f"{base.backend}+lowrank(s={rows.size})"
        cap = np.eye(rows.size, dtype=D.dtype) + G @ D
        self._cap = sla.lu_factor(cap, check_finite=False)

    def _solve2(self, b: np.ndarray) -> np.ndarray:
        dt = np.complex128 if (self.is_complex or b.dtype.kind == "c") else np.float64
        y = self.base._solve2(np.asarray(b, dtype=dt))
        z = sla.lu_solve(self._cap, y[self.rows], check_finite=False)
        corr = np.zeros_like(y)
        corr[self.rows] = self.D @ z
        return y - self.base._solve2(corr)


class _EmbeddedFactor(Factor):
    """Complex Hermitian M through CHOLMOD on the real symmetric 2n embedding [[R, -K], [K, R]]."""

    is_complex = True
    backend = "cholmod-embedded"

    def __init__(self, M: sp.csr_matrix) -> None:
        self.n = M.shape[0]
        self.matrix = M
        R = _part(M, imag=False)
        K = _part(M, imag=True)
        E = sp.bmat([[R, -K], [K, R]], format="csr")
        E.sort_indices()
        self._real = _CholmodFactor(E)

    def _solve2(self, b: np.ndarray) -> np.ndarray:
        b = np.asarray(b, dtype=np.complex128)
        rhs = np.ascontiguousarray(np.vstack([b.real, b.imag]))
        x = self._real._solve_real(rhs)
        return x[: self.n] + 1j * x[self.n :]


def _real_factor(M: sp.csr_matrix, backend: str) -> _RealFactor:
    if backend == "cholmod" or (backend == "auto" and HAVE_CHOLMOD):
        if not HAVE_CHOLMOD:
            raise RuntimeError(
                "backend='cholmod' needs the cholespy package (pip install cholespy); "
                "use backend='superlu' or 'auto'"
            )
        return _CholmodFactor(M)
    return _SuperLURealFactor(M)


def _inverse_block(base: _RealFactor, rows: np.ndarray) -> np.ndarray:
    """(M0^{-1})[rows, rows] by solves with unit vectors, in blocks that keep memory small."""
    n, s = base.n, rows.size
    G = np.empty((s, s))
    # a few right-hand sides at a time keep the (n, chunk) blocks (ours and CHOLMOD's) small
    chunk = int(max(4, min(32, 1_000_000 // max(n, 1))))
    for j0 in range(0, s, chunk):
        j1 = min(s, j0 + chunk)
        E = np.zeros((n, j1 - j0))
        E[rows[j0:j1], np.arange(j1 - j0)] = 1.0
        G[:, j0:j1] = base._solve_real(E)[rows]
    return 0.5 * (G + G.T)


def _touched_rows(D: sp.csr_matrix) -> np.ndarray:
    D = D.tocoo()
    return np.unique(np.concatenate([D.row, D.col])).astype(np.int64)


def factorize(
    M: sp.spmatrix,
    *,
    backend: Backend = "auto",
    base: Factor | None = None,
) -> Factor:
    """Factor a sparse Hermitian positive definite matrix for repeated solves.

    Parameters
    ----------
    M : (n, n) sparse, float64 or complex128
        Hermitian positive definite, e.g. A - sigma B with sigma below the spectrum.
    backend : {"auto", "cholmod", "superlu"}
        ``"cholmod"``: CHOLMOD (cholespy) for real M; for complex M CHOLMOD on Re(M) plus an exact
        low-rank correction for the imaginary part, or on the real 2n embedding when that part is
        spread over many rows. ``"superlu"``: SciPy's SuperLU on M itself (real or complex).
        ``"auto"``: CHOLMOD when cholespy is importable, with SuperLU for complex M whose imaginary
        part is not low rank; SuperLU otherwise.
    base : Factor, optional
        A factorisation of a *real* matrix M0 that differs from M only on a few rows and columns
        (e.g. the phase-0 matrix of a phase sweep). M is then solved by a Woodbury update of
        ``base``; the s x s block of M0^{-1} on those rows is cached on ``base``.

    Returns
    -------
    Factor
        With ``.solve(b)`` for (n,) or (n, r) real or complex right-hand sides.
    """
    if backend not in ("auto", "cholmod", "superlu"):
        raise ValueError(f"backend must be 'auto', 'cholmod' or 'superlu', got {backend!r}")
    Mc = _real_if_possible(_as_csr(M, "M"))
    if not Mc.has_sorted_indices:
        Mc = Mc.sorted_indices()
    n = Mc.shape[0]
    if base is not None:
        if base.n != n:
            raise ValueError(f"base factor has order {base.n}, but M has order {n}")
        if not isinstance(base, _RealFactor):
            raise ValueError(f"base must factor a real matrix, got backend {base.backend!r}")
        D = (Mc - base.matrix).tocsr()
        D.eliminate_zeros()
        if D.nnz == 0:
            return base
        rows = _touched_rows(D)
        cache: dict[bytes, np.ndarray] = base.__dict__.setdefault("_inverse_blocks", {})
        key = rows.tobytes()
        if key not in cache:
            cache[key] = _inverse_block(base, rows)
        Dd = D[rows][:, rows].toarray()
        return _LowRankFactor(Mc, base, rows, Dd, cache[key])
    if Mc.dtype.kind != "c":
        return _real_factor(Mc, backend)
    if backend == "superlu" or (backend == "auto" and not HAVE_CHOLMOD):
        return _SuperLUFactor(Mc)
    K = _part(Mc, imag=True)
    rows = _touched_rows(K)
    if rows.size > min(LOWRANK_MAX_ROWS, LOWRANK_MAX_FRACTION * n):
        if backend == "auto":
            return _SuperLUFactor(Mc)
        return _EmbeddedFactor(Mc)
    R = _part(Mc, imag=False)
    R.sort_indices()
    f0 = _real_factor(R, backend)
    G = _inverse_block(f0, rows)
    Dd = 1j * K[rows][:, rows].toarray()
    return _LowRankFactor(Mc, f0, rows, Dd, G)


# --------------------------------------------------------------------------------------------
# the eigensolver


def _start_block(
    v0: np.ndarray | None, n: int, p: int, dtype: Any, rng: np.random.Generator
) -> np.ndarray:
    """The first Lanczos block (p, n): v0 (or generic combinations of a block v0), completed by
    seeded random vectors."""
    def random(q: int) -> np.ndarray:
        x = rng.uniform(-1.0, 1.0, (q, n))
        if dtype is np.complex128:
            x = x + 1j * rng.uniform(-1.0, 1.0, (q, n))
        return x.astype(dtype)

    if v0 is None:
        return random(p)
    x = np.asarray(v0)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2 or x.shape[0] != n:
        raise ValueError(f"v0 must have shape ({n},) or ({n}, j), got {np.shape(v0)}")
    if not np.all(np.isfinite(x)) or not np.any(x):
        raise ValueError("v0 must be finite and not zero")
    if dtype is np.float64 and x.dtype.kind == "c":
        # a real pencil's eigenvectors are real up to a unit factor; keep both parts
        x = x.real + 0.6180339887 * x.imag
    x = x.astype(dtype)
    j = x.shape[1]
    if j > p:
        # generic combinations keep a component along every column of the block
        x = x @ rng.uniform(0.5, 1.5, (j, p))
    rows = np.ascontiguousarray(x.T)
    if rows.shape[0] < p:
        rows = np.vstack([rows, random(p - rows.shape[0])])
    return rows


def _check_k(k: object, n: int) -> int:
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
        raise ValueError(f"k must be a positive integer, got {k!r}")
    k = int(k)
    if k < 1:
        raise ValueError(f"k must be at least 1, got {k}")
    if k > n:
        raise ValueError(f"k={k} eigenpairs requested, but the problem has only n={n} unknowns")
    return k


def _dense(A: sp.csr_matrix, B: sp.csr_matrix, k: int, sigma: float, scale: float) -> EigenResult:
    Ad = A.toarray()
    Bd = B.toarray()
    w, X = sla.eigh(Ad, Bd, subset_by_index=[0, k - 1])
    res = relative_residuals(A, B, w, X, scale)
    return EigenResult(w, X, res, 0, 0, float(sigma), "dense", path="dense")


def shift_invert_eigsh(
    A: sp.spmatrix,
    B: sp.spmatrix,
    k: int,
    *,
    sigma: float | None = None,
    seed: int = 0,
    tol: float = DEFAULT_TOL,
    maxiter: int = 300,
    v0: np.ndarray | None = None,
    factor: Factor | None = None,
    ncv: int | None = None,
    method: Method = "auto",
    backend: Backend = "auto",
    block_size: int | None = None,
) -> EigenResult:
    """The ``k`` smallest eigenpairs of A x = lambda B x.

    Parameters
    ----------
    A : (n, n) sparse, Hermitian positive semi-definite (float64 or complex128)
    B : (n, n) sparse, Hermitian positive definite
    k : int
        Number of eigenpairs, 1 <= k <= n (k close to n only on the dense path).
    sigma : float, optional
        Shift below the spectrum; default :func:`default_shift` (a small negative multiple of the
        typical eigenvalue, so that a scaled mesh gets a scaled shift).
    seed : int
        Seed of the random start vector (and of the combination weights of a block ``v0``);
        equal inputs and seed give identical results.
    tol : float
        Every returned pair satisfies ``relative_residuals(...) <= tol``.
    maxiter : int
        Maximum number of Lanczos restarts.
    v0 : (n,) or (n, j) array, optional
        Start vector, or a block (e.g. the eigenvectors of a neighbouring phase) that is combined
        into one start vector.
    factor : Factor, optional
        A factorisation of ``A - sigma B`` to reuse (``sigma`` must then be given).
    ncv : int, optional
        Lanczos basis size, default ``max(ceil(1.8 k), k + 20, k + 2 block_size)`` rounded up
        to a multiple of ``block_size``. Memory: (ncv + block_size) vectors of length n.
    method : {"auto", "lanczos", "dense"}
        ``"auto"`` uses dense ``scipy.linalg.eigh`` for n <= DENSE_MAX_AUTO or when the basis
        would not be smaller than n.
    backend : {"auto", "cholmod", "superlu"}
        Passed to :func:`factorize` when ``factor`` is not given.
    block_size : int, optional
        Lanczos block size p; default 4 for a real pencil (a CHOLMOD solve with 4 right-hand
        sides costs about 2 single ones) and 2 for a complex one (each complex solve already
        carries 4 real right-hand sides). The p solves of a block share one call, and an
        (almost) degenerate eigenvalue of multiplicity up to p is resolved directly. When p or
        more (at least 2) copies of one eigenvalue are found below the largest wanted one, the
        converged vectors are locked and the iteration continues with a fresh random block of
        size multiplicity + 1, so copies beyond p are not missed (symmetric meshes: spheres,
        flat tori).

    Returns
    -------
    EigenResult
        ``values`` (k,) ascending, ``vectors`` (n, k) B-orthonormal (float64 for a real pencil,
        complex128 otherwise), ``residuals`` (k,).

    Raises
    ------
    EigenNoConvergence
        Fewer than k pairs reached ``tol`` within ``maxiter`` restarts; carries the converged ones.
    ValueError
        Bad shapes, k, sigma or options.
    """
    A = _real_if_possible(_as_csr(A, "A"))
    B = _real_if_possible(_as_csr(B, "B"))
    n = A.shape[0]
    if B.shape != A.shape:
        raise ValueError(f"A has shape {A.shape} but B has shape {B.shape}; they must match")
    k = _check_k(k, n)
    if method not in ("auto", "lanczos", "dense"):
        raise ValueError(f"method must be 'auto', 'lanczos' or 'dense', got {method!r}")
    if backend not in ("auto", "cholmod", "superlu"):
        raise ValueError(f"backend must be 'auto', 'cholmod' or 'superlu', got {backend!r}")
    if not (isinstance(tol, (int, float)) and 0.0 < tol < 1.0):
        raise ValueError(f"tol must be a relative residual in (0, 1), got {tol!r}")
    if isinstance(maxiter, bool) or not isinstance(maxiter, (int, np.integer)) or maxiter < 1:
        raise ValueError(f"maxiter must be a positive integer, got {maxiter!r}")
    if factor is not None and sigma is None:
        raise ValueError("a reused factor needs the sigma it was built with: pass sigma=...")
    scale = typical_eigenvalue(A, B)
    if sigma is None:
        sigma = default_shift(A, B)
    sigma = float(sigma)
    if not np.isfinite(sigma):
        raise ValueError(f"sigma must be finite, got {sigma}")
    is_complex = A.dtype.kind == "c" or B.dtype.kind == "c"
    if block_size is None:
        block_size = 2 if is_complex else 4
    if isinstance(block_size, bool) or not isinstance(block_size, (int, np.integer)) or block_size < 1:
        raise ValueError(f"block_size must be a positive integer, got {block_size!r}")
    p = int(block_size)
    if ncv is None:
        # measured on tori of 10k-160k vertices: about 1.8 k is fastest (fewer vectors to
        # orthogonalise against, one or two restarts more) and keeps the basis small
        ncv = max(-(-9 * k // 5), k + 20, k + 2 * p)
    ncv = int(p * -(-int(ncv) // p))  # a whole number of blocks
    use_dense = method == "dense" or (method == "auto" and (n <= DENSE_MAX_AUTO or ncv + p > n))
    if use_dense:
        if n > DENSE_MAX:
            raise ValueError(
                f"the dense eigensolver is limited to n <= {DENSE_MAX}, got n={n}; "
                f"ask for fewer eigenpairs (k={k}) so that the Lanczos basis fits"
            )
        return _dense(A, B, k, sigma, scale)
    if not (k + p <= ncv and ncv + p <= n):
        raise ValueError(
            f"the Lanczos basis size ncv={ncv} must satisfy k + block_size <= ncv <= n - "
            f"block_size (k={k}, block_size={p}, n={n}); "
            f"use method='dense' for k close to n"
        )
    dtype = np.complex128 if is_complex else np.float64
    if factor is None:
        factor = factorize((A - sigma * B).tocsr(), backend=backend)
    elif factor.n != n:
        raise ValueError(f"factor has order {factor.n}, but A has order {n}")
    elif factor.is_complex and not is_complex:
        raise ValueError("factor is complex but the pencil is real; factor A - sigma B instead")
    elif is_complex and not factor.is_complex:
        raise ValueError(
            "factor is real but the pencil is complex; factor A - sigma B (complex) instead, "
            "e.g. factorize(A - sigma * B, base=real_factor) to reuse a real factorisation"
        )
    rng = np.random.default_rng(seed)
    start = _start_block(v0, n, p, dtype, rng)
    with one_blas_thread():
        res = _lanczos(A, B, k, sigma, factor, start, ncv, p, tol, maxiter, dtype, rng, scale)
    # A Krylov method with block size p sees at most p copies of an exactly (or very nearly)
    # degenerate eigenvalue; further copies come only from rounding. When a cluster of p or more
    # found copies is followed by larger found eigenvalues, copies may be missing below them:
    # restart with the converged vectors locked and a fresh random block one larger than the
    # cluster, asking for one pair more, until no such cluster is left.
    solves, iterations = res.n_solves, res.iterations
    for _ in range(4):
        c = _inner_cluster_size(res.values, scale)
        if c < max(p, 2):
            break
        p = c + 1
        m = k + p * max(2, -(-(ncv - k) // p))
        if m + p > n:
            break
        start = _start_block(None, n, p, dtype, rng)
        theta = 1.0 / (res.values - sigma)
        locked = (np.ascontiguousarray(res.vectors.T), theta)
        with one_blas_thread():
            more = _lanczos(A, B, k + 1, sigma, factor, start, m, p, tol, maxiter, dtype, rng,
                            scale, locked=locked)
        solves += more.n_solves
        iterations += more.iterations
        res = EigenResult(more.values[:k], more.vectors[:, :k], more.residuals[:k], iterations,
                          solves, sigma, "lanczos", path="lanczos")
    return res


#: Found eigenvalues closer than this (relative) count as one cluster for the multiplicity check.
CLUSTER_RTOL = 1e-4


def _inner_cluster_size(values: np.ndarray, scale: float) -> int:
    """Size of the largest cluster of (nearly) equal values that is not at the top end."""
    lam = np.asarray(values)
    if lam.size < 2:
        return 1
    close = np.diff(lam) <= CLUSTER_RTOL * np.maximum(np.abs(lam[1:]), scale)
    # cluster ids: a new cluster starts wherever two neighbours are not close
    ids = np.concatenate([[0], np.cumsum(~close)])
    sizes = np.bincount(ids)
    inner = sizes[: ids[-1]]  # the cluster containing the largest value cannot lose copies
    return int(inner.max()) if inner.size else 1


def _lanczos(
    A: sp.csr_matrix,
    B: sp.csr_matrix,
    k: int,
    sigma: float,
    factor: Factor,
    start: np.ndarray,
    m: int,
    p: int,
    tol: float,
    maxiter: int,
    dtype: Any,
    rng: np.random.Generator,
    scale: float,
    locked: tuple[np.ndarray, np.ndarray] | None = None,
) -> EigenResult:
    """Thick-restart block Lanczos on C = M^{-1} B in the B inner product.

    ``locked`` = (X (q, n) rows, theta (q,)): converged eigenvectors to start from as if they were
    kept Ritz vectors of a previous cycle (``start`` is then made B-orthogonal to them).

    Invariant (columns of V^T are the basis vectors, stored as rows so each is contiguous):
    V[:j + p] is B-orthonormal and C V[:j]^T = V[:j + p]^T T[:j + p, :j], with T Hermitian
    block-tridiagonal, plus an arrowhead coupling to the kept Ritz vectors after a restart.
    ``start`` is the (p, n) first block.
    """
    n = A.shape[0]
    cplx = dtype is np.complex128
    V = np.empty((m + p, n), dtype=dtype)
    T = np.zeros((m + p, m), dtype=dtype)
    eta = 1.0 / np.sqrt(2.0)
    chunk = 2048  # columns per step of the restart rotation: its temporary stays small

    def bmul(W: np.ndarray) -> np.ndarray:
        """B applied to the rows of W, as rows (row by row: no transposed copies)."""
        out = np.empty_like(W)
        for a in range(W.shape[0]):
            out[a] = B @ W[a]
        return out

    def coefficients(BW: np.ndarray, j: int) -> np.ndarray:
        """H[a, b] = <V[a], W[b]>_B for a < j, given the rows of B W."""
        return np.conj(V[:j] @ np.conj(BW.T)) if cplx else V[:j] @ BW.T

    def norms(W: np.ndarray, BW: np.ndarray) -> np.ndarray:
        # Re(w^H B w) = sum(Re w Re Bw + Im w Im Bw): one real dot product per row, no
        # temporaries (the float64 views interleave real and imaginary parts)
        if cplx:
            d = np.einsum("ij,ij->i", W.view(np.float64), BW.view(np.float64))
        else:
            d = np.einsum("ij,ij->i", W, BW)
        return np.sqrt(np.maximum(d, 0.0))

    def orthogonalize(W: np.ndarray, BW: np.ndarray, j: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """B-orthogonalise the rows of W against V[:j]; classical Gram-Schmidt, repeated while
        a row loses more than 1 - 1/sqrt(2) of its norm. Returns W, B W, coefficients."""
        H = np.zeros((j, W.shape[0]), dtype=dtype)
        before = norms(W, BW)
        for _ in range(3):
            H2 = coefficients(BW, j)
            W = W - H2.T @ V[:j]
            H += H2
            BW = bmul(W)
            after = norms(W, BW)
            if np.all(after >= eta * before):
                break
            before = after
        return W, BW, H

    def orthonormalize(W: np.ndarray, BW: np.ndarray, j: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """B-orthonormal Q with W = R^T Q (R upper triangular), Q also B-orthogonal to V[:j].

        Cholesky QR twice; rows that are (numerically) dependent are replaced by random
        directions, with a zero row of R.
        """
        q = W.shape[0]
        scale0 = norms(W, BW)
        R = np.eye(q, dtype=dtype)
        for _ in range(2):
            G = np.conj(W) @ BW.T
            G = 0.5 * (G + np.conj(G.T))
            try:
                L = np.linalg.cholesky(G)  # G = L L^H
            except np.linalg.LinAlgError:
                break
            d = np.abs(np.diag(L))
            if d.min() <= 1e-8 * max(d.max(), np.finfo(float).tiny):
                break
            # rows: W = conj(L) Q, so Q = conj(L)^{-1} W (L is q x q, well conditioned here)
            Li = np.linalg.inv(np.conj(L)) if cplx else np.linalg.inv(L)
            W = Li @ W
            BW = Li @ BW
            R = np.conj(L.T) @ R
        else:
            return W, BW, R
        # rank-deficient block: Gram-Schmidt row by row (q is small) with random replacements
        Wc = W.copy()
        Q = np.empty_like(W)
        BQ = np.empty_like(W)
        Rr = np.zeros((q, q), dtype=dtype)
        for a in range(q):
            x = Wc[a]
            Bx = BW[a]
            for _ in range(2):
                if a:
                    c = np.conj(Q[:a] @ np.conj(Bx)) if cplx else Q[:a] @ Bx
                    x = x - c @ Q[:a]
                    Rr[:a, a] += c
                Bx = B @ x
            nx = float(np.sqrt(max(np.real(np.vdot(x, Bx)), 0.0)))
            if nx <= 1e-10 * max(float(scale0.max()), np.finfo(float).tiny):
                x = rng.uniform(-1.0, 1.0, n).astype(dtype)
                xx, Bxx, _h = orthogonalize(x[None, :], bmul(x[None, :]), j)
                x, Bx = xx[0], Bxx[0]
                for _ in range(2):
                    if a:
                        c = np.conj(Q[:a] @ np.conj(Bx)) if cplx else Q[:a] @ Bx
                        x = x - c @ Q[:a]
                    Bx = B @ x
                nr = float(np.sqrt(max(np.real(np.vdot(x, Bx)), 0.0)))
                Q[a], BQ[a] = x / nr, Bx / nr
            else:
                Q[a], BQ[a] = x / nx, Bx / nx
                Rr[a, a] = nx
        return Q, BQ, Rr @ R

    # Cheap residual estimates between restarts: for a Ritz pair (theta, x = V[:j]^T y) of the
    # first j vectors, C x - theta x = V[j:j+p]^T S with S = R y[j-p:j], so the residual in the
    # pencil is -(M V[j:j+p]^T S) / theta, whose norm needs only the p x p Gram matrix of
    # M V[j:j+p]^T. ||B x|| is taken from the last explicit check (initially sqrt(mean diag B)).
    bx_norm = float(np.sqrt(max(np.real(B.diagonal()).mean(), np.finfo(float).tiny)))
    calib = 1.0
    check_step = p * max(1, -(-8 // p))
    eps = np.finfo(float).eps
    # Checkpoints cost a dense eigensolve of T and 2p sparse products: after the first two, the
    # next one is put where the worst estimate, decreasing geometrically at its last observed
    # rate, is predicted to reach tol (half that distance, so an accelerating convergence is
    # not overshot by much; a full basis is always checked).
    last_check = (0, float("inf"))  # (solves, worst estimate) at the previous checkpoint
    next_check = 0

    def schedule(est: np.ndarray | None) -> int:
        nonlocal last_check
        worst = float(est.max()) if est is not None and est.size else float("inf")
        step = check_step
        solves0, worst0 = last_check
        if np.isfinite(worst) and tol < worst < worst0:
            rate = (np.log(worst0) - np.log(worst)) / max(n_solves - solves0, 1)
            need = (np.log(worst) - np.log(tol)) / rate
            step = max(step, p * int(0.5 * need / p))
        last_check = (n_solves, worst)
        return step

    def ritz(jj: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        Tj = T[:jj, :jj]
        theta, Y = np.linalg.eigh(0.5 * (Tj + np.conj(Tj.T)))
        theta, Y = theta[::-1], Y[:, ::-1]
        S = T[jj : jj + p, jj - p : jj] @ Y[jj - p : jj]
        return theta, Y, S, min(k, int(np.count_nonzero(theta > 0)))

    def estimate(theta: np.ndarray, S: np.ndarray, kk: int, jj: int) -> np.ndarray:
        Vr = V[jj : jj + p]
        MV = np.empty_like(Vr)
        for a in range(p):
            MV[a] = A @ Vr[a] - sigma * (B @ Vr[a])
        G = np.conj(MV) @ MV.T
        Sk = S[:, :kk]
        num = np.sqrt(np.maximum(np.real(np.sum(np.conj(Sk) * (G @ Sk), axis=0)), 0.0))
        lam = sigma + 1.0 / theta[:kk]
        den = (np.abs(lam) + np.maximum(np.abs(lam), scale)) * bx_norm
        return calib * num / theta[:kk] / den

    def exact(theta: np.ndarray, X: np.ndarray, kk: int, est: np.ndarray, S: np.ndarray):
        nonlocal calib, bx_norm
        lam = sigma + 1.0 / theta[:kk]
        res, nb = _residual_parts(A, B, lam, X, scale)
        bx_norm = float(nb.min())
        open_ = (res > tol) & (est[:kk] > 0)
        if np.any(open_):
            calib = float(np.clip(calib * np.max(res[open_] / est[:kk][open_]), 1e-2, 1e2))
        # Rounding floor: the Krylov residuals are at machine precision but the pencil residual
        # is not below tol; more iterations cannot help.
        stuck = bool(np.any(res > tol)) and bool(
            np.all(np.linalg.norm(S[:, :kk], axis=0)[res > tol] <= 10 * eps * theta[0])
        )
        return lam, res, stuck

    def fail(lam: np.ndarray, res: np.ndarray, it: int, why: str,
             stuck: bool) -> EigenNoConvergence:
        good = np.flatnonzero(res <= tol)
        good = good[np.argsort(lam[good])]
        worst = float(res.max()) if res.size else float("nan")
        best = None
        if lam.size == k:
            best = EigenResult(lam.copy(), np.array(V[:k].T), res.copy(), it, n_solves,
                               sigma, "lanczos", converged=False, path="lanczos")
        return EigenNoConvergence(
            f"shift-invert Lanczos converged {good.size} of {k} eigenpairs in {it} restart(s) "
            f"({n_solves} solves); worst relative residual {worst:.2e} > tol={tol:.1e}; {why}",
            lam[good],
            np.array(V[good].T),
            res[good],
            best=best,
            stuck=stuck,
        )

    nkeep = 0  # Ritz vectors kept from the previous cycle
    if locked is not None:
        nkeep = locked[0].shape[0]
        V[:nkeep] = locked[0]
        T[np.arange(nkeep), np.arange(nkeep)] = locked[1]
        start, Bstart, _h = orthogonalize(start, bmul(start), nkeep)
        start, Bstart, _h = orthogonalize(start, Bstart, nkeep)
    # first block
    Q0, BQ, _r = orthonormalize(start, bmul(start), nkeep)
    V[nkeep : nkeep + p] = Q0
    n_solves = 0
    it = 0
    j = nkeep
    while True:
        # expand the block V[j:j+p]
        W = factor.solve(np.ascontiguousarray(BQ.T)).T
        n_solves += p
        if not cplx and W.dtype.kind == "c":
            W = W.real
        W = np.ascontiguousarray(W, dtype=dtype)
        # Local block recurrence first (coupling to the current block and, past the kept Ritz
        # vectors, to the previous one, known from T); the full re-orthogonalisation then
        # removes rounding-level components only, so one pass is nearly always enough.
        Hloc = np.zeros((j + p, p), dtype=dtype)
        Hloc[j:] = np.conj(BQ) @ W.T
        if j > nkeep:
            Hloc[j - p : j] = np.conj(T[j : j + p, j - p : j].T)
        lo = j - p if j > nkeep else j
        W = W - Hloc[lo:].T @ V[lo : j + p]
        W, BW, H = orthogonalize(W, bmul(W), j + p)
        T[: j + p, j : j + p] = H + Hloc
        Qn, BQ, R = orthonormalize(W, BW, j + p)
        V[j + p : j + 2 * p] = Qn
        T[j + p : j + 2 * p, j : j + p] = R
        j += p
        full = j == m
        if not full and (j < k + p or n_solves < next_check):
            continue
        # checkpoint: Ritz pairs of V[:j] and cheap estimates of their pencil residuals
        theta, Y, S, kk = ritz(j)
        est = estimate(theta, S, kk, j) if kk else np.zeros(0)
        ready = kk == k and bool(np.all(est <= tol))
        next_check = n_solves + schedule(est if kk == k else None)
        if not (full or ready):
            continue
        if full:
            it += 1
        # thick restart: rotate V[:keep] to the leading Ritz vectors (in place, by column
        # chunks); keep k plus up to half the free space (more as pairs converge), with
        # m - keep a whole number of blocks
        nconv_est = int(np.count_nonzero(est <= tol))
        target = max(kk, min(m - p, k + min(nconv_est, (m - k) // 2)))
        keep = m - p * ((m - target + p - 1) // p)
        if keep < kk:
            keep += p
        keep = min(keep, j)
        Yk = np.ascontiguousarray(Y[:, :keep].T)
        for c0 in range(0, n, chunk):
            V[:keep, c0 : c0 + chunk] = Yk @ V[:j, c0 : c0 + chunk]
        lam = sigma + 1.0 / theta[:kk]
        if ready or it >= maxiter:
            lam, res, stuck = exact(theta, V[:kk].T, kk, est, S)
            if kk == k and np.all(res <= tol):
                break
            if stuck:
                raise fail(lam, res, it, "the residuals stopped at the rounding floor; ask for "
                           "a larger tol", True)
            if it >= maxiter:
                raise fail(lam, res, it, f"raise maxiter or ncv (ncv={m})", False)
        # continue from the kept Ritz vectors and the last block
        if keep < j:
            V[keep : keep + p] = V[j : j + p]
        T[:] = 0
        T[np.arange(keep), np.arange(keep)] = theta[:keep]
        T[keep : keep + p, :keep] = S[:, :keep]
        nkeep = keep
        j = keep
    # Return the first kk rows of V without a second (n, k) array: theta is descending, so the
    # rows are already in ascending eigenvalue order; shrink V in place and hand out its
    # transpose.
    del W, BW, Qn, Q0, BQ
    V = V[:kk].copy() if not V.flags.owndata else V
    V.resize((kk, n), refcheck=False)
    return EigenResult(
        values=lam,
        vectors=V.T,
        residuals=res,
        iterations=it,
        n_solves=n_solves,
        sigma=sigma,
        method="lanczos",
        path="lanczos",
    )
