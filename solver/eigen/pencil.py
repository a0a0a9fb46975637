"""Checks, scale, default shift and relative residuals of a Hermitian pencil A x = lambda B x."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..tolerances import tol as _tol

#: The default shift is ``-SHIFT_FRACTION * trace(A) / (n * trace(B))``.
SHIFT_FRACTION = 1e-2
#: Default convergence tolerance on the relative residual (see :func:`relative_residuals`).
DEFAULT_TOL = _tol.eig_residual


def as_csr(M: object, name: str) -> sp.csr_matrix:
    """``M`` as a square float64 or complex128 CSR matrix; ``name`` goes into the error message.

    Dense 2-D arrays are converted; other dtypes are cast (integers to float64).
    """
    if not sp.issparse(M):
        arr = np.asarray(M)
        if arr.ndim != 2:
            raise ValueError(
                f"{name} must be a square 2-D matrix, got an array of shape {arr.shape}"
            )
        M = sp.csr_matrix(arr)
    out = sp.csr_matrix(M)
    if out.shape[0] != out.shape[1]:
        raise ValueError(f"{name} must be square, got shape {out.shape}")
    if out.dtype.kind not in "fc":
        out = out.astype(np.float64)
    elif out.dtype not in (np.float64, np.complex128):
        out = out.astype(np.complex128 if out.dtype.kind == "c" else np.float64)
    return out


def real_if_possible(M: sp.csr_matrix) -> sp.csr_matrix:
    """The real part of ``M`` when its imaginary part is exactly zero, else ``M``."""
    if M.dtype.kind == "c" and not np.any(M.data.imag):
        return sp.csr_matrix((M.data.real.copy(), M.indices, M.indptr), shape=M.shape)
    return M


def csr_part(M: sp.csr_matrix, imag: bool) -> sp.csr_matrix:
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
    return residual_parts(A, B, lam, X, scale)[0]


def residual_parts(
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
