"""Isolated zeros of complex P1 sections and their indices (paper §4.4)."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from solver import shapes
from solver.connection import corner_phases, cut_sides
from solver.cuts import Cut
from solver.discretize import BundleOperator
from solver.fem import p1_element_matrices
from solver.homology import homology_basis
from solver.mesh import SurfaceMesh
from solver.spectrum import spectrum
from solver.zeros import (
    ZERO_DIRECTION,
    boundary_winding,
    edge_transport,
    face_windings,
    isolated_zeros,
)

from .grids import u_loop, v_loop

RNG = np.random.default_rng(20240611)


# ------------------------------------------------------------------------------------ helpers


def complex_xy(mesh: SurfaceMesh) -> np.ndarray:
    return mesh.vertices[:, 0] + 1j * mesh.vertices[:, 1]


def random_section(n: int) -> np.ndarray:
    return RNG.standard_normal(n) + 1j * RNG.standard_normal(n)


def face_local(mesh: SurfaceMesh, x: np.ndarray, cuts, phases) -> np.ndarray:
    """(m, 3) face-local values x * conj(p) (the convention of the assembled matrices)."""
    z = x[mesh.faces].astype(complex)
    if cuts:
        z = z * np.conj(corner_phases(cut_sides(mesh, cuts), phases))
    return z


def face_map_orientation(mesh: SurfaceMesh, x: np.ndarray, cuts, phases) -> np.ndarray:
    """sign Im(conj(z1 - z0) (z2 - z0)) of each face's local affine map (parameter orientation:
    the corners in face order are a positively oriented triangle)."""
    z = face_local(mesh, x, cuts, phases)
    return np.sign((np.conj(z[:, 1] - z[:, 0]) * (z[:, 2] - z[:, 0])).imag)


NU, NV = 32, 16
BETA = np.pi / 4


@cache
def bumpy_torus(moved: bool = False) -> SurfaceMesh:
    """Torus of revolution with a mild smooth deformation: no symmetry, so eigenvalues are simple
    and zeros of eigenfunctions are generic. ``moved``: the same after a rigid motion."""
    v, f = shapes.torus(1.0, 0.4, nu=NU, nv=NV)
    v = shapes.deform(v, amplitude=0.03, seed=1)
    return SurfaceMesh(shapes.rigid_motion(v, seed=3) if moved else v, f)


def torus_cut(name: str) -> Cut:
    """Name "u5": the u-loop (parallel) through grid row 5; "v3": the v-loop (meridian) column 3."""
    i = int(name[1:])
    return u_loop(i, NU, NV) if name[0] == "u" else v_loop(i, NU, NV)


@cache
def torus_spectrum(cut: str, moved: bool = False):
    """Seven eigenpairs with phase BETA across one cut (cached: solves dominate this file)."""
    return spectrum(bumpy_torus(moved), 7, [torus_cut(cut)], [BETA], vectors=True)


# ------------------------------------------------------------------------ exact P1 sections


def test_face_local_values_are_those_of_the_assembled_energy() -> None:
    """x^H A(beta) x equals the sum over faces of the Dirichlet energy of the linear interpolant
    of the face-local values x * conj(p): the zeros are those of the section the solver computes."""
    mesh = SurfaceMesh(*shapes.torus(nu=16, nv=8))
    cuts = [u_loop(2, 16, 8), v_loop(5, 16, 8)]
    phases = [0.8, -1.9]
    A, _ = BundleOperator(mesh, cuts).matrices(phases)
    K, _ = p1_element_matrices(mesh.vertices, mesh.faces)
    for _ in range(3):
        x = random_section(mesh.n_vertices)
        z = face_local(mesh, x, cuts, phases)
        energy = np.einsum("fa,fab,fb->", np.conj(z), K, z).real
        assert abs(np.vdot(x, A @ x).real - energy) < 1e-10 * energy
        # and the transport along every edge agrees with both adjacent faces
        q = edge_transport(mesh, cuts, phases)
        lo, hi = mesh.edges[:, 0], mesh.edges[:, 1]
        for col in (0, 1):
            f = mesh.edge_faces[:, col]
            ok = f >= 0
            zf = z[f[ok]]
            where_lo = mesh.faces[f[ok]] == lo[ok, None]
            where_hi = mesh.faces[f[ok]] == hi[ok, None]
            z_lo, z_hi = zf[where_lo], zf[where_hi]
            np.testing.assert_allclose(z_hi / z_lo, x[hi[ok]] * q[ok] / x[lo[ok]], rtol=1e-12)


@pytest.mark.parametrize("c", [0.3 + 0.2j, -0.55 + 0.1j, 0.05 - 0.7j])
def test_affine_section_has_its_zero_exactly(c: complex) -> None:
    """P1 reproduces affine sections, so the zero of x - c is found at c, with index +1; the
    conjugate section turns the other way and has index -1."""
    mesh = SurfaceMesh(*shapes.disk(n=10))
    xy = complex_xy(mesh)
    for values, index in ((xy - c, 1), (np.conj(xy - c), -1), (2j * (xy - c), 1)):
        z = isolated_zeros(mesh, values)
        assert z.indices.tolist() == [index]
        np.testing.assert_allclose(z.points[0], [c.real, c.imag, 0.0], atol=1e-12)
        assert z.barycentric.min() >= 0 and abs(z.barycentric.sum() - 1) < 1e-14
        # the barycentric point rebuilds the location from the face's corners
        corners = mesh.vertices[mesh.faces[z.faces[0]]]
        np.testing.assert_allclose(z.barycentric[0] @ corners, z.points[0], atol=1e-15)


def test_index_is_the_orientation_of_the_face_map_and_the_zero_lies_inside() -> None:
    mesh = SurfaceMesh(*shapes.torus(nu=24, nv=12))
    cuts = [u_loop(2, 24, 12), v_loop(5, 24, 12)]
    phases = [0.9, -2.1]
    x = random_section(mesh.n_vertices)
    z = isolated_zeros(mesh, x, cuts, phases)
    assert z.n_zeros > 20
    orient = face_map_orientation(mesh, x, cuts, phases)
    np.testing.assert_array_equal(z.indices, orient[z.faces])
    # the linear interpolant really vanishes at the reported point (no clipping was needed)
    local = face_local(mesh, x, cuts, phases)
    residual = np.abs((z.barycentric * local[z.faces]).sum(axis=1))
    assert residual.max() < 1e-12 * np.abs(x).max()


def test_double_zero_at_a_vertex_keeps_its_total_index() -> None:
    """(z - v0)^2 vanishes exactly at the vertex v0 with multiplicity 2: the zero there is counted
    once (exact-zero convention) and the zeros of the interpolant near v0 add up to index 2."""
    mesh = SurfaceMesh(*shapes.disk(n=12))
    xy = complex_xy(mesh)
    v0 = int(np.argmin(np.abs(xy - (0.2 + 0.1j))))
    for power, total in ((1, 1), (2, 2), (3, 3)):
        values = (xy - xy[v0]) ** power
        assert values[v0] == 0
        z = isolated_zeros(mesh, values)
        near = np.linalg.norm(z.points - mesh.vertices[v0], axis=1) < 3 * mesh.mean_edge_length
        assert int(z.indices[near].sum()) == total
        assert z.index_sum == total
        if power == 1:  # a simple zero sits at the vertex itself
            np.testing.assert_allclose(z.points, mesh.vertices[[v0]], atol=1e-15)


# ------------------------------------------------------------------------------ Chern: sum 0


def _closed_cases():
    t = SurfaceMesh(*shapes.torus(nu=24, nv=12))
    yield "torus", t, [u_loop(0, 24, 12), v_loop(3, 24, 12)]
    s = SurfaceMesh(*shapes.sphere(subdivisions=2))
    yield "sphere", s, []
    g = SurfaceMesh(*shapes.genus_surface(2, resolution=3))
    yield "genus2", g, homology_basis(g)


@pytest.mark.parametrize("kind", ["generic", "vertex_zeros", "real", "quantised"])
def test_index_sum_is_exactly_zero_on_closed_surfaces(kind: str) -> None:
    """Any section of a flat bundle over a closed surface has index sum 0, including sections with
    exact zeros at vertices and real sections (every sign change is an exact tie)."""
    for name, mesh, cuts in _closed_cases():
        for _ in range(4):
            phases = RNG.uniform(-np.pi, np.pi, len(cuts))
            x = random_section(mesh.n_vertices)
            if kind == "vertex_zeros":
                x[RNG.choice(mesh.n_vertices, mesh.n_vertices // 5, replace=False)] = 0
            elif kind == "real":
                x, phases = x.real, np.pi * RNG.integers(0, 2, len(cuts))
            elif kind == "quantised":  # values on a coarse lattice: many exact ties
                x = np.round(2 * x) / 2
            z = isolated_zeros(mesh, x, cuts, phases)
            assert z.index_sum == 0, name
            assert set(np.unique(z.indices).tolist()) <= {-1, 1}, name
            if kind == "generic":
                assert z.n_zeros > 10, name


# ------------------------------------------------------------------------ surfaces with boundary


def test_index_sum_is_the_boundary_winding_on_planar_domains() -> None:
    mesh = SurfaceMesh(*shapes.disk_with_holes(3, n=12))
    assert mesh.n_boundaries == 4
    xy = complex_xy(mesh)
    # one zero per factor; the holes are centred at 0.5 (cos a_k, sin a_k), radius 0.2
    centres = 0.5 * np.exp(2j * np.pi * np.arange(3) / 3)
    sec = (xy - 0.1j) * np.conj(xy - 0.8) * (xy - centres[1])
    z = isolated_zeros(mesh, sec)
    w = boundary_winding(mesh, sec)
    np.testing.assert_allclose(w, np.round(w), atol=1e-12)  # trivial bundle: integer windings
    # outer rim winds once per zero inside (with sign); the hole around centres[1] winds -1 when
    # traversed with the faces on its left (clockwise in the plane)
    outer = int(np.argmax([np.abs(xy[loop]).max() for loop in mesh.boundary_loops]))
    assert round(w[outer]) == 1 - 1 + 1
    assert z.index_sum == round(w.sum()) == 1 + (-1)
    for _ in range(5):
        x = random_section(mesh.n_vertices)
        assert isolated_zeros(mesh, x).index_sum == round(boundary_winding(mesh, x).sum())


@pytest.mark.parametrize("beta", [0.7, np.pi / 4, 2.5])
def test_cylinder_with_a_phase_on_the_arc(beta: float) -> None:
    """An arc joining the two rims makes each rim's winding fractional (holonomy e^{±i beta});
    the two fractions cancel and the total equals the index sum."""
    nu, nv = 24, 8
    mesh = SurfaceMesh(*shapes.cylinder(nu=nu, nv=nv))
    arc = Cut(tuple(3 * (nv + 1) + j for j in range(nv + 1)), closed=False)
    for _ in range(5):
        x = random_section(mesh.n_vertices)
        w = boundary_winding(mesh, x, [arc], [beta])
        frac = np.mod(w + beta / (2 * np.pi), 1.0)  # each rim: -beta/2pi or +beta/2pi mod 1
        frac2 = np.mod(w - beta / (2 * np.pi), 1.0)
        ok = np.minimum(np.minimum(frac, 1 - frac), np.minimum(frac2, 1 - frac2))
        assert ok.max() < 1e-9
        assert abs(w.sum() - round(w.sum())) < 1e-9
        assert isolated_zeros(mesh, x, [arc], [beta]).index_sum == round(w.sum())


def test_a_phase_of_two_pi_is_the_trivial_bundle() -> None:
    mesh = SurfaceMesh(*shapes.torus(nu=24, nv=12))
    x = random_section(mesh.n_vertices)
    cut = u_loop(4, 24, 12)
    np.testing.assert_array_equal(
        face_windings(mesh, x), face_windings(mesh, x, [cut], [2 * np.pi])
    )
    np.testing.assert_allclose(edge_transport(mesh, [cut], [2 * np.pi]), 1.0, atol=1e-15)


# ----------------------------------------------------------------- eigenfunctions (paper Fig. 9)


def test_eigenfunction_zeros_have_both_signs_and_sum_zero() -> None:
    """Paper Fig. 9 analogue: phase pi/4 across one loop. Every eigenfunction's indices sum to 0,
    so whenever zeros exist there are +1 and -1 zeros, in equal numbers."""
    mesh = bumpy_torus()
    for name in ("u5", "v3"):
        s = torus_spectrum(name)
        counts = []
        for i in range(6):
            z = isolated_zeros(mesh, s.eigenvectors[:, i], [torus_cut(name)], [BETA])
            assert z.index_sum == 0
            plus, minus = int((z.indices == 1).sum()), int((z.indices == -1).sum())
            assert plus == minus
            counts.append(plus)
        assert max(counts) >= 1  # some low eigenfunction does vanish at isolated points


def test_zeros_do_not_depend_on_the_global_phase() -> None:
    mesh = bumpy_torus()
    x = torus_spectrum("u5").eigenvectors[:, 4]
    a = isolated_zeros(mesh, x, [torus_cut("u5")], [BETA])
    b = isolated_zeros(mesh, np.exp(2.3j) * x, [torus_cut("u5")], [BETA])
    assert a.n_zeros > 0
    np.testing.assert_array_equal(a.faces, b.faces)
    np.testing.assert_array_equal(a.indices, b.indices)
    np.testing.assert_allclose(a.points, b.points, atol=1e-12)


def _zeros_of_simple_eigenfunctions(cut: str, moved: bool = False, k: int = 6) -> tuple:
    s = torus_spectrum(cut, moved)
    lam = s.eigenvalues
    out = {}
    for i in range(k):
        gap = min(abs(lam[i] - lam[i - 1]) if i else np.inf, abs(lam[i + 1] - lam[i]))
        if gap > 1e-3 * lam[i]:
            out[i] = isolated_zeros(
                bumpy_torus(moved), s.eigenvectors[:, i], [torus_cut(cut)], [BETA]
            )
    return lam[:k], out


def test_zeros_do_not_move_when_the_cut_is_replaced_by_a_homologous_one() -> None:
    h = bumpy_torus().mean_edge_length
    lam_a, za = _zeros_of_simple_eigenfunctions("u5")
    lam_b, zb = _zeros_of_simple_eigenfunctions("u13")
    np.testing.assert_allclose(lam_a, lam_b, rtol=1e-8)
    assert za.keys() == zb.keys() and any(z.n_zeros for z in za.values())
    for i in za:
        np.testing.assert_array_equal(za[i].faces, zb[i].faces)
        np.testing.assert_array_equal(za[i].indices, zb[i].indices)
        np.testing.assert_allclose(za[i].points, zb[i].points, atol=1e-6 * h)


def test_zeros_follow_a_rigid_motion() -> None:
    h = bumpy_torus().mean_edge_length
    lam_a, za = _zeros_of_simple_eigenfunctions("v3")
    lam_b, zb = _zeros_of_simple_eigenfunctions("v3", moved=True)
    np.testing.assert_allclose(lam_a, lam_b, rtol=1e-8)
    assert any(z.n_zeros >= 2 for z in za.values())
    for i in za:
        np.testing.assert_array_equal(za[i].faces, zb[i].faces)
        np.testing.assert_array_equal(za[i].indices, zb[i].indices)
        np.testing.assert_allclose(za[i].barycentric, zb[i].barycentric, atol=1e-6)
        # distances between zeros are preserved
        da = np.linalg.norm(za[i].points[:, None] - za[i].points[None], axis=-1)
        db = np.linalg.norm(zb[i].points[:, None] - zb[i].points[None], axis=-1)
        np.testing.assert_allclose(da, db, atol=1e-6 * h)


# ---------------------------------------------------------------------------------- errors


def test_input_errors() -> None:
    mesh = SurfaceMesh(*shapes.torus(nu=12, nv=6))
    n = mesh.n_vertices
    with pytest.raises(ValueError, match=r"values must have shape \(72,\), one value per vertex"):
        isolated_zeros(mesh, np.ones(n - 1))
    with pytest.raises(ValueError, match="looks like a P2 vector"):
        isolated_zeros(mesh, np.ones(n + mesh.n_edges))
    bad = np.ones(n, dtype=complex)
    bad[7] = np.nan
    with pytest.raises(ValueError, match=r"values\[7\] is .*nan.*finite"):
        isolated_zeros(mesh, bad)
    with pytest.raises(ValueError, match="got 1 phase"):
        isolated_zeros(mesh, np.ones(n), [], [0.5])
    with pytest.raises(ValueError, match="got 2 phases for 1 cuts"):
        isolated_zeros(mesh, np.ones(n), [u_loop(0, 12, 6)], [0.5, 0.1])


def test_exact_zero_direction_is_generic() -> None:
    """The replacement direction of exact zeros is a unit number that is not a low-order root of
    unity (which would create ties with real or Gaussian-integer data)."""
    assert abs(abs(ZERO_DIRECTION) - 1) < 1e-15
    for k in range(1, 25):
        assert abs(ZERO_DIRECTION**k - 1) > 1e-3
