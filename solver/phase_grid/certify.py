"""Certified error bounds of Ritz pairs on a phase grid: residual norms in the B^-1 norm, the
quadratic refinement on clusters, and the rounding level of each eigenvalue."""

from __future__ import annotations

import numpy as np

from ..tolerances import RITZ_CLUSTER_RTOL, ROUNDING_EPS, ZERO_SCALE


def _column_sq_norms(x: np.ndarray) -> np.ndarray:
    """Squared 2-norms of the columns of real or complex x (n, k)."""
    xr = np.ascontiguousarray(x)
    if xr.dtype.kind == "c":
        v = xr.view(np.float64)  # (n, 2k): real and imaginary parts interleaved
        return np.einsum("ij,ij->j", v, v).reshape(-1, 2).sum(axis=1)
    return np.einsum("ij,ij->j", xr, xr)


def norms_from(
    ax: np.ndarray, bx: np.ndarray, theta: np.ndarray, dinv: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Relative residuals and ||r||_{B^-1} bounds (k,) of Ritz pairs from A x and B x (n, k),
    both overwritten; ``dinv`` (n,) bounds B^-1 above (the inverse of a diagonal below B)."""
    den = np.sqrt(_column_sq_norms(ax)) + np.abs(theta) * np.sqrt(_column_sq_norms(bx))
    np.multiply(bx, theta[None, :], out=bx)
    r = np.subtract(ax, bx, out=ax)
    rel = np.sqrt(_column_sq_norms(r)) / np.where(den > 0, den, 1.0)
    r *= np.sqrt(dinv)[:, None]
    eps = np.sqrt(_column_sq_norms(r))
    return rel, eps


def residual_norms(
    A, B, x: np.ndarray, theta: np.ndarray, dlow: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Relative residuals and ||r||_{B^-1} upper bounds for B-normalised columns x (n, k);
    ``dlow`` (n,) is a diagonal below B."""
    return norms_from(np.asarray(A @ x), np.asarray(B @ x), theta, 1.0 / dlow)


def error_bounds(
    theta: np.ndarray, eps: np.ndarray, theta_next: float, floor: float | np.ndarray = 0.0
) -> np.ndarray:
    """Relative bounds from linear residual bounds, refined quadratically per Ritz cluster.

    ``floor`` is the absolute rounding level of the eigenvalues, one per eigenvalue or one for
    all (see :func:`rounding_floors`): no computed eigenvalue is closer to the exact one than
    that, whatever the residual says.
    """
    k = theta.size
    vals = np.append(theta, theta_next)
    e = np.append(eps, eps[-1] if k else 0.0)
    # Relative to |theta|, but a (numerically) zero eigenvalue is measured against 1e-3 of the
    # largest one: a relative error of a zero is meaningless.
    scale = np.maximum(np.abs(theta), ZERO_SCALE * np.abs(theta).max(initial=1e-300))
    # Clusters: consecutive Ritz values whose linear intervals overlap, or that are nearly equal.
    close = np.diff(vals) <= 2 * (e[:-1] + e[1:]) + RITZ_CLUSTER_RTOL * np.abs(vals[1:])
    starts = np.flatnonzero(np.r_[True, ~close])
    labels = np.cumsum(np.r_[True, ~close]) - 1
    out = np.empty(k)
    for c in range(starts.size):  # loops over clusters of the k Ritz values
        members = np.flatnonzero(labels == c)
        members = members[members < k]
        if members.size == 0:
            continue
        lo, hi = members[0], members[-1]
        left = vals[lo] - (vals[lo - 1] + e[lo - 1]) if lo > 0 else np.inf
        right = (vals[hi + 1] - e[hi + 1]) - vals[hi] if hi + 1 < vals.size else np.inf
        gap = min(left, right)
        eps_c = np.sqrt(np.sum(e[members] ** 2))
        lin = e[members]
        quad = eps_c**2 / gap if gap > 0 else np.inf
        out[members] = np.minimum(lin, quad)
    return (out + floor) / scale


def rounding_floors(abs_a, x: np.ndarray) -> np.ndarray:
    """Absolute rounding level of the Rayleigh quotients of B-normalised columns x (n, k):
    ROUNDING_EPS (32) machine epsilons times ``|x|^T |A| |x|``, the size of the terms whose sum is x^H A x.

    ``abs_a`` is the entrywise modulus of the phase-0 stiffness matrix (a bundle's entries have
    the same modulus up to the few cut terms). A smooth low eigenvector weights the rows of |A|
    by their share of the mass, so a few sliver rows raise its level by their share only, not
    to the largest eigenvalue (32 eps max_i A_ii / B_ii, the worst case).
    """
    ax = np.abs(x)
    return ROUNDING_EPS * np.finfo(np.float64).eps * np.einsum("ij,ij->j", ax, abs_a @ ax)
