"""Homology bases of H_1(M, dM): ranks, Z_2 classes, shortest lengths, invariances."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from solver import shapes
from solver.cuts import Cut
from solver.homology import (
    HOMOLOGY_METHODS,
    homology_basis,
    homology_classes,
    homology_rank,
    z2_homology_classes,
    z2_rank,
)
from solver.mesh import MeshError, SurfaceMesh

METHODS = list(HOMOLOGY_METHODS)


def int_det(a: np.ndarray) -> int:
    """Exact determinant of a small integer matrix (fraction-free Bareiss elimination)."""
    m = [[int(x) for x in row] for row in a]
    n, sign, prev = len(m), 1, 1
    for k in range(n - 1):
        if m[k][k] == 0:
            swap = next((i for i in range(k + 1, n) if m[i][k] != 0), None)
            if swap is None:
                return 0
            m[k], m[swap] = m[swap], m[k]
            sign = -sign
        for i in range(k + 1, n):
            for j in range(k + 1, n):
                m[i][j] = (m[i][j] * m[k][k] - m[i][k] * m[k][j]) // prev
        prev = m[k][k]
    return sign * m[-1][-1] if n else 1


def grid_index(nvv: int):
    """Vertex index of grid vertex (i, j) for the structured shapes (``i * nvv + j``)."""
    return lambda i, j: int(i) * nvv + int(j)


def drop_cells(v: np.ndarray, f: np.ndarray, cells: list[tuple[int, int]], nu: int, nv: int):
    """Remove the two triangles of each grid cell (i, j) of a periodic nu x nv grid."""
    idx = grid_index(nv)
    drop = np.zeros(len(f), dtype=bool)
    for i, j in cells:
        quad = {
            idx(i, j),
            idx((i + 1) % nu, j),
            idx((i + 1) % nu, (j + 1) % nv),
            idx(i, (j + 1) % nv),
        }
        drop |= np.array([set(row.tolist()) <= quad for row in f])
    assert drop.sum() == 2 * len(cells)
    return v, f[~drop]


def torus_with_holes(n_holes: int, nu: int = 24, nv: int = 12) -> SurfaceMesh:
    v, f = shapes.torus(R=1.0, r=0.4, nu=nu, nv=nv)
    cells = [(0, 0), (nu // 2, nv // 2), (nu // 4, nv // 4)][:n_holes]
    return SurfaceMesh(*drop_cells(v, f, cells, nu, nv))


def combined(*meshes: tuple[np.ndarray, np.ndarray]) -> SurfaceMesh:
    vs, fs, off = [], [], 0
    for k, (v, f) in enumerate(meshes):
        vs.append(v + np.array([10.0 * k, 0.0, 0.0]))
        fs.append(f + off)
        off += len(v)
    return SurfaceMesh(np.vstack(vs), np.vstack(fs))


CASES = {
    # name: (mesh factory, expected rank, loops, arcs)
    "sphere": (lambda: SurfaceMesh(*shapes.sphere(2)), 0, 0, 0),
    "disk": (lambda: SurfaceMesh(*shapes.disk(n=4)), 0, 0, 0),
    "torus": (lambda: SurfaceMesh(*shapes.torus(nu=24, nv=12)), 2, 2, 0),
    "genus2": (lambda: SurfaceMesh(*shapes.genus_surface(2, 4)), 4, 4, 0),
    "genus3": (lambda: SurfaceMesh(*shapes.genus_surface(3, 4)), 6, 6, 0),
    "cylinder": (lambda: SurfaceMesh(*shapes.cylinder(nu=16)), 1, 0, 1),
    "pair_of_pants": (lambda: SurfaceMesh(*shapes.pair_of_pants(n=10)), 2, 0, 2),
    "disk_3_holes": (lambda: SurfaceMesh(*shapes.disk_with_holes(3, n=12)), 3, 0, 3),
    "torus_and_sphere": (
        lambda: SurfaceMesh(*shapes.two_components({"nu": 16, "nv": 8}, 1)),
        2,
        2,
        0,
    ),
    "torus_1_hole": (lambda: torus_with_holes(1), 2, 2, 0),
    "torus_2_holes": (lambda: torus_with_holes(2), 3, 2, 1),
    "torus_3_holes_and_cylinder": (
        lambda: combined(
            shapes.cylinder(nu=12), (torus_with_holes(3).vertices, torus_with_holes(3).faces)
        ),
        5,
        2,
        3,
    ),
}


@pytest.fixture(scope="module")
def meshes() -> dict[str, SurfaceMesh]:
    return {name: factory() for name, (factory, *_rest) in CASES.items()}


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name", sorted(CASES))
def test_basis_size_validity_and_independence(name, method, meshes):
    m = meshes[name]
    _, rank, n_loops, n_arcs = CASES[name]
    assert homology_rank(m) == rank
    cuts = homology_basis(m, method=method)
    assert len(cuts) == rank
    assert sum(c.closed for c in cuts) == n_loops
    assert sum(not c.closed for c in cuts) == n_arcs
    for c in cuts:
        c.validate(m)
        assert len(set(c.vertices)) == len(c.vertices), "cuts must be simple"
    classes = z2_homology_classes(m, cuts)
    assert classes.shape == (rank, rank) and classes.dtype == np.uint8
    assert z2_rank(classes) == rank
    # signed classes reduce to the Z_2 ones, and the basis is a basis over the integers
    integer = homology_classes(m, cuts)
    assert np.array_equal(integer % 2, classes)
    assert abs(int_det(integer)) == 1
    lengths = [c.length(m) for c in cuts]
    assert lengths == sorted(lengths)
    # per component: 2g loops and b - 1 arcs
    comp = m.vertex_component
    for k in range(m.n_components):
        mine = [c for c in cuts if comp[c.vertices[0]] == k]
        assert all(comp[np.array(c.vertices)].min() == k for c in mine)
        assert sum(c.closed for c in mine) == 2 * m.component_genus[k]
        assert sum(not c.closed for c in mine) == max(m.component_n_boundaries[k] - 1, 0)


@pytest.mark.parametrize("name", ["torus_2_holes", "torus_3_holes_and_cylinder", "pair_of_pants"])
def test_shortest_cuts_keep_off_the_boundary(name, meshes):
    m = meshes[name]
    on_boundary = m.boundary_loop_of_vertex >= 0
    for c in homology_basis(m):
        assert not np.any(m.is_boundary_edge[m.edge_index(c.edge_array)])
        if not c.closed:
            assert not np.any(on_boundary[list(c.vertices[1:-1])])


def test_star_arcs_start_on_the_first_loop_of_each_component(meshes):
    m = meshes["disk_3_holes"]
    arcs = [c for c in homology_basis(m, method="tree-cotree") if not c.closed]
    label = m.boundary_loop_of_vertex
    assert {int(label[c.vertices[0]]) for c in arcs} == {0}
    assert sorted(int(label[c.vertices[-1]]) for c in arcs) == [1, 2, 3]


# ---------------------------------------------------------------------------- Z_2 classes
def test_classes_of_known_loops_on_the_torus():
    nu, nv = 12, 8
    m = SurfaceMesh(*shapes.torus(nu=nu, nv=nv))
    idx = grid_index(nv)
    ring = lambda j: Cut([idx(i, j) for i in range(nu)], closed=True)  # noqa: E731
    meridian = lambda i: Cut([idx(i, j) for j in range(nv)], closed=True)  # noqa: E731
    # 8 vertices around the grid vertex (5, 4): bounds a disk
    i0, j0 = 5, 4
    around = [(-1, -1), (0, -1), (1, -1), (1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0)]
    link = Cut([idx(i0 + a, j0 + b) for a, b in around], closed=True)
    # monotone staircase with nu u-steps and nv v-steps: a simple loop of class ring + meridian
    moves = sorted(
        [((k + 0.5) / nu, 1, 0) for k in range(nu)] + [((k + 0.5) / nv, 0, 1) for k in range(nv)]
    )
    stairs, i, j = [], 0, 0
    for _, di, dj in moves:
        stairs.append(idx(i % nu, j % nv))
        i, j = i + di, j + dj
    cuts = [ring(0), ring(3), meridian(0), meridian(7), link, Cut(stairs, closed=True)]
    cls = z2_homology_classes(m, cuts)
    assert np.array_equal(cls[0], cls[1]) and np.array_equal(cls[2], cls[3])
    assert cls[0].any() and cls[2].any() and not np.array_equal(cls[0], cls[2])
    assert not cls[4].any()
    assert np.array_equal(cls[5], cls[0] ^ cls[2])
    # reversing a loop does not change its Z_2 class
    rev = z2_homology_classes(m, [Cut(cuts[2].vertices[::-1], closed=True)])
    assert np.array_equal(rev[0], cls[2])
    # with signs: the staircase is ring + meridian, reversal negates, homologous loops agree
    cuts.append(Cut(cuts[2].vertices[::-1], closed=True))
    h = homology_classes(m, cuts)
    assert np.array_equal(h % 2, z2_homology_classes(m, cuts))
    assert np.array_equal(h[0], h[1]) and np.array_equal(h[2], h[3])
    assert not h[4].any()
    assert np.array_equal(h[5], h[0] + h[2])
    assert np.array_equal(h[6], -h[2])
    assert abs(int_det(h[[0, 2]])) == 1


def test_relative_classes_on_the_cylinder():
    nu, nv = 12, 12
    m = SurfaceMesh(*shapes.cylinder(R=1.0, h=2.0, nu=nu, nv=nv))
    idx = grid_index(nv + 1)
    straight = Cut([idx(3, z) for z in range(nv + 1)], closed=False)
    # staircase arc that winds once around the axis on its way up
    path = []
    for k in range(nv):
        path += [idx(k % nu, k), idx((k + 1) % nu, k)]
    path.append(idx(nv % nu, nv))
    winding = Cut(path, closed=False)
    core = Cut([idx(i, nv // 2) for i in range(nu)], closed=True)
    rim = Cut(m.boundary_loops[0].tolist(), closed=True)
    cls = z2_homology_classes(m, [straight, winding, core, rim])
    assert cls.shape == (4, 1)
    assert cls[0, 0] == 1 and cls[1, 0] == 1
    h = homology_classes(m, [straight, winding, Cut(straight.vertices[::-1], closed=False)])
    assert h.tolist() == [[1], [1], [-1]]
    # the core circle is parallel to the boundary: trivial relative to dM
    assert cls[2, 0] == 0 and cls[3, 0] == 0


def test_arc_between_holes_is_the_sum_of_arcs_to_the_rim():
    m = SurfaceMesh(*shapes.pair_of_pants(n=10))
    arcs = homology_basis(m)
    label = m.boundary_loop_of_vertex
    rim = int(np.argmax([len(lp) for lp in m.boundary_loops]))
    assert all(int(label[c.vertices[0]]) == rim or int(label[c.vertices[-1]]) == rim for c in arcs)
    # an arc from one hole to the other, avoiding the rim: shortest path on the interior edges
    holes = [i for i in range(3) if i != rim]
    ok = m.edge_faces[:, 1] >= 0
    ok &= (label[m.edges[:, 0]] != rim) & (label[m.edges[:, 1]] != rim)
    e = m.edges[ok]
    g = coo_matrix((m.edge_lengths[ok], (e[:, 0], e[:, 1])), shape=(m.n_vertices,) * 2)
    src = m.boundary_loops[holes[0]]
    dist, pred, _ = dijkstra(
        g, directed=False, indices=src, min_only=True, return_predecessors=True
    )
    tgt = m.boundary_loops[holes[1]]
    path = [int(tgt[np.argmin(dist[tgt])])]
    while pred[path[-1]] >= 0:
        path.append(int(pred[path[-1]]))
    between = Cut(path[::-1], closed=False)
    between.validate(m)
    (c,) = z2_homology_classes(m, [between])
    a, b = (z2_homology_classes(m, [c])[0] for c in arcs)
    assert a.any() and b.any() and not np.array_equal(a, b)
    assert np.array_equal(c, a ^ b)


# ---------------------------------------------------------------------------- shortest lengths
def test_flat_torus_shortest_cuts_are_the_two_circles():
    r1, r2, nu, nv = 1.0, 2.0, 24, 48
    m = SurfaceMesh(*shapes.flat_torus_r4(r1, r2, nu=nu, nv=nv))
    cuts = homology_basis(m)
    assert [c.closed for c in cuts] == [True, True]
    lengths = [c.length(m) for c in cuts]
    # inscribed polygons of the two circles, in that order
    assert lengths[0] == pytest.approx(2 * nu * r1 * np.sin(np.pi / nu), rel=1e-12)
    assert lengths[1] == pytest.approx(2 * nv * r2 * np.sin(np.pi / nv), rel=1e-12)
    assert lengths[0] == pytest.approx(2 * np.pi * r1, rel=5e-3)
    assert lengths[1] == pytest.approx(2 * np.pi * r2, rel=5e-3)
    v0 = np.array(cuts[0].vertices)
    v1 = np.array(cuts[1].vertices)
    assert len(set((v0 % nv).tolist())) == 1 and len(v0) == nu  # u varies, v fixed
    assert len(set((v1 // nv).tolist())) == 1 and len(v1) == nv  # v varies, u fixed


def test_torus_of_revolution_shortest_loops():
    R, r, nu, nv = 1.0, 0.4, 48, 24
    m = SurfaceMesh(*shapes.torus(R=R, r=r, nu=nu, nv=nv))
    short = homology_basis(m)
    tube = 2 * nv * r * np.sin(np.pi / nv)
    inner = 2 * nu * (R - r) * np.sin(np.pi / nu)
    assert short[0].length(m) == pytest.approx(tube, rel=1e-12)
    assert inner <= short[1].length(m) <= 1.03 * inner
    tc = homology_basis(m, method="tree-cotree")
    assert sum(c.length(m) for c in short) <= sum(c.length(m) for c in tc)


def test_genus_surface_loops_are_short():
    m = SurfaceMesh(*shapes.genus_surface(2, 5, R=1.0, r=0.5))
    short = homology_basis(m)
    tc = homology_basis(m, method="tree-cotree")
    # the four shortest independent loops go around the tubes and around the holes, each of
    # length ~ 2 pi * 0.5
    lengths = np.array([c.length(m) for c in short])
    assert np.all(lengths > 0.9 * np.pi) and np.all(lengths < 1.2 * np.pi)
    assert lengths.sum() < sum(c.length(m) for c in tc)


def test_arcs_are_shortest_boundary_distances():
    # holes of radius 0.2 centred at distance 0.5: 0.3 from the rim, 0.5 sqrt(3) - 0.4 apart
    m = SurfaceMesh(*shapes.disk_with_holes(3, radius=1.0, hole_radius=0.2, n=20))
    arcs = homology_basis(m)
    rim = int(np.argmax([len(lp) for lp in m.boundary_loops]))
    label = m.boundary_loop_of_vertex
    for c in arcs:
        assert rim in (int(label[c.vertices[0]]), int(label[c.vertices[-1]]))
        assert 0.3 * 0.98 <= c.length(m) <= 0.3 * 1.1
    # the cylinder arc runs straight up a grid line
    cyl = SurfaceMesh(*shapes.cylinder(R=1.0, h=3.0, nu=16))
    (arc,) = homology_basis(cyl)
    assert arc.length(cyl) == pytest.approx(3.0, rel=1e-12)


# ---------------------------------------------------------------------------- invariances
@pytest.mark.parametrize("method", METHODS)
def test_deterministic_for_a_seed(method, meshes):
    m = meshes["torus_2_holes"]
    a = homology_basis(m, method=method, seed=3)
    b = homology_basis(m, method=method, seed=3)
    assert a == b
    other = homology_basis(m, method=method, seed=4)
    assert z2_rank(z2_homology_classes(m, other)) == 3


def test_lengths_invariant_under_permutation_and_rigid_motion():
    v, f = shapes.flat_torus_r4(1.0, 2.0, nu=16, nv=32)
    ref = [c.length(SurfaceMesh(v, f)) for c in homology_basis(SurfaceMesh(v, f))]
    pv, pf, _ = shapes.permute(v, f, seed=11)
    for verts in (pv, shapes.rigid_motion(pv, seed=2)):
        m = SurfaceMesh(verts, pf)
        cuts = homology_basis(m)
        assert [c.length(m) for c in cuts] == pytest.approx(ref, rel=1e-9)
        assert z2_rank(z2_homology_classes(m, cuts)) == 2


def test_tree_cotree_and_shortest_span_the_same_space(meshes):
    m = meshes["torus_3_holes_and_cylinder"]
    a = z2_homology_classes(m, homology_basis(m, method="shortest"))
    b = z2_homology_classes(m, homology_basis(m, method="tree-cotree"))
    r = homology_rank(m)
    assert z2_rank(a) == z2_rank(b) == z2_rank(np.vstack([a, b])) == r


@pytest.mark.timeout(120)
def test_large_torus():
    m = SurfaceMesh(*shapes.torus(R=1.0, r=0.4, nu=283, nv=141))
    assert m.n_vertices > 39_000
    cuts = homology_basis(m)
    assert len(cuts) == 2
    assert cuts[0].length(m) == pytest.approx(2 * 141 * 0.4 * np.sin(np.pi / 141), rel=1e-12)
    assert z2_rank(z2_homology_classes(m, cuts)) == 2


# ---------------------------------------------------------------------------- helpers and errors
def test_z2_rank():
    assert z2_rank(np.array([[1, 1, 0], [0, 1, 1], [1, 0, 1]])) == 2  # rank 3 over the reals
    assert z2_rank(np.eye(70, dtype=np.uint8)) == 70
    assert z2_rank(np.zeros((3, 4))) == 0
    assert z2_rank(np.array([[3, 2]])) == 1
    with pytest.raises(ValueError, match="2-D"):
        z2_rank(np.ones(3))


def test_errors(meshes):
    m = meshes["torus"]
    with pytest.raises(ValueError, match=r"unknown homology method 'fast'; use one of"):
        homology_basis(m, method="fast")
    with pytest.raises(ValueError, match="n_roots must be a positive integer, got 0"):
        homology_basis(m, n_roots=0)
    with pytest.raises(ValueError, match="is not a mesh edge"):
        z2_homology_classes(m, [Cut([0, 2, 5], closed=True)])
    assert z2_homology_classes(m, []).shape == (0, 2)
    assert homology_classes(m, []).shape == (0, 2)
    with pytest.raises(ValueError, match="is not a mesh edge"):
        homology_classes(m, [Cut([0, 2, 5], closed=True)])
    assert homology_basis(meshes["sphere"]) == []


def test_candidate_loops_lose_their_tails():
    # A torus whose tube has a flat top and a deep bottom. From a root on the outer equator the
    # shortest loop around the hole crosses the flat top to the inner side, goes around the hole
    # and comes back the same way: both tree paths share that walk, which must be cut off.
    from solver.homology.classes import HomologyCoordinates
    from solver.homology.loops import LoopPool

    R, a, top, bottom, nu, nv = 3.0, 2.0, 0.2, 2.0, 48, 24
    _, f = shapes.torus(nu=nu, nv=nv)
    u = 2 * np.pi * (np.arange(nu * nv) // nv) / nu
    v = 2 * np.pi * (np.arange(nu * nv) % nv) / nv
    rho = R + a * np.cos(v)
    z = np.where(np.sin(v) > 0, top, bottom) * np.sin(v)
    m = SurfaceMesh(np.column_stack([rho * np.cos(u), rho * np.sin(u), z]), f)
    pool = LoopPool(m, HomologyCoordinates(m), m.edge_faces[:, 1] >= 0)
    pool.add_round(np.array([0]))  # vertex (0, 0): u = 0 on the outer equator
    chosen = pool.select(2)
    assert len(chosen) == 2
    loops = [pool.cut(rnd, u, v, top) for _, rnd, u, v, top in chosen]
    for (length, *_), c in zip(chosen, loops, strict=True):
        c.validate(m)
        assert len(set(c.vertices)) == len(c.vertices)
        assert c.length(m) == pytest.approx(length, rel=1e-12)
    # the loop around the hole starts where the two tree paths part, not at the root
    tailed = [c for (*_, top), c in zip(chosen, loops, strict=True) if top != 0]
    assert len(tailed) == 1
    assert 0 not in tailed[0].vertices
    assert len(set(np.array(tailed[0].vertices) // nv)) == nu  # it goes around the hole


# ---------------------------------------------------------------------------- real meshes (optional)
DATA = Path(__file__).resolve().parents[3] / "shared" / "data"
REAL = [
    "PatchEncoder/eight.off",
    "libigl-tutorial-data/3holes.off",
    "PatchEncoder/genus3.off",
    "submesh/kitten_main_component.off",
    "odedstein-meshes/plane_holes.obj",
    "Hyperspectral-Inverse-Skinning/horse-poses/1.obj",
]
HOSTILE = {
    "DiscreteGradientExplorer/knot.off": "invalid_mesh",  # unreferenced vertices come first
    "libigl-tutorial-data/truck.obj": "non_manifold",
    "common-3d-test-models/cow.obj": "non_manifold",
}


def _catalog() -> dict[str, dict[str, str]]:
    lines = (DATA / "CATALOG.tsv").read_text().splitlines()
    head = lines[0].split("\t")
    return {
        row[0]: dict(zip(head, row, strict=False)) for row in (ln.split("\t") for ln in lines[1:])
    }


def _load(rel: str) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    tm = trimesh.load(DATA / rel, process=False, force="mesh")
    return np.asarray(tm.vertices), np.asarray(tm.faces)


@pytest.mark.data
@pytest.mark.skipif(not DATA.is_dir(), reason="shared data folder absent")
@pytest.mark.parametrize("rel", REAL)
def test_real_meshes_topology_and_basis(rel):
    row = _catalog()[rel]
    m = SurfaceMesh(*_load(rel))
    assert m.euler_characteristic == int(row["euler_chi"])
    assert m.n_boundaries == int(row["boundary_loops"])
    assert m.n_components == int(row["components"])
    assert m.genus == int(float(row["genus_estimate"]))
    rank = homology_rank(m)
    for method in METHODS:
        cuts = homology_basis(m, method=method)
        assert len(cuts) == rank
        for c in cuts:
            c.validate(m)
            assert len(set(c.vertices)) == len(c.vertices)
        assert z2_rank(z2_homology_classes(m, cuts)) == rank
        assert abs(int_det(homology_classes(m, cuts))) == 1


@pytest.mark.data
@pytest.mark.skipif(not DATA.is_dir(), reason="shared data folder absent")
@pytest.mark.parametrize("rel", sorted(HOSTILE))
def test_real_defective_meshes_are_rejected(rel):
    with pytest.raises(MeshError) as info:
        SurfaceMesh(*_load(rel))
    assert info.value.code == HOSTILE[rel]
