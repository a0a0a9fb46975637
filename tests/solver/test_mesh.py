"""SurfaceMesh: validation errors, topology numbers and edge/boundary invariants."""

from __future__ import annotations

import pickle
import re

import numpy as np
import pytest

from solver import shapes
from solver.checks import degenerate_faces
from solver.fem import p1_element_matrices
from solver.mesh import MESH_ERROR_CODES, MeshError, SurfaceMesh
from solver.tolerances import tol

TET_V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
TET_F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def raises(code: str, pattern: str, v, f) -> MeshError:
    with pytest.raises(MeshError, match=pattern) as info:
        SurfaceMesh(v, f)
    assert info.value.code == code, str(info.value)
    assert isinstance(info.value, ValueError)
    return info.value


def moebius(n: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Moebius strip: n quads around a circle, the last one glued with a half twist."""
    t = 2 * np.pi * np.arange(n) / n
    verts = []
    for s in (-0.3, 0.3):
        w = s * np.cos(t / 2)
        verts.append(np.column_stack([(1 + w) * np.cos(t), (1 + w) * np.sin(t), s * np.sin(t / 2)]))
    v = np.vstack(verts)  # vertex i (inner side), n + i (outer side)
    i = np.arange(n - 1)
    faces = [np.column_stack([i, i + 1, n + i + 1]), np.column_stack([i, n + i + 1, n + i])]
    # twisted closing quad: (n-1, inner) joins (0, outer) and vice versa
    faces.append(np.array([[n - 1, n, 0], [n - 1, 0, 2 * n - 1]]))
    return v, np.vstack(faces)


def signed_area_2d(loop: np.ndarray, xy: np.ndarray) -> float:
    p, q = xy[loop], xy[np.roll(loop, -1)]
    return 0.5 * float(np.sum(p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]))


# ---------------------------------------------------------------------------- validation errors
def test_error_codes_are_the_documented_ones():
    assert set(MESH_ERROR_CODES) == {
        "empty_mesh",
        "invalid_mesh",
        "non_manifold",
        "degenerate_faces",
    }
    with pytest.raises(ValueError, match="unknown MeshError code"):
        MeshError("x", "bogus")


@pytest.mark.parametrize(
    "v, f, pattern",
    [
        (np.zeros((0, 3)), np.zeros((0, 3), int), "no vertices"),
        (TET_V, np.zeros((0, 3), int), "no faces"),
        ([], [], "no vertices"),
    ],
)
def test_empty_mesh(v, f, pattern):
    raises("empty_mesh", pattern, v, f)


def test_vertices_shape():
    raises("invalid_mesh", r"shape \(n, d\) with d >= 2, got shape \(4, 1\)", TET_V[:, :1], TET_F)
    raises("invalid_mesh", r"d >= 2, got shape \(12,\)", TET_V.ravel(), TET_F)
    raises("invalid_mesh", "numeric", [["a", "b"], ["c", "d"], ["e", "f"]], [[0, 1, 2]])


def test_faces_shape_and_dtype():
    raises(
        "invalid_mesh", r"faces must have shape \(m, 3\).*got shape \(1, 4\)", TET_V, [[0, 1, 2, 3]]
    )
    raises("invalid_mesh", "integer array", TET_V, np.array([["0", "1", "2"]]))
    raises(
        "invalid_mesh",
        r"face 1 has non-integer vertex indices \[0.0, 1.5, 3.0\]",
        TET_V,
        np.array([[0, 2, 1], [0, 1.5, 3]]),
    )
    # integral floats are accepted
    m = SurfaceMesh(TET_V, TET_F.astype(float))
    assert m.faces.dtype == np.int64 and m.n_faces == 4


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_coordinates_name_the_vertex(bad):
    v = TET_V.copy()
    v[2, 1] = bad
    err = raises("invalid_mesh", "vertex 2 has a non-finite coordinate", v, TET_F)
    assert "1 vertices are affected" in str(err)


def test_index_out_of_range_names_face_vertex_and_count():
    f = TET_F.copy()
    f[3, 1] = 912
    raises("invalid_mesh", "face 3 references vertex 912, but the mesh has 4 vertices", TET_V, f)
    f[3, 1] = -1
    raises("invalid_mesh", "face 3 references vertex -1, but a negative index", TET_V, f)


def test_repeated_vertex_in_a_face():
    f = np.vstack([TET_F, [[1, 1, 2]]])
    raises("degenerate_faces", r"face 4 repeats a vertex \(\[1, 1, 2\]\)", TET_V, f)


def test_unreferenced_vertex():
    v = np.vstack([TET_V, [[5.0, 5.0, 5.0]], TET_V[:1]])
    raises(
        "invalid_mesh",
        "vertex 4 is not referenced.*2 unreferenced.*remove unreferenced vertices first",
        v,
        TET_F,
    )


def test_zero_area_face_is_named():
    # a fan around vertex 1 whose third face is a sliver with three collinear vertices
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [1, 1, 0]], dtype=float)
    f = np.array([[0, 1, 3], [1, 2, 3], [0, 2, 1]])
    err = raises("degenerate_faces", r"face 2 \(vertices \[0, 2, 1\]\) has zero area", v, f)
    assert "remove degenerate faces (1 found)" in str(err)
    # just above the threshold is accepted
    h = 10 * tol.area_rel
    v2 = v.copy()
    v2[1, 1] = -h
    assert SurfaceMesh(v2, f).n_faces == 3


@pytest.mark.parametrize("h", [1.0e-14, 1.5e-14, 1.8e-14, 3.0e-14, 1e-6])
def test_the_mesh_and_the_assembly_refuse_the_same_zero_area_faces(h: float) -> None:
    # a sliver of height h below a unit triangle: its longest side is 1, the mean side length of
    # the mesh 0.902, so a rule scaled by the face's own longest side would refuse h = 1.8e-14,
    # which the mesh's rule accepts
    v = np.array([[0, 0], [1, 0], [0, 1], [0.5, -h]], dtype=float)
    f = np.array([[0, 1, 2], [1, 0, 3]])
    degenerate = bool(degenerate_faces(v, f).any())
    assert degenerate == (h < 1.7e-14)  # area h / 2 against 1e-14 x 0.902^2
    try:
        SurfaceMesh(v, f)
        mesh_refuses = False
    except MeshError as err:
        assert err.code == "degenerate_faces"
        mesh_refuses = True
    try:
        p1_element_matrices(v, f)
        assembly_refuses = False
    except ValueError as err:
        assert "is degenerate" in str(err)
        assembly_refuses = True
    assert mesh_refuses == assembly_refuses == degenerate


def test_duplicate_faces_in_either_orientation():
    raises(
        "non_manifold",
        r"faces 0 and 4 are duplicates \(both use vertices \[0, 1, 2\]\)",
        TET_V,
        np.vstack([TET_F, [[0, 2, 1]]]),
    )
    raises(
        "non_manifold",
        r"faces 1 and 4 are duplicates \(both use vertices \[0, 1, 3\]\)",
        TET_V,
        np.vstack([TET_F, [[3, 1, 0]]]),
    )


def test_non_manifold_edge_names_edge_and_faces():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]], dtype=float)
    f = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    raises("non_manifold", r"edge \(0, 1\) is shared by 3 faces \(0, 1, 2\)", v, f)


def test_bow_tie_vertex():
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [-1, 0, 0], [-1, -1, 0]], dtype=float)
    f = np.array([[0, 1, 2], [0, 3, 4]])
    raises("non_manifold", "vertex 0 is non-manifold: its faces form 2 separate fans", v, f)


def test_bow_tie_between_two_tori():
    # two tori glued at a single vertex: every edge is manifold, vertex 0 is not
    v1, f1 = shapes.torus(nu=8, nv=5)
    v2 = v1 + np.array([5.0, 0.0, 0.0])
    f2 = f1 + len(v1)
    f2[f2 == len(v1)] = 0
    v = np.vstack([v1, v2[1:]])
    f2 = np.where(f2 > len(v1), f2 - 1, f2)
    raises(
        "non_manifold",
        "vertex 0 is non-manifold: its faces form 2 separate fans",
        v,
        np.vstack([f1, f2]),
    )


def test_inconsistent_orientation_says_how_to_fix():
    v, f = shapes.torus(nu=12, nv=8)
    f = f.copy()
    f[17] = f[17, ::-1]
    err = raises("invalid_mesh", "faces are not consistently oriented", v, f)
    msg = str(err)
    assert re.search(r"faces \d+ and \d+ both traverse edge \d+ -> \d+", msg)
    assert "17" in msg.split("both traverse")[0]
    assert "re-orient the faces" in msg
    assert "reversing 1 face, e.g. face 17" in msg


def test_two_triangles_facing_opposite_ways():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, -1, 0]], dtype=float)
    raises("invalid_mesh", r"faces 0 and 1 both traverse edge 0 -> 1", v, [[0, 1, 2], [0, 1, 3]])


def test_moebius_strip_is_non_orientable():
    v, f = moebius(12)
    raises(
        "invalid_mesh",
        r"the surface is non-orientable \(Moebius-like\): faces cannot be "
        "oriented consistently",
        v,
        f,
    )
    # the untwisted band with the same construction is fine
    n = 12
    i = np.arange(n)
    j = (i + 1) % n
    band = np.vstack([np.column_stack([i, j, n + j]), np.column_stack([i, n + j, n + i])])
    m = SurfaceMesh(v, band)
    assert (m.genus, m.n_boundaries, m.euler_characteristic) == (0, 2, 0)


# ---------------------------------------------------------------------------- topology
TOPOLOGY = {
    # name: (factory, genus, n_boundaries, n_components, euler characteristic)
    "tetrahedron": (lambda: (TET_V, TET_F), 0, 0, 1, 2),
    "sphere": (lambda: shapes.sphere(2), 0, 0, 1, 2),
    "torus": (lambda: shapes.torus(nu=16, nv=8), 1, 0, 1, 0),
    "flat_torus_r4": (lambda: shapes.flat_torus_r4(nu=8), 1, 0, 1, 0),
    "genus2": (lambda: shapes.genus_surface(2, 4), 2, 0, 1, -2),
    "genus3": (lambda: shapes.genus_surface(3, 4), 3, 0, 1, -4),
    "cylinder": (lambda: shapes.cylinder(nu=12), 0, 2, 1, 0),
    "disk": (lambda: shapes.disk(n=4), 0, 1, 1, 1),
    "pair_of_pants": (lambda: shapes.pair_of_pants(n=12), 0, 3, 1, -1),
    "disk_3_holes": (lambda: shapes.disk_with_holes(3, n=10), 0, 4, 1, -2),
    "torus_and_sphere": (
        lambda: shapes.two_components({"nu": 12, "nv": 6}, sphere_subdivisions=1),
        1,
        0,
        2,
        2,
    ),
}


@pytest.mark.parametrize("name", sorted(TOPOLOGY))
def test_topology_numbers(name):
    factory, g, b, k, chi = TOPOLOGY[name]
    v, f = factory()
    m = SurfaceMesh(v, f)
    assert (m.genus, m.n_boundaries, m.n_components, m.euler_characteristic) == (g, b, k, chi)
    assert m.n_vertices - m.n_edges + m.n_faces == chi
    assert len(m.boundary_loops) == b
    assert m.component_genus.sum() == g and m.component_n_boundaries.sum() == b
    assert np.array_equal(
        m.component_euler_characteristic, 2 - 2 * m.component_genus - m.component_n_boundaries
    )
    top = m.topology()
    assert top == {
        "n_vertices": len(v),
        "n_faces": len(f),
        "genus": g,
        "n_boundaries": b,
        "n_components": k,
        "euler_characteristic": chi,
        "area": pytest.approx(m.area),
    }
    assert f"genus={g}" in repr(m) and f"n_boundaries={b}" in repr(m)


def test_components_of_torus_and_sphere():
    v, f = shapes.two_components({"nu": 12, "nv": 6}, sphere_subdivisions=1)
    m = SurfaceMesh(v, f)
    n_torus = 12 * 6
    assert np.all(m.vertex_component[:n_torus] == m.vertex_component[0])
    assert np.all(m.vertex_component[n_torus:] != m.vertex_component[0])
    assert np.array_equal(m.face_component, m.vertex_component[m.faces[:, 0]])
    assert sorted(m.component_genus.tolist()) == [0, 1]
    assert sorted(m.component_euler_characteristic.tolist()) == [0, 2]


def test_planar_mesh_in_2d():
    v, f = shapes.disk_with_holes(2, n=8)
    m = SurfaceMesh(v[:, :2], f)
    assert m.dim == 2 and (m.genus, m.n_boundaries) == (0, 3)
    assert m.area == pytest.approx(SurfaceMesh(v, f).area, rel=1e-13)


def test_areas_match_cross_product_formula():
    rng = np.random.default_rng(3)
    v = rng.standard_normal((3 * 50, 3))
    f = np.arange(3 * 50).reshape(50, 3)
    m = SurfaceMesh(v, f)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    ref = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    np.testing.assert_allclose(m.face_areas, ref, rtol=1e-12)
    assert m.area == pytest.approx(ref.sum(), rel=1e-12)
    assert m.n_components == 50 and m.n_boundaries == 50


def test_flat_torus_area_is_exact_in_r4():
    # every grid triangle is a right triangle whose legs are chords of the two circles
    nu, nv = 8, 16
    m = SurfaceMesh(*shapes.flat_torus_r4(1.0, 2.0, nu=nu, nv=nv))
    a = 2 * 1.0 * np.sin(np.pi / nu)
    b = 2 * 2.0 * np.sin(np.pi / nv)
    assert m.dim == 4
    assert m.area == pytest.approx(nu * nv * a * b, rel=1e-12)


# ---------------------------------------------------------------------------- invariants
@pytest.fixture(scope="module")
def pants() -> SurfaceMesh:
    return SurfaceMesh(*shapes.pair_of_pants(n=10))


@pytest.fixture(scope="module")
def torus() -> SurfaceMesh:
    return SurfaceMesh(*shapes.torus(nu=16, nv=8))


@pytest.mark.parametrize("which", ["pants", "torus"])
def test_edge_arrays_are_consistent(which, request):
    m: SurfaceMesh = request.getfixturevalue(which)
    e = m.edges
    assert e.dtype == np.int64 and np.all(e[:, 0] < e[:, 1])
    order = np.lexsort((e[:, 1], e[:, 0]))
    assert np.array_equal(order, np.arange(len(e)))
    assert len(np.unique(e, axis=0)) == len(e)
    # face_edges[f, k] is the edge {faces[f,k], faces[f,k+1]}
    f = m.faces
    for k in range(3):
        pair = np.sort(np.column_stack([f[:, k], f[:, (k + 1) % 3]]), axis=1)
        assert np.array_equal(e[m.face_edges[:, k]], pair)
    # edge_faces: column 0 holds i -> j, column 1 holds j -> i; boundary edges have -1
    ef = m.edge_faces
    boundary = ef[:, 1] < 0
    assert np.array_equal(boundary, m.is_boundary_edge)
    half = {
        (int(a), int(b)): i
        for i, row in enumerate(f)
        for a, b in zip(row, np.roll(row, -1), strict=True)
    }
    for idx in np.flatnonzero(~boundary):
        i, j = e[idx]
        assert half[(i, j)] == ef[idx, 0] and half[(j, i)] == ef[idx, 1]
    for idx in np.flatnonzero(boundary):
        i, j = e[idx]
        assert half.get((i, j), half.get((j, i))) == ef[idx, 0]
    # every face lists each of its edges
    for col in range(2):
        ok = ef[:, col] >= 0
        fe = m.face_edges[ef[ok, col]]
        assert np.all((fe == np.flatnonzero(ok)[:, None]).any(axis=1))
    assert np.allclose(
        m.edge_lengths, np.linalg.norm(m.vertices[e[:, 0]] - m.vertices[e[:, 1]], axis=1)
    )
    assert m.mean_edge_length == pytest.approx(m.edge_lengths.mean())


def test_edge_index(torus):
    m = torus
    idx = np.arange(m.n_edges)
    assert np.array_equal(m.edge_index(m.edges), idx)
    assert np.array_equal(m.edge_index(m.edges[:, ::-1]), idx)
    non_edges = np.array([[0, 0], [-1, 3], [0, m.n_vertices], [0, 8 * 4]])
    assert np.array_equal(m.edge_index(non_edges), [-1, -1, -1, -1])
    assert m.edge_index(np.zeros((0, 2), int)).shape == (0,)


def test_boundary_loops_follow_the_faces(pants):
    m = pants
    xy = m.vertices[:, :2]
    loops = m.boundary_loops
    assert sum(len(lp) for lp in loops) == int(m.is_boundary_edge.sum())
    # one loop per boundary circle, consecutive vertices joined by boundary edges in face order
    half = set(zip(m.faces.ravel(), m.faces[:, [1, 2, 0]].ravel(), strict=True))
    areas = []
    for i, lp in enumerate(loops):
        assert lp[0] == lp.min() and len(set(lp.tolist())) == len(lp)
        pairs = np.column_stack([lp, np.roll(lp, -1)])
        assert np.all(m.is_boundary_edge[m.edge_index(pairs)])
        assert all((int(a), int(b)) in half for a, b in pairs)
        assert np.all(m.boundary_loop_of_vertex[lp] == i)
        areas.append(signed_area_2d(lp, xy))
    # faces are CCW seen from +z: the rim runs counter-clockwise, the holes clockwise
    areas = np.array(areas)
    assert (areas > 0).sum() == 1 and (areas < 0).sum() == 2
    assert areas.max() == pytest.approx(np.pi, rel=0.02)
    assert np.all(
        m.boundary_loop_of_vertex[np.setdiff1d(np.arange(m.n_vertices), np.concatenate(loops))]
        == -1
    )
    assert loops[0].min() < loops[1].min() < loops[2].min()


def test_long_boundary_loop_order():
    m = SurfaceMesh(*shapes.cylinder(nu=3000, nv=1))
    assert m.n_boundaries == 2
    for lp in m.boundary_loops:
        assert len(lp) == 3000
        assert np.all(m.is_boundary_edge[m.edge_index(np.column_stack([lp, np.roll(lp, -1)]))])


def test_immutable_and_copied():
    v, f = TET_V.copy(), TET_F.copy()
    m = SurfaceMesh(v, f)
    v[0, 0] = 99.0
    f[0, 0] = 3
    assert m.vertices[0, 0] == 0.0 and m.faces[0, 0] == 0
    for arr in (
        m.vertices,
        m.faces,
        m.edges,
        m.face_edges,
        m.edge_faces,
        m.edge_lengths,
        m.face_areas,
        m.boundary_loop_of_vertex,
        m.vertex_component,
    ):
        with pytest.raises(ValueError, match="read-only"):
            arr[0] = 1
    with pytest.raises(AttributeError, match="immutable"):
        m.foo = 1


def test_pickle_round_trip_stays_immutable(pants):
    assert len(pants.boundary_loops) == 3  # computed, cached values travel along
    m = pickle.loads(pickle.dumps(pants))
    assert m.topology() == pants.topology()
    assert np.array_equal(m.faces, pants.faces) and np.array_equal(m.edge_faces, pants.edge_faces)
    for a, b in zip(m.boundary_loops, pants.boundary_loops, strict=True):
        assert np.array_equal(a, b)
    for arr in (m.vertices, m.faces, m.edges, m.boundary_loops[0]):
        with pytest.raises(ValueError, match="read-only"):
            arr[0] = 1
    with pytest.raises(AttributeError, match="immutable"):
        m.faces = None


@pytest.mark.parametrize("name", ["pair_of_pants", "genus2", "torus_and_sphere", "flat_torus_r4"])
def test_topology_invariant_under_permutation_and_rigid_motion(name):
    factory = TOPOLOGY[name][0]
    v, f = factory()
    ref = SurfaceMesh(v, f).topology()
    pv, pf, _ = shapes.permute(v, f, seed=5)
    moved = shapes.rigid_motion(pv, seed=7)
    for mesh in (SurfaceMesh(pv, pf), SurfaceMesh(moved, pf)):
        top = mesh.topology()
        assert top["area"] == pytest.approx(ref["area"], rel=1e-10)
        assert {k: x for k, x in top.items() if k != "area"} == {
            k: x for k, x in ref.items() if k != "area"
        }
    scaled = SurfaceMesh(shapes.rigid_motion(v, seed=1, scale=3.0), f)
    assert scaled.area == pytest.approx(9.0 * ref["area"], rel=1e-10)
