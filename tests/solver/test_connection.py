"""Corner phases of cuts (solver.connection) and the bundle matrices they give (solver.fem)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as la
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from solver.connection import corner_phases, corner_windings, cut_faces, cut_sides
from solver.cuts import Cut
from solver.fem import (
    Assembler,
    element_nodes,
    p1_element_matrices,
    p2_element_matrices,
)
from solver.mesh import SurfaceMesh
from solver.shapes import cylinder, flat_torus_r4, sphere, torus
from solver.tolerances import tol

# ------------------------------------------------------------------------------------ helpers


class Grid:
    """A periodic-in-u grid mesh of solver.shapes with vertex (i, j) at i * nvv + j."""

    def __init__(self, verts: np.ndarray, faces: np.ndarray, nu: int, periodic_v: bool) -> None:
        self.mesh = SurfaceMesh(verts, faces)
        self.nu = nu
        self.nvv = self.mesh.n_vertices // nu
        self.periodic_v = periodic_v

    def vid(self, i: int, j: int) -> int:
        j = j % self.nvv if self.periodic_v else j
        return (i % self.nu) * self.nvv + j

    def u_loop(self, j: int) -> Cut:
        return Cut(tuple(self.vid(i, j) for i in range(self.nu)), closed=True)

    def v_loop(self, i: int) -> Cut:
        return Cut(tuple(self.vid(i, j) for j in range(self.nvv)), closed=True)

    def v_arc(self, i: int) -> Cut:
        return Cut(tuple(self.vid(i, j) for j in range(self.nvv)), closed=False)


def flat_grid(nu: int = 6, nv: int = 12, diagonal: str = "same", r1=1.0, r2=2.0) -> Grid:
    return Grid(*flat_torus_r4(r1, r2, nu=nu, nv=nv, diagonal=diagonal), nu, True)


def torus_grid(nu: int = 12, nv: int = 6) -> Grid:
    return Grid(*torus(nu=nu, nv=nv), nu, True)


def cylinder_grid(nu: int = 10, nv: int = 4, **kw) -> Grid:
    return Grid(*cylinder(nu=nu, nv=nv, **kw), nu, False)


def bundle(mesh: SurfaceMesh, cuts, phases, order: int = 1):
    fn = p1_element_matrices if order == 1 else p2_element_matrices
    K, M = fn(mesh.vertices, mesh.faces)
    el = element_nodes(mesh.faces, mesh.face_edges, mesh.n_vertices, order)
    asm = Assembler(el, mesh.n_vertices + (mesh.n_edges if order == 2 else 0))
    p = corner_phases(cut_sides(mesh, cuts, order), phases)
    return asm.matrix(K, p), asm.matrix(M, p)


def dense_spectrum(mesh: SurfaceMesh, cuts, phases, order: int = 1, k: int = 12) -> np.ndarray:
    A, B = bundle(mesh, cuts, phases, order)
    return la.eigh(A.toarray(), B.toarray(), eigvals_only=True)[:k]


def edge_transport(mesh: SurfaceMesh, p: np.ndarray) -> dict[tuple[int, int], list[complex]]:
    """All values of p_a conj(p_b) on directed edges (a, b), one per face containing the edge."""
    out: dict[tuple[int, int], list[complex]] = {}
    f = mesh.faces
    for j in range(3):
        a, b = f[:, j], f[:, (j + 1) % 3]
        h = p[:, j] * np.conj(p[:, (j + 1) % 3])
        for x, y, z in zip(a.tolist(), b.tolist(), h.tolist(), strict=True):
            out.setdefault((x, y), []).append(z)
            out.setdefault((y, x), []).append(np.conj(z))
    return out


def holonomy(transport, loop: list[int]) -> complex:
    h = 1.0 + 0j
    for a, b in zip(loop, loop[1:] + loop[:1], strict=True):
        h *= transport[(a, b)][0]
    return h


def torus_exact(e1: float, e2: float, beta_u_loop: float, beta_v_loop: float, k: int):
    """Flat torus with periods 2 pi e1 (u), 2 pi e2 (v): a phase across the u-loop shifts the
    v wave number and vice versa."""
    ev = [
        ((m + beta_v_loop / (2 * np.pi)) / e1) ** 2 + ((n + beta_u_loop / (2 * np.pi)) / e2) ** 2
        for m in range(-6, 7)
        for n in range(-6, 7)
    ]
    return np.sort(ev)[:k]


def chord_radius(r: float, n: int) -> float:
    """Radius of the circle whose circumference is the perimeter of the inscribed n-gon: the
    polyhedral grid surfaces are intrinsically flat with these periods."""
    return r * n * np.sin(np.pi / n) / np.pi


# ------------------------------------------------------------------------------------ sides


def test_simple_loop_right_side_convention() -> None:
    g = flat_grid()
    cut = g.u_loop(0)
    sides = cut_sides(g.mesh, [cut])
    w = corner_windings(sides)[:, :, 0]
    f = g.mesh.faces
    fwd = {(a, b) for a, b in cut.edge_array.tolist()}
    for j in range(3):
        a, b = f[:, j], f[:, (j + 1) % 3]
        has_fwd = np.array([(x, y) in fwd for x, y in zip(a, b, strict=True)])
        has_rev = np.array([(y, x) in fwd for x, y in zip(a, b, strict=True)])
        # the face containing v -> u for a cut step u -> v is on the right: phase at both ends
        assert np.all(w[has_rev, j] == 1) and np.all(w[has_rev, (j + 1) % 3] == 1)
        # the face containing u -> v is on the left: no phase anywhere on it
        assert np.all(w[has_fwd] == 0)
    assert set(np.unique(w).tolist()) == {0, 1}
    on_cut = np.isin(f, cut.vertices)
    assert np.all(w[~on_cut] == 0)  # only nodes on the cut carry a phase
    # every cut vertex: its fan is split, some corners get the phase and some do not
    for v in cut.vertices:
        vals = w[f == v]
        assert vals.min() == 0 and vals.max() == 1
    el, loc = sides.right_side(0)
    assert el.size == int((w == 1).sum())


def test_p2_edge_nodes_of_the_right_faces() -> None:
    g = flat_grid()
    cut = g.u_loop(2)
    w = corner_windings(cut_sides(g.mesh, [cut], order=2))[:, :, 0]
    f = g.mesh.faces
    rev = {(b, a) for a, b in cut.edge_array.tolist()}
    for j in range(3):
        is_rev = np.array([(x, y) in rev for x, y in zip(f[:, j], f[:, (j + 1) % 3], strict=True)])
        np.testing.assert_array_equal(w[:, 3 + j], is_rev.astype(int))
    assert int(w[:, 3:].sum()) == len(cut.vertices)  # one edge node per cut edge
    # vertex corners agree with the P1 windings
    w1 = corner_windings(cut_sides(g.mesh, [cut], order=1))[:, :, 0]
    np.testing.assert_array_equal(w[:, :3], w1)


@pytest.mark.parametrize("diagonal", ["same", "alternate"])
def test_two_cuts_through_a_common_vertex_multiply(diagonal: str) -> None:
    g = flat_grid(diagonal=diagonal)
    cuts = [g.u_loop(0), g.v_loop(0)]  # they meet at vertex (0, 0) only
    sides = cut_sides(g.mesh, cuts)
    b = np.array([0.7, 1.9])
    p = corner_phases(sides, b)
    np.testing.assert_allclose(
        p, corner_phases(sides, [b[0], 0]) * corner_phases(sides, [0, b[1]]), atol=1e-15
    )
    at0 = np.round(np.angle(p[g.mesh.faces == g.vid(0, 0)]), 12)
    expected = np.round(np.angle(np.exp(1j * np.array([0.0, b[0], b[1], b[0] + b[1]]))), 12)
    assert set(at0.tolist()) == set(expected.tolist())  # four sectors, one with the product


def test_phase_is_an_edge_connection_with_the_right_holonomy() -> None:
    g = flat_grid(nu=6, nv=10, diagonal="alternate")
    cuts = [g.u_loop(3), g.v_loop(1)]
    b = np.array([0.9, -2.3])
    p = corner_phases(cut_sides(g.mesh, cuts), b)
    tr = edge_transport(g.mesh, p)
    # p_a conj(p_b) is the same in both faces of every edge (on and off the cuts)
    for vals in tr.values():
        assert len(vals) == 2 and abs(vals[0] - vals[1]) < 1e-14
    # flat: trivial holonomy around every vertex link
    for v in (g.vid(0, 3), g.vid(1, 3), g.vid(1, 5), g.vid(4, 4)):
        faces = g.mesh.faces[(g.mesh.faces == v).any(axis=1)]
        nxt = {}
        for f in faces.tolist():
            k = f.index(v)
            nxt[f[(k + 1) % 3]] = f[(k + 2) % 3]
        ring = [next(iter(nxt))]
        while len(ring) < len(nxt):
            ring.append(nxt[ring[-1]])
        assert abs(holonomy(tr, ring) - 1) < 1e-13
    # going up in v the loop crosses the u-loop cut from its right side to its left side
    up = [g.vid(4, j) for j in range(g.nvv)]
    assert abs(holonomy(tr, up) - np.exp(-1j * b[0])) < 1e-13
    assert abs(holonomy(tr, up[::-1]) - np.exp(1j * b[0])) < 1e-13
    around = [g.vid(i, 7) for i in range(g.nu)]  # crosses the v-loop cut once, leftwards
    assert abs(abs(np.angle(holonomy(tr, around))) - abs(b[1])) < 1e-13
    assert abs(holonomy(tr, around) - np.exp(1j * b[1])) < 1e-13


def test_p2_edge_nodes_follow_the_same_connection() -> None:
    g = torus_grid()
    cuts = [g.u_loop(1), g.v_loop(4)]
    p = corner_phases(cut_sides(g.mesh, cuts, order=2), [1.3, 0.4])
    f, fe, ef = g.mesh.faces, g.mesh.face_edges, g.mesh.edge_faces
    # for every edge: edge-node phase relative to each endpoint agrees in both faces
    rel = {}
    for j in range(3):
        for end in (j, (j + 1) % 3):
            r = p[:, 3 + j] * np.conj(p[:, end])
            for face in range(f.shape[0]):
                rel.setdefault((int(fe[face, j]), int(f[face, end])), []).append(r[face])
    assert all(abs(v[0] - v[1]) < 1e-14 for v in rel.values())
    assert len(rel) == 2 * ef.shape[0]


def test_faces_touched_grow_with_cut_length_not_mesh_size() -> None:
    counts, totals = [], []
    for nu in (8, 16, 32):
        g = flat_grid(nu=nu, nv=2 * nu)
        cut = g.u_loop(0)
        counts.append(int(cut_faces(cut_sides(g.mesh, [cut])).sum()))
        totals.append(g.mesh.n_faces)
        assert counts[-1] <= 3 * len(cut.vertices)
    assert counts[1] == 2 * counts[0] and counts[2] == 2 * counts[1]
    assert totals[2] == 16 * totals[0]


def test_arc_on_a_cylinder_reaches_the_boundary() -> None:
    g = cylinder_grid()
    arc = g.v_arc(3)
    w = corner_windings(cut_sides(g.mesh, [arc]))[:, :, 0]
    f = g.mesh.faces
    for end in (arc.vertices[0], arc.vertices[-1]):  # boundary end vertices are split too
        vals = w[f == end]
        assert vals.min() == 0 and vals.max() == 1
    # crossing the arc: a loop around the cylinder has holonomy exp(±i beta)
    p = corner_phases(cut_sides(g.mesh, [arc]), [1.1])
    tr = edge_transport(g.mesh, p)
    around = [g.vid(i, 2) for i in range(g.nu)]
    assert abs(abs(np.angle(holonomy(tr, around))) - 1.1) < 1e-13


@pytest.mark.parametrize("order", [1, 2])
def test_arc_running_along_the_boundary_is_equivalent(order: int) -> None:
    g = cylinder_grid(nu=8, nv=3)
    straight = g.v_arc(0)
    # start on the bottom boundary two edges away, walk along it, then straight up at i = 0
    along = Cut((g.vid(6, 0), g.vid(7, 0)) + straight.vertices, closed=False)
    w = corner_windings(cut_sides(g.mesh, [along], order))
    bottom = np.flatnonzero(g.mesh.edge_faces[:, 1] < 0)
    if order == 2:  # an edge node on the boundary has one face: it carries no jump
        on_boundary = np.isin(
            element_nodes(g.mesh.faces, g.mesh.face_edges, g.mesh.n_vertices, 2)[:, 3:]
            - g.mesh.n_vertices,
            bottom,
        )
        assert np.all(w[:, 3:, 0][on_boundary] == 0)
    b = [1.3]
    np.testing.assert_allclose(
        dense_spectrum(g.mesh, [along], b, order),
        dense_spectrum(g.mesh, [straight], b, order),
        rtol=1e-9,
    )


def test_retraced_spur_cancels() -> None:
    g = flat_grid()
    plain = g.u_loop(0)
    v = list(plain.vertices)
    spur = v[:3] + [g.vid(2, 1), g.vid(2, 2), g.vid(2, 1)] + v[2:]  # up two edges and back
    a = cut_sides(g.mesh, [plain])
    b = cut_sides(g.mesh, [Cut(tuple(spur), closed=True)])
    np.testing.assert_array_equal(corner_windings(a), corner_windings(b))


def test_self_crossing_figure_eight_is_gauge_trivial() -> None:
    g = flat_grid(nu=8, nv=12)
    x = g.vid(3, 5)
    eight = [
        x,
        g.vid(4, 5),
        g.vid(4, 4),
        g.vid(3, 4),  # clockwise lobe ...
        x,
        g.vid(3, 6),
        g.vid(2, 6),
        g.vid(2, 5),
    ]  # ... crossing at x, counter-clockwise
    cut = Cut(tuple(eight), closed=True)
    w = corner_windings(cut_sides(g.mesh, [cut]))[:, :, 0]
    # four sectors at the crossing: right of both passes (2), of one (1), of none (0)
    assert set(w[g.mesh.faces == x].tolist()) == {0, 1, 2}
    # null-homologous: no holonomy anywhere, the spectrum of the trivial bundle
    p = corner_phases(cut_sides(g.mesh, [cut]), [1.7])
    tr = edge_transport(g.mesh, p)
    for loop in ([g.vid(3, j) for j in range(g.nvv)], [g.vid(i, 5) for i in range(g.nu)]):
        assert abs(holonomy(tr, loop) - 1) < 1e-13
    lam = dense_spectrum(g.mesh, [cut], [1.7])
    lam0 = dense_spectrum(g.mesh, [], [])
    np.testing.assert_allclose(lam, lam0, rtol=1e-10, atol=1e-10)


def test_loop_traversed_twice_gives_twice_the_phase() -> None:
    g = flat_grid()
    a, b = g.u_loop(0), g.u_loop(2)
    # one closed walk: along j = 0, up the i = 0 line, along j = 2, back down
    walk = list(a.vertices) + [g.vid(0, 0), g.vid(0, 1)]
    walk += list(b.vertices) + [g.vid(0, 2), g.vid(0, 1)]
    cut = Cut(tuple(walk), closed=True)
    lam = dense_spectrum(g.mesh, [cut], [0.8])
    np.testing.assert_allclose(lam, dense_spectrum(g.mesh, [a], [1.6]), rtol=1e-10, atol=1e-10)


# ------------------------------------------------------------------------------------ matrices


CASES = {
    "flat_torus": lambda: (flat_grid(), lambda g: [g.u_loop(0), g.v_loop(0)]),
    "torus": lambda: (torus_grid(), lambda g: [g.u_loop(2), g.v_loop(5)]),
    "cylinder": lambda: (cylinder_grid(), lambda g: [g.v_arc(0)]),
}


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("order", [1, 2])
def test_bundle_matrices_hermitian_positive_and_trivial_at_phase_zero(case, order) -> None:
    g, make = CASES[case]()
    cuts = make(g)
    mesh = g.mesh
    n = mesh.n_vertices + (mesh.n_edges if order == 2 else 0)
    one = np.ones(n)
    A0, B0 = bundle(mesh, cuts, np.zeros(len(cuts)), order)
    assert A0.dtype == np.float64
    assert np.abs(A0 @ one).max() < 1e-11 * abs(A0).max()
    assert one @ (B0 @ one) == pytest.approx(mesh.area, rel=1e-12)
    rng = np.random.default_rng(11)  # per test: the draws do not depend on the test order
    for _ in range(2):
        # a holonomy away from the trivial one (|b| >= 0.5 on every cut), with random signs
        b = rng.uniform(0.5, np.pi, size=len(cuts)) * rng.choice([-1.0, 1.0], size=len(cuts))
        A, B = bundle(mesh, cuts, b, order)
        assert A.dtype == np.complex128
        for X in (A, B):
            assert sp.linalg.norm(X - X.conj().T) <= tol.hermitian * sp.linalg.norm(X)
        assert np.linalg.eigvalsh(B.toarray()).min() > 0
        assert np.linalg.norm(A @ one) > 1e-3 * sp.linalg.norm(A)  # constants are not flat
        lam = la.eigh(A.toarray(), B.toarray(), eigvals_only=True)
        assert lam[0] > 1e-3  # no parallel section for a nontrivial holonomy
    Apm, Bpm = bundle(mesh, cuts, np.full(len(cuts), np.pi), order)
    assert Apm.dtype == np.float64 and Bpm.dtype == np.float64  # sign flips: real bundle


def test_closed_sphere_without_cuts() -> None:
    mesh = SurfaceMesh(*sphere(2))
    sides = cut_sides(mesh, [])
    assert sides.n_cuts == 0 and not cut_faces(sides).any()
    np.testing.assert_array_equal(corner_phases(sides, []), np.ones((mesh.n_faces, 3)))
    A, _ = bundle(mesh, [], [], 2)
    assert np.abs(A @ np.ones(A.shape[0])).max() < 1e-11 * abs(A).max()


@pytest.mark.parametrize("order", [1, 2])
def test_homologous_cuts_and_shared_edges_give_the_same_spectrum(order: int) -> None:
    g = flat_grid(nu=6, nv=10)
    b = [0.6, 2.1]
    ref = dense_spectrum(g.mesh, [g.u_loop(0), g.v_loop(0)], b, order)
    moved = dense_spectrum(g.mesh, [g.u_loop(4), g.v_loop(3)], b, order)
    # a v-loop that first runs along the u-loop cut (shares an edge with it), then goes up
    detour = [g.vid(0, 0), g.vid(1, 0), g.vid(1, 1)] + [g.vid(0, j) for j in range(1, g.nvv)]
    shared = dense_spectrum(g.mesh, [g.u_loop(0), Cut(tuple(detour), closed=True)], b, order)
    np.testing.assert_allclose(moved, ref, rtol=1e-9)
    np.testing.assert_allclose(shared, ref, rtol=1e-9)
    other = dense_spectrum(g.mesh, [g.u_loop(0), g.v_loop(0)], [0.6, 1.0], order)
    assert np.abs(other - ref).max() > 1e-3  # and the phases do matter


def test_fourier_expansion_of_cut_sides_matches_direct_assembly() -> None:
    g = torus_grid()
    cuts = [g.u_loop(0), g.v_loop(0)]
    for order in (1, 2):
        sides = cut_sides(g.mesh, cuts, order)
        K, _ = (p1_element_matrices if order == 1 else p2_element_matrices)(
            g.mesh.vertices, g.mesh.faces
        )
        el = element_nodes(g.mesh.faces, g.mesh.face_edges, g.mesh.n_vertices, order)
        asm = Assembler(el, int(el.max()) + 1)
        touched = cut_faces(sides)
        fx = asm.split(K, touched).fourier(corner_windings(sides, np.flatnonzero(touched)))
        assert 0 < fx.n_terms <= 8
        assert sum(p.size for p in fx.term_positions) < 0.2 * asm.pattern.nnz
        for b in ([0.4, -1.2], [np.pi, np.pi / 2]):
            ref = asm.matrix(K, corner_phases(sides, b))
            np.testing.assert_allclose(fx.matrix(b).toarray(), ref.toarray(), atol=1e-12)


def test_input_errors() -> None:
    g = flat_grid()
    sides = cut_sides(g.mesh, [g.u_loop(0), g.v_loop(0)])
    with pytest.raises(ValueError, match=r"got 3 phases for 2 cuts; pass one phase \(radians\)"):
        corner_phases(sides, [0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="phases must be finite"):
        corner_phases(sides, [0.1, np.nan])
    with pytest.raises(ValueError, match="cut 1: cut step 0 from vertex 0 to 2 is not a mesh edge"):
        cut_sides(g.mesh, [g.u_loop(0), Cut((0, 2, 4), closed=True)])
    with pytest.raises(ValueError, match="cut 0: arc end vertex 0 is not on a boundary"):
        cut_sides(g.mesh, [Cut((0, 1, 2), closed=False)])
    with pytest.raises(ValueError, match="element order must be 1 or 2, got 3"):
        cut_sides(g.mesh, [], order=3)
    with pytest.raises(TypeError, match=r"cuts\[0\] is a tuple"):
        cut_sides(g.mesh, [(0, 1, 2)])
    with pytest.raises(ValueError, match="cut index 2 is out of range"):
        sides.right_side(2)


# ------------------------------------------------------------------------------------ spectra


def _smallest(A, B, k: int) -> np.ndarray:
    v0 = np.ones(A.shape[0])
    return np.sort(sla.eigsh(A, k, B, sigma=-0.05, which="LM", v0=v0)[0])


def test_flat_torus_spectrum_with_phases_p2() -> None:
    r1, r2, nu, nv = 1.0, 2.0, 12, 24
    g = flat_grid(nu=nu, nv=nv, r1=r1, r2=r2)
    b = np.array([1.0, 2.0])
    A, B = bundle(g.mesh, [g.u_loop(0), g.v_loop(0)], b, order=2)
    lam = _smallest(A, B, 8)
    ex = torus_exact(chord_radius(r1, nu), chord_radius(r2, nv), b[0], b[1], 8)
    # the polyhedral torus is flat with the chord radii; against the smooth radii the error
    # would be the O(h^2) geometric one (2 % here), not the discretisation error
    np.testing.assert_allclose(lam, ex, rtol=2e-3)


def test_cylinder_spectrum_with_phase_across_the_arc() -> None:
    R, h, nu = 1.0, 2.0, 16
    g = Grid(*cylinder(R=R, h=h, nu=nu, nv=5), nu, False)
    beta = 2.0
    A, B = bundle(g.mesh, [g.v_arc(0)], [beta], order=2)
    lam = _smallest(A, B, 6)
    Re = chord_radius(R, nu)
    ex = np.sort(
        [
            ((m + beta / (2 * np.pi)) / Re) ** 2 + (np.pi * n / h) ** 2
            for m in range(-5, 6)
            for n in range(6)
        ]
    )[:6]
    np.testing.assert_allclose(lam, ex, rtol=2e-3)


@pytest.mark.slow
@pytest.mark.parametrize("order, rate", [(1, 2.0), (2, 4.0)])
def test_flat_torus_convergence_rate_with_phases(order: int, rate: float) -> None:
    r1, r2, b = 1.0, 2.0, np.array([1.0, 2.0])
    errs, hs = [], []
    for nu in (6, 10, 16):
        g = flat_grid(nu=nu, nv=2 * nu, r1=r1, r2=r2)
        A, B = bundle(g.mesh, [g.u_loop(0), g.v_loop(0)], b, order)
        lam = _smallest(A, B, 6)
        ex = torus_exact(chord_radius(r1, nu), chord_radius(r2, 2 * nu), b[0], b[1], 6)
        errs.append(np.abs(lam / ex - 1).max())
        hs.append(1.0 / nu)
    slope = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert slope == pytest.approx(rate, abs=0.3)
