"""Thick-restart block Lanczos on C = (A - sigma B)^{-1} B in the B inner product.

The iteration behind :func:`solver.eigen.shift_invert_eigsh`: block classical Gram-Schmidt
against the whole basis (repeated when a vector loses too much norm), Cholesky QR within a
block, residuals in the original pencil estimated cheaply between restarts and computed exactly
for the result.

:func:`lanczos` is the driver loop (expand, checkpoint, restart); :class:`BlockLanczos` holds
the basis and does the steps: block expansion with re-orthogonalisation, checkpoints (Ritz
pairs, cheap residual estimates and where the next one goes), the thick restart that keeps and
locks the leading Ritz vectors, and the certification by exact residuals.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from ..tolerances import (
    LANCZOS_BLOCK_RANK_RTOL,
    LANCZOS_CALIB_RANGE,
    LANCZOS_FLOOR_EPS,
    LANCZOS_REORTH_KEEP,
    LANCZOS_ROW_DEPENDENT_RTOL,
)
from .factor import Factor
from .pencil import residual_parts
from .result import EigenNoConvergence, EigenResult

#: Columns per step of the restart rotation: its temporary stays small.
ROTATION_CHUNK = 2048
#: Fewest solves between two checkpoints (rounded up to whole blocks).
CHECK_SOLVES = 8

_TINY = np.finfo(float).tiny


class BlockLanczos:
    """The basis and the steps of one thick-restart block Lanczos run on C = M^{-1} B.

    Invariant (columns of V^T are the basis vectors, stored as rows so each is contiguous):
    V[:j + p] is B-orthonormal and C V[:j]^T = V[:j + p]^T T[:j + p, :j], with T Hermitian
    block-tridiagonal, plus an arrowhead coupling to the kept Ritz vectors after a restart.
    """

    def __init__(
        self,
        A: sp.csr_matrix,
        B: sp.csr_matrix,
        k: int,
        sigma: float,
        factor: Factor,
        m: int,
        p: int,
        tol: float,
        dtype: Any,
        rng: np.random.Generator,
        scale: float,
    ) -> None:
        self.A, self.B, self.k, self.sigma, self.factor = A, B, k, sigma, factor
        self.m, self.p, self.tol, self.dtype, self.rng, self.scale = m, p, tol, dtype, rng, scale
        self.n = A.shape[0]
        self.cplx = dtype is np.complex128
        self.V = np.empty((m + p, self.n), dtype=dtype)
        self.T = np.zeros((m + p, m), dtype=dtype)
        self.n_solves = 0
        # Cheap residual estimates between restarts: for a Ritz pair (theta, x = V[:j]^T y) of
        # the first j vectors, C x - theta x = V[j:j+p]^T S with S = R y[j-p:j], so the residual
        # in the pencil is -(M V[j:j+p]^T S) / theta, whose norm needs only the p x p Gram matrix
        # of M V[j:j+p]^T. ||B x|| is taken from the last explicit check (initially
        # sqrt(mean diag B)); calib scales the estimates to the last exact residuals.
        self.bx_norm = float(np.sqrt(max(np.real(B.diagonal()).mean(), _TINY)))
        self.calib = 1.0
        self.check_step = p * max(1, -(-CHECK_SOLVES // p))
        # (solves, worst estimate) at the previous checkpoint
        self.last_check: tuple[int, float] = (0, float("inf"))

    # -- B inner products -----------------------------------------------------------------

    def bmul(self, W: np.ndarray) -> np.ndarray:
        """B applied to the rows of W, as rows (row by row: one sparse product with a block of
        vectors was measured slower, 4x at 40k unknowns, and it needs transposed copies)."""
        out = np.empty_like(W)
        for a in range(W.shape[0]):
            out[a] = self.B @ W[a]
        return out

    def coefficients(self, BW: np.ndarray, j: int) -> np.ndarray:
        """H[a, b] = <V[a], W[b]>_B for a < j, given the rows of B W."""
        V = self.V
        return np.conj(V[:j] @ np.conj(BW.T)) if self.cplx else V[:j] @ BW.T

    def norms(self, W: np.ndarray, BW: np.ndarray) -> np.ndarray:
        """B-norms of the rows of W, given the rows of B W."""
        # Re(w^H B w) = sum(Re w Re Bw + Im w Im Bw): one real dot product per row, no
        # temporaries (the float64 views interleave real and imaginary parts)
        if self.cplx:
            d = np.einsum("ij,ij->i", W.view(np.float64), BW.view(np.float64))
        else:
            d = np.einsum("ij,ij->i", W, BW)
        return np.sqrt(np.maximum(d, 0.0))

    # -- orthogonalisation ----------------------------------------------------------------

    def orthogonalize(
        self, W: np.ndarray, BW: np.ndarray, j: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """B-orthogonalise the rows of W against V[:j]; classical Gram-Schmidt, repeated while
        a row keeps less than LANCZOS_REORTH_KEEP of its norm. Returns W, B W, coefficients."""
        V = self.V
        H = np.zeros((j, W.shape[0]), dtype=self.dtype)
        before = self.norms(W, BW)
        for _ in range(3):
            H2 = self.coefficients(BW, j)
            W = W - H2.T @ V[:j]
            H += H2
            BW = self.bmul(W)
            after = self.norms(W, BW)
            if np.all(after >= LANCZOS_REORTH_KEEP * before):
                break
            before = after
        return W, BW, H

    def orthonormalize(
        self, W: np.ndarray, BW: np.ndarray, j: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """B-orthonormal Q with W = R^T Q (R upper triangular), Q also B-orthogonal to V[:j].

        Cholesky QR twice; rows that are (numerically) dependent are replaced by random
        directions, with a zero row of R.
        """
        scale0 = self.norms(W, BW)
        R = np.eye(W.shape[0], dtype=self.dtype)
        for _ in range(2):
            G = np.conj(W) @ BW.T
            G = 0.5 * (G + np.conj(G.T))
            try:
                L = np.linalg.cholesky(G)  # G = L L^H
            except np.linalg.LinAlgError:
                break
            d = np.abs(np.diag(L))
            if d.min() <= LANCZOS_BLOCK_RANK_RTOL * max(d.max(), _TINY):
                break
            # rows: W = conj(L) Q, so Q = conj(L)^{-1} W (L is q x q, well conditioned here)
            Li = np.linalg.inv(np.conj(L)) if self.cplx else np.linalg.inv(L)
            W = Li @ W
            BW = Li @ BW
            R = np.conj(L.T) @ R
        else:
            return W, BW, R
        return self.rowwise_orthonormalize(W, BW, R, j, float(scale0.max()))

    def rowwise_orthonormalize(
        self, W: np.ndarray, BW: np.ndarray, R: np.ndarray, j: int, scale0: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A rank-deficient block: Gram-Schmidt row by row (q is small), dependent rows (B-norm
        below LANCZOS_ROW_DEPENDENT_RTOL * ``scale0``) replaced by random directions that are
        B-orthogonal to V[:j] and to the earlier rows. ``R`` is the triangular factor so far."""
        B, cplx = self.B, self.cplx
        q = W.shape[0]
        Wc = W.copy()
        Q = np.empty_like(W)
        BQ = np.empty_like(W)
        Rr = np.zeros((q, q), dtype=self.dtype)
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
            if nx <= LANCZOS_ROW_DEPENDENT_RTOL * max(scale0, _TINY):
                x = self.rng.uniform(-1.0, 1.0, self.n).astype(self.dtype)
                xx, Bxx, _h = self.orthogonalize(x[None, :], self.bmul(x[None, :]), j)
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

    # -- the basis ------------------------------------------------------------------------

    def first_block(self, start: np.ndarray, locked: tuple[np.ndarray, np.ndarray] | None) -> int:
        """Start the basis: the ``locked`` rows (as kept Ritz vectors with their theta), then
        ``start`` B-orthonormalised against them. Returns the number of locked rows."""
        nkeep = 0
        if locked is not None:
            nkeep = locked[0].shape[0]
            self.V[:nkeep] = locked[0]
            self.T[np.arange(nkeep), np.arange(nkeep)] = locked[1]
            start, Bstart, _h = self.orthogonalize(start, self.bmul(start), nkeep)
            start, Bstart, _h = self.orthogonalize(start, Bstart, nkeep)
        Q0, self.BQ, _r = self.orthonormalize(start, self.bmul(start), nkeep)
        self.V[nkeep : nkeep + self.p] = Q0
        return nkeep

    def expand(self, j: int, nkeep: int) -> None:
        """One block step: V[j + p : j + 2p] and T's columns j .. j + p from C V[j : j + p]."""
        V, T, p, dtype = self.V, self.T, self.p, self.dtype
        BQ = self.BQ
        W = self.factor.solve(np.ascontiguousarray(BQ.T)).T
        self.n_solves += p
        if not self.cplx and W.dtype.kind == "c":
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
        W, BW, H = self.orthogonalize(W, self.bmul(W), j + p)
        T[: j + p, j : j + p] = H + Hloc
        Qn, self.BQ, R = self.orthonormalize(W, BW, j + p)
        V[j + p : j + 2 * p] = Qn
        T[j + p : j + 2 * p, j : j + p] = R

    # -- checkpoints ----------------------------------------------------------------------

    def ritz(self, jj: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """Ritz values theta (descending) and vectors Y of T[:jj, :jj], the coupling S of the
        Ritz vectors to the next block, and how many wanted pairs (theta > 0) there are."""
        T, p = self.T, self.p
        Tj = T[:jj, :jj]
        theta, Y = np.linalg.eigh(0.5 * (Tj + np.conj(Tj.T)))
        theta, Y = theta[::-1], Y[:, ::-1]
        S = T[jj : jj + p, jj - p : jj] @ Y[jj - p : jj]
        return theta, Y, S, min(self.k, int(np.count_nonzero(theta > 0)))

    def estimate(self, theta: np.ndarray, S: np.ndarray, kk: int, jj: int) -> np.ndarray:
        """Cheap estimates of the relative pencil residuals of the first kk Ritz pairs."""
        A, B, p, sigma = self.A, self.B, self.p, self.sigma
        Vr = self.V[jj : jj + p]
        MV = np.empty_like(Vr)
        for a in range(p):
            MV[a] = A @ Vr[a] - sigma * (B @ Vr[a])
        G = np.conj(MV) @ MV.T
        Sk = S[:, :kk]
        num = np.sqrt(np.maximum(np.real(np.sum(np.conj(Sk) * (G @ Sk), axis=0)), 0.0))
        lam = sigma + 1.0 / theta[:kk]
        den = (np.abs(lam) + np.maximum(np.abs(lam), self.scale)) * self.bx_norm
        return self.calib * num / theta[:kk] / den

    def schedule(self, est: np.ndarray | None) -> int:
        """Solves until the next checkpoint.

        A checkpoint costs a dense eigensolve of T and 2p sparse products: after the first two,
        the next one is put where the worst estimate, decreasing geometrically at its last
        observed rate, is predicted to reach tol (half that distance, so an accelerating
        convergence is not overshot by much; a full basis is always checked)."""
        p, tol = self.p, self.tol
        worst = float(est.max()) if est is not None and est.size else float("inf")
        step = self.check_step
        solves0, worst0 = self.last_check
        if np.isfinite(worst) and tol < worst < worst0:
            rate = (np.log(worst0) - np.log(worst)) / max(self.n_solves - solves0, 1)
            need = (np.log(worst) - np.log(tol)) / rate
            step = max(step, p * int(0.5 * need / p))
        self.last_check = (self.n_solves, worst)
        return step

    # -- restart and certification --------------------------------------------------------

    def rotate_to_ritz(self, Y: np.ndarray, est: np.ndarray, kk: int, j: int) -> int:
        """Thick restart: rotate V[:keep] to the leading Ritz vectors (in place, by column
        chunks); keep k plus up to half the free space (more as pairs converge), with
        m - keep a whole number of blocks. Returns keep."""
        m, p, k, V = self.m, self.p, self.k, self.V
        nconv_est = int(np.count_nonzero(est <= self.tol))
        target = max(kk, min(m - p, k + min(nconv_est, (m - k) // 2)))
        keep = m - p * ((m - target + p - 1) // p)
        if keep < kk:
            keep += p
        keep = min(keep, j)
        Yk = np.ascontiguousarray(Y[:, :keep].T)
        for c0 in range(0, self.n, ROTATION_CHUNK):
            V[:keep, c0 : c0 + ROTATION_CHUNK] = Yk @ V[:j, c0 : c0 + ROTATION_CHUNK]
        return keep

    def lock(self, theta: np.ndarray, S: np.ndarray, keep: int, j: int) -> int:
        """Continue from the kept (rotated) Ritz vectors and the last block: T becomes the
        arrowhead of their Ritz values and couplings. Returns the new basis length (keep)."""
        V, T, p = self.V, self.T, self.p
        if keep < j:
            V[keep : keep + p] = V[j : j + p]
        T[:] = 0
        T[np.arange(keep), np.arange(keep)] = theta[:keep]
        T[keep : keep + p, :keep] = S[:, :keep]
        return keep

    def certify(
        self, theta: np.ndarray, kk: int, est: np.ndarray, S: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, bool]:
        """Exact relative residuals of the first kk (rotated) Ritz pairs; recalibrates the
        estimates. Returns eigenvalues, residuals and whether the iteration is stuck at the
        rounding floor."""
        tol = self.tol
        lam = self.sigma + 1.0 / theta[:kk]
        res, nb = residual_parts(self.A, self.B, lam, self.V[:kk].T, self.scale)
        self.bx_norm = float(nb.min())
        open_ = (res > tol) & (est[:kk] > 0)
        if np.any(open_):
            ratio = self.calib * np.max(res[open_] / est[:kk][open_])
            self.calib = float(np.clip(ratio, 1.0 / LANCZOS_CALIB_RANGE, LANCZOS_CALIB_RANGE))
        # Rounding floor: the Krylov residuals are at machine precision but the pencil residual
        # is not below tol; more iterations cannot help.
        floor = LANCZOS_FLOOR_EPS * np.finfo(float).eps * theta[0]
        stuck = bool(np.any(res > tol)) and bool(
            np.all(np.linalg.norm(S[:, :kk], axis=0)[res > tol] <= floor)
        )
        return lam, res, stuck

    def failure(
        self, lam: np.ndarray, res: np.ndarray, it: int, why: str, stuck: bool
    ) -> EigenNoConvergence:
        """The error to raise: the converged pairs, and all k at their residuals as ``best``."""
        k, tol, V = self.k, self.tol, self.V
        good = np.flatnonzero(res <= tol)
        good = good[np.argsort(lam[good])]
        worst = float(res.max()) if res.size else float("nan")
        best = None
        if lam.size == k:
            best = EigenResult(
                lam.copy(),
                np.array(V[:k].T),
                res.copy(),
                it,
                self.n_solves,
                self.sigma,
                "lanczos",
                converged=False,
                path="lanczos",
            )
        return EigenNoConvergence(
            f"shift-invert Lanczos converged {good.size} of {k} eigenpairs in {it} restart(s) "
            f"({self.n_solves} solves); worst relative residual {worst:.2e} > tol={tol:.1e}; "
            f"{why}",
            lam[good],
            np.array(V[good].T),
            res[good],
            best=best,
            stuck=stuck,
        )

    def result(self, lam: np.ndarray, res: np.ndarray, kk: int, it: int) -> EigenResult:
        """The converged pairs: the first kk rows of V without a second (n, k) array (theta is
        descending, so the rows are already in ascending eigenvalue order; V is shrunk in place
        and its transpose handed out). The run is finished after this."""
        V = self.V
        del self.V, self.BQ
        V = V[:kk].copy() if not V.flags.owndata else V
        V.resize((kk, self.n), refcheck=False)
        return EigenResult(
            values=lam,
            vectors=V.T,
            residuals=res,
            iterations=it,
            n_solves=self.n_solves,
            sigma=self.sigma,
            method="lanczos",
            path="lanczos",
        )


def lanczos(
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
    """The k largest eigenpairs of C = M^{-1} B (M = A - sigma B factored by ``factor``), as
    eigenpairs lambda = sigma + 1 / theta of A x = lambda B x, by thick-restart block Lanczos.

    ``start`` is the (p, n) first block; ``m`` the basis size (a multiple of p past the locked
    rows), ``maxiter`` the most restarts, ``scale`` the residual floor of
    :func:`~solver.eigen.relative_residuals`. ``locked`` = (X (q, n) rows, theta (q,)):
    converged eigenvectors to start from as if they were kept Ritz vectors of a previous cycle
    (``start`` is then made B-orthogonal to them).

    Raises :class:`~solver.eigen.EigenNoConvergence` at the rounding floor or after
    ``maxiter`` restarts.
    """
    run = BlockLanczos(A, B, k, sigma, factor, m, p, tol, dtype, rng, scale)
    j = nkeep = run.first_block(start, locked)
    it = 0
    next_check = 0
    while True:
        run.expand(j, nkeep)
        j += p
        full = j == m
        if not full and (j < k + p or run.n_solves < next_check):
            continue
        # checkpoint: Ritz pairs of V[:j] and cheap estimates of their pencil residuals
        theta, Y, S, kk = run.ritz(j)
        est = run.estimate(theta, S, kk, j) if kk else np.zeros(0)
        ready = kk == k and bool(np.all(est <= tol))
        next_check = run.n_solves + run.schedule(est if kk == k else None)
        if not (full or ready):
            continue
        if full:
            it += 1
        keep = run.rotate_to_ritz(Y, est, kk, j)
        if ready or it >= maxiter:
            lam, res, stuck = run.certify(theta, kk, est, S)
            if kk == k and np.all(res <= tol):
                return run.result(lam, res, kk, it)
            if stuck:
                why = "the residuals stopped at the rounding floor; ask for a larger tol"
                raise run.failure(lam, res, it, why, True)
            if it >= maxiter:
                raise run.failure(lam, res, it, f"raise maxiter or ncv (ncv={m})", False)
        j = nkeep = run.lock(theta, S, keep, j)
