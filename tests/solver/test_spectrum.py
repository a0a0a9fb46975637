"""solver.spectrum against analytic spectra, convergence rates and invariances."""

from __future__ import annotations

import numpy as np
import pytest

import solver
from solver import Cut, SurfaceMesh, shapes
from solver.discretize import BundleOperator
from tests.solver import analytic

R1, R2 = 1.0, 2.0


def flat_torus_mesh(nu: int = 24, diagonal: str = "same") -> tuple[SurfaceMesh, float, float]:
    nv = 2 * nu
    mesh = SurfaceMesh(*shapes.flat_torus_r4(R1, R2, nu=nu, nv=nv, diagonal=diagonal))
    # The polyhedral surface is exactly flat with the chordal periods.
    return mesh, analytic.chord(R1, nu), analytic.chord(R2, nv)


@pytest.fixture(scope="module")
def flat_torus():
    mesh, L1, L2 = flat_torus_mesh(64)
    cuts = solver.homology_basis(mesh)
    return mesh, cuts, L1, L2


def rel_err(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return np.abs(a - b) / np.maximum(np.abs(b), 1e-12)


# --------------------------------------------------------------------------------------------------
# flat torus in R^4


def test_flat_torus_shortest_cuts(flat_torus):
    mesh, cuts, _, _ = flat_torus
    assert len(cuts) == 2
    lengths = [c.length(mesh) for c in cuts]
    assert lengths[0] == pytest.approx(2 * np.pi * R1, rel=0.02)
    assert lengths[1] == pytest.approx(2 * np.pi * R2, rel=0.02)


@pytest.mark.parametrize("beta", [0.0, np.pi / 2, 0.7 * np.pi, np.pi])
@pytest.mark.parametrize("which", [0, 1, "both"])
def test_flat_torus_phases_match_analytic(flat_torus, beta, which):
    mesh, cuts, _, _ = flat_torus
    if which == "both":
        phases, s_u, s_v = [beta, 0.5 * beta], 0.5 * beta / (2 * np.pi), beta / (2 * np.pi)
    elif which == 0:  # cut along the u-loop shifts the v-momentum
        phases, s_u, s_v = [beta, 0.0], 0.0, beta / (2 * np.pi)
    else:  # cut along the v-loop shifts the u-momentum
        phases, s_u, s_v = [0.0, beta], beta / (2 * np.pi), 0.0
    s = solver.spectrum(mesh, 10, cuts=cuts, phases=phases)
    # Continuous flat torus radii r1 = 1, r2 = 2: the 0.5 % of the issue.
    ref = analytic.flat_torus(10, 2 * np.pi * R1, 2 * np.pi * R2, s_u, s_v)
    mask = ref > 1e-9
    assert np.all(rel_err(s.eigenvalues[mask], ref[mask]) < 5e-3)
    assert np.all(np.abs(s.eigenvalues[~mask]) < 1e-8)


def test_phase_zero_is_laplace_beltrami_and_matches_lapy():
    lapy = pytest.importorskip("lapy")
    v, f = shapes.torus(nu=40, nv=16)
    mesh = SurfaceMesh(v, f)
    cuts = solver.homology_basis(mesh)
    ours = solver.spectrum(mesh, 12, cuts=cuts, phases=[0.0, 0.0]).eigenvalues
    plain = solver.spectrum(mesh, 12).eigenvalues
    ref, _ = lapy.Solver(lapy.TriaMesh(v, f)).eigs(k=12)
    np.testing.assert_allclose(ours, plain, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(ours[1:], ref[1:], rtol=1e-8)
    assert abs(ours[0]) < 1e-9


# --------------------------------------------------------------------------------------------------
# cylinder and sphere


@pytest.mark.parametrize("beta", [0.0, np.pi / 2, 0.7 * np.pi, np.pi])
@pytest.mark.parametrize("boundary", ["neumann", "dirichlet"])
def test_cylinder_arc_phase(beta, boundary):
    mesh = SurfaceMesh(*shapes.cylinder(R=1.0, h=3.0, nu=64, nv=48))
    cuts = solver.homology_basis(mesh)
    assert len(cuts) == 1 and not cuts[0].closed
    s = solver.spectrum(mesh, 10, cuts=cuts, phases=[beta], boundary=boundary, order=2)
    ref = analytic.cylinder(10, 1.0, 3.0, beta / (2 * np.pi), dirichlet=boundary == "dirichlet")
    mask = ref > 1e-9
    assert np.all(rel_err(s.eigenvalues[mask], ref[mask]) < 5e-3)
    assert np.all(np.abs(s.eigenvalues[~mask]) < 1e-8)


def test_unit_sphere():
    mesh = SurfaceMesh(*shapes.sphere(subdivisions=4))
    s = solver.spectrum(mesh, 16)
    ref = analytic.sphere(16)
    assert abs(s.eigenvalues[0]) < 1e-8
    assert np.all(rel_err(s.eigenvalues[1:], ref[1:]) < 1e-2)


# --------------------------------------------------------------------------------------------------
# convergence


@pytest.mark.parametrize("order, expected", [(1, 2.0), (2, 4.0)])
def test_convergence_rate_on_flat_torus(order, expected):
    hs, errs = [], []
    beta = 0.7 * np.pi
    for nu in (6, 8, 12, 16) if order == 2 else (8, 12, 16, 24):
        mesh, L1, L2 = flat_torus_mesh(nu)
        cuts = solver.homology_basis(mesh)
        s = solver.spectrum(mesh, 6, cuts=cuts, phases=[beta, 0.0], order=order)
        ref = analytic.flat_torus(6, L1, L2, 0.0, beta / (2 * np.pi))
        hs.append(mesh.mean_edge_length)
        errs.append(np.max(rel_err(s.eigenvalues, ref)))
    slope = analytic.fitted_slope(np.array(hs), np.array(errs))
    assert slope == pytest.approx(expected, abs=0.3), (hs, errs)


# --------------------------------------------------------------------------------------------------
# invariances


def _meridian(nu: int, nv: int, i: int) -> Cut:
    """The tube loop at grid column i of shapes.torus (vertices i * nv + j)."""
    return Cut(tuple(i * nv + j for j in range(nv)), closed=True)


def test_homologous_cut_leaves_spectrum_and_modulus_unchanged():
    nu, nv = 48, 16
    mesh = SurfaceMesh(*shapes.torus(nu=nu, nv=nv))
    a = solver.spectrum(mesh, 8, cuts=[_meridian(nu, nv, 0)], phases=[0.6], vectors=True)
    b = solver.spectrum(mesh, 8, cuts=[_meridian(nu, nv, 17)], phases=[0.6], vectors=True)
    np.testing.assert_allclose(a.eigenvalues, b.eigenvalues, rtol=1e-8)
    # Compare |phi| on simple eigenvalues (degenerate eigenspaces have no canonical basis).
    lam = a.eigenvalues
    gaps = np.minimum(np.diff(lam, prepend=-np.inf), np.diff(lam, append=np.inf))
    simple = np.flatnonzero(gaps > 1e-6 * lam.max())
    assert simple.size >= 1
    np.testing.assert_allclose(
        np.abs(a.eigenvectors[:, simple]), np.abs(b.eigenvectors[:, simple]), atol=1e-6
    )


def test_rigid_motion_and_permutation_change_nothing():
    v, f = shapes.torus(nu=40, nv=16)
    mesh = SurfaceMesh(v, f)
    cuts = solver.homology_basis(mesh)
    phases = [0.9, 2.1]
    ref = solver.spectrum(mesh, 10, cuts=cuts, phases=phases).eigenvalues
    moved = SurfaceMesh(shapes.rigid_motion(v, seed=3), f)
    np.testing.assert_allclose(
        solver.spectrum(moved, 10, cuts=cuts, phases=phases).eigenvalues, ref, rtol=1e-9
    )
    pv, pf, perm = shapes.permute(v, f, seed=5)
    inverse = np.empty_like(perm)
    inverse[perm] = np.arange(perm.size)
    pcuts = [Cut(tuple(int(inverse[x]) for x in c.vertices), c.closed) for c in cuts]
    permuted = SurfaceMesh(pv, pf)
    np.testing.assert_allclose(
        solver.spectrum(permuted, 10, cuts=pcuts, phases=phases).eigenvalues, ref, rtol=1e-9
    )


def test_beta_and_minus_beta_give_equal_spectra(flat_torus):
    mesh, cuts, _, _ = flat_torus
    a = solver.spectrum(mesh, 10, cuts=cuts, phases=[0.8, 0.3]).eigenvalues
    b = solver.spectrum(mesh, 10, cuts=cuts, phases=[-0.8, -0.3]).eigenvalues
    np.testing.assert_allclose(a, b, rtol=1e-9)


def test_phase_pi_gives_real_eigenvectors():
    mesh = SurfaceMesh(*shapes.torus(nu=40, nv=16))
    cuts = solver.homology_basis(mesh)
    s = solver.spectrum(mesh, 6, cuts=cuts, phases=[np.pi, 0.0], vectors=True)
    assert np.max(np.abs(s.eigenvectors.imag)) < 1e-10
    assert s.eigenvalues[0] > 1e-3  # no flat section with a sign flip


def test_eigenvectors_b_orthonormal_and_rotated():
    mesh = SurfaceMesh(*shapes.torus(nu=40, nv=16))
    cuts = solver.homology_basis(mesh)
    op = BundleOperator(mesh, cuts)
    s = solver.spectrum(mesh, 8, cuts=cuts, phases=[0.7, 1.3], vectors=True)
    A, B = op.matrices([0.7, 1.3])
    x = s.eigenvectors
    np.testing.assert_allclose(x.conj().T @ (B @ x), np.eye(8), atol=1e-8)
    np.testing.assert_allclose(
        np.linalg.norm(A @ x - (B @ x) * s.eigenvalues, axis=0), 0.0, atol=1e-7
    )
    ref = x[solver.spectrum.__globals__["REFERENCE_VERTEX"]]
    assert np.all(np.abs(ref.imag) < 1e-12) and np.all(ref.real >= 0)


# --------------------------------------------------------------------------------------------------
# argument validation


def test_invalid_arguments_raise_clear_errors(flat_torus):
    mesh, cuts, _, _ = flat_torus
    with pytest.raises(ValueError, match="k must be at least 1"):
        solver.spectrum(mesh, 0)
    with pytest.raises(ValueError, match="free nodes"):
        solver.spectrum(mesh, mesh.n_vertices)
    with pytest.raises(ValueError, match="phase"):
        solver.spectrum(mesh, 4, cuts=cuts, phases=[0.1])
    with pytest.raises(ValueError, match="not a mesh edge"):
        solver.spectrum(mesh, 4, cuts=[Cut((0, 5, 9), closed=True)], phases=[0.1])
    with pytest.raises(ValueError, match="not on a boundary"):
        solver.spectrum(mesh, 4, cuts=[Cut(cuts[0].vertices[:3], closed=False)], phases=[0.1])
    with pytest.raises(ValueError, match="order"):
        solver.spectrum(mesh, 4, order=3)
    with pytest.raises(ValueError, match="closed"):
        solver.spectrum(mesh, 4, boundary="dirichlet")
