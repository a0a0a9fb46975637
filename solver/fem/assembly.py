"""Assembly of global (bundle) matrices from element matrices in one fixed sparsity pattern."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from .expansions import SplitMatrix
from .pattern import SparsityPattern, check_element_values, csr_from_triplets, pair_phases


class Assembler:
    """Assemble global matrices from element matrices in one fixed sparsity pattern.

    Parameters
    ----------
    elements : (m, q) int
        Global node ids per element (see :func:`element_nodes`).
    n_nodes : int
        Number of global nodes (matrix size).

    Notes
    -----
    The COO -> CSR map is computed once (``np.unique`` over ``row * n + col``); each matrix is then
    one ``np.bincount`` per real / imaginary part. All matrices share ``pattern.indptr`` and
    ``pattern.indices``, whose column indices are sorted.

    Examples
    --------
    >>> K, M = p1_element_matrices([[0, 0], [1, 0], [1, 1], [0, 1]], [[0, 1, 2], [0, 2, 3]])
    >>> asm = Assembler([[0, 1, 2], [0, 2, 3]], 4)
    >>> B = asm.matrix(M)
    >>> round(float(B.sum()), 12), B.dtype.name, asm.pattern.nnz
    (1.0, 'float64', 14)
    """

    def __init__(self, elements: Any, n_nodes: int) -> None:
        el = np.asarray(elements)
        if el.ndim != 2 or el.shape[1] < 1:
            raise ValueError(f"elements must have shape (m, q), got shape {el.shape}")
        if el.size and not np.issubdtype(el.dtype, np.integer):
            raise ValueError(f"elements must be an integer array, got dtype {el.dtype}")
        el = el.astype(np.int64)
        n = int(n_nodes)
        if el.size and (el.min() < 0 or el.max() >= n):
            bad = int(np.flatnonzero(((el < 0) | (el >= n)).any(axis=1))[0])
            raise ValueError(
                f"element {bad} references node {el[bad].tolist()}, but n_nodes is {n}"
            )
        m, q = el.shape
        self.elements = el
        self.elements.setflags(write=False)
        self.n_nodes = n
        rows = np.broadcast_to(el[:, :, None], (m, q, q)).ravel()
        cols = np.broadcast_to(el[:, None, :], (m, q, q)).ravel()
        indptr, indices, self._map = csr_from_triplets(rows, cols, n)
        self.pattern = SparsityPattern(indptr, indices, (n, n))

    @property
    def n_elements(self) -> int:
        return int(self.elements.shape[0])

    @property
    def nodes_per_element(self) -> int:
        return int(self.elements.shape[1])

    def data(self, values: Any, corner_phases: Any = None) -> np.ndarray:
        """Entries (nnz,) of the assembled matrix in pattern order (float64 or complex128)."""
        m, q = self.elements.shape
        v = check_element_values(values, m, q)
        nnz = self.pattern.nnz
        if corner_phases is None:
            return np.bincount(self._map, weights=v.ravel(), minlength=nnz)
        re, im = pair_phases(corner_phases, m, q)
        out = np.bincount(self._map, weights=(v * re).ravel(), minlength=nnz)
        if im is None:
            return out
        return out + 1j * np.bincount(self._map, weights=(v * im).ravel(), minlength=nnz)

    def matrix(self, values: Any, corner_phases: Any = None) -> sp.csr_matrix:
        """Assemble ``A_ij = sum_T p_a conj(p_b) values_T[a, b]`` as a ``csr_matrix``.

        Parameters
        ----------
        values : (m, q, q) float
            Element matrices (e.g. ``K`` or ``M``).
        corner_phases : (m, q) complex, optional
            Unit phase of each element's local basis functions; None means all 1. The result is
            float64 when every phase is real (e.g. ±1), complex128 otherwise.
        """
        return self.pattern.csr(self.data(values, corner_phases))

    def split(self, values: Any, cut_elements: Any) -> SplitMatrix:
        """Split into a phase-independent part and the part of the ``cut_elements``.

        Parameters
        ----------
        values : (m, q, q) float
        cut_elements : (m,) bool mask or (c,) int ids
            Elements whose corner phases may differ from 1 (e.g. ``connection.cut_faces``).
        """
        m, q = self.elements.shape
        v = check_element_values(values, m, q)
        sel = np.asarray(cut_elements)
        if sel.dtype == bool:
            if sel.shape != (m,):
                raise ValueError(f"cut element mask has shape {sel.shape}; expected {(m,)}")
            ids = np.flatnonzero(sel)
        else:
            ids = np.unique(sel.astype(np.int64))
            if ids.size and (ids[0] < 0 or ids[-1] >= m):
                bad = int(ids[0] if ids[0] < 0 else ids[-1])
                raise ValueError(f"cut element {bad} is out of range: there are {m} elements")
        weight = np.ones(m)
        weight[ids] = 0.0
        const = np.bincount(
            self._map, weights=(v * weight[:, None, None]).ravel(), minlength=self.pattern.nnz
        )
        pos_all = self._map.reshape(m, q * q)[ids].ravel()
        positions, inverse = np.unique(pos_all, return_inverse=True)
        return SplitMatrix(self.pattern, const, ids, v[ids].copy(), positions, inverse.ravel())
