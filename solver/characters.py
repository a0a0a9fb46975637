"""Spectra over the whole character torus, summarised by statistics no choice of basis changes.

A flat unitary line bundle is a character of H_1(M, dM; Z): one phase per generator, a point of
the torus T^n (n = 2g + arcs). A change of homology basis acts on T^n by an integer unimodular
matrix, which preserves the Haar measure, so an *integral over the torus* of a function of the
spectrum is a shape invariant: the per-band means and quantiles of lambda_j(theta) (the
integrated density of states of the maximal abelian cover, band by band) and the heat trace
averaged over characters. The integrals are estimated on a fixed number of points of a
quasi-random (Kronecker) sequence on T^n, the same number whatever the genus, laid out in
canonical coordinates (:func:`canonical_points`: the LLL-reduced basis of the lattice of harmonic
1-forms, :func:`harmonic_gram`), so that the quadrature itself does not depend on the basis.

Conventions for the vectors (:func:`band_features`, :func:`heat_features`):

* band j = 0, 1, ... counts every eigenvalue of a character from the bottom, the zero mode of the
  trivial bundle included; band 0 is the "lifted zero mode", lambda_0(theta) ~ theta^T Q theta / area
  near theta = 0, the band a thin handle changes first;
* eigenvalues are area-normalised and Weyl-weighted as Shape-DNA, band j divided by 4 pi max(j, 1);
* a shape without generators (genus 0, one boundary) has a one-point torus: every statistic is
  its phase-0 spectrum, so these blocks add the same to every genus-0 shape and a genus-0
  collection ranks exactly as with plain Shape-DNA; as a handle pinches off, the bundle
  spectra tend to the phase-0 one, and so do these statistics (continuity across a change of
  topology).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from .profiling import stage
from .tolerances import tol

if TYPE_CHECKING:
    from .phase_grid import ShiftedFactor

#: Quantile levels of each band over the characters.
BAND_QUANTILES = (0.1, 0.5, 0.9)


def _phi(d: int) -> float:
    """The unique positive root of x^(d+1) = x + 1 (the golden ratio for d = 1)."""
    x = 2.0
    for _ in range(60):
        x = (1.0 + x) ** (1.0 / (d + 1))
    return x


def character_points(n: int, count: int, offset: float = 0.5) -> np.ndarray:
    """``count`` quasi-random points of the torus T^n in radians, shape (count, n).

    The additive recurrence (Kronecker) sequence with the generalised golden ratio of dimension n
    (Roberts' R_n sequence): point i is ``2 pi frac(offset + (i + 1) alpha)``, alpha_j = phi_n^-j.
    Its discrepancy is among the lowest of any sequence in every dimension, so the point set
    samples the torus evenly at the same count for every genus. ``n = 0`` gives ``count`` empty
    rows (the one-point torus).
    """
    if n < 0 or count < 1:
        raise ValueError(f"need n >= 0 and count >= 1, got n={n}, count={count}")
    if n == 0:
        return np.zeros((count, 0))
    g = _phi(n)
    alpha = g ** -np.arange(1, n + 1)
    i = np.arange(1, count + 1)[:, None]
    return 2.0 * np.pi * np.mod(offset + i * alpha[None, :], 1.0)


def band_features(lam: np.ndarray, area_scale: float, k: int) -> np.ndarray:
    """Per-band mean and quantiles over characters.

    Parameters
    ----------
    lam : (S, >= k) eigenvalues at S characters (ascending per row, zero modes included)
    area_scale : float
        Multiplier that makes eigenvalues scale-free (the area, or 1).
    k : int
        Bands kept (0 .. k - 1).

    Returns
    -------
    (k * (1 + len(BAND_QUANTILES)),) float64: the k band means, then per quantile level the k
    band quantiles.
    """
    x = np.asarray(lam, dtype=np.float64)[:, :k] * area_scale
    x = x / (4.0 * np.pi * np.maximum(np.arange(k), 1))[None, :]
    mean = x.mean(axis=0)
    q = np.quantile(x, BAND_QUANTILES, axis=0)
    return np.concatenate([mean, q.ravel()])


def heat_features(lam: np.ndarray, times: Sequence[float]) -> np.ndarray:
    """Heat trace averaged over characters, at dimensionless times (``t * area`` already folded
    into ``lam`` by the caller: pass area-normalised eigenvalues), divided by that of a disk of
    the same area's Weyl term so that every entry is O(1).

    Parameters
    ----------
    lam : (S, k) area-normalised eigenvalues (zero modes included)
    times : dimensionless heat times tau

    Returns
    -------
    (len(times),) float64: mean over characters of sum_j exp(-lambda_j tau), times 4 pi tau
    (Weyl: the trace of a surface of unit area is ~ 1 / (4 pi tau) at small tau).
    """
    tau = np.asarray(times, dtype=np.float64)
    e = np.exp(-np.maximum(np.asarray(lam, dtype=np.float64), 0.0)[:, :, None] * tau[None, None, :])
    return e.sum(axis=1).mean(axis=0) * 4.0 * np.pi * tau


# --------------------------------------------------------------------------------------------------
# canonical torus coordinates: the lattice of harmonic 1-forms


#: Relative residual ``||A_0 u + r|| / ||r||`` to which the harmonic potentials are iterated with
#: the shifted phase-0 factorisation. Q is the minimum of an energy over u, so its error is of the
#: order of the residual squared: far below rounding.
GRAM_CG_RESIDUAL = 1e-10
#: Preconditioned CG steps before the potentials are solved exactly with a pinned factorisation
#: instead (measured: 3-4 steps on fertility, kitten, 3holes and 9handles, where the shift lies
#: far below the low spectrum; a sliver element can put it above, and CG then needs many more).
GRAM_CG_MAX_STEPS = 30


def harmonic_gram(op, shifted: ShiftedFactor | None = None) -> np.ndarray:
    """Gram matrix Q (n_cuts, n_cuts) of the harmonic 1-forms dual to the generators.

    The energy of the section ``exp(i theta . u)`` of the bundle theta, minimised over the
    potentials u, is ``theta^T Q theta + O(|theta|^4)``: the lowest band near the trivial
    character is ``lambda_0(theta) ~ theta^T Q theta / area``. With the Fourier split
    A(beta) = A_0 + sum_t e^{i beta . d_t} A_t, entry (a, b) of term t carries the phase
    difference g = d_t + u_b - u_a and Q = -1/2 sum A_ab g g^T; u_c solves A_0 u_c = -r_c with
    r_c = sum_t d_tc A_t 1 (consistent: r_c sums to zero on every component).

    ``shifted``: the factorisation of ``A_0 - sigma B_0`` of the phase-0 spectrum
    (:func:`solver.phase_grid.phase_zero`) of the same operator. The potentials are then
    iterated by conjugate gradients preconditioned with it (all generators at once, a few
    multi-right-hand-side solves, no new factorisation) to :data:`GRAM_CG_RESIDUAL`. Without it,
    or should CG not get there in :data:`GRAM_CG_MAX_STEPS` steps, they are solved exactly: one
    node of every component A_0 leaves singular (no Dirichlet node) is pinned to 0 (constants
    are irrelevant), so no shift enters -- the shift sized from the pencil's trace is far above
    the low spectrum on a mesh with a sliver element, so a single shifted solve would leave u
    near 0 and Q inflated.
    """
    import scipy.sparse as sp

    R = cut_loads(op)
    A0, _B0 = op.matrices(np.zeros(op.n_cuts))
    A0 = sp.csr_matrix(A0.real) if np.iscomplexobj(A0.data) else sp.csr_matrix(A0)
    rhs = -R[op.free]
    sol = None
    if shifted is not None and shifted.factor.n == op.n_free and not shifted.factor.is_complex:
        with stage("shifted cg"):
            sol = shifted_cg(A0, rhs, shifted.factor)
    if sol is None:
        sol = pinned_solve(A0, rhs)
    U = np.zeros((op.n_nodes, op.n_cuts))
    U[op.free] = sol
    return gram_of_potentials(op, U)


def cut_loads(op) -> np.ndarray:
    """(n_nodes, n_cuts) float64: column c is ``r_c = sum_t d_tc A_t 1``, what the jump of the
    generator-c phase across the cuts puts on each node (the right-hand side of the harmonic
    potentials, :func:`harmonic_gram`)."""
    exp = op.stiffness
    n_terms = len(exp.exponents)
    if n_terms == 0:
        return np.zeros((op.n_nodes, op.n_cuts))
    pos, term, vals = cut_entries(exp)
    # row sums of every term at once: S[a, t] = (A_t 1)_a
    S = np.bincount(
        exp.pattern.rows[pos] * n_terms + term, weights=vals, minlength=op.n_nodes * n_terms
    ).reshape(op.n_nodes, n_terms)
    return S @ np.asarray(exp.exponents, dtype=np.float64).reshape(n_terms, op.n_cuts)


def cut_entries(exp) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The entries of the cut terms of a Fourier expansion, all terms at once: positions in
    its pattern, the term index of each entry and the values, each (nnz_cut,)."""
    lengths = [len(p) for p in exp.term_positions]
    pos = np.concatenate([np.asarray(p, dtype=np.int64) for p in exp.term_positions])
    term = np.repeat(np.arange(len(lengths)), lengths)
    vals = np.concatenate([np.asarray(v) for v in exp.term_data])
    return pos, term, vals


def shifted_cg(A0, rhs: np.ndarray, factor) -> np.ndarray | None:
    """Solve ``A0 X = rhs`` (A0 (n, n) real symmetric positive semi-definite, ``rhs`` (n, c)
    consistent: orthogonal to the kernel of A0) by conjugate gradients preconditioned with
    ``factor`` (a real factorisation of ``A0 - sigma B0``, sigma < 0), every column at once;
    None when some column misses :data:`GRAM_CG_RESIDUAL` after :data:`GRAM_CG_MAX_STEPS`
    steps. The kernel part of the solution is left at about zero (it does not enter Q)."""
    X = np.zeros_like(rhs)
    r = rhs.copy()
    target = GRAM_CG_RESIDUAL * np.linalg.norm(rhs, axis=0)
    active = np.linalg.norm(r, axis=0) > target
    z = factor.solve(r)
    p = z.copy()
    rz = np.einsum("ij,ij->j", r, z)
    for _ in range(GRAM_CG_MAX_STEPS):  # a few preconditioned steps
        if not active.any():
            break
        q = A0 @ p
        pq = np.einsum("ij,ij->j", p, q)
        alpha = np.where(active & (pq > 0), rz / np.where(pq > 0, pq, 1.0), 0.0)
        X += alpha[None, :] * p
        r -= alpha[None, :] * q
        active &= np.linalg.norm(r, axis=0) > target
        z = factor.solve(r)
        rz_new = np.einsum("ij,ij->j", r, z)
        beta = np.where(active & (rz > 0), rz_new / np.where(rz > 0, rz, 1.0), 0.0)
        p = z + beta[None, :] * p
        rz = rz_new
    # the recurrence's residual drifts from the true one: judge by the true residual
    true = np.linalg.norm(rhs - A0 @ X, axis=0)
    return X if np.all(true <= 2.0 * target) else None


def pinned_solve(A0, rhs: np.ndarray) -> np.ndarray:
    """Solve ``A0 X = rhs`` exactly (A0 (n, n) real symmetric positive semi-definite, ``rhs``
    (n, c) consistent) by one sparse Cholesky factorisation with one node of every singular
    component (no row touching a removed Dirichlet node) pinned to 0."""
    from scipy.sparse.csgraph import connected_components

    from . import eigen

    n_comp, comp = connected_components(A0, directed=False)
    # a component is singular (constants in its kernel) when no row of it touches a removed node
    row_sums = np.abs(np.asarray(A0.sum(axis=1)).ravel())
    scale = np.abs(A0.diagonal())
    touches = np.bincount(
        comp, weights=(row_sums > tol.touching_row * scale).astype(float), minlength=n_comp
    )
    first = np.full(n_comp, -1)
    first[comp[::-1]] = np.arange(comp.size)[::-1]  # the first node of each component
    keep = np.ones(comp.size, dtype=bool)
    keep[first[touches == 0]] = False
    factor = eigen.factorize(A0[keep][:, keep].tocsr())
    sol = np.zeros(rhs.shape)
    sol[keep] = np.asarray(factor.solve(rhs[keep])).reshape(int(keep.sum()), rhs.shape[1])
    return sol


def gram_of_potentials(op, U: np.ndarray) -> np.ndarray:
    """Q (n_cuts, n_cuts) from the harmonic potentials U (n_nodes, n_cuts): minus half the
    stiffness-weighted sum of g g^T over the entries, g = d_t + u_b - u_a (:func:`harmonic_gram`),
    symmetrised."""
    exp = op.stiffness
    pat = exp.pattern
    rows, cols = pat.rows, pat.indices
    # the constant part (d = 0); np.take gathers rows several times faster than indexing
    g = np.take(U, cols, axis=0) - np.take(U, rows, axis=0)
    Q = -0.5 * (g * exp.constant_data[:, None]).T @ g
    if len(exp.exponents):
        pos, term, vals = cut_entries(exp)
        d = np.asarray(exp.exponents, dtype=np.float64).reshape(-1, op.n_cuts)
        g = d[term] + np.take(U, cols[pos], axis=0) - np.take(U, rows[pos], axis=0)
        Q -= 0.5 * (g * vals[:, None]).T @ g
    return 0.5 * (Q + Q.T)


def gram_schmidt_coefficients(G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Gram-Schmidt coefficients of a basis from its Gram matrix G (n, n): ``mu`` (n, n),
    ``mu[i, j] = <b_i, b*_j> / <b*_j, b*_j>`` below the diagonal, and ``bstar`` (n,), the squared
    norms of the orthogonalised b*_j. From the Cholesky factor G = C C^T (mu = C / diag(C),
    bstar = diag(C)^2); by the recurrence when G is not numerically positive definite."""
    n = G.shape[0]
    try:
        C = np.linalg.cholesky(G)
    except np.linalg.LinAlgError:
        mu = np.zeros((n, n))
        bstar = np.zeros(n)
        for i in range(n):  # loops over the n basis vectors (n = 2g + arcs, small)
            for j in range(i):
                mu[i, j] = (G[i, j] - mu[j, :j] @ (mu[i, :j] * bstar[:j])) / bstar[j]
            bstar[i] = G[i, i] - np.sum(mu[i, :i] ** 2 * bstar[:i])
        return mu, bstar
    d = np.diag(C)
    return np.tril(C / d[None, :], -1), d * d


def lll_reduce(Q: np.ndarray, delta: float = 0.99) -> np.ndarray:
    """Unimodular integer M with M^T Q M LLL-reduced (Q symmetric positive definite).

    Columns of M are the reduced basis in the original coordinates, ordered by their Q-norm
    and signed so that the first nonzero entry of each is positive (a convention: the spectrum is
    only invariant under theta -> -theta as a whole).
    """
    n = Q.shape[0]
    M = np.eye(n, dtype=np.int64)
    if n <= 1:
        return M

    def gso(M):
        return gram_schmidt_coefficients(M.T @ Q @ M)

    k = 1
    mu, bstar = gso(M)
    for _ in range(100 * n * n):  # bounded: LLL terminates in polynomially many swaps
        if k >= n:
            break
        for j in range(k - 1, -1, -1):
            q = int(np.rint(mu[k, j]))
            if q:
                M[:, k] -= q * M[:, j]
                mu, bstar = gso(M)
        if bstar[k] >= (delta - mu[k, k - 1] ** 2) * bstar[k - 1]:
            k += 1
        else:
            M[:, [k - 1, k]] = M[:, [k, k - 1]]
            mu, bstar = gso(M)
            k = max(k - 1, 1)
    norms = np.einsum("ij,ik,kj->j", M, Q, M)
    M = M[:, np.argsort(norms, kind="stable")]
    first = M[np.argmax(M != 0, axis=0), np.arange(n)]
    return M * np.where(first < 0, -1, 1)[None, :]


def canonical_points(Q: np.ndarray, count: int) -> np.ndarray:
    """``count`` characters (count, n) in radians: the Kronecker points in the LLL-reduced
    coordinates of the harmonic-form lattice Q, mapped back (theta = M phi mod 2 pi, a
    measure-preserving bijection of the torus), so that the sample set follows the shape, not
    the basis the generators happen to come in."""
    M = lll_reduce(Q)
    phi = character_points(Q.shape[0], count)
    return np.mod(phi @ M.T.astype(np.float64), 2.0 * np.pi)


# --------------------------------------------------------------------------------------------------
# the lattice itself: conductances of the handles and the cheapest twists


def lattice_minima(Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Q-norms of the LLL-reduced basis of the lattice (Q, Z^n), ascending, and that basis.

    Returns
    -------
    norms : (n,) float64
        ``m_i = M_i^T Q M_i``, an approximation of the successive minima (exact up to the LLL
        factor, and exact for n <= 2). ``m_i`` is the Dirichlet energy of the cheapest harmonic
        1-form with integer periods in the i-th direction: the "conductance" of a handle, about
        (circumference / length) of a tube, scale and isometry invariant (it depends only on the
        conformal structure), and unchanged by any change of homology basis.
    M : (n, n) int64
        Columns: the reduced basis in the generators' coordinates, in the order of ``norms``.
    """
    Q = np.asarray(Q, dtype=np.float64)
    if Q.shape[0] == 0:
        return np.zeros(0), np.zeros((0, 0), dtype=np.int64)
    M = lll_reduce(Q)
    return np.einsum("ij,ik,kj->j", M, Q, M), M


def cheap_count(n: int, handles: int) -> int:
    """How many of the n reduced directions count as cheap twists: all but one per handle.

    On a surface the 2g loops of the g handles pair up (around a tube and through it) and the
    lattice pairs each such conductance m with about 1 / m, so only the cheaper one of each pair
    is kept; the b - 1 arcs between boundaries have no partner. A solid's H^1 has no pairing:
    ``handles = 0`` keeps every direction.
    """
    return max(n - handles, 0)


def conductance_features(norms: np.ndarray, slots: int, keep: int) -> np.ndarray:
    """(slots,) float64: squares of the ``keep`` smallest lattice norms (:func:`cheap_count`),
    largest first, zero-padded (the ``slots`` largest when there are more).

    Squares, largest first and zero padding make the vector continuous across a change of
    topology and flat at it: as a handle pinches off its conductance m tends to 0, which is the
    padding of a shape without it, and a thin handle (m ~ 0.03: a strap, a defect that closes a
    gap) adds m^2 ~ 0.001, while a substantial handle (m ~ 0.3-0.5) registers a 10 % change of
    its thickness.
    """
    m = np.sort(np.asarray(norms, dtype=np.float64))[:keep]
    v = np.maximum(m, 0.0)[::-1][:slots] ** 2
    out = np.zeros(slots)
    out[: v.size] = v
    return out


def cheap_twists(norms: np.ndarray, M: np.ndarray, count: int, keep: int) -> np.ndarray:
    """(c, n) int64, c <= count: the ``count`` cheapest reduced directions among the ``keep``
    cheap ones (:func:`cheap_count`), the most expensive of them first (the order of :func:`conductance_features`, so that a handle
    that pinches off leaves the last slot). A character ``beta * row`` twists the phase by
    beta across that handle only."""
    order = np.argsort(norms, kind="stable")[: min(count, keep)]
    return M[:, order[::-1]].T.astype(np.int64)
