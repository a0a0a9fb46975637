"""Zero sets of real sections, their Z_2 classes and characteristic cycles (paper §4.5)."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from solver import shapes
from solver.cuts import Cut
from solver.homology import homology_basis, z2_rank
from solver.mesh import SurfaceMesh
from solver.nodal import (
    characteristic_cycles,
    crossing_parity,
    sign_changes,
    zero_set,
)
from solver.spectrum import spectrum

from .analytic import fitted_slope
from .grids import u_loop, v_loop

RNG = np.random.default_rng(7)


# ------------------------------------------------------------------------------------ helpers


def square(n: int) -> SurfaceMesh:
    """Unit square [0, 1]^2 in z = 0 with n x n cells, each split along its (0,0)-(1,1) diagonal."""
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    v = np.column_stack([i.ravel() / n, j.ravel() / n, np.zeros(i.size)])
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a = (i * (n + 1) + j).ravel()
    b, c, d = a + n + 1, a + n + 2, a + 1
    return SurfaceMesh(v, np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])]))


def inscribed_bounds(radius: float, segments: int) -> tuple[float, float]:
    """Length bounds of a closed polyline with 2 * segments vertices on a circle, where vertex
    2k sits at angle 2 pi k / segments and vertex 2k + 1 anywhere in between: sin(t a) +
    sin((1 - t) a) is concave in t, so the length lies between the regular inscribed
    ``segments``-gon and the regular inscribed ``2 segments``-gon."""
    a = np.pi / segments
    return segments * 2 * radius * np.sin(a), 2 * segments * 2 * radius * np.sin(a / 2)


def p1_antiperiodic_eigenvalue(radius: float, segments: int) -> float:
    """Exact discrete eigenvalue of cos(theta / 2) on the regular inscribed polygon: P1 with a
    consistent mass on ``segments`` cells of length h = 2 radius sin(pi / segments), half a turn
    of phase per loop (theta = pi / segments per cell): 6 (1 - cos theta) / (h^2 (2 + cos theta)).
    On the flat torus grid a function of one angle is interpolated exactly as a function of that
    angle alone, so the 2-D P1 Rayleigh quotient is this 1-D one."""
    t = np.pi / segments
    h = 2 * radius * np.sin(np.pi / segments)
    return float(6 * (1 - np.cos(t)) / (h**2 * (2 + np.cos(t))))


def angle(p: np.ndarray, i: int, j: int) -> np.ndarray:
    return np.mod(np.arctan2(p[:, j], p[:, i]), 2 * np.pi)


def assert_chained(zs) -> None:
    """Curves use every crossed edge once, consecutive points share a segment, lengths add up."""
    seg = {tuple(sorted(e)) for e in zs.segment_edges.tolist()}
    used = np.concatenate([c.edges for c in zs.curves]) if zs.curves else np.zeros(0, int)
    assert np.unique(used).size == used.size == np.unique(zs.segment_edges).size
    for c in zs.curves:
        e = c.edges.tolist()
        pairs = list(zip(e, np.roll(e, -1).tolist() if c.closed else e[1:], strict=False))
        assert all(tuple(sorted(p)) in seg for p in pairs)
    assert abs(sum(c.length for c in zs.curves) - zs.length) < 1e-12 * max(zs.length, 1)


# ---------------------------------------------------------------------- planar exact zero sets


@pytest.mark.parametrize(("a", "c"), [((1.0, 0.0), -0.25), ((0.6, -0.8), 0.3), ((1, 2), 0.1)])
def test_affine_section_has_the_exact_chord(a, c) -> None:
    mesh = SurfaceMesh(*shapes.disk(n=10))
    a = np.asarray(a, dtype=float)
    x = mesh.vertices[:, :2] @ a + c
    zs = zero_set(mesh, x)
    assert len(zs.curves) == 1 and not zs.curves[0].closed
    curve = zs.curves[0]
    # every point lies on the line a.p + c = 0 ...
    assert np.abs(curve.points[:, :2] @ a + c).max() < 1e-12
    # ... in order, so the polyline is straight, and its ends are on boundary edges
    ends = curve.points[[0, -1]]
    assert abs(curve.length - np.linalg.norm(ends[1] - ends[0])) < 1e-12
    assert np.all(mesh.edge_faces[curve.edges[[0, -1]], 1] == -1)
    assert_chained(zs)
    # the boundary polygon is inscribed in the unit circle: its sagitta bounds the chord
    edge = mesh.edge_lengths[mesh.edge_faces[:, 1] < 0].max()
    r_min = 1 - edge**2 / 8
    d = abs(c) / np.linalg.norm(a)
    lo, hi = 2 * np.sqrt(r_min**2 - d**2), 2 * np.sqrt(1 - d**2)
    assert lo - 1e-12 <= zs.length <= hi + 1e-12


def test_zeros_on_vertices_follow_the_grid_line() -> None:
    """x - 3/8 vanishes exactly on the grid column x = 3/8: every crossing point is a vertex of
    that column (exact zeros count as +0) and the zero set is the column, length exactly 1."""
    n = 8
    mesh = square(n)
    zs = zero_set(mesh, mesh.vertices[:, 0] - 3 / n)
    assert abs(zs.length - 1.0) < 1e-14
    finite = zs.edge_points[np.isfinite(zs.edge_points[:, 0])]
    np.testing.assert_array_equal(finite[:, 0], 3 / n)
    assert len(zs.curves) == 1 and not zs.curves[0].closed
    assert abs(zs.curves[0].length - 1.0) < 1e-14


def test_circle_converges_at_second_order() -> None:
    rho = 0.55
    h, err, radial = [], [], []
    for n in (6, 12, 24):
        mesh = SurfaceMesh(*shapes.disk(n=n))
        p = mesh.vertices[:, :2]
        zs = zero_set(mesh, (p * p).sum(axis=1) - rho**2)
        assert len(zs.curves) == 1 and zs.curves[0].closed
        assert_chained(zs)
        h.append(mesh.mean_edge_length)
        err.append(abs(zs.length - 2 * np.pi * rho))
        radial.append(np.abs(np.linalg.norm(zs.curves[0].points[:, :2], axis=1) - rho).max())
    assert fitted_slope(np.array(h), np.array(err)) > 1.8
    assert fitted_slope(np.array(h), np.array(radial)) > 1.8


# --------------------------------------------------------------------------- flat torus in R^4


def test_sine_on_the_flat_torus() -> None:
    """sin(m u - phi) vanishes on 2m v-loops u = (phi + k pi) / m of length 2 pi r2. On this grid
    the interpolated zero set of a function of u alone is a polygon at constant u with vertices
    at v_j and v_j + t h_v: its length obeys the inscribed-polygon bounds exactly."""
    r1, r2, nu, nv, m, phi = 1.0, 1.5, 36, 24, 2, 0.3
    mesh = SurfaceMesh(*shapes.flat_torus_r4(r1, r2, nu=nu, nv=nv))
    u = angle(mesh.vertices, 0, 1)
    zs = zero_set(mesh, np.sin(m * u - phi))
    assert len(zs.curves) == 2 * m
    lo, hi = inscribed_bounds(r2, nv)
    hu = 2 * np.pi / nu
    found = []
    for c in zs.curves:
        assert c.closed
        uc = angle(c.points, 0, 1)
        assert np.ptp(uc) < 1e-12  # constant u along the curve
        assert lo - 1e-12 <= c.length <= hi + 1e-12
        found.append(uc[0])
    exact = np.sort(np.mod((phi + np.pi * np.arange(2 * m)) / m, 2 * np.pi))
    # linear interpolation of sin moves the root by at most O(h^2)
    np.testing.assert_allclose(np.sort(found), exact, atol=m * hu**2)
    assert_chained(zs)
    # four v-loops cross the u-loop four times and never cross a v-loop
    np.testing.assert_array_equal(
        crossing_parity(mesh, np.sin(m * u - phi), [u_loop(0, nu, nv), v_loop(0, nu, nv)], [0, 0]),
        [0, 0],
    )


def test_first_real_eigenfunction_on_the_flat_torus() -> None:
    """Phase pi across the u-loop (length 2 pi r1): sections flip sign around v, the first
    eigenspace is spanned by cos(v/2), sin(v/2) with eigenvalue 1 / (2 r2)^2, and the zero set of
    any combination is one u-loop: v constant along it, length 2 pi r1 (inscribed bounds)."""
    r1, r2, nu, nv = 1.0, 2.0, 24, 48
    mesh = SurfaceMesh(*shapes.flat_torus_r4(r1, r2, nu=nu, nv=nv))
    cuts = [u_loop(3, nu, nv), v_loop(5, nu, nv)]
    s = spectrum(mesh, 3, cuts, [np.pi, 0.0], vectors=True)
    h = 2 * np.pi * r2 / nv
    np.testing.assert_allclose(s.eigenvalues[:2], p1_antiperiodic_eigenvalue(r2, nv), rtol=1e-8)
    assert abs(p1_antiperiodic_eigenvalue(r2, nv) - 1 / (2 * r2) ** 2) < 0.01 / (2 * r2) ** 2
    for col in (0, 1):
        x = s.eigenvectors[:, col]
        for part in (x.real, x.imag):
            if np.abs(part).max() < 1e-3 * np.abs(x).max():
                continue
            zs = zero_set(mesh, part, cuts, [np.pi, 0.0])
            assert len(zs.curves) == 1 and zs.curves[0].closed
            v = angle(zs.curves[0].points, 2, 3)
            assert np.ptp(v) < 1e-6 * h
            lo, hi = inscribed_bounds(r1, nu)
            assert lo - 1e-12 <= zs.length <= hi + 1e-12
            np.testing.assert_array_equal(crossing_parity(mesh, part, cuts, [np.pi, 0]), [0, 1])


# ------------------------------------------------------------------------- Z_2 homology class


@pytest.mark.parametrize("eps", [(0, 0), (1, 0), (0, 1), (1, 1)])
def test_crossing_parity_is_the_intersection_form_on_the_torus(eps) -> None:
    """The zero set of ANY section of the real bundle with phases pi eps represents
    eps_0 a + eps_1 b; a and b (u- and v-loop) meet once, so its parities are (eps_1, eps_0)."""
    nu, nv = 16, 10
    mesh = SurfaceMesh(*shapes.torus(nu=nu, nv=nv))
    cuts = [u_loop(2, nu, nv), v_loop(7, nu, nv)]
    phases = np.pi * np.asarray(eps, dtype=float)
    for trial in range(6):
        x = RNG.standard_normal(mesh.n_vertices)
        if trial % 2:
            x[RNG.choice(mesh.n_vertices, 30, replace=False)] = 0.0  # exact zeros, incl. on cuts
        np.testing.assert_array_equal(crossing_parity(mesh, x, cuts, phases), eps[::-1])
        zs = zero_set(mesh, x, cuts, phases)
        assert all(c.closed for c in zs.curves)  # closed surface: no open curves
        assert_chained(zs)
        assert sign_changes(mesh, x, cuts, phases).sum() == sum(c.edges.size for c in zs.curves)


def test_crossing_parity_on_genus_two_is_an_alternating_nondegenerate_form() -> None:
    """P[k, j] = parity of a section of the bundle flipped across cut k with cut j is the
    intersection number cut_k . cut_j: symmetric, zero diagonal, invertible over Z_2, the same
    for every section, and linear in the phase vector."""
    mesh = SurfaceMesh(*shapes.genus_surface(2, resolution=3))
    cuts = homology_basis(mesh)
    n = len(cuts)
    assert n == 4
    P = np.stack(
        [
            crossing_parity(mesh, RNG.standard_normal(mesh.n_vertices), cuts, np.pi * e)
            for e in np.eye(n)
        ]
    )
    np.testing.assert_array_equal(P, P.T)
    np.testing.assert_array_equal(np.diag(P), 0)
    assert z2_rank(P) == n
    for _ in range(8):
        eps = RNG.integers(0, 2, n)
        x = RNG.standard_normal(mesh.n_vertices)
        np.testing.assert_array_equal(crossing_parity(mesh, x, cuts, np.pi * eps), eps @ P % 2)


@pytest.mark.parametrize("flip", [0, 1])
def test_zero_set_of_a_flipped_cylinder_joins_the_rims(flip: int) -> None:
    """With phase pi across the arc the section changes sign an odd number of times around each
    rim, so an odd number of zero-set curve ends lie on each boundary loop (even without it)."""
    nu, nv = 20, 6
    mesh = SurfaceMesh(*shapes.cylinder(nu=nu, nv=nv))
    arc = Cut(tuple(4 * (nv + 1) + j for j in range(nv + 1)), closed=False)
    for _ in range(6):
        x = RNG.standard_normal(mesh.n_vertices)
        zs = zero_set(mesh, x, [arc], [np.pi * flip])
        ends = [c.edges[[0, -1]] for c in zs.curves if not c.closed]
        ends = np.concatenate(ends) if ends else np.zeros(0, dtype=np.int64)
        assert np.all(mesh.edge_faces[ends, 1] == -1)
        loop = mesh.boundary_loop_of_vertex[mesh.edges[ends, 0]]
        counts = np.bincount(loop, minlength=2)
        np.testing.assert_array_equal(counts % 2, [flip, flip])
        assert_chained(zs)


# ------------------------------------------------------------------ characteristic cycles


def test_characteristic_cycles_of_a_torus_of_revolution() -> None:
    """R = 1, r = 0.4. Phase pi across the meridian: the first eigenspace is cos(u/2 - theta) g(v),
    its zero set one meridian, length 2 pi r. Phase pi across a parallel: the first eigenfunction
    is antiperiodic in v and even under z -> -z (cos(v/2)-like: the gradient sits where the tube
    is thin), so it vanishes on the inner equator, length 2 pi (R - r). The (1, 1) class is
    longer and is not picked."""
    R, r, nu, nv = 1.0, 0.4, 64, 32
    mesh = SurfaceMesh(*shapes.torus(R, r, nu=nu, nv=nv))
    parallel, meridian = u_loop(3, nu, nv), v_loop(5, nu, nv)
    cycles = characteristic_cycles(mesh, [parallel, meridian])
    assert len(cycles) == 2
    first, second = cycles
    assert first.length <= second.length
    np.testing.assert_array_equal(first.homology_class, [0, 1])  # class of the meridian cut
    np.testing.assert_array_equal(second.homology_class, [1, 0])
    np.testing.assert_array_equal(first.parity, [1, 0])
    np.testing.assert_array_equal(second.parity, [0, 1])
    for cyc, expected in ((first, 2 * np.pi * r), (second, 2 * np.pi * (R - r))):
        assert len(cyc.curves) == 1 and cyc.curves[0].closed
        assert abs(cyc.length - expected) < 0.01 * expected
    p = second.curves[0].points
    np.testing.assert_allclose(np.hypot(p[:, 0], p[:, 1]), R - r, atol=1e-3)
    np.testing.assert_allclose(p[:, 2], 0.0, atol=1e-3)
    q = first.curves[0].points  # a meridian: one azimuth
    az = np.arctan2(q[:, 1], q[:, 0])
    assert np.ptp(np.unwrap(az)) < 2 * np.pi / nu


def test_characteristic_cycles_of_the_flat_torus() -> None:
    r1, r2, nu, nv = 1.0, 2.0, 16, 32
    mesh = SurfaceMesh(*shapes.flat_torus_r4(r1, r2, nu=nu, nv=nv))
    cycles = characteristic_cycles(mesh, [u_loop(3, nu, nv), v_loop(5, nu, nv)])
    assert [c.homology_class.tolist() for c in cycles] == [[1, 0], [0, 1]]
    # (zero set on a circle of radius r with n segments; sign flip around the other circle)
    for cyc, (radius, seg), (r_flip, n_flip) in (
        (cycles[0], (r1, nu), (r2, nv)),
        (cycles[1], (r2, nv), (r1, nu)),
    ):
        lo, hi = inscribed_bounds(radius, seg)
        assert lo - 1e-12 <= cyc.length <= hi + 1e-12
        lam = p1_antiperiodic_eigenvalue(r_flip, n_flip)
        assert abs(cyc.eigenvalue - lam) < 1e-8 * lam
        np.testing.assert_array_equal(cyc.parity, cyc.homology_class[::-1])


def test_characteristic_cycle_of_a_cylinder_is_a_ruling() -> None:
    """Phase pi across the arc: the first eigenfunction is cos(u/2 - theta)-like, constant along
    the axis, so its zero set is one ruling from rim to rim, of length h. Rigorous checks: the
    eigenvalue lies between the exact one of the (intrinsically flat) polygonal cylinder,
    (pi / P)^2 with P its perimeter, and the Rayleigh quotient of the axis-constant trial
    function (the 1-D P1 value); the curve is at least h long and its excess length vanishes
    faster than h^2 under refinement."""
    R, h = 1.0, 3.0
    excess = []
    for nu, nv in ((24, 10), (48, 20)):
        mesh = SurfaceMesh(*shapes.cylinder(R, h, nu=nu, nv=nv))
        arc = Cut(tuple(2 * (nv + 1) + j for j in range(nv + 1)), closed=False)
        (cyc,) = characteristic_cycles(mesh, [arc])
        perimeter = nu * 2 * R * np.sin(np.pi / nu)
        assert (np.pi / perimeter) ** 2 <= cyc.eigenvalue
        assert cyc.eigenvalue <= p1_antiperiodic_eigenvalue(R, nu) * (1 + 1e-12)
        (curve,) = cyc.curves
        assert not curve.closed
        ends = mesh.edges[curve.edges[[0, -1]], 0]
        assert sorted(mesh.boundary_loop_of_vertex[ends].tolist()) == [0, 1]
        assert curve.length >= h - 1e-12
        excess.append(curve.length - h)
    assert excess[1] < excess[0] / 4


def test_characteristic_cycles_of_a_genus_two_surface() -> None:
    """Two tori (R = 1, r = 0.4) fused side by side: two tube meridians (2 pi r, at the far ends
    x = ±(R + r/2 + R)) and the two hole circles (2 pi (R - r), centred at x = ±(R + r/2))."""
    R, r = 1.0, 0.4
    mesh = SurfaceMesh(*shapes.genus_surface(2, resolution=4, R=R, r=r))
    cycles = characteristic_cycles(mesh)
    assert len(cycles) == 4
    assert z2_rank(np.stack([c.homology_class for c in cycles])) == 4
    assert z2_rank(np.stack([c.parity for c in cycles])) == 4
    lengths = [c.length for c in cycles]
    assert lengths == sorted(lengths)
    for c in cycles:
        assert len(c.curves) == 1 and c.curves[0].closed
    centre = R + r / 2
    for c in cycles[:2]:
        assert abs(c.length - 2 * np.pi * r) < 0.02 * 2 * np.pi * r
        assert abs(abs(c.curves[0].points[:, 0].mean()) - (centre + R)) < 0.05
    for c in cycles[2:]:
        assert abs(c.length - 2 * np.pi * (R - r)) < 0.02 * 2 * np.pi * (R - r)
        p = c.curves[0].points
        assert abs(abs(p[:, 0].mean()) - centre) < 0.05 and np.abs(p[:, 2]).max() < 0.05


@cache
def bumpy() -> tuple[np.ndarray, np.ndarray]:
    v, f = shapes.torus(1.0, 0.4, nu=32, nv=16)
    return shapes.deform(v, amplitude=0.03, seed=2), f


@cache
def bumpy_cycles(variant: str) -> list:
    v, f = bumpy()
    if variant == "moved":
        v = shapes.rigid_motion(v, seed=5)
    rows, cols = (11, 19) if variant == "homologous" else (4, 3)
    return characteristic_cycles(SurfaceMesh(v, f), [u_loop(rows, 32, 16), v_loop(cols, 32, 16)])


@pytest.mark.parametrize("variant", ["moved", "homologous"])
def test_characteristic_cycles_are_invariant(variant: str) -> None:
    """Rigid motion and homologous cuts (a real gauge change) leave every zero set's length,
    class and eigenvalue unchanged; the asymmetric shape makes the first eigenvalues simple."""
    base, other = bumpy_cycles("base"), bumpy_cycles(variant)
    for a, b in zip(base, other, strict=True):
        np.testing.assert_array_equal(a.homology_class, b.homology_class)
        assert abs(a.eigenvalue - b.eigenvalue) < 1e-8 * a.eigenvalue
        assert abs(a.length - b.length) < 1e-6 * a.length


# ---------------------------------------------------------------------------------- errors


def test_input_errors() -> None:
    nu, nv = 12, 6
    mesh = SurfaceMesh(*shapes.torus(nu=nu, nv=nv))
    cut = u_loop(0, nu, nv)
    x = RNG.standard_normal(mesh.n_vertices)
    xc = x.astype(complex)
    xc[3] += 1j
    with pytest.raises(ValueError, match=r"the section is not real: max\|Im x\| = 1 exceeds"):
        zero_set(mesh, xc)
    with pytest.raises(ValueError, match=r"phases that are multiples of pi, got \[0.5\]"):
        zero_set(mesh, x, [cut], [0.5])
    zero_set(mesh, x + 1e-12j, [cut], [3 * np.pi])  # negligible imaginary part, odd multiple ok
    with pytest.raises(ValueError, match=r"14 cuts need 2\^14 - 1 = 16383 eigensolves"):
        characteristic_cycles(mesh, [cut] * 14)
    with pytest.raises(ValueError, match="needs a connected surface, this mesh has 2 components"):
        characteristic_cycles(SurfaceMesh(*shapes.two_components()))
    with pytest.raises(ValueError, match="k must be a positive integer"):
        characteristic_cycles(mesh, [cut], k=0)
    assert characteristic_cycles(SurfaceMesh(*shapes.sphere(subdivisions=1))) == []
