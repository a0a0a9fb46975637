"""Thick-restart block Lanczos on C = (A - sigma B)^{-1} B in the B inner product.

The iteration behind :func:`solver.eigen.shift_invert_eigsh`: block classical Gram-Schmidt
against the whole basis (repeated when a vector loses too much norm), Cholesky QR within a
block, residuals in the original pencil estimated cheaply between restarts and computed exactly
for the result.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from .factor import Factor
from .pencil import _residual_parts
from .result import EigenNoConvergence, EigenResult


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

    def orthogonalize(
        W: np.ndarray, BW: np.ndarray, j: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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

    def orthonormalize(
        W: np.ndarray, BW: np.ndarray, j: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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

    def fail(
        lam: np.ndarray, res: np.ndarray, it: int, why: str, stuck: bool
    ) -> EigenNoConvergence:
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
                n_solves,
                sigma,
                "lanczos",
                converged=False,
                path="lanczos",
            )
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
                raise fail(
                    lam,
                    res,
                    it,
                    "the residuals stopped at the rounding floor; ask for a larger tol",
                    True,
                )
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
