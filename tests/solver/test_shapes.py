"""Tests of the synthetic meshes in solver.shapes.

Topology is computed here from scratch (edge counts, boundary cycles, components) so these tests
do not depend on solver.mesh.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from solver import shapes
from solver.mesh import SurfaceMesh

# --------------------------------------------------------------------------------------------
# independent mesh measurements
# --------------------------------------------------------------------------------------------


def half_edges(f: np.ndarray) -> np.ndarray:
    return np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])


def topology(v: np.ndarray, f: np.ndarray) -> dict:
    """Counts, Euler characteristic, components, boundary loops and genus of a triangle mesh."""
    n = len(v)
    he = half_edges(f)
    und, count = np.unique(np.sort(he, axis=1), axis=0, return_counts=True)
    _, dcount = np.unique(he, axis=0, return_counts=True)
    graph = coo_matrix((np.ones(len(und)), (und[:, 0], und[:, 1])), shape=(n, n))
    n_comp, _ = connected_components(graph, directed=False)
    bnd = und[count == 1]
    if len(bnd):
        bv, bidx = np.unique(bnd, return_inverse=True)
        bidx = bidx.reshape(-1, 2)
        bgraph = coo_matrix((np.ones(len(bnd)), (bidx[:, 0], bidx[:, 1])), shape=(len(bv),) * 2)
        n_loops, _ = connected_components(bgraph, directed=False)
        bdeg = np.bincount(bidx.ravel(), minlength=len(bv))
    else:
        n_loops, bdeg = 0, np.zeros(0, dtype=int)
    chi = n - len(und) + len(f)
    return {
        "V": n,
        "E": len(und),
        "F": len(f),
        "chi": chi,
        "components": n_comp,
        "boundaries": n_loops,
        "genus": (2 * n_comp - chi - n_loops) // 2,
        "max_faces_per_edge": int(count.max()),
        "max_directed_use": int(dcount.max()),
        "boundary_vertex_degrees": set(bdeg.tolist()),
        "referenced": np.unique(f).size == n,
    }


def assert_valid_surface(v: np.ndarray, f: np.ndarray, closed: bool) -> dict:
    """Manifold, consistently oriented, every vertex used, int64/float64 arrays."""
    assert v.dtype == np.float64 and f.dtype == np.int64
    assert f.ndim == 2 and f.shape[1] == 3
    assert np.all(np.isfinite(v))
    assert np.all(f[:, 0] != f[:, 1]) and np.all(f[:, 1] != f[:, 2]) and np.all(f[:, 0] != f[:, 2])
    t = topology(v, f)
    assert t["referenced"], "unreferenced vertices"
    assert t["max_faces_per_edge"] <= 2, "non-manifold edge"
    # each directed edge used once: adjacent faces traverse a shared edge in opposite directions
    assert t["max_directed_use"] == 1, "inconsistent orientation"
    if closed:
        assert t["boundaries"] == 0
    else:
        # boundary edges form simple cycles (no pinched boundary vertex)
        assert t["boundary_vertex_degrees"] == {2}
    return t


def face_areas(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Triangle areas in any dimension (Gram determinant)."""
    a = v[f[:, 1]] - v[f[:, 0]]
    b = v[f[:, 2]] - v[f[:, 0]]
    aa, bb, ab = (a * a).sum(1), (b * b).sum(1), (a * b).sum(1)
    return 0.5 * np.sqrt(np.maximum(aa * bb - ab * ab, 0.0))


def min_angle_deg(v: np.ndarray, f: np.ndarray) -> float:
    p = v[f]
    out = []
    for k in range(3):
        a = p[:, (k + 1) % 3] - p[:, k]
        b = p[:, (k + 2) % 3] - p[:, k]
        c = (a * b).sum(1) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
        out.append(np.degrees(np.arccos(np.clip(c, -1, 1))))
    return float(np.min(out))


def signed_volume(v: np.ndarray, f: np.ndarray) -> float:
    p = v[f]
    return float(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0)


def assert_not_degenerate(v: np.ndarray, f: np.ndarray, ratio: float) -> None:
    a = face_areas(v, f)
    assert a.min() > ratio * a.mean(), f"min/mean face area {a.min() / a.mean():.3g} < {ratio}"


def slope(h: np.ndarray, err: np.ndarray) -> float:
    return float(np.polyfit(np.log(h), np.log(err), 1)[0])


# --------------------------------------------------------------------------------------------
# grid shapes
# --------------------------------------------------------------------------------------------

CASES = {
    # name: (builder, closed, chi, boundaries, components, genus)
    "torus": (lambda: shapes.torus(), True, 0, 0, 1, 1),
    "torus_alt": (lambda: shapes.torus(nu=20, nv=10, diagonal="alternate"), True, 0, 0, 1, 1),
    "flat_torus_r4": (lambda: shapes.flat_torus_r4(), True, 0, 0, 1, 1),
    "flat_torus_r4_alt": (lambda: shapes.flat_torus_r4(diagonal="alternate"), True, 0, 0, 1, 1),
    "cylinder": (lambda: shapes.cylinder(), False, 0, 2, 1, 0),
    "cylinder_one_ring": (lambda: shapes.cylinder(nu=5, nv=1), False, 0, 2, 1, 0),
    "icosphere": (lambda: shapes.sphere(3), True, 2, 0, 1, 0),
    "icosahedron": (lambda: shapes.sphere(0), True, 2, 0, 1, 0),
    "uv_sphere": (lambda: shapes.uv_sphere(), True, 2, 0, 1, 0),
    "uv_sphere_coarse": (lambda: shapes.uv_sphere(2, 3), True, 2, 0, 1, 0),
    "disk": (lambda: shapes.disk(), False, 1, 1, 1, 0),
    "disk_with_holes": (lambda: shapes.disk_with_holes(3), False, -2, 4, 1, 0),
    "disk_with_one_hole": (lambda: shapes.disk_with_holes(1, hole_radius=0.4), False, 0, 2, 1, 0),
    "disk_with_five_holes": (
        lambda: shapes.disk_with_holes(5, hole_radius=0.12, n=30),
        False,
        -4,
        6,
        1,
        0,
    ),
    "pair_of_pants": (lambda: shapes.pair_of_pants(), False, -1, 3, 1, 0),
    "two_components": (lambda: shapes.two_components(), True, 2, 0, 2, 1),
}


@pytest.mark.parametrize("name", list(CASES))
def test_topology_and_validity(name: str) -> None:
    build, closed, chi, nb, nc, genus = CASES[name]
    v, f = build()
    t = assert_valid_surface(v, f, closed)
    assert (t["chi"], t["boundaries"], t["components"], t["genus"]) == (chi, nb, nc, genus)
    assert_not_degenerate(v, f, 0.05)
    mesh = SurfaceMesh(v, f)
    assert mesh.euler_characteristic == chi
    assert mesh.n_boundaries == nb
    assert mesh.n_components == nc
    assert mesh.genus == genus


@pytest.mark.parametrize("name", ["torus", "torus_alt", "icosphere", "uv_sphere", "two_components"])
def test_closed_surfaces_have_outward_normals(name: str) -> None:
    v, f = CASES[name][0]()
    assert signed_volume(v, f) > 0
    # and locally: every face normal points away from the inside (sphere / torus centre lines)
    p = v[f].mean(axis=1)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    if name in ("icosphere", "uv_sphere"):
        assert np.all((n * p).sum(1) > 0)
    if name in ("torus", "torus_alt"):
        rho = np.hypot(p[:, 0], p[:, 1])
        core = np.column_stack([p[:, 0] / rho, p[:, 1] / rho, np.zeros(len(p))])  # R = 1
        assert np.all((n * (p - core)).sum(1) > 0)


def test_signed_volumes_converge_to_analytic() -> None:
    ns = np.array([16, 32, 64])
    exact = 2 * np.pi**2 * 1.0 * 0.4**2
    err = np.array([exact - signed_volume(*shapes.torus(1.0, 0.4, 2 * n, n)) for n in ns])
    assert np.all(err > 0)
    assert slope(1.0 / ns, err) == pytest.approx(2.0, abs=0.1)
    s = np.arange(1, 5)
    exact = 4 / 3 * np.pi * 8.0
    err = np.array([exact - signed_volume(*shapes.sphere(int(k), radius=2.0)) for k in s])
    assert np.all(err > 0)
    assert slope(0.5**s, err) == pytest.approx(2.0, abs=0.1)


def test_planar_shapes_point_up_and_cylinder_outward() -> None:
    for v, f in (shapes.disk(), shapes.disk_with_holes(), shapes.pair_of_pants()):
        assert np.all(v[:, 2] == 0)
        e1 = v[f[:, 1]] - v[f[:, 0]]
        e2 = v[f[:, 2]] - v[f[:, 0]]
        assert np.all(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] > 0)
    v, f = shapes.cylinder()
    p = v[f].mean(axis=1)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    assert np.all(n[:, 0] * p[:, 0] + n[:, 1] * p[:, 1] > 0)
    assert v[:, 2].min() == 0.0 and v[:, 2].max() == 3.0


def test_planar_meshes_are_well_shaped_and_holes_are_round() -> None:
    v, f = shapes.disk_with_holes(3, radius=1.0, hole_radius=0.2, n=24)
    assert min_angle_deg(v, f) > 20
    a = 2 * np.pi * np.arange(3) / 3
    centers = 0.5 * np.column_stack([np.cos(a), np.sin(a)])
    d = np.linalg.norm(v[:, None, :2] - centers[None], axis=2)
    assert d.min() == pytest.approx(0.2, abs=1e-12)  # no vertex inside a hole
    assert np.linalg.norm(v[:, :2], axis=1).max() == pytest.approx(1.0, abs=1e-12)
    # area: polygonal disk minus polygonal holes, within the chord error
    h = 1.0 / 24
    exact = np.pi * (1 - 3 * 0.2**2)
    assert face_areas(v, f).sum() == pytest.approx(exact, abs=2 * np.pi * h**2)


def test_disk_area_converges_quadratically() -> None:
    ns = np.array([8, 16, 32])
    err = np.array([np.pi - face_areas(*shapes.disk(n=int(n))).sum() for n in ns])
    assert np.all(err > 0)  # an inscribed polygon
    assert slope(1.0 / ns, err) == pytest.approx(2.0, abs=0.25)


def test_hole_layout_errors_name_the_limit() -> None:
    with pytest.raises(ValueError, match=r"hole_radius=0\.45 .* rim"):
        shapes.disk_with_holes(3, hole_radius=0.45)
    with pytest.raises(ValueError, match=r"holes overlap"):
        shapes.disk_with_holes(8, hole_radius=0.2)
    with pytest.raises(ValueError, match=r"n_holes must be an integer >= 0, got -1"):
        shapes.disk_with_holes(-1)


def test_torus_area_converges_at_second_order() -> None:
    R, r = 1.0, 0.4
    ns = np.array([16, 32, 64])
    err = np.array(
        [4 * np.pi**2 * R * r - face_areas(*shapes.torus(R, r, 2 * n, n)).sum() for n in ns]
    )
    assert np.all(err > 0)
    assert slope(1.0 / ns, err) == pytest.approx(2.0, abs=0.1)
    assert err[-1] / (4 * np.pi**2 * R * r) < 2e-3


def test_sphere_area_converges_at_second_order() -> None:
    s = np.arange(1, 5)
    err = np.array([4 * np.pi - face_areas(*shapes.sphere(int(k))).sum() for k in s])
    assert np.all(err > 0)
    assert slope(0.5**s, err) == pytest.approx(2.0, abs=0.1)
    v, _ = shapes.sphere(4, radius=3.0)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 3.0, rtol=1e-14)
    err_uv = [4 * np.pi - face_areas(*shapes.uv_sphere(n, 2 * n)).sum() for n in (16, 32, 64)]
    assert slope(np.array([1 / 16, 1 / 32, 1 / 64]), np.array(err_uv)) == pytest.approx(2, abs=0.1)


def test_cylinder_area_is_polygon_prism_and_converges() -> None:
    R, h = 1.5, 2.0
    for nu in (8, 32):
        v, f = shapes.cylinder(R, h, nu=nu, nv=3)
        assert face_areas(v, f).sum() == pytest.approx(
            nu * 2 * R * np.sin(np.pi / nu) * h, rel=1e-12
        )
    ns = np.array([16, 32, 64])
    err = np.array(
        [2 * np.pi * R * h - face_areas(*shapes.cylinder(R, h, nu=int(n))).sum() for n in ns]
    )
    assert slope(1.0 / ns, err) == pytest.approx(2.0, abs=0.05)


@pytest.mark.parametrize("diagonal", ["same", "alternate"])
def test_flat_torus_r4_is_on_both_circles_with_analytic_area(diagonal: str) -> None:
    r1, r2 = 1.0, 2.0
    v, f = shapes.flat_torus_r4(r1, r2, diagonal=diagonal)
    assert v.shape[1] == 4
    nu, nv = 32, 64  # near-square cells: nu / nv = r1 / r2
    assert len(v) == nu * nv
    np.testing.assert_allclose(np.linalg.norm(v[:, :2], axis=1), r1, rtol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(v[:, 2:], axis=1), r2, rtol=1e-14)
    a = face_areas(v, f)
    # every triangle is a right triangle with legs equal to the two chords
    legs = 2 * r1 * np.sin(np.pi / nu) * 2 * r2 * np.sin(np.pi / nv) / 2
    np.testing.assert_allclose(a, legs, rtol=1e-12)
    err = []
    ns = np.array([8, 16, 32])
    for n in ns:
        err.append(
            4 * np.pi**2 * r1 * r2
            - face_areas(*shapes.flat_torus_r4(r1, r2, nu=int(n), diagonal=diagonal)).sum()
        )
    assert slope(1.0 / ns, np.array(err)) == pytest.approx(2.0, abs=0.05)
    assert err[-1] / (4 * np.pi**2 * r1 * r2) < 5e-3


def test_flat_torus_r4_grid_ratio_and_variants_differ() -> None:
    v, f = shapes.flat_torus_r4(1.0, 3.0, nv=30)
    assert len(v) == 10 * 30
    v2, f2 = shapes.flat_torus_r4(1.0, 3.0, nv=30, diagonal="alternate")
    np.testing.assert_array_equal(v, v2)
    assert {tuple(sorted(t)) for t in f.tolist()} != {tuple(sorted(t)) for t in f2.tolist()}
    with pytest.raises(ValueError, match="diagonal must be 'same' or 'alternate', got 'x'"):
        shapes.flat_torus_r4(diagonal="x")  # type: ignore[arg-type]


def test_argument_errors() -> None:
    with pytest.raises(ValueError, match=r"tube radius r=1\.0 must be smaller than R=1\.0"):
        shapes.torus(1.0, 1.0)
    with pytest.raises(ValueError, match=r"nu must be an integer >= 3, got 2"):
        shapes.torus(nu=2)
    with pytest.raises(ValueError, match=r"R must be a positive finite number, got -1"):
        shapes.cylinder(R=-1)
    with pytest.raises(ValueError, match=r"subdivisions must be an integer >= 0, got 1\.5"):
        shapes.sphere(1.5)  # type: ignore[arg-type]


def test_two_components_are_disjoint() -> None:
    v, f = shapes.two_components()
    vt, ft = shapes.torus()
    n = len(vt)
    np.testing.assert_array_equal(v[:n], vt)
    assert f[: len(ft)].max() < n and f[len(ft) :].min() >= n
    assert v[n:, 0].min() > v[:n, 0].max() + 0.5


# --------------------------------------------------------------------------------------------
# transformations
# --------------------------------------------------------------------------------------------


def pairwise(v: np.ndarray) -> np.ndarray:
    return np.linalg.norm(v[:, None] - v[None], axis=2)


@pytest.mark.parametrize("d", [2, 3, 4, 5])
def test_rigid_motion_preserves_distances_and_orientation(d: int) -> None:
    rng = np.random.default_rng(1)
    x = rng.standard_normal((30, d))
    y = shapes.rigid_motion(x, seed=7)
    np.testing.assert_allclose(pairwise(y), pairwise(x), atol=1e-12)
    # orientation of a d-simplex is kept (proper rotation)
    sx = np.linalg.det(x[1 : d + 1] - x[0])
    sy = np.linalg.det(y[1 : d + 1] - y[0])
    assert np.sign(sx) == np.sign(sy)
    assert not np.allclose(y, x)
    np.testing.assert_array_equal(y, shapes.rigid_motion(x, seed=7))
    assert not np.allclose(y, shapes.rigid_motion(x, seed=8))
    z = shapes.rigid_motion(x, seed=7, scale=2.5)
    np.testing.assert_allclose(pairwise(z), 2.5 * pairwise(x), atol=1e-12)


def test_rigid_motion_keeps_outward_orientation_of_a_mesh() -> None:
    v, f = shapes.sphere(2)
    w = shapes.rigid_motion(v, seed=3)
    assert signed_volume(w, f) == pytest.approx(signed_volume(v, f), rel=1e-12)


def test_permute_contract() -> None:
    v, f = shapes.torus(nu=12, nv=6)
    nv_, nf, perm = shapes.permute(v, f, seed=5)
    assert perm.dtype == np.int64 and sorted(perm.tolist()) == list(range(len(v)))
    np.testing.assert_array_equal(nv_, v[perm])  # new vertex i = old vertex perm[i]
    back = perm[nf]  # faces in old numbering
    old = {tuple(np.roll(t, -int(np.argmin(t)))) for t in f.tolist()}
    new = [tuple(np.roll(t, -int(np.argmin(t)))) for t in back.tolist()]
    assert set(new) == old and len(new) == len(old)  # same oriented faces
    assert not np.array_equal(nf, f)
    assert np.any(back[:, 0] != f[:, 0])
    assert signed_volume(nv_, nf) == pytest.approx(signed_volume(v, f), rel=1e-12)
    # corners were rotated: not every face starts at the same corner as its original
    starts = {tuple(t) for t in back.tolist()}
    assert len(starts & {tuple(t) for t in f.tolist()}) < len(f)


def test_subdivide_counts_orientation_and_exact_refinement() -> None:
    v, f = shapes.torus(nu=10, nv=6)
    t0 = topology(v, f)
    w, g = shapes.subdivide(v, f)
    t1 = assert_valid_surface(w, g, closed=True)
    assert (t1["V"], t1["F"], t1["chi"]) == (t0["V"] + t0["E"], 4 * t0["F"], t0["chi"])
    np.testing.assert_array_equal(w[: len(v)], v)
    assert face_areas(w, g).sum() == pytest.approx(face_areas(v, f).sum(), rel=1e-12)
    assert signed_volume(w, g) == pytest.approx(signed_volume(v, f), rel=1e-12)
    # with the sphere projection, one step of the icosphere reproduces the next level
    w, g = shapes.subdivide(*shapes.sphere(1), project=shapes.sphere_projection())
    v2, f2 = shapes.sphere(2)
    np.testing.assert_array_equal(w, v2)
    np.testing.assert_array_equal(g, f2)


def test_subdivided_flat_torus_is_the_finer_grid() -> None:
    r1, r2 = 1.0, 2.0
    v, f = shapes.flat_torus_r4(r1, r2, nu=6, nv=12)
    w, g = shapes.subdivide(v, f, project=shapes.flat_torus_r4_projection(r1, r2))
    fine, _ = shapes.flat_torus_r4(r1, r2, nu=12, nv=24)
    a = np.round(w, 12)
    b = np.round(fine, 12)
    assert {tuple(x) for x in a.tolist()} == {tuple(x) for x in b.tolist()}
    np.testing.assert_allclose(face_areas(w, g), face_areas(fine, _), rtol=1e-12)


def test_subdivide_with_projection_converges_on_torus_and_cylinder() -> None:
    R, r = 1.0, 0.4
    v, f = shapes.torus(R, r, nu=16, nv=8)
    proj = shapes.torus_projection(R, r)
    errs = []
    for _ in range(3):
        v, f = shapes.subdivide(v, f, project=proj)
        rho = np.hypot(v[:, 0], v[:, 1])
        np.testing.assert_allclose(np.hypot(rho - R, v[:, 2]), r, rtol=1e-12)
        errs.append(4 * np.pi**2 * R * r - face_areas(v, f).sum())
    assert slope(np.array([1, 0.5, 0.25]), np.array(errs)) == pytest.approx(2.0, abs=0.15)
    v, f = shapes.cylinder(R=2.0, nu=6, nv=2)
    w, _ = shapes.subdivide(v, f, project=shapes.cylinder_projection(2.0))
    np.testing.assert_allclose(np.hypot(w[:, 0], w[:, 1]), 2.0, rtol=1e-14)


def test_subdivide_rejects_bad_projection() -> None:
    v, f = shapes.sphere(0)
    with pytest.raises(ValueError, match=r"project must return an array of shape \(30, 3\)"):
        shapes.subdivide(v, f, project=lambda x: x[:, :2])


def test_deform_is_smooth_bounded_and_keeps_the_surface_valid() -> None:
    v, f = shapes.sphere(3)
    np.testing.assert_array_equal(shapes.deform(v, 0.0), v)
    amp = 0.03
    w = shapes.deform(v, amplitude=amp, seed=2)
    size = np.linalg.norm(v.max(0) - v.min(0))
    disp = w - v
    assert 0.1 * amp * size < np.linalg.norm(disp, axis=1).max() <= amp * size
    # Lipschitz bound of the displacement: |d(x) - d(y)| <= 2 pi amp |x - y|
    i, j = f[:, 0], f[:, 1]
    ratio = np.linalg.norm(disp[i] - disp[j], axis=1) / np.linalg.norm(v[i] - v[j], axis=1)
    assert ratio.max() <= 2 * np.pi * amp
    n0 = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n1 = np.cross(w[f[:, 1]] - w[f[:, 0]], w[f[:, 2]] - w[f[:, 0]])
    assert np.all((n0 * n1).sum(1) > 0)  # no face flipped
    np.testing.assert_array_equal(w, shapes.deform(v, amplitude=amp, seed=2))
    assert not np.allclose(w, shapes.deform(v, amplitude=amp, seed=3))
    x4, _ = shapes.flat_torus_r4(nu=8)
    assert shapes.deform(x4, 0.02, seed=1).shape == x4.shape


# --------------------------------------------------------------------------------------------
# implicit surfaces
# --------------------------------------------------------------------------------------------


def unit_sphere_field(x, y, z):
    return np.sqrt(x * x + y * y + z * z) - 1.0


def torus_field(R: float, r: float):
    return lambda x, y, z: np.sqrt((np.hypot(x, y) - R) ** 2 + z * z) - r


@pytest.mark.parametrize("seed", range(6))
def test_marching_tetrahedra_is_a_closed_oriented_manifold_on_random_grids(seed: int) -> None:
    # node values are independent random numbers: every one of the 16 sign patterns of a
    # tetrahedron and every configuration of neighbouring cubes occurs many times
    rng = np.random.default_rng(seed)
    values = rng.standard_normal((9, 8, 7)) + 0.3
    values[[0, -1]] = values[:, [0, -1]] = values[:, :, [0, -1]] = 1.0
    if seed == 0:
        values[3:5, 3:5, 3:5] = 0.0  # exact zeros count as outside
    v, f = shapes.marching_tetrahedra(values, origin=(1.0, -2.0, 0.5), spacing=(0.5, 1.0, 2.0))
    t = assert_valid_surface(v, f, closed=True)
    assert t["chi"] % 2 == 0
    mesh = SurfaceMesh(v, f)  # no bow-tie vertices, no zero-area faces
    assert mesh.n_boundaries == 0
    assert signed_volume(v, f) > 0  # encloses the inside (f < 0)
    # every vertex sits on a Kuhn-grid edge node + t * offset, offset in {0, 1}^3, whose end
    # values change sign, at the linear interpolation clamped to [0.05, 0.95]
    idx = (v - np.array([1.0, -2.0, 0.5])) / np.array([0.5, 1.0, 2.0])
    node = np.floor(idx + 1e-9).astype(int)
    frac = idx - node
    offset = frac > 1e-9
    assert np.all(offset.any(axis=1))
    tt = frac.max(axis=1)
    np.testing.assert_allclose(
        np.where(offset, frac, tt[:, None]), tt[:, None].repeat(3, 1), atol=1e-9
    )
    fa = values[tuple(node.T)]
    fb = values[tuple((node + offset).T)]
    assert np.all((fa < 0) != (fb < 0))
    np.testing.assert_allclose(tt, np.clip(fa / (fa - fb), 0.05, 0.95), atol=1e-9)


def test_marching_tetrahedra_single_node_and_bubble() -> None:
    # one inside node has 14 edges in the Kuhn grid; the wrapped surface is a sphere
    values = np.ones((3, 3, 3))
    values[1, 1, 1] = -1.0
    v, f = shapes.marching_tetrahedra(values)
    t = assert_valid_surface(v, f, closed=True)
    assert (t["V"], t["F"], t["chi"]) == (14, 24, 2)
    # crossings at the midpoints of the 14 Kuhn edges +-o, o in {0, 1}^3 \ {0}, of node (1, 1, 1)
    o = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)][1:])
    expected = {tuple(x) for x in np.vstack([o, -o]).tolist()}
    assert {tuple(x) for x in np.rint(2 * (v - 1.0)).astype(int).tolist()} == expected
    np.testing.assert_allclose(2 * (v - 1.0), np.rint(2 * (v - 1.0)), atol=1e-15)
    assert signed_volume(v, f) > 0
    # an outside bubble within the inside region: its normals point into the bubble
    big = -np.ones((5, 5, 5))
    big[[0, -1]] = big[:, [0, -1]] = big[:, :, [0, -1]] = 1.0
    big[2, 2, 2] = 1.0  # an outside bubble inside the inside region
    vb, fb = shapes.marching_tetrahedra(big)
    tb = assert_valid_surface(vb, fb, closed=True)
    assert tb["components"] == 2
    comp_inner = np.linalg.norm(vb - 2.0, axis=1) < 1.0
    inner = np.all(comp_inner[fb], axis=1)
    assert inner.sum() == 24
    assert signed_volume(vb, fb[inner]) < 0 < signed_volume(vb, fb[~inner])


def test_marching_tetrahedra_clamp_prevents_degenerate_faces() -> None:
    # grid nodes lie exactly on the sphere |x| = 1: without clamping, crossings coincide
    g = np.indices((9, 9, 9)).astype(float) * 0.5 - 2.0
    values = (g**2).sum(axis=0) - 1.0
    assert np.sum(values == 0) == 6
    v0, f0 = shapes.marching_tetrahedra(values, origin=(-2, -2, -2), spacing=0.5, clamp=0.0)
    assert face_areas(v0, f0).min() == 0.0
    v, f = shapes.marching_tetrahedra(values, origin=(-2, -2, -2), spacing=0.5)
    np.testing.assert_array_equal(f, f0)  # clamping never changes connectivity
    assert_not_degenerate(v, f, 1e-3)
    assert_valid_surface(v, f, closed=True)


def test_marching_tetrahedra_argument_errors() -> None:
    with pytest.raises(ValueError, match=r"values must be a 3-D grid .* got shape \(4, 4\)"):
        shapes.marching_tetrahedra(np.ones((4, 4)))
    with pytest.raises(ValueError, match=r"values contain 1 NaN or inf entries"):
        bad = np.ones((3, 3, 3))
        bad[1, 1, 1] = np.nan
        shapes.marching_tetrahedra(bad)
    with pytest.raises(ValueError, match=r"clamp must be in \[0, 0.5\), got 0.5"):
        shapes.marching_tetrahedra(np.ones((3, 3, 3)), clamp=0.5)


def test_implicit_sphere_lies_on_the_surface_and_converges() -> None:
    errs, hs = [], []
    for res in (8, 16, 32):
        v, f = shapes.implicit_surface(unit_sphere_field, [[-1.2] * 3, [1.2] * 3], res)
        t = assert_valid_surface(v, f, closed=True)
        assert (t["chi"], t["components"]) == (2, 1)
        np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-12)
        n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        assert np.all((n * v[f].mean(axis=1)).sum(axis=1) > 0)  # outward
        assert min_angle_deg(v, f) > 15
        errs.append(4 * np.pi - face_areas(v, f).sum())
        hs.append(2.4 / res)
    assert np.all(np.array(errs) > 0)  # inscribed polyhedron
    assert slope(np.array(hs), np.array(errs)) == pytest.approx(2.0, abs=0.1)


def test_implicit_torus_topology_and_area_convergence() -> None:
    R, r = 1.0, 0.4
    field = torus_field(R, r)
    errs, hs = [], []
    for res in (16, 32, 64):
        v, f = shapes.implicit_surface(field, [[-1.5, -1.5, -0.5], [1.5, 1.5, 0.5]], res)
        t = assert_valid_surface(v, f, closed=True)
        assert (t["chi"], t["components"], t["genus"]) == (0, 1, 1)
        np.testing.assert_allclose(field(*v.T), 0.0, atol=1e-12)
        errs.append(4 * np.pi**2 * R * r - face_areas(v, f).sum())
        hs.append(3.0 / res)
    assert slope(np.array(hs), np.array(errs)) == pytest.approx(2.0, abs=0.2)
    assert errs[-1] / (4 * np.pi**2 * R * r) < 2e-4


def test_implicit_surface_raw_output_is_marching_tetrahedra() -> None:
    v, f = shapes.implicit_surface(
        unit_sphere_field, [[-1.2] * 3, [1.2] * 3], 10, smoothing_steps=0
    )
    assert_valid_surface(v, f, closed=True)
    r = np.linalg.norm(v, axis=1)
    h = 0.24
    assert np.abs(r - 1).max() < h  # interpolated, not projected
    assert np.abs(r - 1).max() > 1e-6
    v2, f2 = shapes.implicit_surface(unit_sphere_field, [[-1.2] * 3, [1.2] * 3], 10)
    np.testing.assert_array_equal(f, f2)  # smoothing only moves vertices


def test_classic_polynomial_double_torus() -> None:
    # a non-distance field with strongly varying gradient: (x(x-1)^2(x-2) + y^2)^2 + z^2 = 0.01
    def field(x, y, z):
        return (x * (x - 1) ** 2 * (x - 2) + y * y) ** 2 + z * z - 0.01

    v, f = shapes.implicit_surface(field, [[-0.4, -1.0, -0.2], [2.4, 1.0, 0.2]], 60)
    t = assert_valid_surface(v, f, closed=True)
    assert (t["chi"], t["components"], t["genus"]) == (-2, 1, 2)
    assert signed_volume(v, f) > 0
    assert np.abs(field(*v.T)).max() < 1e-12
    assert min_angle_deg(v, f) > 15


def test_implicit_surface_errors() -> None:
    box = [[-1.2] * 3, [1.2] * 3]
    with pytest.raises(ValueError, match=r"not enclosed by bounds: f <= 0 at \d+ grid points"):
        shapes.implicit_surface(unit_sphere_field, [[-0.9] * 3, [0.9] * 3], 8)
    with pytest.raises(ValueError, match=r"no sign change on the grid"):
        shapes.implicit_surface(lambda x, y, z: x * x + y * y + z * z + 1.0, box, 8)
    with pytest.raises(
        ValueError,
        match=r"one value per point: called with \d+ points, "
        r"returned shape \(\)",
    ):
        shapes.implicit_surface(lambda x, y, z: 1.0, box, 8)
    with pytest.raises(ValueError, match=r"not finite at grid point"):
        shapes.implicit_surface(lambda x, y, z: np.where(x > 0.5, np.nan, 1.0), box, 8)
    with pytest.raises(
        ValueError,
        match=r"bounds must be \[\[xmin, ymin, zmin\], \[xmax, ymax, "
        r"zmax\]\] with max > min",
    ):
        shapes.implicit_surface(unit_sphere_field, [[1.0] * 3, [-1.0] * 3], 8)
    with pytest.raises(ValueError, match=r"resolution must be an integer >= 2, got 1"):
        shapes.implicit_surface(unit_sphere_field, box, 1)


def test_implicit_surface_refuses_a_fold_from_an_unresolved_gap() -> None:
    # two unit spheres 0.05 apart, sampled with a grid step of 0.12: marching tetrahedra joins
    # them through the gap and projecting onto the two spheres folds faces there
    def field(x, y, z):
        return np.minimum(
            np.sqrt((x - 1.025) ** 2 + y * y + z * z) - 1,
            np.sqrt((x + 1.025) ** 2 + y * y + z * z) - 1,
        )

    box = [[-2.5, -1.2, -1.2], [2.5, 1.2, 1.2]]
    with pytest.raises(
        RuntimeError,
        match=r"faces of the smoothed surface point against the "
        r"gradient of f \(first near \[.*\]\): the grid "
        r"step 0\.122 does not resolve f",
    ):
        shapes.implicit_surface(field, box, 41)
    v, f = shapes.implicit_surface(field, box, 40)  # this grid keeps the spheres apart
    t = assert_valid_surface(v, f, closed=True)
    assert (t["components"], t["chi"]) == (2, 4)


@pytest.mark.parametrize("g", [0, 1, 2, 3])
def test_genus_surface_topology_quality_and_orientation(g: int) -> None:
    v, f = shapes.genus_surface(g, resolution=6)
    t = assert_valid_surface(v, f, closed=True)
    assert (t["chi"], t["components"], t["genus"]) == (2 - 2 * g, 1, g)
    assert signed_volume(v, f) > 0
    assert min_angle_deg(v, f) > 15
    assert_not_degenerate(v, f, 0.05)
    mesh = SurfaceMesh(v, f)
    assert mesh.genus == g and mesh.n_components == 1
    if g >= 1:
        # vertices lie on the smooth union of the tori, rebuilt here independently
        centers = (np.arange(g) - (g - 1) / 2) * 2.5
        d = np.array(
            [
                np.sqrt((np.hypot(v[:, 0] - c, v[:, 1]) - 1.0) ** 2 + v[:, 2] ** 2) - 0.5
                for c in centers
            ]
        )
        b = 0.1
        field = -b * np.log(np.exp(-d / b).sum(axis=0))
        assert np.abs(field).max() < 1e-10
        dmin = d.min(axis=0)
        assert np.all(dmin >= -1e-9) and np.all(dmin <= b * np.log(g) + 1e-9)
        # far from the other tubes the surface is the torus: the smooth minimum differs from the
        # plain minimum by at most b * (g - 1) * exp(-gap / b)
        gap = np.sort(d, axis=0)[1] - dmin if g > 1 else np.full(len(v), np.inf)
        far = gap > 1.0
        assert far.mean() > 0.5
        assert np.all(dmin[far] <= b * (g - 1) * np.exp(-1.0 / b) + 1e-12)


def test_genus_three_is_fast_and_moderately_sized() -> None:
    import time

    start = time.perf_counter()
    v, f = shapes.genus_surface(3)
    elapsed = time.perf_counter() - start
    assert 5_000 <= len(v) <= 20_000
    assert elapsed < 2.0, f"genus_surface(3) took {elapsed:.2f} s"
    t = topology(v, f)
    assert t["genus"] == 3 and t["components"] == 1


def test_genus_surface_refines_with_resolution_and_validates_arguments() -> None:
    a = face_areas(*shapes.genus_surface(1, resolution=4)).sum()
    b = face_areas(*shapes.genus_surface(1, resolution=8)).sum()
    c = face_areas(*shapes.genus_surface(1, resolution=16)).sum()
    exact = 4 * np.pi**2 * 1.0 * 0.5  # g = 1 is the plain torus (nothing to blend)
    assert exact - c < (exact - b) / 3 < (exact - a) / 9
    with pytest.raises(ValueError, match=r"tube radius r=1\.5 must be smaller than R=1\.0"):
        shapes.genus_surface(2, r=1.5)
    with pytest.raises(ValueError, match=r"g must be an integer >= 0, got -1"):
        shapes.genus_surface(-1)
