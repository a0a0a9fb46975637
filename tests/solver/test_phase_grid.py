"""Phase grids: plans, reduced basis against independent full solves, spectral flow."""

from __future__ import annotations

import numpy as np
import pytest

import solver
from solver import PhasePlan, SurfaceMesh, shapes
from solver.phase_grid import GRID_TOL, ZERO_SCALE


@pytest.fixture(scope="module")
def torus():
    mesh = SurfaceMesh(*shapes.torus(nu=48, nv=18))
    return mesh, solver.homology_basis(mesh)


@pytest.fixture(scope="module")
def genus2():
    mesh = SurfaceMesh(*shapes.genus_surface(2, resolution=4))
    assert mesh.genus == 2
    return mesh, solver.homology_basis(mesh)


def test_families_plan_rows():
    grid, fams = PhasePlan("families", steps=5, generators=2).grid(3)
    assert grid.shape == (9, 3)
    assert np.all(grid[0] == 0)
    assert [f.generator for f in fams] == [0, 1]
    np.testing.assert_allclose(grid[fams[1].rows[1:], 1], np.arange(1, 5) * np.pi / 4)
    assert np.all(grid[fams[1].rows[1:]][:, [0, 2]] == 0)
    # fewer cuts than generators: only the existing families
    g2, f2 = PhasePlan("families", steps=5, generators=4).grid(1)
    assert g2.shape == (5, 1) and len(f2) == 1


def test_lattice_plan_and_cap():
    grid, _ = PhasePlan("lattice", roots=3).grid(2)
    assert grid.shape == (9, 2)
    assert {tuple(np.round(r / (2 * np.pi / 3)).astype(int)) for r in grid} == {
        (a, b) for a in range(3) for b in range(3)
    }
    with pytest.raises(ValueError, match="cap"):
        PhasePlan("lattice", roots=4, cap=64).grid(4)


def test_explicit_plan_shape_checked():
    with pytest.raises(ValueError, match="one column per cut"):
        PhasePlan("explicit", phases=((0.0, 1.0),)).grid(3)


@pytest.mark.parametrize("fixture", ["torus", "genus2"])
def test_reduced_basis_matches_independent_solves(fixture, request):
    mesh, cuts = request.getfixturevalue(fixture)
    plan = PhasePlan("families", steps=9, generators=2)
    k = 12
    grid = solver.phase_grid(mesh, k, cuts, plan)
    assert grid.eigenvalues.shape == (grid.n_points, k)
    assert not grid.full_solve.all()  # the reduced basis did some of the work
    assert np.all(grid.error_bounds <= GRID_TOL)
    reduced = np.flatnonzero(~grid.full_solve)
    ref = solver.phase_grid(
        mesh, k, cuts, PhasePlan("explicit", phases=grid.phases[reduced]), method="full"
    ).eigenvalues
    scale = np.maximum(np.abs(ref), ref[:, -1:] * ZERO_SCALE)
    assert np.max(np.abs(grid.eigenvalues[reduced] - ref) / scale) < GRID_TOL


def test_families_anchor_only_the_real_bundles(torus):
    """A family sweep is solved in full only at its real ends (phases 0 and pi); the complex
    points come from the reduced basis, enriched by shift-invert steps where needed, and agree
    with independent solves."""
    mesh, cuts = torus
    plan = PhasePlan("families", steps=9, generators=1)
    grid = solver.phase_grid(mesh, 12, cuts, plan)
    fam = grid.families[0]
    assert sorted(np.flatnonzero(grid.full_solve)) == sorted([fam.rows[0], fam.rows[-1]])
    assert grid.enrichments >= 1 and grid.basis_size > 2 * 12
    inner = np.asarray(fam.rows[1:-1])
    ref = solver.phase_grid(
        mesh, 12, cuts, PhasePlan("explicit", phases=grid.phases[inner]), method="full"
    ).eigenvalues
    scale = np.maximum(np.abs(ref), ref[:, -1:] * ZERO_SCALE)
    assert np.max(np.abs(grid.eigenvalues[inner] - ref) / scale) < GRID_TOL


def test_full_method_matches_reduced(torus):
    mesh, cuts = torus
    plan = PhasePlan("families", steps=5, generators=1)
    a = solver.phase_grid(mesh, 8, cuts, plan, method="full")
    b = solver.phase_grid(mesh, 8, cuts, plan, method="reduced")
    assert a.full_solve.all()
    np.testing.assert_allclose(a.eigenvalues, b.eigenvalues, rtol=1e-8, atol=1e-10)


def test_error_bounds_cover_actual_errors(torus):
    """A loose tolerance leaves visible reduced-basis errors; the bounds must cover them."""
    mesh, cuts = torus
    plan = PhasePlan("families", steps=9, generators=1)
    grid = solver.phase_grid(mesh, 10, cuts, plan, tol=1e-4)
    rows = np.flatnonzero(~grid.full_solve)
    assert rows.size
    ref = solver.phase_grid(
        mesh, 10, cuts, PhasePlan("explicit", phases=grid.phases[rows]), method="full"
    )
    err = np.abs(grid.eigenvalues[rows] - ref.eigenvalues) / np.abs(ref.eigenvalues)
    allowed = grid.error_bounds[rows] + ref.error_bounds + 1e-13
    nz = ref.eigenvalues > 1e-8
    assert np.all(err[nz] <= allowed[nz])


def test_spectral_flow_on_genus_two(genus2):
    """Paper Fig. 7: the zero eigenvalue rises monotonically with the phase; no jumps."""
    mesh, cuts = genus2
    plan = PhasePlan("families", steps=17, generators=1)
    grid = solver.phase_grid(mesh, 6, cuts, plan)
    rows = grid.families[0].rows
    lam0 = grid.eigenvalues[rows, 0]
    assert abs(lam0[0]) < 1e-8
    assert np.all(np.diff(lam0) > 0)
    # continuity: neighbouring grid points differ by much less than the spectral spread
    jumps = np.abs(np.diff(grid.eigenvalues[rows], axis=0)).max()
    assert jumps < 0.25 * (grid.eigenvalues[rows, -1].max() - lam0.max())


def test_vectors_are_ritz_vectors(torus):
    mesh, cuts = torus
    plan = PhasePlan("families", steps=5, generators=1)
    grid = solver.phase_grid(mesh, 6, cuts, plan, vectors=True)
    op = solver.BundleOperator(mesh, cuts)
    for row in range(grid.n_points):
        A, B = op.matrices(grid.phases[row])
        x = grid.eigenvectors[row]
        r = A @ x - (B @ x) * grid.eigenvalues[row]
        assert np.linalg.norm(r, axis=0).max() < 1e-5 * max(1.0, grid.eigenvalues[row].max())
