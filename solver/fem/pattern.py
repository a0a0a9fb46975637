"""Fixed CSR sparsity patterns shared by many matrices, and their restriction to kept nodes."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp


def _index_dtype(n: int) -> np.dtype[Any]:
    # scipy keeps int32 index arrays as given when they fit, so the pattern can be shared
    return np.dtype(np.int32) if n < np.iinfo(np.int32).max else np.dtype(np.int64)


@dataclass(frozen=True, eq=False)
class SparsityPattern:
    """A fixed CSR pattern with sorted column indices (arrays are shared, never modified)."""

    indptr: np.ndarray
    indices: np.ndarray
    shape: tuple[int, int]

    @property
    def nnz(self) -> int:
        return int(self.indices.size)

    @property
    def rows(self) -> np.ndarray:
        """Row of every stored entry, (nnz,) int64."""
        return np.repeat(np.arange(self.shape[0], dtype=np.int64), np.diff(self.indptr))

    def csr(self, data: np.ndarray) -> sp.csr_matrix:
        """A ``csr_matrix`` with this pattern and ``data`` (nnz,), sharing indptr / indices."""
        if data.shape != (self.nnz,):
            raise ValueError(f"data has shape {data.shape}; the pattern has {self.nnz} entries")
        A = sp.csr_matrix((data, self.indices, self.indptr), shape=self.shape, copy=False)
        # scipy stores views; put the very arrays back so that sharing is checkable with `is`
        A.indices, A.indptr = self.indices, self.indptr
        A.has_sorted_indices = True
        A.has_canonical_format = True
        return A

    def __post_init__(self) -> None:
        # shared by many matrices: an in-place change to one would silently corrupt all
        self.indptr.setflags(write=False)
        self.indices.setflags(write=False)


def csr_from_triplets(rows: np.ndarray, cols: np.ndarray, n: int) -> tuple[np.ndarray, ...]:
    """Unique (row, col) pairs in CSR order: (indptr, indices, inverse) with data of pair k at
    position ``inverse[k]``."""
    keys = rows.astype(np.int64) * n + cols.astype(np.int64)
    uniq, inverse = np.unique(keys, return_inverse=True)
    dt = _index_dtype(max(uniq.size, n))
    indptr: np.ndarray = np.zeros(n + 1, dtype=dt)
    np.cumsum(np.bincount(uniq // n, minlength=n), out=indptr[1:])
    indices: np.ndarray = (uniq % n).astype(dt)
    return indptr, indices, inverse.ravel().astype(np.int64)


def check_element_values(values: Any, m: int, q: int) -> np.ndarray:
    """``values`` as float64 element matrices (m, q, q); ValueError names a wrong shape."""
    v = np.asarray(values, dtype=np.float64)
    if v.shape != (m, q, q):
        raise ValueError(f"element values have shape {v.shape}; expected {(m, q, q)}")
    return v


def pair_phases(phases: Any, m: int, q: int) -> tuple[np.ndarray, np.ndarray | None]:
    """(real, imag) parts of ``p_a conj(p_b)``, each (m, q, q); imag is None if all real."""
    p = np.asarray(phases)
    if p.shape != (m, q):
        raise ValueError(f"corner phases have shape {p.shape}; expected {(m, q)}")
    if np.iscomplexobj(p) and np.any(p.imag != 0):
        pr, pi = p.real, p.imag
        re = pr[:, :, None] * pr[:, None, :] + pi[:, :, None] * pi[:, None, :]
        im = pi[:, :, None] * pr[:, None, :] - pr[:, :, None] * pi[:, None, :]
        return re, im
    pr = np.asarray(p.real, dtype=np.float64)
    return pr[:, :, None] * pr[:, None, :], None


class Restriction:
    """Restrict matrices of one pattern to kept nodes (homogeneous Dirichlet), sharing the result's
    pattern across calls.

    Parameters
    ----------
    pattern : SparsityPattern
        Pattern of the matrices to restrict (e.g. ``Assembler.pattern``).
    keep : (k,) int
        Sorted node ids to keep (:func:`dirichlet_keep`).

    Examples
    --------
    >>> asm = Assembler([[0, 1, 2]], 3)
    >>> R = Restriction(asm.pattern, [0, 2])
    >>> R(asm.matrix(np.arange(9.0).reshape(1, 3, 3))).toarray().tolist()
    [[0.0, 2.0], [6.0, 8.0]]
    """

    def __init__(self, pattern: SparsityPattern, keep: Any) -> None:
        keep = np.asarray(keep, dtype=np.int64).ravel()
        n = pattern.shape[0]
        if keep.size and (np.any(np.diff(keep) <= 0) or keep[0] < 0 or keep[-1] >= n):
            raise ValueError(
                f"keep must be strictly increasing node ids in [0, {n}); use dirichlet_keep"
            )
        new_id = np.full(n, -1, dtype=np.int64)
        new_id[keep] = np.arange(keep.size)
        r = new_id[pattern.rows]
        c = new_id[pattern.indices]
        ok = (r >= 0) & (c >= 0)
        self.source = pattern
        self.keep = keep
        self.positions = np.flatnonzero(ok)
        k = keep.size
        dt = _index_dtype(max(self.positions.size, k))
        indptr = np.zeros(k + 1, dtype=dt)
        np.cumsum(np.bincount(r[ok], minlength=k), out=indptr[1:])
        self.pattern = SparsityPattern(indptr, c[ok].astype(dt), (k, k))

    def __call__(self, A: sp.spmatrix) -> sp.csr_matrix:
        """``A[keep][:, keep]`` for a matrix in the source pattern."""
        A = A if sp.issparse(A) and A.format == "csr" else sp.csr_matrix(A)
        same = A.indices is self.source.indices or (
            A.nnz == self.source.nnz
            and np.array_equal(A.indices, self.source.indices)
            and np.array_equal(A.indptr, self.source.indptr)
        )
        if not same:
            raise ValueError(
                "matrix is not in the restriction's source pattern; assemble it with the same "
                "Assembler"
            )
        return self.pattern.csr(A.data[self.positions].copy())
