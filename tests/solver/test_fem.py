"""Element matrices, assembly in a fixed pattern, splits, restriction (solver.fem)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from solver.fem import (
    Assembler,
    Restriction,
    boundary_nodes,
    dirichlet_keep,
    element_nodes,
    p1_element_matrices,
    p2_element_matrices,
    project_fourier,
)
from solver.mesh import SurfaceMesh
from solver.shapes import cylinder, flat_torus_r4, rigid_motion, sphere, torus
from solver.tolerances import tol

RNG = np.random.default_rng(7)

MESHES = {
    "sphere": lambda: sphere(2),
    "torus": lambda: torus(nu=12, nv=6),
    "cylinder": lambda: cylinder(nu=10, nv=4),
    "flat_torus_r4": lambda: flat_torus_r4(nu=6, nv=10),
}


def _mesh(name: str) -> SurfaceMesh:
    return SurfaceMesh(*MESHES[name]())


def _random_triangles(m: int, d: int) -> tuple[np.ndarray, np.ndarray]:
    x = RNG.normal(size=(3 * m, d))
    return x, np.arange(3 * m).reshape(m, 3)


def _angles(x: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Interior angle at each local vertex, (m, 3)."""
    out = np.empty(f.shape)
    for j in range(3):
        a = x[f[:, (j + 1) % 3]] - x[f[:, j]]
        b = x[f[:, (j + 2) % 3]] - x[f[:, j]]
        cos = (a * b).sum(1) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
        out[:, j] = np.arccos(np.clip(cos, -1, 1))
    return out


def _areas(x: np.ndarray, f: np.ndarray) -> np.ndarray:
    a, b = x[f[:, 1]] - x[f[:, 0]], x[f[:, 2]] - x[f[:, 0]]
    G = np.stack([(a * a).sum(1), (a * b).sum(1), (b * b).sum(1)], axis=1)
    return 0.5 * np.sqrt(G[:, 0] * G[:, 2] - G[:, 1] ** 2)


# ------------------------------------------------------------------------------------ P1 elements


@pytest.mark.parametrize("d", [2, 3, 4])
def test_p1_stiffness_is_the_cotangent_formula(d: int) -> None:
    x, f = _random_triangles(50, d)
    K, M = p1_element_matrices(x, f)
    th = _angles(x, f)
    for j in range(3):
        a, b, c = j, (j + 1) % 3, (j + 2) % 3  # entry (a, b) uses the angle at c
        np.testing.assert_allclose(K[:, a, b], -0.5 / np.tan(th[:, c]), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(K.sum(axis=2), 0.0, atol=1e-12 * np.abs(K).max())
    np.testing.assert_allclose(M.sum(axis=(1, 2)), _areas(x, f), rtol=1e-12)
    assert np.array_equal(K, K.transpose(0, 2, 1))


def test_p1_energy_of_a_linear_function_is_exact() -> None:
    g = np.array([0.3, -1.7])
    x = RNG.uniform(size=(40, 2))
    from scipy.spatial import Delaunay

    f = Delaunay(x).simplices
    K, _ = p1_element_matrices(x, f)
    A = Assembler(f, x.shape[0]).matrix(K)
    u = x @ g
    area = _areas(x, f).sum()
    assert u @ (A @ u) == pytest.approx(area * (g @ g), rel=1e-12)


@pytest.mark.parametrize("order", [1, 2])
def test_element_matrices_invariant_under_rigid_motion_and_embedding(order: int) -> None:
    fn = p1_element_matrices if order == 1 else p2_element_matrices
    v, f = torus(nu=8, nv=5)
    K0, M0 = fn(v, f)
    K1, M1 = fn(rigid_motion(v, seed=3), f)
    Q, _ = np.linalg.qr(RNG.normal(size=(4, 4)))
    v4 = np.column_stack([v, np.zeros(len(v))]) @ Q.T + RNG.normal(size=4)
    K2, M2 = fn(v4, f)
    scale = np.abs(K0).max()
    for K, M in ((K1, M1), (K2, M2)):
        np.testing.assert_allclose(K, K0, atol=1e-12 * scale)
        np.testing.assert_allclose(M, M0, rtol=1e-12, atol=1e-15)


def test_scaling_scales_mass_by_s2_and_leaves_stiffness() -> None:
    v, f = sphere(1)
    for fn in (p1_element_matrices, p2_element_matrices):
        K0, M0 = fn(v, f)
        K1, M1 = fn(2.5 * v, f)
        np.testing.assert_allclose(K1, K0, atol=1e-13 * np.abs(K0).max())
        np.testing.assert_allclose(M1, 6.25 * M0, rtol=1e-13)


# ------------------------------------------------------------------------------------ P2 elements

# textbook P2 mass matrix on a triangle of area A: A / 180 * this (nodes v0 v1 v2 e01 e12 e20)
P2_MASS_180 = np.array(
    [
        [6, -1, -1, 0, -4, 0],
        [-1, 6, -1, 0, 0, -4],
        [-1, -1, 6, -4, 0, 0],
        [0, 0, -4, 32, 16, 16],
        [-4, 0, 0, 16, 32, 16],
        [0, -4, 0, 16, 16, 32],
    ],
    dtype=float,
)

# 6-point Gauss rule, exact for degree 4 (barycentric points, weights summing to 1)
_A1, _B1, _W1 = 0.445948490915965, 0.108103018168070, 0.223381589678011
_A2, _B2, _W2 = 0.091576213509771, 0.816847572980459, 0.109951743655322
QUAD_L = np.array(
    [
        [_A1, _A1, _B1],
        [_A1, _B1, _A1],
        [_B1, _A1, _A1],
        [_A2, _A2, _B2],
        [_A2, _B2, _A2],
        [_B2, _A2, _A2],
    ]
)
QUAD_W = np.array([_W1] * 3 + [_W2] * 3)


def _p2_by_quadrature(x: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reference P2 matrices by numerical quadrature with tangent-plane gradients from the
    pseudo-inverse of the Jacobian (independent of the closed-form implementation)."""
    m = f.shape[0]
    J = np.stack([x[f[:, 1]] - x[f[:, 0]], x[f[:, 2]] - x[f[:, 0]]], axis=2)  # (m, d, 2)
    Jp = np.linalg.pinv(J)  # (m, 2, d): rows are grad l1, grad l2
    gl = np.concatenate([-(Jp[:, :1] + Jp[:, 1:]), Jp], axis=1)  # (m, 3, d)
    area = _areas(x, f)
    K = np.zeros((m, 6, 6))
    M = np.zeros((m, 6, 6))
    pairs = [(0, 1), (1, 2), (2, 0)]
    for lam, w in zip(QUAD_L, QUAD_W, strict=True):
        phi = np.array(
            [lam[i] * (2 * lam[i] - 1) for i in range(3)] + [4 * lam[a] * lam[b] for a, b in pairs]
        )
        grad = np.stack(
            [(4 * lam[i] - 1) * gl[:, i] for i in range(3)]
            + [4 * (lam[b] * gl[:, a] + lam[a] * gl[:, b]) for a, b in pairs],
            axis=1,
        )  # (m, 6, d)
        K += w * np.einsum("mak,mbk->mab", grad, grad)
        M += w * np.outer(phi, phi)[None]
    return K * area[:, None, None], M * area[:, None, None]


@pytest.mark.parametrize("d", [2, 3, 4])
def test_p2_matrices_match_quadrature_and_textbook_mass(d: int) -> None:
    x, f = _random_triangles(30, d)
    K, M = p2_element_matrices(x, f)
    Kq, Mq = _p2_by_quadrature(x, f)
    np.testing.assert_allclose(K, Kq, rtol=1e-9, atol=1e-9 * np.abs(Kq).max())
    np.testing.assert_allclose(M, Mq, rtol=1e-9, atol=1e-12)
    area = _areas(x, f)
    np.testing.assert_allclose(M, area[:, None, None] * P2_MASS_180 / 180.0, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(K.sum(axis=2), 0.0, atol=1e-11 * np.abs(K).max())
    assert np.array_equal(K, K.transpose(0, 2, 1))


def _planar_patch() -> tuple[SurfaceMesh, np.ndarray]:
    """Irregular triangulation of the rectangle [0, 2] x [0, 1] (embedded in R^3 at z = 0)."""
    from scipy.spatial import Delaunay

    g = np.stack(np.meshgrid(np.linspace(0, 2, 7), np.linspace(0, 1, 5), indexing="ij"), -1)
    g = g.reshape(-1, 2)
    inner = (g[:, 0] > 0) & (g[:, 0] < 2) & (g[:, 1] > 0) & (g[:, 1] < 1)
    g[inner] += RNG.uniform(-0.06, 0.06, size=(inner.sum(), 2))
    tri = Delaunay(g).simplices
    a, b = g[tri[:, 1]] - g[tri[:, 0]], g[tri[:, 2]] - g[tri[:, 0]]
    ccw = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0] > 0
    tri[~ccw] = tri[~ccw][:, [0, 2, 1]]
    return SurfaceMesh(np.column_stack([g, np.zeros(len(g))]), tri), g


def _rect_moment(p: int, q: int, a: float = 2.0, b: float = 1.0) -> float:
    """int_0^a int_0^b x^p y^q dy dx."""
    return a ** (p + 1) / (p + 1) * b ** (q + 1) / (q + 1)


def test_p2_is_exact_for_quadratics_on_a_planar_patch() -> None:
    mesh, g = _planar_patch()
    el = element_nodes(mesh.faces, mesh.face_edges, mesh.n_vertices, 2)
    K, M = p2_element_matrices(mesh.vertices, mesh.faces)
    asm = Assembler(el, mesh.n_vertices + mesh.edges.shape[0])
    A, B = asm.matrix(K), asm.matrix(M)
    nodes = np.concatenate([g, 0.5 * (g[mesh.edges[:, 0]] + g[mesh.edges[:, 1]])])
    X, Y = nodes[:, 0], nodes[:, 1]
    # u = x^2 + 3xy - y^2: |grad u|^2 = (2x + 3y)^2 + (3x - 2y)^2 = 13 x^2 + 13 y^2
    u = X**2 + 3 * X * Y - Y**2
    energy = 13 * (_rect_moment(2, 0) + _rect_moment(0, 2))
    assert u @ (A @ u) == pytest.approx(energy, rel=1e-12)
    # int u^2 for u = x^2: int x^4
    w = X**2
    assert w @ (B @ w) == pytest.approx(_rect_moment(4, 0), rel=1e-12)
    one = np.ones_like(X)
    assert one @ (B @ one) == pytest.approx(2.0, rel=1e-13)
    assert np.abs(A @ one).max() < 1e-12 * abs(A).max()


def test_p1_is_exact_for_linears_but_not_quadratics() -> None:
    mesh, g = _planar_patch()
    K, M = p1_element_matrices(mesh.vertices, mesh.faces)
    A = Assembler(mesh.faces, mesh.n_vertices).matrix(K)
    u = g[:, 0] ** 2
    # the quadratic-exactness check above is a real test: P1 misses the energy of x^2
    assert abs(u @ (A @ u) - 4 * _rect_moment(2, 0)) > 1e-3


# ------------------------------------------------------------------------------------ nodes


def test_element_nodes_share_edge_nodes_between_neighbours() -> None:
    mesh = _mesh("torus")
    el = element_nodes(mesh.faces, mesh.face_edges, mesh.n_vertices, 2)
    assert el.shape == (mesh.n_faces, 6)
    np.testing.assert_array_equal(el[:, :3], mesh.faces)
    n = mesh.n_vertices
    for j in range(3):
        e = mesh.edges[el[:, 3 + j] - n]
        ends = np.sort(mesh.faces[:, [j, (j + 1) % 3]], axis=1)
        np.testing.assert_array_equal(e, ends)
    # every edge node is used by exactly two faces on a closed surface
    assert np.all(np.bincount(el[:, 3:].ravel() - n) == 2)
    np.testing.assert_array_equal(element_nodes(mesh.faces, mesh.face_edges, n, 1), mesh.faces)
    with pytest.raises(ValueError, match="order must be 1 or 2, got 3"):
        element_nodes(mesh.faces, mesh.face_edges, n, 3)


def test_boundary_nodes_of_a_cylinder() -> None:
    nu, nv = 10, 4
    mesh = SurfaceMesh(*cylinder(nu=nu, nv=nv))
    b1 = boundary_nodes(mesh, 1)
    z = mesh.vertices[:, 2]
    np.testing.assert_array_equal(b1, np.flatnonzero((z < 1e-12) | (z > 3.0 - 1e-12)))
    b2 = boundary_nodes(mesh, 2)
    assert b2.size == 4 * nu
    e = mesh.edges[b2[2 * nu :] - mesh.n_vertices]
    assert np.all(np.abs(z[e[:, 0]] - z[e[:, 1]]) < 1e-12)  # boundary edges are horizontal
    assert boundary_nodes(_mesh("sphere"), 2).size == 0
    keep = dirichlet_keep(mesh.n_vertices, b1)
    assert keep.size == mesh.n_vertices - 2 * nu and not np.isin(b1, keep).any()
    with pytest.raises(ValueError, match=f"fixed node {mesh.n_vertices} is out of range"):
        dirichlet_keep(mesh.n_vertices, [mesh.n_vertices])


# ------------------------------------------------------------------------------------ assembly


def _naive(elements: np.ndarray, n: int, values: np.ndarray, p: np.ndarray | None):
    if p is None:
        p = np.ones(elements.shape)
    vals = p[:, :, None] * np.conj(p)[:, None, :] * values
    q = elements.shape[1]
    r = np.repeat(elements, q, axis=1).ravel()
    c = np.tile(elements, (1, q)).ravel()
    return sp.coo_matrix((vals.ravel(), (r, c)), shape=(n, n)).toarray()


def _herm_err(A: sp.spmatrix) -> float:
    return sp.linalg.norm(A - A.conj().T) / sp.linalg.norm(A)


@pytest.mark.parametrize("name", list(MESHES))
@pytest.mark.parametrize("order", [1, 2])
def test_assembler_matches_naive_coo_and_shares_pattern(name: str, order: int) -> None:
    mesh = _mesh(name)
    fn = p1_element_matrices if order == 1 else p2_element_matrices
    K, M = fn(mesh.vertices, mesh.faces)
    el = element_nodes(mesh.faces, mesh.face_edges, mesh.n_vertices, order)
    n = int(el.max()) + 1
    asm = Assembler(el, n)
    p = np.exp(1j * RNG.uniform(0, 2 * np.pi, size=el.shape))
    A = asm.matrix(K, p)
    B = asm.matrix(M, p)
    A0 = asm.matrix(K)
    Apm = asm.matrix(K, np.where(RNG.uniform(size=el.shape) < 0.5, -1.0, 1.0) + 0j)
    np.testing.assert_allclose(A.toarray(), _naive(el, n, K, p), atol=1e-12)
    np.testing.assert_allclose(B.toarray(), _naive(el, n, M, p), atol=1e-14)
    assert A.dtype == np.complex128 and A0.dtype == np.float64 and Apm.dtype == np.float64
    for X in (A, B, A0, Apm):
        assert X.indices is asm.pattern.indices and X.indptr is asm.pattern.indptr
        assert X.has_sorted_indices and X.nnz == asm.pattern.nnz
        assert _herm_err(X) <= tol.hermitian
    assert np.abs(A0 @ np.ones(n)).max() < 1e-11 * abs(A0).max()
    assert asm.matrix(M).sum() == pytest.approx(mesh.area, rel=1e-12)
    evals = np.linalg.eigvalsh(B.toarray())
    assert evals.min() > 0
    # B is positive definite with a bounded condition number (mass matrices are well conditioned)
    assert evals.max() / evals.min() < 1e3


def test_pattern_is_the_union_of_element_couplings() -> None:
    mesh = _mesh("torus")
    asm = Assembler(mesh.faces, mesh.n_vertices)
    # P1 on a closed surface: diagonal plus both directions of every edge
    assert asm.pattern.nnz == mesh.n_vertices + 2 * mesh.edges.shape[0]
    rows, cols = asm.pattern.rows, asm.pattern.indices
    key = rows * mesh.n_vertices + cols
    assert np.all(np.diff(key) > 0)  # CSR order, sorted, unique


def test_split_matrix_equals_direct_assembly() -> None:
    mesh = _mesh("flat_torus_r4")
    K, _ = p1_element_matrices(mesh.vertices, mesh.faces)
    asm = Assembler(mesh.faces, mesh.n_vertices)
    cut = np.zeros(mesh.n_faces, dtype=bool)
    cut[RNG.choice(mesh.n_faces, 12, replace=False)] = True
    split = asm.split(K, cut)
    p = np.ones(mesh.faces.shape, dtype=complex)
    p[cut] = np.exp(1j * RNG.uniform(0, 2 * np.pi, size=(cut.sum(), 3)))
    direct = asm.matrix(K, p)
    full = split.matrix(p)
    assert full.indices is asm.pattern.indices
    np.testing.assert_allclose(full.toarray(), direct.toarray(), atol=1e-13)
    np.testing.assert_allclose(split.matrix(p[cut]).toarray(), direct.toarray(), atol=1e-13)
    part = split.cut_matrix(p)
    np.testing.assert_allclose((split.constant + part).toarray(), direct.toarray(), atol=1e-13)
    assert part.nnz <= 9 * cut.sum() < asm.pattern.nnz
    assert split.constant.dtype == np.float64
    with pytest.raises(ValueError, match="cut element 999999 is out of range"):
        asm.split(K, [0, 999999])


def test_fourier_expansion_reproduces_integer_phases() -> None:
    mesh = _mesh("torus")
    K, _ = p1_element_matrices(mesh.vertices, mesh.faces)
    asm = Assembler(mesh.faces, mesh.n_vertices)
    w = np.zeros((mesh.n_faces, 3, 2), dtype=np.int64)
    sel = RNG.choice(mesh.n_faces, 20, replace=False)
    w[sel] = RNG.integers(-2, 3, size=(20, 3, 2))
    cut = w.any(axis=(1, 2))
    fx = asm.split(K, cut).fourier(w)
    for beta in ([0.3, -1.1], [np.pi, 0.0], [2.0, 5.0]):
        p = np.exp(1j * (w @ np.asarray(beta)))
        ref = asm.matrix(K, p).toarray()
        A = fx.matrix(beta)
        assert A.indices is asm.pattern.indices
        np.testing.assert_allclose(A.toarray(), ref, atol=1e-12)
    for beta in ([np.pi, 0.0], [7 * np.pi, -3 * np.pi], [0.0, 12 * np.pi]):
        assert fx.matrix(beta).dtype == np.float64  # sign flips stay exactly real
    # the expansion pairs every exponent d with -d and A_{-d} = A_d^T
    ex = {tuple(d): T for d, T in zip(fx.exponents.tolist(), fx.terms, strict=True)}
    for d, T in ex.items():
        np.testing.assert_allclose(ex[tuple(-np.asarray(d))].toarray(), T.T.toarray(), atol=0)
    # projection onto a basis
    V = RNG.normal(size=(mesh.n_vertices, 5)) + 1j * RNG.normal(size=(mesh.n_vertices, 5))
    C0, Ct = project_fourier(fx, V)
    beta = np.array([0.7, 2.2])
    red = C0 + np.einsum("t,tij->ij", fx.coefficients(beta), Ct)
    full = fx.matrix(beta)
    np.testing.assert_allclose(red, V.conj().T @ (full @ V), rtol=1e-12, atol=1e-10)
    with pytest.raises(ValueError, match="got 3 phases for 2 cuts"):
        fx.matrix([0.0, 0.0, 0.0])
    bad = w.copy()
    bad[np.flatnonzero(~cut)[0], 0, 0] = 1
    with pytest.raises(ValueError, match="nonzero winding but is not a cut element"):
        asm.split(K, cut).fourier(bad)


def test_restriction_shares_pattern_and_equals_slicing() -> None:
    mesh = SurfaceMesh(*cylinder(nu=8, nv=3))
    el = element_nodes(mesh.faces, mesh.face_edges, mesh.n_vertices, 2)
    n = int(el.max()) + 1
    asm = Assembler(el, n)
    K, M = p2_element_matrices(mesh.vertices, mesh.faces)
    keep = dirichlet_keep(n, boundary_nodes(mesh, 2))
    R = Restriction(asm.pattern, keep)
    p = np.exp(1j * RNG.uniform(size=el.shape))
    A, B = asm.matrix(K, p), asm.matrix(M, p)
    Ar, Br = R(A), R(B)
    np.testing.assert_array_equal(Ar.toarray(), A[keep][:, keep].toarray())
    assert Ar.indices is Br.indices and Ar.has_sorted_indices
    assert np.linalg.eigvalsh(Ar.toarray()).min() > 0  # Dirichlet: A positive definite
    with pytest.raises(ValueError, match="not in the restriction's source pattern"):
        R(sp.eye(n, format="csr"))


# ------------------------------------------------------------------------------------ errors


def test_errors_name_the_problem() -> None:
    x = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [0.0, 1.0]])
    with pytest.raises(ValueError, match=r"face 1 \(vertices \[0, 1, 2\]\) is degenerate"):
        p1_element_matrices(x, [[0, 1, 3], [0, 1, 2]])
    with pytest.raises(ValueError, match="face 0 references vertex"):
        p2_element_matrices(x, [[0, 1, 7]])
    with pytest.raises(ValueError, match=r"vertices must have shape \(n, d\) with d >= 2"):
        p1_element_matrices(np.zeros((3, 1)), [[0, 1, 2]])
    with pytest.raises(ValueError, match=r"element values have shape \(1, 3, 3\); expected"):
        Assembler([[0, 1, 2], [1, 2, 3]], 4).matrix(np.zeros((1, 3, 3)))
    with pytest.raises(ValueError, match="element 0 references node"):
        Assembler([[0, 1, 5]], 4)
    with pytest.raises(ValueError, match=r"corner phases have shape \(2, 2\); expected \(1, 3\)"):
        Assembler([[0, 1, 2]], 3).matrix(np.zeros((1, 3, 3)), np.ones((2, 2)))
