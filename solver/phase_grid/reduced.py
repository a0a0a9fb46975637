"""The reduced basis of a phase grid: an orthonormal basis grown by blocks, and the projected
pencils V^H A(beta) V, V^H B(beta) V built from the Fourier terms of the cut entries."""

from __future__ import annotations

import numpy as np

from ..tolerances import BASIS_DROP_RTOL, BASIS_SECOND_PASS_FLOOR
from .matrices import PhaseMatrix, real_times


def _gram_orthonormal(X: np.ndarray, floor: float) -> np.ndarray:
    """Orthonormal basis of span(X) from the eigen-decomposition of X^H X (BLAS-3, cheaper than a
    Householder QR for tall X), dropping directions with singular value below ``floor``.
    Real X gives a real basis."""
    w, U = np.linalg.eigh(X.conj().T @ X)
    keep = w > floor**2
    return X @ (U[:, keep] / np.sqrt(w[keep]))


class ReducedBasis:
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
        out = real_times(self.real, np.asarray(y[:r], dtype=np.complex128))
        if self.cplx.shape[1]:
            out += self.cplx @ y[r:]
        return out

    def adjoint_times(self, X: np.ndarray) -> np.ndarray:
        """V^H X for X (n, q) real or complex -> (m, q) complex."""
        top = real_times(self.real.T, X).astype(np.complex128, copy=False)
        return np.concatenate([top, self.cplx.conj().T @ X], axis=0)

    def rows(self, idx: np.ndarray, stop: int | None = None) -> np.ndarray:
        """V[idx, :stop] as a complex array."""
        out = np.concatenate([self.real[idx], self.cplx[idx]], axis=1).astype(np.complex128)
        return out if stop is None else out[:, :stop]

    def extend(self, X: np.ndarray) -> np.ndarray:
        """Append an orthonormal basis of the part of X orthogonal to V; returns the new columns.

        Two passes of block classical Gram-Schmidt against V first, so that only directions
        carrying less than BASIS_DROP_RTOL of a column's norm are dropped (they are already in the span to
        rounding); then an orthonormalisation of the block, itself repeated once for
        orthogonality to rounding. Real X is kept real while V has no complex columns.
        """
        real = X.dtype.kind != "c" and not self.cplx.shape[1]
        X = np.asarray(X, dtype=np.float64 if real else np.complex128)
        floor = BASIS_DROP_RTOL * float(np.linalg.norm(X, axis=0).max())
        for _ in range(2 if self.m else 0):
            X = X - self._project(X, real)
        q = _gram_orthonormal(X, floor)
        if self.m:
            q = q - self._project(q, real)
        q = _gram_orthonormal(q, BASIS_SECOND_PASS_FLOOR)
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


class Projector:
    """Projections V^H A(beta) V of the Fourier expansion of A onto a basis V that grows by
    blocks: extending V by q columns costs O(n m q), not O(n m^2)."""

    def __init__(self, matrix: PhaseMatrix) -> None:
        self.matrix = matrix
        self.const = np.zeros((0, 0), dtype=np.complex128)
        self.terms = [np.zeros((0, 0), dtype=np.complex128) for _ in matrix.terms]
        self.m = 0

    def extend(self, V: ReducedBasis, Q: np.ndarray) -> None:
        """Account for the columns Q (n, q), just appended to V (now m + q columns)."""
        m, mq = self.m, V.m
        # the phase-independent part is real symmetric: the lower block is the upper's adjoint
        up = V.adjoint_times(real_times(self.matrix.const, Q))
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
