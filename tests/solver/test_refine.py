"""Refinement to a minimum resolution: midpoint subdivision keeps the shape, the spectrum of a
coarse exact mesh converges to the shape's, and meshes at resolution are left alone."""

from __future__ import annotations

import json

import numpy as np
import pytest

import solver
from solver import DescriptorConfig, SurfaceMesh, shapes
from solver.refine import (
    refine_mesh,
    refine_tetrahedra,
    refine_triangles,
    refined_vertex_count,
    subdivide_tetrahedra,
    subdivide_triangles,
)
from solver.solid import TetMesh, box
from solver.solid_descriptors import describe_solid

OFF = DescriptorConfig(refine_min_vertices=0, refine_max_edge=0.0)


def cube12() -> tuple[np.ndarray, np.ndarray]:
    """The unit cube as 12 triangles, outward normals."""
    v = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
    quads = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    f = np.array([[q[0], q[1], q[2]] for q in quads] + [[q[0], q[2], q[3]] for q in quads])
    return v, f


def grid_cube(n: int, flip: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The unit cube with an n x n grid on each side (2 n^2 triangles a side), its own
    triangulation (``flip`` swaps the diagonals): a remeshing of :func:`cube12`."""
    t = np.linspace(0.0, 1.0, n + 1)
    a, b = (x.ravel() for x in np.meshgrid(t, t, indexing="ij"))
    i, j = (x.ravel() for x in np.meshgrid(np.arange(n), np.arange(n), indexing="ij"))
    q = np.stack(
        [i * (n + 1) + j, (i + 1) * (n + 1) + j, (i + 1) * (n + 1) + j + 1, i * (n + 1) + j + 1],
        axis=1,
    )
    verts, faces = [], []
    for axis in range(3):
        for side in (0.0, 1.0):
            p = np.zeros((a.size, 3))
            p[:, axis] = side
            p[:, (axis + 1) % 3], p[:, (axis + 2) % 3] = a, b
            quad = q if side == 1.0 else q[:, ::-1]
            diag = (
                (quad[:, [0, 1, 2]], quad[:, [0, 2, 3]])
                if not flip
                else (quad[:, [0, 1, 3]], quad[:, [1, 2, 3]])
            )
            faces.append(np.vstack(diag) + sum(len(x) for x in verts))
            verts.append(p)
    v, f = np.vstack(verts), np.vstack(faces)
    # merge the shared edge vertices of the six sides
    _, first, inv = np.unique(np.round(v, 12), axis=0, return_index=True, return_inverse=True)
    return v[first], inv.ravel()[f]


def test_subdivision_keeps_the_surface_and_its_topology():
    v, f = shapes.torus(nu=12, nv=6)
    mesh = SurfaceMesh(v, f)
    v2, f2 = subdivide_triangles(v, f)
    fine = SurfaceMesh(v2, f2)  # validates: manifold, consistently oriented, no zero area
    assert np.array_equal(v2[: len(v)], v) and len(f2) == 4 * len(f)
    assert fine.n_vertices == refined_vertex_count(mesh.n_vertices, mesh.n_edges, len(f), 1)
    assert (fine.genus, fine.euler_characteristic, fine.n_boundaries) == (1, 0, 0)
    assert fine.area == pytest.approx(mesh.area, rel=1e-13)  # piecewise flat: exact
    # every new vertex is the midpoint of an old edge
    e = mesh.edges
    assert np.allclose(v2[len(v) :], 0.5 * (v[e[:, 0]] + v[e[:, 1]]))
    # normals keep their direction: the children of a face are parallel to it
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n2 = np.cross(v2[f2[:, 1]] - v2[f2[:, 0]], v2[f2[:, 2]] - v2[f2[:, 0]])
    assert np.allclose(np.repeat(n, 4, axis=0) / 4.0, n2)
    disk = SurfaceMesh(*shapes.disk(n=4))
    out = SurfaceMesh(*subdivide_triangles(disk.vertices, disk.faces))
    assert out.n_boundaries == 1 and out.area == pytest.approx(disk.area, rel=1e-13)


def test_levels_follow_the_vertex_count_and_the_edge_length():
    v, f = cube12()
    _, _, levels = refine_triangles(v, f, min_vertices=1000, max_edge=0.0)
    assert levels == 4  # 8 -> 26 -> 98 -> 386 -> 1538 vertices
    _, _, levels = refine_triangles(v, f, min_vertices=0, max_edge=0.1)
    assert levels == 4  # longest edge sqrt(2) / sqrt(3) of the diameter, halved until <= 0.1
    same_v, same_f, levels = refine_triangles(v, f, min_vertices=8, max_edge=0.0)
    assert levels == 0 and same_v is v and same_f is f


@pytest.fixture(scope="module")
def fine_cube_eigenvalues():
    v, f = grid_cube(48)  # 27 650 vertices
    return solver.spectrum(SurfaceMesh(v, f), 13).eigenvalues[1:]


def test_the_12_triangle_cube_has_the_cube_spectrum_within_one_percent(fine_cube_eigenvalues):
    cfg = DescriptorConfig()
    mesh, _ = refine_mesh(SurfaceMesh(*cube12()), cfg.refine_min_vertices, cfg.refine_max_edge)
    assert mesh.n_vertices >= cfg.refine_min_vertices
    assert mesh.area == pytest.approx(6.0, rel=1e-13)
    lam = solver.spectrum(mesh, 13).eigenvalues[1:]  # the first 12 non-zero
    assert np.max(np.abs(lam / fine_cube_eigenvalues - 1.0)) < 0.01
    # and the error is that of P1 elements: O(h^2), a quarter per level
    errors = []
    for levels in (2, 3, 4):
        vv, ff = cube12()
        for _ in range(levels):
            vv, ff = subdivide_triangles(vv, ff)
        errors.append(
            np.abs(
                solver.spectrum(SurfaceMesh(vv, ff), 4).eigenvalues[1] / fine_cube_eigenvalues[0]
                - 1.0
            )
        )
    rates = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all((rates > 1.8) & (rates < 2.3)), rates


def test_a_12_triangle_cube_and_a_fine_cube_are_neighbours_like_two_remeshings():
    """The refined 12-triangle cube is as close to a 20k-face cube as an independent remeshing
    of the cube with as many vertices as the refinement gives it; by the spectrum it is also
    closer than a box stretched by 5 % (the heat features at this resolution are not)."""
    cfg = DescriptorConfig(ext_kinds=True)
    coarse = solver.describe(SurfaceMesh(*cube12()), cfg)
    fine = solver.describe(SurfaceMesh(*grid_cube(41)), cfg)  # 20 172 faces
    remesh = solver.describe(SurfaceMesh(*grid_cube(16, flip=True)), cfg)  # 1538 vertices
    v, f = grid_cube(29)
    stretched = solver.describe(SurfaceMesh(v * [1.0, 1.0, 1.05], f), cfg)
    for kind in ("shapedna", "ext_shapedna", "hks", "canon_shapedna", "canon_hks"):
        d = solver.descriptor_distance(coarse.vector(kind), fine.vector(kind))
        d_remesh = solver.descriptor_distance(remesh.vector(kind), fine.vector(kind))
        d_shape = solver.descriptor_distance(stretched.vector(kind), fine.vector(kind))
        assert d <= 1.05 * d_remesh, (kind, d, d_remesh)
        if "shapedna" in kind:
            assert d < d_shape, (kind, d, d_shape)


def test_meshes_at_resolution_are_described_exactly_as_without_refinement():
    mesh = SurfaceMesh(*shapes.torus(nu=48, nv=24))  # 1152 vertices, short edges
    cfg = DescriptorConfig(k=8)
    a = solver.describe(mesh, cfg)
    b = solver.describe(mesh, DescriptorConfig(k=8, refine_min_vertices=0, refine_max_edge=0.0))
    for kind in a.kinds:
        assert np.array_equal(a.vector(kind), b.vector(kind)), kind


def test_cuts_given_to_describe_are_carried_onto_the_refined_mesh():
    mesh = SurfaceMesh(*shapes.torus(nu=12, nv=6))
    cuts = solver.homology_basis(mesh)
    refined, carried = refine_mesh(mesh, 1000, 0.0, cuts)
    assert carried is not None and refined.n_vertices >= 1000
    for c, r in zip(cuts, carried, strict=True):
        r.validate(refined)
        assert r.length(refined) == pytest.approx(c.length(mesh), rel=1e-12)
    cfg = DescriptorConfig(k=8, ext_kinds=True)  # the per-generator kinds see the cuts
    given, own = solver.describe(mesh, cfg, cuts=cuts), solver.describe(mesh, cfg)
    assert np.allclose(given.vector("ext_shapedna"), own.vector("ext_shapedna"), rtol=1e-6)


def test_the_config_json_of_refinement():
    cfg = DescriptorConfig()
    assert DescriptorConfig.from_json(cfg.to_json()) == cfg
    legacy = json.loads(cfg.to_json())
    del legacy["refine_min_vertices"], legacy["refine_max_edge"]
    old = DescriptorConfig.from_json(json.dumps(legacy))  # stored before refinement existed
    assert (old.refine_min_vertices, old.refine_max_edge) == (0, 0.0)
    assert old.to_json() == json.dumps(legacy, sort_keys=True)
    with pytest.raises(ValueError, match="refine_min_vertices"):
        DescriptorConfig(refine_min_vertices=-1)


# -- tetrahedral solids ---------------------------------------------------------------------------
def test_tetrahedral_subdivision_keeps_the_solid():
    v, t = box((1.0, 2.0, 0.5), (2, 2, 1))
    mesh = TetMesh(v, t)
    v2, t2 = subdivide_tetrahedra(v, t)
    fine = TetMesh(v2, t2)  # validates: a manifold solid, no zero volume
    assert len(t2) == 8 * len(t) and fine.volume == pytest.approx(mesh.volume, rel=1e-13)
    assert fine.betti_numbers == mesh.betti_numbers
    sign = np.sign(
        np.einsum(
            "ij,ij->i",
            np.cross(v2[t2[:, 1]] - v2[t2[:, 0]], v2[t2[:, 2]] - v2[t2[:, 0]]),
            v2[t2[:, 3]] - v2[t2[:, 0]],
        )
    )
    parent = np.sign(
        np.einsum(
            "ij,ij->i",
            np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]]),
            v[t[:, 3]] - v[t[:, 0]],
        )
    )
    assert np.array_equal(sign, np.repeat(parent, 8))
    fine_boundary = fine.boundary_surface
    assert fine_boundary.area == pytest.approx(mesh.boundary_surface.area, rel=1e-13)


def test_a_single_tetrahedron_is_refined_and_solved():
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    tet = TetMesh(v, np.array([[0, 1, 2, 3]]))
    cfg = DescriptorConfig(k=6)
    d = describe_solid(tet, cfg)
    assert d.topology["n_vertices"] >= cfg.refine_min_vertices
    for kind in d.kinds:
        assert np.all(np.isfinite(d.vector(kind))), kind
    # the spectrum converges under further refinement (P1: a quarter of the error per level)
    lam = []
    vv, tt = v, np.array([[0, 1, 2, 3]])
    for _ in range(5):
        vv, tt = subdivide_tetrahedra(vv, tt)
        if len(vv) > 150:
            lam.append(solver.solid.solid_spectrum(TetMesh(vv, tt), 2).eigenvalues[1])
    lam = np.array(lam)
    steps = np.abs(np.diff(lam))
    assert lam[-1] == pytest.approx(d.eigenvalues[0, 1], rel=1e-12)
    assert np.all(steps[1:] < 0.4 * steps[:-1])
    _, _, levels = refine_tetrahedra(v, [[0, 1, 2, 3]], min_vertices=1000, max_edge=0.0)
    assert levels == 5
