"""Products of phase-dependent matrices with blocks of vectors: A(beta) x from the Fourier terms."""

from __future__ import annotations

import numpy as np


def real_times(M, x: np.ndarray) -> np.ndarray:
    """Real M (sparse or dense) times x (n, q): real x directly, complex x as one real product on
    the interleaved real and imaginary parts."""
    if x.dtype.kind != "c":
        return np.asarray(M @ x)
    x = np.ascontiguousarray(x, dtype=np.complex128)
    return np.ascontiguousarray(M @ x.view(np.float64)).view(np.complex128)


class PhaseMatrix:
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
        out = real_times(self.const, x)
        if self.terms:
            coef = self.expansion.coefficients(phases)
            for a, (rows, cols, t) in zip(coef, self.terms, strict=True):
                out[rows] += a * (t @ x[cols])
        return out
