"""Factorisations of Hermitian positive definite sparse matrices for repeated solves M x = b.

Real M: a sparse Cholesky factorisation (CHOLMOD through ``cholespy``), or SciPy's SuperLU when
``cholespy`` is not importable. Complex Hermitian M = Re(M) + i Im(M): CHOLMOD on the real part
with the imaginary part, supported on a few rows, added exactly by the Sherman-Morrison-Woodbury
formula; SuperLU on M itself (or CHOLMOD on the real 2n embedding) when that part is spread over
the mesh. A phase sweep reuses a real base factorisation through ``factorize(M, base=...)``.
"""

from __future__ import annotations

import abc
from typing import Literal

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..profiling import staged
from .pencil import as_csr, csr_part, real_if_possible

try:  # CHOLMOD through cholespy; SciPy's SuperLU is the fallback.
    import cholespy as _cholespy
except ImportError:  # pragma: no cover - exercised only where cholespy is missing
    _cholespy = None


Backend = Literal["auto", "cholmod", "superlu"]

#: A complex matrix whose imaginary part touches more than
#: ``min(LOWRANK_MAX_ROWS, LOWRANK_MAX_FRACTION * n)`` rows is factored directly, not by a
#: low-rank update of its real part.
LOWRANK_MAX_ROWS = 4000
LOWRANK_MAX_FRACTION = 0.1

HAVE_CHOLMOD = _cholespy is not None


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

    def __init__(
        self, M: sp.csr_matrix, base: _RealFactor, rows: np.ndarray, D: np.ndarray, G: np.ndarray
    ) -> None:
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
        R = csr_part(M, imag=False)
        K = csr_part(M, imag=True)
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


@staged("factorize")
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
    Mc = real_if_possible(as_csr(M, "M"))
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
    K = csr_part(Mc, imag=True)
    rows = _touched_rows(K)
    if rows.size > min(LOWRANK_MAX_ROWS, LOWRANK_MAX_FRACTION * n):
        if backend == "auto":
            return _SuperLUFactor(Mc)
        return _EmbeddedFactor(Mc)
    R = csr_part(Mc, imag=False)
    R.sort_indices()
    f0 = _real_factor(R, backend)
    G = _inverse_block(f0, rows)
    Dd = 1j * K[rows][:, rows].toarray()
    return _LowRankFactor(Mc, f0, rows, Dd, G)
