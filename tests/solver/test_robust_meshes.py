"""Meshes as they come from real pipelines are described, never refused by the solver.

Sliver triangles straight from marching tetrahedra, several components, coordinates from 1e-4 to
1e5, boundaries, genus 20, a fine torus of revolution: each gets a descriptor with finite values
and certified eigenvalues, and the descriptor agrees with that of a well-shaped version of the
same surface.
"""

from __future__ import annotations

import numpy as np
import pytest

from solver import SurfaceMesh, describe, shapes, spectrum
from solver.descriptors import DescriptorConfig

KINDS = ("shapedna", "ext_shapedna", "hks", "ext_hks")
#: The grid kinds too: these meshes exercise the phase grid as well as the phase-0 solve.
EXT = DescriptorConfig(ext_kinds=True)


def _check(d, max_bound: float = 1e-6) -> None:
    for kind in d.kinds:
        assert np.all(np.isfinite(d.vector(kind))), kind
    assert d.error_bounds.max() <= max_bound, (d.error_bounds.max(), d.solve_paths)
    assert len(d.solve_paths) == d.phases.shape[0]


def _rel(a, b, kind: str) -> float:
    x, y = a.vector(kind).astype(float), b.vector(kind).astype(float)
    return float(np.linalg.norm(x - y) / np.linalg.norm(y))


def _lemniscate_genus2(clamp: float, n: int = 70) -> tuple[np.ndarray, np.ndarray]:
    """(x^2 (1 - x^2) - y^2)^2 + z^2 = 0.01 on an n^3 grid, raw marching tetrahedra output
    (clamp 0: crossings may sit arbitrarily close to grid nodes, giving slivers)."""
    ax = np.linspace(-1.2, 1.2, n + 1)
    az = np.linspace(-0.4, 0.4, n + 1)
    x, y, z = np.meshgrid(ax, ax, az, indexing="ij")
    values = (x**2 * (1 - x**2) - y**2) ** 2 + z**2 - 0.01
    h = (ax[1] - ax[0], ax[1] - ax[0], az[1] - az[0])
    return shapes.marching_tetrahedra(values, origin=(-1.2, -1.2, -0.4), spacing=h, clamp=clamp)


@pytest.mark.slow
def test_marching_output_with_slivers_is_described_like_a_well_shaped_mesh() -> None:
    sliver = SurfaceMesh(*_lemniscate_genus2(clamp=0.0))
    areas = sliver.face_areas
    assert sliver.genus == 2 and areas.min() / np.median(areas) < 1e-5  # really has slivers
    clean = SurfaceMesh(*_lemniscate_genus2(clamp=0.2))
    assert clean.face_areas.min() / np.median(clean.face_areas) > 1e-3
    a, b = describe(sliver, EXT), describe(clean, EXT)
    _check(a)
    _check(b)
    # the same surface up to O(h) geometry: the descriptors agree to discretisation accuracy
    for kind in KINDS:
        assert _rel(a, b, kind) < 0.02, kind


def test_several_components_of_different_topology() -> None:
    sv, sf = shapes.sphere(3)
    tv, tf = shapes.torus(R=1.0, r=0.35, nu=48, nv=24)
    cv, cf = shapes.cylinder(R=0.5, h=1.0, nu=32, nv=12)
    parts = [(sv, sf), (tv + [4.0, 0.0, 0.0], tf), (cv + [0.0, 4.0, 0.0], cf)]
    verts, faces, off = [], [], 0
    for v, f in parts:
        verts.append(v)
        faces.append(f + off)
        off += len(v)
    mesh = SurfaceMesh(np.vstack(verts), np.vstack(faces))
    assert mesh.n_components == 3 and mesh.n_boundaries == 2
    d = describe(mesh, EXT)
    _check(d)
    # one zero mode per component at phase 0 is dropped: the descriptor starts above zero
    assert d.vector("shapedna")[0] > 1e-3
    assert np.sum(np.abs(d.eigenvalues[0]) < 1e-8 * np.abs(d.eigenvalues[0]).max()) == 3


@pytest.mark.parametrize("scale", [1e-4, 1e5])
def test_coordinates_far_from_unit_size(scale: float) -> None:
    v, f = shapes.torus(R=1.0, r=0.35, nu=48, nv=24)
    ref = describe(SurfaceMesh(v, f), EXT)
    d = describe(SurfaceMesh(v * scale, f), EXT)
    _check(d)
    for kind in KINDS:
        assert _rel(d, ref, kind) < 1e-5, kind


def test_a_unit_shape_far_from_the_origin() -> None:
    v, f = shapes.torus(R=1.0, r=0.35, nu=48, nv=24)
    ref = describe(SurfaceMesh(v, f), EXT)
    d = describe(SurfaceMesh(v + 1e5, f), EXT)
    _check(d)
    for kind in KINDS:
        assert _rel(d, ref, kind) < 1e-4, kind


@pytest.mark.parametrize("shape", ["disk_with_holes", "pair_of_pants", "cylinder"])
def test_surfaces_with_boundaries(shape: str) -> None:
    v, f = {
        "disk_with_holes": lambda: shapes.disk_with_holes(),
        "pair_of_pants": lambda: shapes.pair_of_pants(),
        "cylinder": lambda: shapes.cylinder(R=0.5, h=2.0, nu=32, nv=24),
    }[shape]()
    mesh = SurfaceMesh(v, f)
    assert mesh.n_boundaries >= 2
    _check(describe(mesh, EXT))


@pytest.mark.slow
def test_genus_twenty() -> None:
    mesh = SurfaceMesh(*shapes.genus_surface(20, resolution=3))
    assert mesh.genus == 20
    d = describe(mesh, EXT)
    _check(d)
    assert len(d.cut_lengths) >= 2


@pytest.mark.slow
def test_a_fine_torus_of_revolution() -> None:
    """45,000 vertices (300 x 150): failed in the eigensolver before the fallback ladder."""
    mesh = SurfaceMesh(*shapes.torus(R=1.0, r=0.35, nu=300, nv=150))
    _check(describe(mesh, EXT))


@pytest.mark.slow
def test_phase_zero_at_the_services_vertex_limit() -> None:
    """A 500,000-vertex mesh (the service's default max_vertices): Laplace-Beltrami spectrum."""
    mesh = SurfaceMesh(*shapes.torus(R=1.0, r=0.35, nu=1000, nv=500))
    assert mesh.n_vertices == 500_000
    s = spectrum(mesh, 20)
    assert s.converged and np.all(s.residuals <= 1e-8)
    assert abs(s.eigenvalues[0]) < 1e-8 and np.all(np.diff(s.eigenvalues) >= -1e-10)
