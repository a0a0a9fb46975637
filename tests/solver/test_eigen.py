"""Tests for solver.eigen: shift-invert Lanczos against dense eigh, factorizations, edge cases."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse as sp

from solver import eigen
from solver.eigen import EigenNoConvergence, EigenResult, factorize, shift_invert_eigsh
from solver.eigen import factor as eigen_factor
from solver.eigen.eigsh import inner_cluster_size
from solver.tolerances import tol


def grid_pencil(
    nx: int,
    ny: int,
    phase: str = "none",
    beta: float = 0.0,
    seed: int = 0,
) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """Magnetic Laplacian and mass of a periodic nx x ny grid graph with random weights.

    A = sum_edges w (e_a - z e_b)(e_a - z e_b)^H (Hermitian PSD), B = sum_edges m (e_a + z e_b)
    (e_a + z e_b)^H + diag(d) (Hermitian PD), z = e^{i theta_ab}. ``phase``: "none" (real, A 1 = 0),
    "cut" (theta = beta on the edges crossing the line x = 0, like a bundle cut), "random" (a
    random theta on every edge).
    """
    rng = np.random.default_rng(seed)
    idx = np.arange(nx * ny).reshape(nx, ny)
    right = np.column_stack([idx.ravel(), np.roll(idx, -1, axis=0).ravel()])
    up = np.column_stack([idx.ravel(), np.roll(idx, -1, axis=1).ravel()])
    diag = np.column_stack([idx.ravel(), np.roll(np.roll(idx, -1, axis=0), -1, axis=1).ravel()])
    e = np.vstack([right, up, diag])
    ne = len(e)
    w = rng.uniform(0.5, 1.5, ne)
    mw = rng.uniform(0.5, 1.5, ne) / 12.0
    theta = np.zeros(ne)
    if phase == "cut":
        # edges from column x = nx - 1 to column x = 0 (the right and diagonal ones) cross x = 0
        crosses = (e[:, 0] // ny == nx - 1) & (e[:, 1] // ny == 0)
        theta[crosses] = beta
    elif phase == "random":
        theta = rng.uniform(-np.pi, np.pi, ne)
    z = np.exp(1j * theta) if phase != "none" else np.ones(ne)
    n = nx * ny
    a, b = e[:, 0], e[:, 1]

    def assemble(weights: np.ndarray, sign: float, extra: np.ndarray) -> sp.csr_matrix:
        rows = np.concatenate([a, b, a, b, np.arange(n)])
        cols = np.concatenate([a, b, b, a, np.arange(n)])
        vals = np.concatenate(
            [weights, weights, sign * weights * np.conj(z), sign * weights * z, extra]
        )
        M = sp.csr_matrix((vals, (rows, cols)), shape=(n, n))
        M.sum_duplicates()
        if phase == "none":
            M = sp.csr_matrix(M.real)
        M.sort_indices()
        return M

    A = assemble(w, -1.0, np.zeros(n))
    B = assemble(mw, 1.0, rng.uniform(0.2, 0.4, n))
    return A, B


def dense_eigs(A, B, k):
    return sla.eigh(A.toarray(), B.toarray(), subset_by_index=[0, k - 1])


def b_orthonormality_error(B, X) -> float:
    G = np.conj(X.T) @ (B @ X)
    return float(np.abs(G - np.eye(X.shape[1])).max())


@pytest.fixture(scope="module")
def pencils():
    return {
        "real": grid_pencil(30, 24, "none"),
        "cut": grid_pencil(30, 24, "cut", beta=1.1),
        "random": grid_pencil(30, 24, "random"),
    }


@pytest.fixture(scope="module")
def references(pencils):
    return {name: dense_eigs(A, B, 40) for name, (A, B) in pencils.items()}


# ---------------------------------------------------------------------------------------------
# against dense eigh


@pytest.mark.parametrize("kind", ["real", "cut", "random"])
@pytest.mark.parametrize("block_size", [1, 3])
def test_lanczos_matches_dense(pencils, references, kind, block_size):
    A, B = pencils[kind]
    w_ref, _ = references[kind]
    k = 30
    res = shift_invert_eigsh(A, B, k, method="lanczos", block_size=block_size)
    assert res.method == "lanczos"
    assert res.values.shape == (k,) and res.vectors.shape == (A.shape[0], k)
    assert res.vectors.dtype == (np.float64 if kind == "real" else np.complex128)
    np.testing.assert_allclose(res.values, w_ref[:k], rtol=1e-9, atol=1e-12 * w_ref[k])
    assert np.all(np.diff(res.values) >= 0)
    assert np.all(res.residuals <= tol.eig_residual)
    assert b_orthonormality_error(B, res.vectors) < 1e-10


@pytest.mark.parametrize("backend", ["auto", "cholmod", "superlu"])
@pytest.mark.parametrize("kind", ["real", "cut", "random"])
def test_every_backend_is_exact(pencils, references, backend, kind):
    A, B = pencils[kind]
    w_ref, _ = references[kind]
    res = shift_invert_eigsh(A, B, 20, method="lanczos", backend=backend)
    np.testing.assert_allclose(res.values, w_ref[:20], rtol=1e-9, atol=1e-12 * w_ref[20])


def test_eigenvectors_span_the_dense_eigenspaces(pencils, references):
    A, B = pencils["cut"]
    w_ref, X_ref = references["cut"]
    k = 25
    res = shift_invert_eigsh(A, B, k, method="lanczos")
    # B-orthogonal projection of each reference vector on the computed ones keeps its norm
    # (works for degenerate eigenvalues too, as long as the cluster is not split at k)
    assert w_ref[k] - w_ref[k - 1] > 1e-6 * w_ref[k]
    C = np.conj(res.vectors.T) @ (B @ X_ref[:, :k])
    np.testing.assert_allclose(np.linalg.norm(C, axis=0), 1.0, atol=1e-8)


def test_degenerate_eigenvalues_come_with_full_multiplicity():
    # uniform weights on a square periodic grid: many exactly degenerate eigenvalues
    n = 34
    idx = np.arange(n * n).reshape(n, n)
    L1 = sp.diags([2 * np.ones(n), -np.ones(n - 1), -np.ones(n - 1)], [0, 1, -1]).tolil()
    L1[0, n - 1] = L1[n - 1, 0] = -1
    eye = sp.identity(n)
    A = (sp.kron(L1, eye) + sp.kron(eye, L1)).tocsr()
    B = sp.identity(n * n, format="csr")
    lam1 = 2 - 2 * np.cos(2 * np.pi * np.arange(n) / n)
    exact = np.sort(np.add.outer(lam1, lam1).ravel())
    assert idx.size == A.shape[0]
    # multiplicities 1, 4, 4, 4, 8, ...: a block at least as large as the multiplicity finds
    # every copy (a Krylov method cannot tell copies apart beyond its block size)
    # ... and a smaller block is completed by the locked restart
    for k, p in ((13, 4), (21, 8), (21, 1), (21, 3)):
        res = shift_invert_eigsh(A, B, k, method="lanczos", block_size=p)
        np.testing.assert_allclose(res.values, exact[:k], rtol=1e-9, atol=1e-12)
        _, counts = np.unique(np.round(res.values, 8), return_counts=True)
        _, counts_exact = np.unique(np.round(exact[:k], 8), return_counts=True)
        np.testing.assert_array_equal(counts, counts_exact)


def test_inner_cluster_size():
    f = inner_cluster_size
    assert f(np.array([0.0, 1.0, 2.0]), 1.0) == 1
    assert f(np.array([0.0, 1.0, 1.0 + 1e-9, 1.0 - 1e-9 + 1e-9, 2.0]), 1.0) == 3
    # the cluster at the top end cannot hide copies below the largest value: not counted
    assert f(np.array([0.0, 1.0, 2.0, 2.0, 2.0]), 1.0) == 1
    # relative closeness, with the scale as floor for values near zero
    assert f(np.array([0.0, 1e-13, 1.0]), 1.0) == 2
    assert f(np.array([1e6, 1e6 + 1.0, 2e6]), 1.0) == 2


def test_zero_eigenvalue_of_a_closed_surface_is_accurate(pencils):
    A, B = pencils["real"]
    res = shift_invert_eigsh(A, B, 5, method="lanczos")
    scale = eigen.typical_eigenvalue(A, B)
    assert abs(res.values[0]) < 1e-12 * scale
    x = res.vectors[:, 0]
    # the constant vector, B-normalised
    c = 1.0 / np.sqrt(B.sum())
    np.testing.assert_allclose(np.abs(x), c, rtol=1e-8)
    assert res.values[1] > 1e-3 * scale


def test_two_components_give_two_zero_eigenvalues():
    A1, B1 = grid_pencil(20, 18, "none", seed=1)
    A2, B2 = grid_pencil(21, 19, "none", seed=2)
    A = sp.block_diag([A1, A2], format="csr")
    B = sp.block_diag([B1, B2], format="csr")
    res = shift_invert_eigsh(A, B, 6, method="lanczos")
    w_ref, _ = dense_eigs(A, B, 6)
    scale = eigen.typical_eigenvalue(A, B)
    assert np.all(np.abs(res.values[:2]) < 1e-12 * scale)
    np.testing.assert_allclose(res.values[2:], w_ref[2:], rtol=1e-9)


# ---------------------------------------------------------------------------------------------
# residuals, reproducibility, real vs complex


def test_reported_residuals_are_the_true_ones(pencils):
    A, B = pencils["cut"]
    res = shift_invert_eigsh(A, B, 15, method="lanczos")
    Ad, Bd = A.toarray(), B.toarray()
    scale = np.trace(Ad).real / (A.shape[0] * np.trace(Bd).real)

    def dense_residuals(lam, X):
        AX, BX = Ad @ X, Bd @ X
        return np.linalg.norm(AX - BX * lam, axis=0) / (
            np.linalg.norm(AX, axis=0) + np.maximum(np.abs(lam), scale) * np.linalg.norm(BX, axis=0)
        )

    # converged pairs sit at the rounding floor, where only the order of magnitude is defined
    np.testing.assert_allclose(res.residuals, dense_residuals(res.values, res.vectors), atol=1e-12)
    assert np.all(res.residuals <= tol.eig_residual)
    # perturbed pairs have well-defined residuals: relative_residuals must reproduce them
    rng = np.random.default_rng(1)
    X = res.vectors + 1e-4 * rng.standard_normal(res.vectors.shape)
    lam = res.values * (1 + 1e-3)
    got = eigen.relative_residuals(A, B, lam, X)
    np.testing.assert_allclose(got, dense_residuals(lam, X), rtol=1e-10)
    assert np.all(got > 1e-6)


def test_same_seed_same_result_other_seed_same_spectrum(pencils):
    A, B = pencils["random"]
    r1 = shift_invert_eigsh(A, B, 12, method="lanczos", seed=3)
    r2 = shift_invert_eigsh(A, B, 12, method="lanczos", seed=3)
    np.testing.assert_array_equal(r1.values, r2.values)
    np.testing.assert_array_equal(r1.vectors, r2.vectors)
    assert r1.n_solves == r2.n_solves
    r3 = shift_invert_eigsh(A, B, 12, method="lanczos", seed=4)
    np.testing.assert_allclose(r3.values, r1.values, rtol=1e-10)
    assert not np.array_equal(r3.vectors, r1.vectors)


def test_complex_dtype_with_zero_imaginary_part_takes_the_real_path(pencils):
    A, B = pencils["real"]
    rr = shift_invert_eigsh(A, B, 10, method="lanczos")
    rc = shift_invert_eigsh(A.astype(np.complex128), B.astype(np.complex128), 10, method="lanczos")
    assert rc.vectors.dtype == np.float64
    np.testing.assert_array_equal(rr.values, rc.values)


def test_gauge_transformed_real_pencil_has_the_same_spectrum(pencils):
    # D A D^H with a diagonal unitary D is complex but unitarily similar to A
    A, B = pencils["real"]
    n = A.shape[0]
    d = sp.diags(np.exp(1j * np.random.default_rng(5).uniform(-np.pi, np.pi, n)))
    Ac = (d @ A @ d.conj()).tocsr()
    Bc = (d @ B @ d.conj()).tocsr()
    rr = shift_invert_eigsh(A, B, 12, method="lanczos")
    rc = shift_invert_eigsh(Ac, Bc, 12, method="lanczos")
    assert rc.vectors.dtype == np.complex128
    np.testing.assert_allclose(rc.values, rr.values, rtol=1e-9, atol=1e-12)
    simple = np.flatnonzero(np.diff(rr.values) > 1e-6 * rr.values[-1])
    simple = simple[(simple > 0)]
    np.testing.assert_allclose(
        np.abs(rc.vectors[:, simple]), np.abs(rr.vectors[:, simple]), atol=1e-7
    )


def test_phase_pi_is_real_and_matches_dense():
    A, B = grid_pencil(30, 24, "cut", beta=np.pi)
    A = sp.csr_matrix(A.real)
    B = sp.csr_matrix(B.real)
    res = shift_invert_eigsh(A, B, 10, method="lanczos")
    w_ref, _ = dense_eigs(A, B, 10)
    np.testing.assert_allclose(res.values, w_ref, rtol=1e-9)
    assert res.values[0] > 1e-3  # no zero mode: the bundle is twisted


# ---------------------------------------------------------------------------------------------
# non-convergence and argument errors


def test_no_convergence_raises_with_the_converged_part(pencils, references):
    A, B = pencils["cut"]
    w_ref, _ = references["cut"]
    k = 30
    with pytest.raises(EigenNoConvergence) as info:
        shift_invert_eigsh(A, B, k, method="lanczos", maxiter=1, ncv=k + 4)
    err = info.value
    msg = str(err)
    assert f"of {k} eigenpairs" in msg and "1 restart" in msg and "residual" in msg
    c = err.eigenvalues.size
    assert 0 < c < k
    assert err.eigenvectors.shape == (A.shape[0], c)
    assert np.all(err.residuals <= tol.eig_residual)
    # every converged value is a true eigenvalue
    gaps = np.abs(err.eigenvalues[:, None] - w_ref[None, :]).min(axis=1)
    assert np.all(gaps <= 1e-8 * w_ref[k])
    assert f"converged {c} of" in msg


def test_unreachable_tolerance_reports_the_floor(pencils):
    A, B = pencils["real"]
    with pytest.raises(EigenNoConvergence, match="rounding floor"):
        shift_invert_eigsh(A, B, 10, method="lanczos", tol=1e-17)


@pytest.mark.parametrize(
    "k, message",
    [
        (0, "at least 1"),
        (-3, "at least 1"),
        (2.5, "positive integer"),
        (True, "positive integer"),
        (10_000, "only n="),
    ],
)
def test_k_validation(pencils, k, message):
    A, B = pencils["real"]
    with pytest.raises(ValueError, match=message):
        shift_invert_eigsh(A, B, k)


def test_argument_validation(pencils):
    A, B = pencils["real"]
    with pytest.raises(ValueError, match="must match"):
        shift_invert_eigsh(A, B[:-1, :-1], 3)
    with pytest.raises(ValueError, match="square"):
        shift_invert_eigsh(A[:-1], B, 3)
    with pytest.raises(ValueError, match="tol"):
        shift_invert_eigsh(A, B, 3, tol=0.0)
    with pytest.raises(ValueError, match="maxiter"):
        shift_invert_eigsh(A, B, 3, maxiter=0)
    with pytest.raises(ValueError, match="ncv"):
        shift_invert_eigsh(A, B, 10, ncv=10, method="lanczos")
    with pytest.raises(ValueError, match="block_size"):
        shift_invert_eigsh(A, B, 3, block_size=0)
    with pytest.raises(ValueError, match="method"):
        shift_invert_eigsh(A, B, 3, method="arpack")
    with pytest.raises(ValueError, match="backend"):
        shift_invert_eigsh(A, B, 3, backend="mumps")
    with pytest.raises(ValueError, match="sigma"):
        shift_invert_eigsh(A, B, 3, factor=factorize(A + B))
    with pytest.raises(ValueError, match="v0"):
        shift_invert_eigsh(A, B, 3, v0=np.zeros(A.shape[0]), method="lanczos")
    with pytest.raises(ValueError, match="v0"):
        shift_invert_eigsh(A, B, 3, v0=np.ones(7), method="lanczos")


def test_shift_above_the_spectrum_is_refused(pencils):
    A, B = pencils["real"]
    with pytest.raises(ValueError, match="not positive definite"):
        shift_invert_eigsh(A, B, 3, sigma=1.0, method="lanczos", backend="cholmod")


# ---------------------------------------------------------------------------------------------
# dense path, warm starts, scaling


def test_small_problems_and_k_close_to_n_use_dense_eigh():
    A, B = grid_pencil(12, 10, "cut", beta=0.7)
    n = A.shape[0]
    w_ref, _ = dense_eigs(A, B, n)
    for k in (5, n - 1, n):
        res = shift_invert_eigsh(A, B, k)
        assert res.method == "dense"
        np.testing.assert_allclose(res.values, w_ref[:k], rtol=1e-12, atol=1e-12)
        assert b_orthonormality_error(B, res.vectors) < 1e-10
        assert np.all(res.residuals < 1e-10)


def test_warm_start_from_a_neighbouring_phase_saves_solves():
    A0, B0 = grid_pencil(30, 24, "cut", beta=1.0)
    A1, B1 = grid_pencil(30, 24, "cut", beta=1.02)
    k = 20
    prev = shift_invert_eigsh(A0, B0, k, method="lanczos")
    cold = shift_invert_eigsh(A1, B1, k, method="lanczos")
    warm = shift_invert_eigsh(A1, B1, k, method="lanczos", v0=prev.vectors)
    np.testing.assert_allclose(warm.values, cold.values, rtol=1e-10)
    assert warm.n_solves < cold.n_solves


def test_scaled_pencil_scales_the_shift_and_the_spectrum(pencils):
    A, B = pencils["cut"]
    c2 = 7.3**2  # lengths x 7.3: 2-D stiffness unchanged, mass x c^2, eigenvalues / c^2
    r1 = shift_invert_eigsh(A, B, 12, method="lanczos")
    r2 = shift_invert_eigsh(A, c2 * B, 12, method="lanczos")
    assert r2.sigma == pytest.approx(r1.sigma / c2, rel=1e-12)
    np.testing.assert_allclose(r2.values, r1.values / c2, rtol=1e-9)
    assert r2.n_solves == r1.n_solves


def test_result_is_a_frozen_dataclass(pencils):
    A, B = pencils["real"]
    res = shift_invert_eigsh(A, B, 3)
    assert isinstance(res, EigenResult)
    with pytest.raises(AttributeError):
        res.values = None  # type: ignore[misc]


# ---------------------------------------------------------------------------------------------
# factorizations


@pytest.mark.parametrize("kind", ["real", "cut", "random"])
@pytest.mark.parametrize("backend", ["auto", "cholmod", "superlu"])
def test_factorize_solves_exactly(pencils, kind, backend):
    A, B = pencils[kind]
    M = (A + 0.01 * B).tocsr()
    F = factorize(M, backend=backend)
    rng = np.random.default_rng(0)
    n = M.shape[0]
    for b in (
        rng.standard_normal(n),
        rng.standard_normal((n, 3)),
        rng.standard_normal((n, 2)) + 1j * rng.standard_normal((n, 2)),
    ):
        x = F.solve(b)
        assert x.shape == b.shape
        assert np.linalg.norm(M @ x - b) <= 1e-10 * np.linalg.norm(b) * 1e3
    assert F.is_complex == (kind != "real")


def test_factorize_picks_the_low_rank_update_for_cut_phases(pencils):
    A, B = pencils["cut"]
    F = factorize((A + 0.01 * B).tocsr())
    # the edges crossing x = 0 touch the two grid columns next to the cut
    assert F.backend == "cholmod+lowrank(s=48)"
    A, B = pencils["random"]
    assert factorize((A + 0.01 * B).tocsr()).backend == "superlu"
    assert factorize((A + 0.01 * B).tocsr(), backend="cholmod").backend == "cholmod-embedded"


def test_factorize_with_a_base_reuses_its_inverse_block():
    A0, B0 = grid_pencil(30, 24, "none")
    F0 = factorize((A0 + 0.01 * B0).tocsr())
    rng = np.random.default_rng(2)
    b = rng.standard_normal(A0.shape[0]) + 1j * rng.standard_normal(A0.shape[0])
    for beta in (0.4, 2.0, np.pi):
        A, B = grid_pencil(30, 24, "cut", beta=beta)
        if beta == np.pi:  # phase pi: a real pencil, and a real update of the real base
            A, B = sp.csr_matrix(A.real), sp.csr_matrix(B.real)
        M = (A + 0.01 * B).tocsr()
        F = factorize(M, base=F0)
        assert F.is_complex == (beta != np.pi)
        x = F.solve(b)
        assert np.linalg.norm(M @ x - b) <= 1e-10 * np.linalg.norm(b)
        xr = F.solve(b.real)
        assert xr.dtype == (np.complex128 if F.is_complex else np.float64)
        assert np.linalg.norm(M @ xr - b.real) <= 1e-10 * np.linalg.norm(b.real)
        # the eigensolver takes the reused factor
        res = shift_invert_eigsh(A, B, 8, sigma=-0.01, factor=F, method="lanczos")
        np.testing.assert_allclose(res.values, dense_eigs(A, B, 8)[0], rtol=1e-9)
    assert len(F0.__dict__["_inverse_blocks"]) == 1
    assert factorize((A0 + 0.01 * B0).tocsr(), base=F0) is F0
    with pytest.raises(ValueError, match="order"):
        factorize(sp.identity(5, format="csr"), base=F0)


def test_factor_is_reused_by_the_eigensolver(pencils, references):
    A, B = pencils["cut"]
    sigma = -0.05
    F = factorize((A - sigma * B).tocsr())
    res = shift_invert_eigsh(A, B, 10, sigma=sigma, factor=F, method="lanczos")
    np.testing.assert_allclose(res.values, references["cut"][0][:10], rtol=1e-9)
    with pytest.raises(ValueError, match="order"):
        shift_invert_eigsh(A[:-1, :-1], B[:-1, :-1], 3, sigma=sigma, factor=F, method="lanczos")
    Ar, Br = pencils["real"]
    with pytest.raises(ValueError, match="complex"):
        shift_invert_eigsh(Ar, Br, 3, sigma=sigma, factor=F, method="lanczos")
    Fr = factorize((Ar - sigma * Br).tocsr())
    with pytest.raises(ValueError, match="real"):
        shift_invert_eigsh(A, B, 3, sigma=sigma, factor=Fr, method="lanczos")


def test_superlu_fallback_without_cholespy(pencils, references, monkeypatch):
    monkeypatch.setattr(eigen_factor, "HAVE_CHOLMOD", False)
    A, B = pencils["cut"]
    F = factorize((A + 0.01 * B).tocsr())
    assert F.backend == "superlu"
    res = shift_invert_eigsh(A, B, 10, method="lanczos")
    np.testing.assert_allclose(res.values, references["cut"][0][:10], rtol=1e-9)
    with pytest.raises(RuntimeError, match="cholespy"):
        factorize((A + 0.01 * B).tocsr(), backend="cholmod")


def test_solve_checks_the_right_hand_side(pencils):
    A, B = pencils["real"]
    F = factorize((A + B).tocsr())
    with pytest.raises(ValueError, match="right-hand side"):
        F.solve(np.ones(3))
