"""The phase-0 solve of a descriptor without grid, the shared factorisation, known null spaces."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

import solver
from solver import SurfaceMesh, shapes
from solver.eigen import shift_invert_eigsh
from solver.phase_grid import GRID_TOL, PhasePlan, phase_grid, phase_zero


def path_laplacian(n: int) -> sp.csr_matrix:
    """Neumann graph Laplacian of a path of n nodes: eigenvalues 2 - 2 cos(pi j / n)."""
    d = np.full(n, 2.0)
    d[0] = d[-1] = 1.0
    return sp.diags([-np.ones(n - 1), d, -np.ones(n - 1)], [-1, 0, 1], format="csr")


@pytest.mark.parametrize("blocks", [(300, 300, 300, 300, 300), (250, 400, 320, 280, 350, 300)])
def test_null_space_of_disjoint_paths_is_locked_and_the_spectrum_is_analytic(blocks):
    A = sp.block_diag([path_laplacian(n) for n in blocks], format="csr")
    B = sp.identity(A.shape[0], format="csr")
    starts = np.cumsum((0,) + blocks[:-1])
    null = np.zeros((A.shape[0], len(blocks)))
    for c, (s0, n) in enumerate(zip(starts, blocks, strict=True)):
        null[s0 : s0 + n, c] = 1.0
    k = len(blocks) + 12
    exact = np.sort(np.concatenate([2 - 2 * np.cos(np.pi * np.arange(n) / n) for n in blocks]))[:k]
    res = shift_invert_eigsh(A, B, k, null_space=null)
    np.testing.assert_allclose(res.values, exact, rtol=1e-9, atol=1e-12)
    # the first q returned pairs span the given null space, B-orthonormal
    X = res.vectors[:, : len(blocks)]
    np.testing.assert_allclose(X.T @ (B @ X), np.eye(len(blocks)), atol=1e-10)
    assert np.linalg.norm(A @ res.vectors[:, : len(blocks)]) < 1e-10
    plain = shift_invert_eigsh(A, B, k)
    np.testing.assert_allclose(plain.values, exact, rtol=1e-9, atol=1e-12)
    # locked from the start: no multiplicity restart, so fewer solves than without
    assert res.n_solves < plain.n_solves


def test_null_space_shape_is_checked():
    A = path_laplacian(200)
    B = sp.identity(200, format="csr")
    with pytest.raises(ValueError, match="null_space"):
        shift_invert_eigsh(A, B, 4, null_space=np.ones((199, 1)))
    with pytest.raises(ValueError, match="null_space"):
        shift_invert_eigsh(A, B, 2, null_space=np.ones((200, 2)))


def five_components() -> SurfaceMesh:
    """Four spheres of different radii and a torus, far apart: 5 components, genus 1."""
    parts = [shapes.sphere(2, radius=r) for r in (1.0, 1.3, 0.8, 1.1)]
    parts.append(shapes.torus(R=1.0, r=0.4, nu=36, nv=14))
    verts, faces, off = [], [], 0
    for i, (v, f) in enumerate(parts):
        verts.append(v + np.array([10.0 * i, 0.0, 0.0]))
        faces.append(f + off)
        off += v.shape[0]
    return SurfaceMesh(np.vstack(verts), np.vstack(faces))


def test_flat_sections_follow_the_holonomy():
    mesh = five_components()
    cuts = solver.homology_basis(mesh)
    op = solver.BundleOperator(mesh, cuts)
    assert op.flat_sections(np.zeros(len(cuts))).shape == (mesh.n_vertices, 5)
    twisted = op.flat_sections(np.r_[np.pi, np.zeros(len(cuts) - 1)])
    assert twisted.shape[1] == 4  # the torus carries the phase
    A, _ = op.matrices(np.r_[np.pi, np.zeros(len(cuts) - 1)])
    assert np.abs(A @ twisted).max() < 1e-12
    assert np.abs(op.flat_sections(np.r_[2 * np.pi, 0.0]).sum(axis=0) - 0).min() > 0


def test_phase_zero_of_a_multi_component_mesh_is_the_union_of_the_spectra():
    mesh = five_components()
    cuts = solver.homology_basis(mesh)
    op = solver.BundleOperator(mesh, cuts)
    k = 5 + 15
    grid, factor = phase_zero(op, k, vectors=True)
    per = []
    for c in range(mesh.n_components):
        faces = mesh.faces[mesh.face_component == c]
        used = np.unique(faces)
        remap = np.full(mesh.n_vertices, -1)
        remap[used] = np.arange(used.size)
        part = SurfaceMesh(mesh.vertices[used], remap[faces])
        per.append(solver.spectrum(part, k).eigenvalues)
    union = np.sort(np.concatenate(per))[:k]
    np.testing.assert_allclose(grid.eigenvalues[0], union, rtol=1e-8, atol=1e-10)
    assert grid.error_bounds.max() <= 2 * GRID_TOL
    # solver.spectrum locks the same zero modes
    np.testing.assert_allclose(solver.spectrum(mesh, k).eigenvalues, union, rtol=1e-8, atol=1e-10)
    # and the phase-0 anchor of a grid: same eigenvalues with and without reuse
    plan = PhasePlan("families", steps=3, generators=1)
    g1 = phase_grid(mesh, k, cuts, plan, operator=op, base_factor=factor)
    g2 = phase_grid(mesh, k, cuts, plan, operator=op)
    np.testing.assert_array_equal(g1.eigenvalues, g2.eigenvalues)
    np.testing.assert_allclose(g1.eigenvalues[0], union, rtol=1e-8, atol=1e-10)


def test_describe_of_a_multi_component_mesh_drops_one_zero_per_component():
    mesh = five_components()
    d = solver.describe(mesh, solver.DescriptorConfig(k=10))
    assert np.abs(d.eigenvalues[0, :5]).max() < 1e-8 * d.eigenvalues[0, 5]
    expected = d.eigenvalues[0, 5:15] * mesh.area / (4 * np.pi * np.arange(1, 11))
    np.testing.assert_allclose(d.vector("shapedna"), expected, rtol=1e-6)
