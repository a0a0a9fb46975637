"""The ``k`` smallest eigenpairs of a Hermitian pencil: checks, dense path, Lanczos driver.

:func:`shift_invert_eigsh` checks its arguments, solves small problems densely, factors
A - sigma B and runs :func:`solver.eigen.lanczos.lanczos`; copies of a degenerate eigenvalue
beyond the block size are found by restarting with the converged vectors locked.

The p solves of a block share one call, and an (almost) degenerate eigenvalue of multiplicity
up to p is resolved directly. When p or more (at least 2) copies of one eigenvalue are found
below the largest wanted one, the converged vectors are locked and the iteration continues with
a fresh random block of size multiplicity + 1, so copies beyond p are not missed (symmetric
meshes: spheres, flat tori). Known null vectors (``null_space``) are B-orthonormalised and
locked from the start, so the iteration only looks for the other k - q pairs and q >= p copies
of the eigenvalue 0 do not force that multiplicity restart.
"""

from __future__ import annotations

from typing import Any, Literal, NamedTuple

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from ..checks import check_positive_int
from ..profiling import stage
from ..tolerances import CLUSTER_RTOL
from .factor import Backend, Factor, factorize
from .lanczos import lanczos
from .pencil import (
    DEFAULT_TOL,
    as_csr,
    default_shift,
    real_if_possible,
    relative_residuals,
    typical_eigenvalue,
)
from .result import EigenResult
from .threads import one_blas_thread

Method = Literal["auto", "lanczos", "dense"]

#: Problems with at most this many unknowns are solved densely by ``method="auto"``.
DENSE_MAX_AUTO = 1000
#: Largest problem the dense path accepts at all (memory ~ 2 * 16 * n^2 bytes).
DENSE_MAX = 6000
#: Below this many unknowns the default Lanczos basis is about 2.5 k instead of 1.8 k.
SMALL_N = 16000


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
    k = check_positive_int("k", k)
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
    null_space: np.ndarray | None = None,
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
        Lanczos basis size, default ``max(ceil(1.8 k), k + 20, k + 2 block_size)``, or
        ``max(ceil(2.5 k), k + 20)`` for n < SMALL_N where it fits, rounded up to a multiple
        of ``block_size``. Memory: (ncv + block_size) vectors of length n.
    method : {"auto", "lanczos", "dense"}
        ``"auto"`` uses dense ``scipy.linalg.eigh`` for n <= DENSE_MAX_AUTO or when the basis
        would not be smaller than n.
    backend : {"auto", "cholmod", "superlu"}
        Passed to :func:`factorize` when ``factor`` is not given.
    block_size : int, optional
        Lanczos block size p; default 4 for a real pencil (a CHOLMOD solve with 4 right-hand
        sides costs about 2 single ones) and 2 for a complex one (each complex solve already
        carries 4 real right-hand sides). Copies of an eigenvalue beyond p: module docs.
    null_space : (n, q) array, optional
        Known exact solutions of A x = 0 (q < k), e.g. the constants on each connected
        component of a trivial bundle (:meth:`solver.BundleOperator.flat_sections`), locked
        from the start (module docs); the first q returned pairs. Ignored on the dense path.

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
    A = real_if_possible(as_csr(A, "A"))
    B = real_if_possible(as_csr(B, "B"))
    n = A.shape[0]
    k = _check_arguments(A, B, k, null_space, method, backend, tol, maxiter, factor, sigma)
    scale = typical_eigenvalue(A, B)
    sigma = _shift(A, B, sigma)
    is_complex = A.dtype.kind == "c" or B.dtype.kind == "c"
    p = _block_size(block_size, is_complex)
    ncv = _basis_size(ncv, k, p, n)
    if _use_dense(method, n, k, p, ncv):
        return _dense(A, B, k, sigma, scale)
    dtype = np.complex128 if is_complex else np.float64
    factor = _shifted_factor(A, B, sigma, factor, backend, is_complex)
    rng = np.random.default_rng(seed)
    start = _start_block(v0, n, p, dtype, rng)
    known = _null_block(null_space, B, k, n, dtype, sigma)
    q = 0 if known is None else known[0].shape[0]
    ncv = _fit_basis_to_locked(ncv, q, p, n)
    with one_blas_thread(), stage("lanczos"):
        res = lanczos(
            A, B, k, sigma, factor, start, ncv, p, tol, maxiter, dtype, rng, scale, locked=known
        )
    run = _Run(A, B, k, sigma, factor, tol, maxiter, dtype, rng, scale)
    return _restart_for_multiplicity(res, run, q, p, ncv)


class _Run(NamedTuple):
    """What the Lanczos runs of one :func:`shift_invert_eigsh` call share."""

    A: sp.csr_matrix
    B: sp.csr_matrix
    k: int
    sigma: float
    factor: Factor
    tol: float
    maxiter: int
    dtype: Any
    rng: np.random.Generator
    scale: float


def _check_arguments(
    A: sp.csr_matrix,
    B: sp.csr_matrix,
    k: object,
    null_space: np.ndarray | None,
    method: object,
    backend: object,
    tol: object,
    maxiter: object,
    factor: Factor | None,
    sigma: float | None,
) -> int:
    """Check the arguments of :func:`shift_invert_eigsh` that need no computation; returns k."""
    n = A.shape[0]
    if B.shape != A.shape:
        raise ValueError(f"A has shape {A.shape} but B has shape {B.shape}; they must match")
    k = _check_k(k, n)
    if null_space is not None and (
        np.ndim(null_space) != 2
        or np.shape(null_space)[0] != n
        or not 0 < np.shape(null_space)[1] < k
    ):
        raise ValueError(
            f"null_space must have shape ({n}, q) with 0 < q < k={k}, got {np.shape(null_space)}"
        )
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
    return k


def _use_dense(method: Method, n: int, k: int, p: int, ncv: int) -> bool:
    """Whether to solve densely (``method``, or "auto" for a small problem or one whose basis
    would not be smaller than n); checks that the chosen path can take the problem."""
    use_dense = method == "dense" or (method == "auto" and (n <= DENSE_MAX_AUTO or ncv + p > n))
    if use_dense and n > DENSE_MAX:
        raise ValueError(
            f"the dense eigensolver is limited to n <= {DENSE_MAX}, got n={n}; "
            f"ask for fewer eigenpairs (k={k}) so that the Lanczos basis fits"
        )
    if not use_dense and not (k + p <= ncv and ncv + p <= n):
        raise ValueError(
            f"the Lanczos basis size ncv={ncv} must satisfy k + block_size <= ncv <= n - "
            f"block_size (k={k}, block_size={p}, n={n}); "
            f"use method='dense' for k close to n"
        )
    return use_dense


def _shift(A: sp.csr_matrix, B: sp.csr_matrix, sigma: float | None) -> float:
    """The shift: ``sigma`` checked, or :func:`default_shift`."""
    if sigma is None:
        sigma = default_shift(A, B)
    sigma = float(sigma)
    if not np.isfinite(sigma):
        raise ValueError(f"sigma must be finite, got {sigma}")
    return sigma


def _block_size(block_size: object, is_complex: bool) -> int:
    """The Lanczos block size: checked, or 2 for a complex pencil and 4 for a real one."""
    if block_size is None:
        block_size = 2 if is_complex else 4
    if (
        isinstance(block_size, bool)
        or not isinstance(block_size, (int, np.integer))
        or block_size < 1
    ):
        raise ValueError(f"block_size must be a positive integer, got {block_size!r}")
    return int(block_size)


def _basis_size(ncv: int | None, k: int, p: int, n: int) -> int:
    """The Lanczos basis size: ``ncv`` or the default, rounded up to whole blocks of p."""
    if ncv is None:
        # measured on tori of 10k-160k vertices: about 1.8 k is fastest (fewer vectors to
        # orthogonalise against, one or two restarts more) and keeps the basis small; below
        # SMALL_N a restart's fixed costs (a dense Ritz solve, the per-block steps) outweigh
        # the longer orthogonalisations, and about 2.5 k is fastest (3k-10k vertices, k = 20-50)
        ncv = max(-(-9 * k // 5), k + 20, k + 2 * p)
        wide = max(-(-5 * k // 2), k + 20)
        if n < SMALL_N and p * -(-wide // p) + p <= n:
            ncv = max(ncv, wide)
    return int(p * -(-int(ncv) // p))  # a whole number of blocks


def _shifted_factor(
    A: sp.csr_matrix,
    B: sp.csr_matrix,
    sigma: float,
    factor: Factor | None,
    backend: Backend,
    is_complex: bool,
) -> Factor:
    """A factorisation of A - sigma B: ``factor`` once checked against the pencil, else new."""
    n = A.shape[0]
    if factor is None:
        return factorize((A - sigma * B).tocsr(), backend=backend)
    if factor.n != n:
        raise ValueError(f"factor has order {factor.n}, but A has order {n}")
    if factor.is_complex and not is_complex:
        raise ValueError("factor is complex but the pencil is real; factor A - sigma B instead")
    if is_complex and not factor.is_complex:
        raise ValueError(
            "factor is real but the pencil is complex; factor A - sigma B (complex) instead, "
            "e.g. factorize(A - sigma * B, base=real_factor) to reuse a real factorisation"
        )
    return factor


def _restart_for_multiplicity(res: EigenResult, run: _Run, q: int, p: int, ncv: int) -> EigenResult:
    """Find copies of a degenerate eigenvalue that a block of size p cannot see.

    A Krylov method with block size p sees at most p copies of an exactly (or very nearly)
    degenerate eigenvalue; further copies come only from rounding. When a cluster of p or more
    found copies is followed by larger found eigenvalues, copies may be missing below them:
    restart with the converged vectors locked and a fresh random block one larger than the
    cluster, asking for one pair more, until no such cluster is left. ``q`` known null vectors
    lead the result; ``ncv`` is the first run's basis size.
    """
    A, B, k, sigma, factor, tol, maxiter, dtype, rng, scale = run
    n = A.shape[0]
    solves, iterations = res.n_solves, res.iterations
    for _ in range(4):
        # the known null vectors are exact: no copy of theirs can be missing
        c = inner_cluster_size(res.values[q:], scale)
        if c < max(p, 2):
            break
        p = c + 1
        m = k + p * max(2, -(-(ncv - k) // p))
        if m + p > n:
            break
        start = _start_block(None, n, p, dtype, rng)
        theta = 1.0 / (res.values - sigma)
        locked = (np.ascontiguousarray(res.vectors.T), theta)
        with one_blas_thread(), stage("lanczos (multiplicity)"):
            more = lanczos(
                A,
                B,
                k + 1,
                sigma,
                factor,
                start,
                m,
                p,
                tol,
                maxiter,
                dtype,
                rng,
                scale,
                locked=locked,
            )
        solves += more.n_solves
        iterations += more.iterations
        res = EigenResult(
            more.values[:k],
            more.vectors[:, :k],
            more.residuals[:k],
            iterations,
            solves,
            sigma,
            "lanczos",
            path="lanczos",
        )
    return res


def _fit_basis_to_locked(ncv: int, q: int, p: int, n: int) -> int:
    """The basis size with ``q`` locked rows: the blocks after them fill the basis exactly."""
    if q and (ncv - q) % p:
        ncv = q + p * -(-(ncv - q) // p)
        if ncv + p > n:
            ncv -= p
    return ncv


def _null_block(
    null_space: np.ndarray | None, B: sp.csr_matrix, k: int, n: int, dtype: Any, sigma: float
) -> tuple[np.ndarray, np.ndarray] | None:
    """``null_space`` B-orthonormalised, as locked Lanczos rows with theta = 1 / (0 - sigma)."""
    if null_space is None:
        return None
    X = np.asarray(null_space).astype(dtype)  # shape checked by the caller
    G = np.conj(X.T) @ (B @ X)
    L = np.linalg.cholesky(0.5 * (G + np.conj(G.T)))
    # rows of X L^-H: B-orthonormal columns, stored as the Lanczos basis stores them
    rows = np.ascontiguousarray(np.conj(np.linalg.solve(L, np.conj(X.T))))
    return rows, np.full(X.shape[1], 1.0 / (0.0 - sigma))


def inner_cluster_size(values: np.ndarray, scale: float) -> int:
    """Size of the largest cluster of (nearly) equal ascending ``values`` that is not at the top
    end (values within CLUSTER_RTOL of each other, relative to max(|value|, ``scale``))."""
    lam = np.asarray(values)
    if lam.size < 2:
        return 1
    close = np.diff(lam) <= CLUSTER_RTOL * np.maximum(np.abs(lam[1:]), scale)
    # cluster ids: a new cluster starts wherever two neighbours are not close
    ids = np.concatenate([[0], np.cumsum(~close)])
    sizes = np.bincount(ids)
    inner = sizes[: ids[-1]]  # the cluster containing the largest value cannot lose copies
    return int(inner.max()) if inner.size else 1
