"""Tetrahedral solids: validation, topology, integer cocycles, P1 bundle spectra (paper §4.6)."""

from __future__ import annotations

from itertools import combinations

import numpy as np
import pytest
import scipy.linalg as sla
from scipy import optimize, special
from scipy.spatial import cKDTree

from solver import fem
from solver.mesh import MeshError, SurfaceMesh
from solver.phase_grid import PhasePlan, phase_grid
from solver.solid import (
    SolidOperator,
    TetMesh,
    box,
    check_cocycles,
    coboundary,
    cocycle_basis,
    flat_torus3_r6,
    generator_surface,
    integer_kernel,
    kuhn_grid,
    p1_tet_element_matrices,
    periodic_slab_r4,
    solid_spectrum,
    solid_torus,
    voxel_solid,
    zero_surface,
)
from solver.tolerances import tol

# --------------------------------------------------------------------------------------------------
# analytic references and builders


def box_eigenvalues(k: int, a: float, b: float, c: float, dirichlet: bool = False) -> np.ndarray:
    """(pi l / a)^2 + (pi m / b)^2 + (pi n / c)^2, l, m, n >= 0 (>= 1 for Dirichlet)."""
    r = np.arange(1 if dirichlet else 0, 15)
    v = (
        (np.pi * r / a)[:, None, None] ** 2
        + (np.pi * r / b)[None, :, None] ** 2
        + (np.pi * r / c)[None, None, :] ** 2
    )
    return np.sort(v.ravel())[:k]


def slab_eigenvalues(
    k: int, L: float, a: float, b: float, shift: float, dirichlet: bool = False
) -> np.ndarray:
    """(2 pi (m + shift) / L)^2 + (pi j / a)^2 + (pi l / b)^2, m in Z, j, l >= 0 (>= 1)."""
    m = np.arange(-30, 31)
    r = np.arange(1 if dirichlet else 0, 30)
    v = (
        (2 * np.pi * (m + shift) / L)[:, None, None] ** 2
        + (np.pi * r / a)[None, :, None] ** 2
        + (np.pi * r / b)[None, None, :] ** 2
    )
    return np.sort(v.ravel())[:k]


def annulus_lowest(nu: float, inner: float, outer: float) -> float:
    """Lowest Neumann eigenvalue k^2 > 0 of e^{i nu theta} R(rho) on the annulus:
    J'_nu(k a) Y'_nu(k b) - J'_nu(k b) Y'_nu(k a) = 0."""

    def f(k: float) -> float:
        return special.jvp(nu, k * inner) * special.yvp(nu, k * outer) - special.jvp(
            nu, k * outer
        ) * special.yvp(nu, k * inner)

    ks = np.linspace(1e-3, 10.0, 5000)
    v = np.array([f(k) for k in ks])
    i = int(np.flatnonzero(np.sign(v[:-1]) != np.sign(v[1:]))[0])
    return optimize.brentq(f, ks[i], ks[i + 1]) ** 2


def chord(radius: float, n: int) -> float:
    return n * 2 * radius * np.sin(np.pi / n)


def slope(h: np.ndarray, err: np.ndarray) -> float:
    return float(np.polyfit(np.log(h), np.log(err), 1)[0])


def grid_ids(cells, periodic=(False, False, False), mask=None) -> dict[tuple[int, ...], int]:
    nodes, _ = kuhn_grid(np.array(cells), periodic, mask)
    return {tuple(int(c) for c in p): i for i, p in enumerate(nodes)}


def pairing(mesh: TetMesh, w: np.ndarray, loop: list[int]) -> np.ndarray:
    """<w, loop> for a closed vertex loop along edges: (c,) integers."""
    v = np.asarray(loop)
    e = np.column_stack([v, np.roll(v, -1)])
    idx = mesh.edge_index(e)
    assert np.all(idx >= 0), "loop does not run along edges"
    sign = np.where(e[:, 0] < e[:, 1], 1, -1)
    return (np.atleast_2d(w)[:, idx].astype(np.int64) * sign).sum(axis=1)


def thickened(faces: np.ndarray, coords: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Surface x [0, 1] in R^(d+1): each prism split into 3 tets by vertex order (conforming)."""
    n = coords.shape[0]
    f = np.sort(faces, axis=1)
    a, b, c = f[:, 0], f[:, 1], f[:, 2]
    tets = np.concatenate(
        [
            np.column_stack([a, b, c, a + n]),
            np.column_stack([b, c, a + n, b + n]),
            np.column_stack([c, a + n, b + n, c + n]),
        ]
    )
    x = np.concatenate(
        [np.column_stack([coords, np.zeros(n)]), np.column_stack([coords, np.full(n, 0.3)])]
    )
    return x, tets


def moebius_band(n: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Triangulated Moebius band (3 vertices across, n columns) embedded in R^3."""

    def vid(i: int, s: int) -> int:
        return (i % n) * 3 + (s if i < n else 2 - s)

    faces = []
    for i in range(n):
        for s in range(2):
            faces.append([vid(i, s), vid(i + 1, s), vid(i + 1, s + 1)])
            faces.append([vid(i, s), vid(i + 1, s + 1), vid(i, s + 1)])
    th = 2 * np.pi * np.repeat(np.arange(n), 3) / n
    t = np.tile([-0.3, 0.0, 0.3], n)
    x = np.column_stack(
        [
            (1 + t * np.cos(th / 2)) * np.cos(th),
            (1 + t * np.cos(th / 2)) * np.sin(th),
            t * np.sin(th / 2),
        ]
    )
    return np.array(faces), x


def flat_torus_grid(n1: int, n2: int) -> tuple[np.ndarray, np.ndarray]:
    """Triangulated Clifford torus (cos u, sin u, cos w, sin w) in R^4."""
    ids = np.arange(n1 * n2).reshape(n1, n2)
    i, j = np.meshgrid(np.arange(n1), np.arange(n2), indexing="ij")
    a, b = ids[i, j], ids[(i + 1) % n1, j]
    c, d = ids[(i + 1) % n1, (j + 1) % n2], ids[i, (j + 1) % n2]
    faces = np.concatenate(
        [
            np.column_stack([a.ravel(), b.ravel(), c.ravel()]),
            np.column_stack([a.ravel(), c.ravel(), d.ravel()]),
        ]
    )
    u, w = 2 * np.pi * i.ravel() / n1, 2 * np.pi * j.ravel() / n2
    return faces, np.column_stack([np.cos(u), np.sin(u), np.cos(w), np.sin(w)])


def ring_complement():
    """A 6 x 6 x 3 block of voxels with a square ring of voxels removed from its middle layer:
    the complement of a solid torus in a box (paper Fig. 11b)."""
    mask = np.ones((6, 6, 3), dtype=bool)
    ring = np.zeros((6, 6), dtype=bool)
    ring[1:5, 1:5] = True
    ring[2:4, 2:4] = False
    mask[:, :, 1][ring] = False
    return mask


def two_holes():
    """5 x 3 x 2 voxels with two vertical tunnels: a genus-2 handlebody."""
    mask = np.ones((5, 3, 2), dtype=bool)
    mask[1, 1, :] = False
    mask[3, 1, :] = False
    return mask


REF_TET = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)


# --------------------------------------------------------------------------------------------------
# validation


def _raises(code: str, match: str, v, t) -> None:
    with pytest.raises(MeshError, match=match) as info:
        TetMesh(v, t)
    assert info.value.code == code


def test_rejects_empty_and_malformed_input():
    _raises("empty_mesh", "no vertices", np.zeros((0, 3)), np.zeros((0, 4), dtype=int))
    _raises("empty_mesh", "no tetrahedra", REF_TET, np.zeros((0, 4), dtype=int))
    _raises("invalid_mesh", r"shape \(n, d\) with d >= 3", REF_TET[:, :2], [[0, 1, 2, 3]])
    _raises("invalid_mesh", r"shape \(m, 4\)", REF_TET, [[0, 1, 2]])
    _raises("invalid_mesh", "non-integer vertex indices", REF_TET, [[0, 1, 2, 2.5]])
    v = REF_TET.copy()
    v[2, 1] = np.nan
    _raises("invalid_mesh", "vertex 2 has a non-finite coordinate", v, [[0, 1, 2, 3]])


def test_rejects_bad_indices_and_unreferenced_vertices():
    _raises(
        "invalid_mesh",
        "tet 0 references vertex 7, but the solid has 4 vertices",
        REF_TET,
        [[0, 1, 2, 7]],
    )
    _raises(
        "invalid_mesh", "tet 0 references vertex -1, but a negative index", REF_TET, [[0, 1, -1, 3]]
    )
    _raises(
        "degenerate_faces", r"tet 0 repeats a vertex \(\[0, 1, 1, 3\]\)", REF_TET, [[0, 1, 1, 3]]
    )
    v = np.vstack([REF_TET, [[5.0, 5.0, 5.0]]])
    _raises("invalid_mesh", "vertex 4 is not referenced", v, [[0, 1, 2, 3]])


def test_rejects_zero_volume_and_duplicates():
    flat = REF_TET.copy()
    flat[3] = [0.5, 0.5, 0.0]
    _raises("degenerate_faces", "tet 0 .* has zero volume", flat, [[0, 1, 2, 3]])
    _raises("non_manifold", "tets 0 and 1 are duplicates", REF_TET, [[0, 1, 2, 3], [3, 2, 1, 0]])


def test_rejects_non_manifold_solids():
    # three tetrahedra on one triangle
    v = np.vstack([REF_TET[:3], [[0.2, 0.2, 1.0], [0.2, 0.2, -1.0], [1.0, 1.0, 0.5]]])
    _raises(
        "non_manifold",
        r"triangle \[0, 1, 2\] is shared by 3 tetrahedra",
        v,
        [[0, 1, 2, 3], [0, 1, 2, 4], [0, 1, 2, 5]],
    )
    # two tetrahedra touching at a vertex, and along an edge
    _raises(
        "non_manifold",
        "vertex 0 is non-manifold: its tetrahedra form 2 groups",
        np.vstack([REF_TET, -REF_TET[1:]]),
        [[0, 1, 2, 3], [0, 4, 5, 6]],
    )
    _raises(
        "non_manifold",
        "is non-manifold: its tetrahedra form 2 groups",
        np.vstack([REF_TET, [[0.0, -1.0, 0.2], [0.0, -0.5, -1.0]]]),
        [[0, 1, 2, 3], [0, 1, 4, 5]],
    )


def test_rejects_a_vertex_whose_link_is_not_a_sphere():
    # the cone over a torus: its apex is an interior vertex with a torus link (chi = 0)
    faces, x = flat_torus_grid(6, 5)
    v = np.vstack([x, np.zeros((1, 4))])
    t = np.column_stack([np.full(len(faces), len(x)), faces])
    _raises(
        "non_manifold",
        f"vertex {len(x)} is non-manifold: its link has Euler characteristic "
        "0, expected 2 for an interior vertex",
        v,
        t,
    )


def test_rejects_non_orientable_solid():
    faces, x = moebius_band(8)
    v, t = thickened(faces, x)
    _raises("invalid_mesh", "the solid is non-orientable", v, t)


def test_immutable():
    m = TetMesh(*box((1, 1, 1), (1, 1, 1)))
    with pytest.raises(AttributeError, match="immutable"):
        m.foo = 1
    for arr in (m.vertices, m.tets, m.edges, m.faces, m.oriented_tets, m.tet_volumes):
        assert not arr.flags.writeable


# --------------------------------------------------------------------------------------------------
# geometry and element matrices


def test_reference_element_matrices():
    K, M = p1_tet_element_matrices(REF_TET, [[0, 1, 2, 3]])
    want = np.array([[3, -1, -1, -1], [-1, 1, 0, 0], [-1, 0, 1, 0], [-1, 0, 0, 1]]) / 6.0
    np.testing.assert_allclose(K[0], want, atol=1e-15)
    np.testing.assert_allclose(M[0], (np.ones((4, 4)) + np.eye(4)) / 120.0, atol=1e-16)


def test_element_matrices_reject_flat_tets():
    flat = REF_TET.copy()
    flat[3] = [0.3, 0.3, 0.0]
    with pytest.raises(ValueError, match=r"tet 0 \(vertices \[0, 1, 2, 3\]\) is degenerate"):
        p1_tet_element_matrices(flat, [[0, 1, 2, 3]])
    with pytest.raises(ValueError, match=r"shape \(n, d\) with d >= 3"):
        p1_tet_element_matrices(REF_TET[:, :2], [[0, 1, 2, 3]])


def test_element_matrices_are_metric_only():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(4, 3))
    K, M = p1_tet_element_matrices(x, [[0, 1, 2, 3]])
    # rigid motion into R^5 (orthonormal 3-frame) and a permutation of the local vertices
    Q, _ = np.linalg.qr(rng.normal(size=(5, 3)))
    y = x @ Q.T + rng.normal(size=5)
    perm = [2, 0, 3, 1]
    K2, M2 = p1_tet_element_matrices(y, [perm])
    np.testing.assert_allclose(K2[0], K[0][np.ix_(perm, perm)], rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(M2[0], M[0][np.ix_(perm, perm)], rtol=1e-12)
    # a linear function u = g . x has energy |g|^2 vol
    g = rng.normal(size=3)
    u = x @ g
    vol = abs(np.linalg.det(x[1:] - x[0])) / 6
    assert u @ K[0] @ u == pytest.approx(g @ g * vol, rel=1e-11)
    assert M.sum() == pytest.approx(vol, rel=1e-13)


def test_either_orientation_gives_the_same_solid():
    v, t = box((1.0, 1.3, 0.8), (2, 3, 2))
    rng = np.random.default_rng(0)
    flip = rng.random(len(t)) < 0.5
    t2 = t.copy()
    t2[flip] = t2[flip][:, [0, 2, 1, 3]]
    m1, m2 = TetMesh(v, t), TetMesh(v, t2)
    ev = v[m2.oriented_tets[:, 1:]] - v[m2.oriented_tets[:, :1]]
    assert np.all(np.linalg.det(ev) > 0)
    np.testing.assert_array_equal(m1.faces, m2.faces)
    for m in (m1, m2):
        s = m.boundary_surface
        # divergence theorem with outward normals: (1/3) sum over faces of x . n dA = volume
        p = s.vertices[s.faces]
        flux = np.einsum("fk,fk->f", p[:, 0], np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]))
        assert flux.sum() / 6.0 == pytest.approx(1.0 * 1.3 * 0.8, rel=1e-12)
        assert m.volume == pytest.approx(1.04, rel=1e-13)
    np.testing.assert_allclose(
        solid_spectrum(m1, 5).eigenvalues, solid_spectrum(m2, 5).eigenvalues, rtol=1e-10, atol=1e-12
    )


def test_flat_slab_in_r4_has_exact_volume_and_torus_boundary():
    cells = (12, 3, 2)
    m = TetMesh(*periodic_slab_r4(1.0, 0.7, 0.4, cells))
    assert m.dim == 4
    assert m.volume == pytest.approx(chord(1.0, 12) * 0.7 * 0.4, rel=1e-12)
    s = m.boundary_surface
    assert (s.genus, s.n_components, s.n_boundaries) == (1, 1, 0)
    assert s.area == pytest.approx(chord(1.0, 12) * 2 * (0.7 + 0.4), rel=1e-12)


# --------------------------------------------------------------------------------------------------
# topology


@pytest.mark.parametrize(
    ("name", "build", "betti"),
    [
        ("box", lambda: box((1, 1, 1), (3, 3, 3)), (1, 0, 0, 0)),
        ("solid torus", lambda: solid_torus(cells=(2, 8, 2)), (1, 1, 0, 0)),
        ("slab in R^4", lambda: periodic_slab_r4(cells=(6, 2, 2)), (1, 1, 0, 0)),
        ("3-torus in R^6", lambda: flat_torus3_r6(cells=(4, 4, 4)), (1, 3, 3, 1)),
        ("box minus solid torus", lambda: voxel_solid(ring_complement()), (1, 1, 1, 0)),
        ("genus-2 handlebody", lambda: voxel_solid(two_holes()), (1, 2, 0, 0)),
        ("thickened torus", None, (1, 2, 1, 0)),
    ],
)
def test_betti_numbers(name, build, betti):
    if build is None:  # T^2 x I
        v, t = thickened(*flat_torus_grid(6, 5))
    else:
        v, t = build()
    m = TetMesh(v, t)
    assert m.betti_numbers == betti
    topo = m.topology()
    assert (topo["b0"], topo["b1"], topo["b2"], topo["b3"]) == betti
    b0, b1, b2, b3 = betti
    assert m.euler_characteristic == b0 - b1 + b2 - b3
    if m.boundary_surface is not None:  # chi(M) = chi(dM) / 2 for a compact 3-manifold
        assert 2 * m.euler_characteristic == m.boundary_surface.euler_characteristic


def test_two_components():
    v, t = box((1, 1, 1), (2, 2, 2))
    v2 = np.vstack([v, v + [3.0, 0.0, 0.0]])
    t2 = np.vstack([t, t + len(v)])
    m = TetMesh(v2, t2)
    assert m.n_components == 2 and m.betti_numbers == (2, 0, 0, 0)
    assert m.boundary_surface.n_components == 2
    np.testing.assert_array_equal(np.unique(m.vertex_component[: len(v)]), [0])
    s = solid_spectrum(m, 3)
    np.testing.assert_allclose(s.eigenvalues[:2], 0.0, atol=1e-9)  # one constant per component
    assert s.eigenvalues[2] > 1.0


# --------------------------------------------------------------------------------------------------
# integer cocycles


def test_integer_kernel_is_a_lattice_basis():
    K = integer_kernel([[2, 4, 6]])
    assert K.shape == (3, 2)
    np.testing.assert_array_equal(np.array([[2, 4, 6]]) @ K, 0)
    # (1, 1, -1) is in the kernel; it must be an integer combination of the basis
    c, *_ = np.linalg.lstsq(K.astype(float), np.array([1.0, 1.0, -1.0]), rcond=None)
    np.testing.assert_allclose(c, np.round(c), atol=1e-12)
    rng = np.random.default_rng(5)
    for _ in range(20):
        R = rng.integers(-3, 4, size=(rng.integers(1, 4), 5))
        K = integer_kernel(R)
        np.testing.assert_array_equal(R @ K, 0)
        assert K.shape[1] == 5 - np.linalg.matrix_rank(R)
        # saturated lattice: the q x q minors of K have gcd 1
        q = K.shape[1]
        if q:
            minors = [
                round(np.linalg.det(K[list(r)].astype(float))) for r in combinations(range(5), q)
            ]
            assert np.gcd.reduce(np.abs(minors)) == 1


def test_cocycles_are_closed_and_pair_unimodularly_with_loops():
    cells = (4, 4, 4)
    per = (True, True, True)
    m = TetMesh(*flat_torus3_r6(cells=cells))
    w = cocycle_basis(m)
    assert w.dtype == np.int8 and w.shape == (3, m.n_edges)
    check_cocycles(m, w)
    ids = grid_ids(cells, per)
    loops = [
        [ids[tuple(i if a == ax else 0 for a in range(3))] for i in range(4)] for ax in range(3)
    ]
    P = np.column_stack([pairing(m, w, lp) for lp in loops])
    assert abs(round(np.linalg.det(P))) == 1  # an integer basis of H^1(T^3; Z) = Z^3


def test_handlebody_and_ring_complement_generators():
    mask = two_holes()
    m = TetMesh(*voxel_solid(mask))
    ids = grid_ids(mask.shape, mask=mask)
    around = [
        [ids[(x, 1, 0)], ids[(x + 1, 1, 0)], ids[(x + 1, 2, 0)], ids[(x, 2, 0)]] for x in (1, 3)
    ]
    P = np.column_stack([pairing(m, m.cocycles, lp) for lp in around])
    assert abs(round(np.linalg.det(P))) == 1
    mask = ring_complement()
    m = TetMesh(*voxel_solid(mask))
    ids = grid_ids(mask.shape, mask=mask)
    link = [ids[(1, 3, 1)], ids[(2, 3, 1)], ids[(2, 3, 2)], ids[(1, 3, 2)]]
    assert abs(int(pairing(m, m.cocycles, link)[0])) == 1


def test_check_cocycles_messages():
    m = TetMesh(*solid_torus(cells=(2, 6, 2)))
    w = m.cocycles.astype(np.int64).copy()
    with pytest.raises(ValueError, match=r"cocycles must have shape \(c, \d+\)"):
        check_cocycles(m, w[:, :-1])
    w[0, 0] += 1
    with pytest.raises(ValueError, match="cocycle 0 is not closed: its signed sum around triangle"):
        check_cocycles(m, w)
    with pytest.raises(ValueError, match="integer valued"):
        check_cocycles(m, m.cocycles + 0.5)
    # a coboundary is closed
    check_cocycles(m, coboundary(m, np.arange(m.n_vertices)))


def test_generator_surface_is_a_membrane_on_the_boundary():
    cells = (2, 12, 2)
    m = TetMesh(*solid_torus(cells=cells))
    w = m.cocycles[0]
    v, t = generator_surface(m, w)
    s = SurfaceMesh(v, t)  # a consistently oriented 2-manifold
    assert s.n_components == 1 and s.n_boundaries >= 1
    # its boundary lies on dM: boundary-edge midpoints and boundary-face centroids
    bf = m.faces[m.boundary_faces]
    bedges = np.unique(
        np.sort(np.concatenate([bf[:, [0, 1]], bf[:, [1, 2]], bf[:, [0, 2]]]), axis=1), axis=0
    )
    on_dm = np.vstack([m.vertices[bedges].mean(axis=1), m.vertices[bf].mean(axis=1)])
    bv = np.unique(np.concatenate(s.boundary_loops))
    dist, _ = cKDTree(on_dm).query(v[bv])
    assert dist.max() < 1e-12
    # and it is crossed once by the core loop of the solid torus
    ids = grid_ids(cells, (False, True, False))
    core = [ids[(1, j, 1)] for j in range(cells[1])]
    assert abs(int(pairing(m, w, core)[0])) == 1


# --------------------------------------------------------------------------------------------------
# operator


def test_bundle_matrices_are_the_edge_phase_and_corner_phase_construction():
    m = TetMesh(*solid_torus(cells=(2, 8, 2)))
    w = m.cocycles.astype(np.int64)
    beta = 0.83
    op = SolidOperator(m, w)
    A, B = op.matrices([beta])
    A0, B0 = SolidOperator(m).matrices()
    # definition: A_ab = exp(i beta w_ab) K_ab with w_ab the value on a -> b
    C = A0.tocoo()
    e = m.edge_index(np.column_stack([C.row, C.col]))
    wab = np.where(e >= 0, w[0, np.maximum(e, 0)] * np.where(C.row < C.col, 1, -1), 0)
    want = C.data * np.exp(1j * beta * wab)
    np.testing.assert_allclose(A.toarray()[C.row, C.col], want, rtol=0, atol=1e-13)
    # paper §3.2 corner phases: p_a = exp(-i beta w_{r -> a}) relative to each tet's first vertex
    t = m.tets
    pot = np.zeros(t.shape)
    for a in range(1, 4):
        ei = m.edge_index(t[:, [0, a]])
        pot[:, a] = w[0, ei] * np.where(t[:, 0] < t[:, a], 1, -1)
    p = np.exp(-1j * beta * pot)
    K, M = p1_tet_element_matrices(m.vertices, t)
    asm = fem.Assembler(t, m.n_vertices)
    np.testing.assert_allclose(asm.matrix(K, p).toarray(), A.toarray(), atol=1e-13)
    np.testing.assert_allclose(asm.matrix(M, p).toarray(), B.toarray(), atol=1e-15)
    # Hermitian, B positive definite, trivial bundle annihilates constants
    for X in (A, B):
        assert abs(X - X.conj().T).max() <= tol.hermitian * abs(X).max()
    assert sla.eigvalsh(B.toarray()).min() > 0
    np.testing.assert_allclose(A0 @ np.ones(m.n_vertices), 0.0, atol=1e-12)
    assert np.linalg.eigvalsh(A.toarray()).min() > 1e-6  # no flat section for beta != 0


def test_operator_errors():
    m = TetMesh(*flat_torus3_r6(cells=(3, 3, 3)))
    with pytest.raises(ValueError, match="needs a solid with boundary"):
        SolidOperator(m, boundary="dirichlet")
    with pytest.raises(ValueError, match=r"got 1 phase\(s\) for 3 cut\(s\)"):
        solid_spectrum(m, 2, phases=[0.5])
    with pytest.raises(ValueError, match="boundary must be 'neumann' or 'dirichlet'"):
        SolidOperator(m, boundary="robin")
    with pytest.raises(ValueError, match="mesh must be a TetMesh"):
        SolidOperator("box")


# --------------------------------------------------------------------------------------------------
# spectra


def test_box_neumann_eigenvalues_converge_at_second_order():
    a, b, c = 1.0, 1.3, 0.8
    ref = box_eigenvalues(4, a, b, c)[1:]
    errs = []
    for n in (6, 12):
        cells = tuple(int(round(n * s)) for s in (a, b, c))
        m = TetMesh(*box((a, b, c), cells))
        assert m.b1 == 0
        s = solid_spectrum(m, 4)
        assert abs(s.eigenvalues[0]) < 1e-9
        errs.append(s.eigenvalues[1:] / ref - 1)
    errs = np.array(errs)
    assert np.all(errs > 0)  # P1 with consistent mass bounds from above
    assert np.all(errs[1] < 0.01)
    rates = np.log(errs[0] / errs[1]) / np.log(2)
    assert np.all((rates > 1.8) & (rates < 2.2)), rates


@pytest.mark.parametrize("beta", [0.0, np.pi / 2, np.pi])
def test_periodic_slab_neumann_spectrum_with_phase(beta):
    cells, a, b = (40, 4, 4), 0.6, 0.5
    m = TetMesh(*periodic_slab_r4(1.0, a, b, cells))
    assert m.b1 == 1
    s = solid_spectrum(m, 4, phases=[beta])
    ref = slab_eigenvalues(4, chord(1.0, cells[0]), a, b, beta / (2 * np.pi))
    np.testing.assert_allclose(s.eigenvalues, ref, rtol=0.01, atol=1e-9)
    assert s.residuals.max() <= tol.eig_residual


def test_periodic_slab_dirichlet_spectrum_richardson():
    """Dirichlet on the flat slab: the P1 error is O(h^2) (ratio 4 on halving h) and one
    Richardson step lands within 0.5 % for beta = 0, pi/2, pi."""
    L, a, b = 2 * np.pi, 4.6, 4.4
    for beta in (0.0, np.pi / 2, np.pi):
        ref = slab_eigenvalues(3, L, a, b, beta / (2 * np.pi), dirichlet=True)
        vals = []
        for f in (1, 2):
            cells = (8 * f, 6 * f, 6 * f)
            R = L / chord(1.0, cells[0])  # the same period on both meshes
            m = TetMesh(*periodic_slab_r4(R, a, b, cells))
            vals.append(solid_spectrum(m, 3, phases=[beta], boundary="dirichlet").eigenvalues)
        coarse, fine = vals
        rates = np.log((coarse - ref) / (fine - ref)) / np.log(2)
        assert np.all((rates > 1.8) & (rates < 2.2)), rates
        np.testing.assert_allclose((4 * fine - coarse) / 3, ref, rtol=0.005)


def test_solid_torus_phases_match_the_annulus_bessel_modes():
    inner, outer, height = 0.6, 1.4, 0.8
    errs = {}
    for cells in ((4, 32, 2), (8, 64, 4)):
        m = TetMesh(*solid_torus(inner, outer, height, cells))
        assert m.b1 == 1
        s0 = solid_spectrum(m, 2, phases=[0.0])
        assert abs(s0.eigenvalues[0]) < 1e-10 * s0.eigenvalues[1]
        for beta in (np.pi / 2, np.pi):
            s = solid_spectrum(m, 1, phases=[beta], vectors=True)
            ref = annulus_lowest(beta / (2 * np.pi), inner, outer)
            errs.setdefault(beta, []).append(s.eigenvalues[0] / ref - 1)
            if beta == np.pi:  # a real bundle: real eigenvectors
                x = s.eigenvectors[:, 0]
                assert np.abs(x.imag).max() <= 1e-10 * np.abs(x).max()
    for beta, (ec, ef) in errs.items():
        assert 0 < ef < 0.01, (beta, ef)
        assert 1.8 < np.log(ec / ef) / np.log(2) < 2.2


def test_gauge_and_linearity_invariance():
    m = TetMesh(*solid_torus(cells=(2, 12, 2)))
    w = m.cocycles.astype(np.int64)
    f = np.random.default_rng(7).integers(-3, 4, size=m.n_vertices)
    base = solid_spectrum(m, 6, w, [0.9], vectors=True)
    gauged = solid_spectrum(m, 6, w + coboundary(m, f), [0.9], vectors=True)
    np.testing.assert_allclose(gauged.eigenvalues, base.eigenvalues, rtol=tol.eig_same)
    # the modulus of a simple eigenvector does not depend on the gauge
    assert base.eigenvalues[1] - base.eigenvalues[0] > 1e-3
    np.testing.assert_allclose(
        np.abs(gauged.eigenvectors[:, 0]), np.abs(base.eigenvectors[:, 0]), atol=1e-7
    )
    # twice the cocycle at half the phase is the same bundle
    np.testing.assert_allclose(
        solid_spectrum(m, 6, 2 * w, [0.45]).eigenvalues, base.eigenvalues, rtol=tol.eig_same
    )
    # phase 2 pi is the trivial bundle
    np.testing.assert_allclose(
        solid_spectrum(m, 6, w, [2 * np.pi]).eigenvalues,
        solid_spectrum(m, 6).eigenvalues,
        rtol=1e-8,
        atol=1e-10,
    )


def test_three_torus_holonomies_through_the_integer_basis():
    cells = (10, 10, 10)
    m = TetMesh(*flat_torus3_r6(cells=cells))
    ids = grid_ids(cells, (True, True, True))
    loops = [
        [ids[tuple(i if a == ax else 0 for a in range(3))] for i in range(10)] for ax in range(3)
    ]
    P = np.column_stack([pairing(m, m.cocycles, lp) for lp in loops])  # (b1, 3)
    hol = np.array([np.pi / 2, np.pi, 0.0])  # wanted holonomies around the three circles
    beta = np.linalg.solve(P.T.astype(float), hol)
    s = solid_spectrum(m, 1, phases=beta)
    L = chord(1.0, 10)
    want = ((2 * np.pi / L) ** 2 * ((hol / (2 * np.pi)) ** 2)).sum()
    assert s.eigenvalues[0] == pytest.approx(want, rel=0.01)


def test_phase_grid_accepts_the_solid_operator():
    m = TetMesh(*solid_torus(cells=(2, 16, 2)))
    op = SolidOperator(m, m.cocycles)
    g = phase_grid(None, 3, (), PhasePlan(steps=3, generators=1), operator=op)
    for row, beta in enumerate(g.phases[:, 0]):
        direct = solid_spectrum(m, 3, phases=[beta]).eigenvalues
        np.testing.assert_allclose(g.eigenvalues[row], direct, rtol=1e-7, atol=1e-10)


# --------------------------------------------------------------------------------------------------
# zero surfaces


def test_zero_surface_of_a_box_mode_is_the_mid_plane():
    a, b, c = 1.0, 1.3, 0.8
    m = TetMesh(*box((a, b, c), (5, 7, 4)))
    s = solid_spectrum(m, 2, vectors=True)
    x = s.eigenvectors[:, 1].real  # ~ cos(pi y / b)
    v, t = zero_surface(m, x)
    z = SurfaceMesh(v, t)
    assert (z.n_components, z.genus, z.n_boundaries) == (1, 0, 1)
    np.testing.assert_allclose(v[:, 1], b / 2, atol=0.02)
    assert z.area == pytest.approx(a * c, rel=0.01)
    # normals point from negative to positive values
    p = v[t]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    side = np.sign(x[np.argmax(m.vertices[:, 1])] - x[np.argmin(m.vertices[:, 1])])
    assert np.all(side * n[:, 1] > 0)


def test_zero_surface_of_the_twisted_first_mode_is_a_meridian():
    inner, outer, height = 0.6, 1.4, 0.8
    m = TetMesh(*solid_torus(inner, outer, height, (4, 32, 2)))
    s = solid_spectrum(m, 1, phases=[np.pi], vectors=True)
    v, t = zero_surface(m, s.eigenvectors[:, 0], phases=[np.pi])
    z = SurfaceMesh(v, t)
    assert (z.n_components, z.euler_characteristic, z.n_boundaries) == (1, 1, 1)  # a disc
    assert z.area == pytest.approx((outer - inner) * height, rel=0.01)
    # its boundary lies on boundary edges of the solid
    bf = m.faces[m.boundary_faces]
    be = np.unique(
        np.sort(np.concatenate([bf[:, [0, 1]], bf[:, [1, 2]], bf[:, [0, 2]]]), axis=1), axis=0
    )
    pa, pb = m.vertices[be[:, 0]], m.vertices[be[:, 1]]
    q = v[np.unique(np.concatenate(z.boundary_loops))]
    d = pb - pa
    tt = np.clip(np.einsum("qek,ek->qe", q[:, None] - pa[None], d) / (d * d).sum(1), 0, 1)
    dist = np.linalg.norm(q[:, None] - (pa[None] + tt[..., None] * d[None]), axis=2).min(axis=1)
    assert dist.max() < 1e-12
    # the zero set of the untwisted first mode (a constant) is empty
    s0 = solid_spectrum(m, 1, vectors=True)
    assert zero_surface(m, s0.eigenvectors[:, 0])[1].shape == (0, 3)


def test_zero_surface_errors():
    m = TetMesh(*solid_torus(cells=(2, 6, 2)))
    x = np.ones(m.n_vertices)
    with pytest.raises(ValueError, match="multiples of pi"):
        zero_surface(m, x, phases=[1.0])
    with pytest.raises(ValueError, match="needs a real section"):
        zero_surface(m, x * np.exp(1j * np.linspace(0, 1, m.n_vertices)), phases=[np.pi])
    with pytest.raises(ValueError, match=r"values must have shape"):
        zero_surface(m, x[:-1])
