"""Matrices that depend on phases only through the few elements next to a cut: the split into a
constant and a cut part, its Fourier expansion in the phases, and projections onto a basis."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..tolerances import tol
from .pattern import SparsityPattern, pair_phases


@dataclass(frozen=True, eq=False)
class SplitMatrix:
    """``A(p) = A_const + A_cut(p)``: the constant part and the few elements that carry phases.

    Attributes
    ----------
    pattern : SparsityPattern
        The assembler's pattern (shared with every full matrix made here).
    constant_data : (nnz,) float64
        Data of the elements outside the cut set.
    cut_elements : (c,) int64
        Ids of the cut elements.
    cut_values : (c, q, q) float64
        Their element matrices.
    positions : (u,) int64
        Sorted data positions (into the pattern) touched by cut elements.
    inverse : (c * q * q,) int64
        Position (into ``positions``) of each cut element entry.
    """

    pattern: SparsityPattern
    constant_data: np.ndarray
    cut_elements: np.ndarray
    cut_values: np.ndarray
    positions: np.ndarray
    inverse: np.ndarray

    @property
    def constant(self) -> sp.csr_matrix:
        """The phase-independent part (float64) in the full pattern."""
        return self.pattern.csr(self.constant_data.copy())

    def _cut_phases(self, corner_phases: Any) -> np.ndarray:
        p = np.asarray(corner_phases)
        c, q = self.cut_values.shape[:2]
        if p.ndim == 2 and p.shape[0] != c and p.shape[1] == q:
            p = p[self.cut_elements]  # full (m, q) array given
        return p

    def cut_data(self, corner_phases: Any) -> np.ndarray:
        """Entries (u,) at ``positions`` contributed by the cut elements; O(c) work.

        ``corner_phases`` is either the full (m, q) array or only the rows of the cut elements
        (c, q).
        """
        c, q = self.cut_values.shape[:2]
        re, im = pair_phases(self._cut_phases(corner_phases), c, q)
        u = self.positions.size
        out = np.bincount(self.inverse, weights=(self.cut_values * re).ravel(), minlength=u)
        if im is None:
            return out
        return out + 1j * np.bincount(
            self.inverse, weights=(self.cut_values * im).ravel(), minlength=u
        )

    def cut_triplets(self, corner_phases: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(rows, cols, data)`` of the cut part, each (u,), sorted by row then column."""
        rows = np.searchsorted(self.pattern.indptr, self.positions, side="right") - 1
        cols = self.pattern.indices[self.positions].astype(np.int64)
        return rows.astype(np.int64), cols, self.cut_data(corner_phases)

    def cut_matrix(self, corner_phases: Any) -> sp.csr_matrix:
        """The cut part alone, a ``csr_matrix`` with u stored entries."""
        r, c, d = self.cut_triplets(corner_phases)
        return sp.csr_matrix((d, (r, c)), shape=self.pattern.shape)

    def matrix(self, corner_phases: Any) -> sp.csr_matrix:
        """The full matrix ``A_const + A_cut(p)`` in the shared pattern."""
        d = self.cut_data(corner_phases)
        data = self.constant_data.astype(d.dtype, copy=True)
        data[self.positions] += d
        return self.pattern.csr(data)

    def fourier(self, windings: Any) -> FourierExpansion:
        """Expansion ``A(beta) = sum_d exp(i beta . d) A_d`` for phases ``p = exp(i beta . w)``.

        Parameters
        ----------
        windings : (c, q, n_cuts) int
            Integer winding of each cut element's local node about each cut, so that the corner
            phase is ``exp(i sum_k beta_k windings[..., k])`` (``connection.corner_windings``).
            A full (m, q, n_cuts) array is accepted too.
        """
        w = np.asarray(windings)
        c, q = self.cut_values.shape[:2]
        if w.ndim != 3 or w.shape[1] != q:
            raise ValueError(f"windings have shape {w.shape}; expected {(c, q, 'n_cuts')}")
        if not np.issubdtype(w.dtype, np.integer):
            raise ValueError(f"windings must be integers, got dtype {w.dtype}")
        if w.shape[0] != c:
            outside = np.ones(w.shape[0], dtype=bool)
            outside[self.cut_elements] = False
            if np.any(w[outside]):
                bad = int(np.flatnonzero(w[outside].any(axis=(1, 2)))[0])
                bad = int(np.flatnonzero(outside)[bad])
                raise ValueError(
                    f"element {bad} has a nonzero winding but is not a cut element of this split; "
                    "split with connection.cut_faces(sides)"
                )
            w = w[self.cut_elements]
        k = w.shape[2]
        if k == 0 or c == 0:  # nothing can carry a phase
            const = self.constant_data.copy()
            const[self.positions] += np.bincount(
                self.inverse, weights=self.cut_values.ravel(), minlength=self.positions.size
            )
            return FourierExpansion(self.pattern, const, np.zeros((0, k), dtype=np.int64), (), ())
        diff = (w[:, :, None, :] - w[:, None, :, :]).reshape(-1, k).astype(np.int64)
        expo, group = unique_int_rows(diff)
        vals = self.cut_values.ravel()
        zero = np.flatnonzero(~expo.any(axis=1))
        const = self.constant_data.copy()
        positions: list[np.ndarray] = []
        data: list[np.ndarray] = []
        exps: list[np.ndarray] = []
        u = self.positions.size
        for t in range(expo.shape[0]):  # a handful of exponent vectors
            sel = group == t
            acc = np.bincount(self.inverse[sel], weights=vals[sel], minlength=u)
            if zero.size and t == zero[0]:
                const[self.positions] += acc
                continue
            nzp = np.flatnonzero(acc != 0)
            if nzp.size == 0:
                continue
            exps.append(expo[t])
            positions.append(self.positions[nzp])
            data.append(acc[nzp])
        exponents = np.array(exps, dtype=np.int64).reshape(-1, k)
        return FourierExpansion(self.pattern, const, exponents, tuple(positions), tuple(data))


@dataclass(frozen=True, eq=False)
class FourierExpansion:
    """``A(beta) = A_0 + sum_t exp(i beta . d_t) A_t`` with real A_0, A_t in one pattern.

    Attributes
    ----------
    pattern : SparsityPattern
    constant_data : (nnz,) float64
        ``A_0`` in the full pattern (all entries whose phase factor is 1 for every beta).
    exponents : (t, n_cuts) int64
        Distinct nonzero exponent vectors ``d_t``; ``-d_t`` appears too, with ``A_t^T``.
    term_positions : tuple of (u_t,) int64
        Data positions (into the pattern) of the entries of ``A_t``; few, only cut elements.
    term_data : tuple of (u_t,) float64
        Their values.
    """

    pattern: SparsityPattern
    constant_data: np.ndarray
    exponents: np.ndarray
    term_positions: tuple[np.ndarray, ...]
    term_data: tuple[np.ndarray, ...]

    @property
    def n_terms(self) -> int:
        return int(self.exponents.shape[0])

    @property
    def constant(self) -> sp.csr_matrix:
        """``A_0`` as a float64 ``csr_matrix`` in the full pattern."""
        return self.pattern.csr(self.constant_data.copy())

    @property
    def terms(self) -> tuple[sp.csr_matrix, ...]:
        """The real sparse ``A_t`` (only their own few entries stored)."""
        rows, cols = self.pattern.rows, self.pattern.indices
        return tuple(
            sp.csr_matrix((d, (rows[p], cols[p])), shape=self.pattern.shape)
            for p, d in zip(self.term_positions, self.term_data, strict=True)
        )

    def coefficients(self, phases: Any) -> np.ndarray:
        """``exp(i beta . d_t)`` for phase vector ``beta`` (n_cuts,) -> (t,) complex128."""
        b = np.asarray(phases, dtype=np.float64).ravel()
        if b.shape != (self.exponents.shape[1],):
            raise ValueError(
                f"got {b.size} phases for {self.exponents.shape[1]} cuts; pass one phase per cut"
            )
        return unit_phase(self.exponents @ b)

    def data(self, phases: Any) -> np.ndarray:
        """Entries (nnz,) of ``A(beta)`` in pattern order; float64 if every factor is real."""
        coef = self.coefficients(phases)
        real = bool(np.all(coef.imag == 0))
        out = self.constant_data.astype(np.float64 if real else np.complex128, copy=True)
        for a, p, d in zip(coef, self.term_positions, self.term_data, strict=True):
            out[p] += (a.real if real else a) * d
        return out

    def matrix(self, phases: Any) -> sp.csr_matrix:
        """``A(beta)`` in the shared pattern: O(nnz) copy plus O(#cut entries) arithmetic."""
        return self.pattern.csr(self.data(phases))


def unique_int_rows(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(a, axis=0, return_inverse=True)`` for an (N, k) integer array, fast.

    The rows are encoded as one int64 each (mixed radix over the per-column ranges, the first
    column most significant), so the sort is of plain integers, not of rows; the order and the
    result are those of ``np.unique``. Falls back to it when the codes would not fit.
    Returns (unique rows (u, k), inverse (N,)).
    """
    a = np.asarray(a, dtype=np.int64)
    if a.ndim != 2 or a.shape[0] == 0 or a.shape[1] == 0:
        u, inv = np.unique(a, axis=0, return_inverse=True)
        return u, inv.ravel()
    lo = a.min(axis=0)
    span = a.max(axis=0) - lo + 1
    if float(np.prod(span.astype(np.float64))) >= 2.0**62:
        u, inv = np.unique(a, axis=0, return_inverse=True)
        return u, inv.ravel()
    stride = np.ones(a.shape[1], dtype=np.int64)
    stride[:-1] = np.cumprod(span[::-1])[::-1][1:]
    code = (a - lo) @ stride
    _, first, inv = np.unique(code, return_index=True, return_inverse=True)
    return a[first], inv.ravel()


def unit_phase(theta: np.ndarray) -> np.ndarray:
    """``exp(i theta)`` (same shape as ``theta``, radians) with the imaginary part snapped to
    exactly 0 where it is below rounding (``tol.real_phase_ulps``), so that phases that are
    multiples of pi give exactly real ±1."""
    theta = np.asarray(theta, dtype=np.float64)
    z = np.exp(1j * theta)
    ulp = tol.real_phase_ulps * np.finfo(np.float64).eps
    tiny = np.abs(z.imag) <= ulp * np.maximum(1.0, np.abs(theta))
    z[tiny] = np.sign(z[tiny].real)
    return z


def project_fourier(expansion: FourierExpansion, V: Any) -> tuple[np.ndarray, np.ndarray]:
    """Project a Fourier expansion onto a basis: ``V^H A(beta) V = C_0 + sum_t c_t(beta) C_t``.

    Parameters
    ----------
    expansion : FourierExpansion
    V : (n, r) float or complex
        Basis vectors as columns.

    Returns
    -------
    C0 : (r, r) complex128
    Ct : (t, r, r) complex128
        Then ``V^H A(beta) V = C0 + einsum('t,tij->ij', expansion.coefficients(beta), Ct)``, which
        costs O(t r^2) per beta independently of the mesh.
    """
    V = np.asarray(V)
    if V.ndim != 2 or V.shape[0] != expansion.pattern.shape[0]:
        raise ValueError(f"basis has shape {V.shape}; expected ({expansion.pattern.shape[0]}, r)")
    Vh = V.conj().T
    r = V.shape[1]
    C0 = np.asarray(Vh @ (expansion.constant @ V), dtype=np.complex128)
    Ct = np.zeros((expansion.n_terms, r, r), dtype=np.complex128)
    for t, T in enumerate(expansion.terms):
        Ct[t] = Vh @ (T @ V)
    return C0, Ct
