"""Decimation for batch indexing: the quadric simplifier where it keeps the topology, the own
edge collapse where it does not, and the check that decides between them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from service.batch.decimate import (
    AGGRESSIVENESS,
    accept,
    decimate,
    quadric_decimate,
    quadric_simplify,
    topology,
)
from service.batch.edge_collapse import collapse_edges
from service.ingest.errors import MeshLoadError
from service.ingest.loader import parse_mesh
from solver import shapes
from solver.mesh import MeshError, SurfaceMesh

DATA = Path(__file__).resolve().parents[3] / "shared" / "data"


@pytest.fixture(scope="module")
def genus2() -> SurfaceMesh:
    """A genus-2 implicit surface (two fused tori, ~5k faces)."""
    return SurfaceMesh(*shapes.genus_surface(2, 4))


@pytest.mark.parametrize("target", [2000, 800, 300, 100])
def test_genus2_surface_reaches_the_target_and_keeps_its_topology(genus2, target):
    out = decimate(genus2, target)
    assert target - 2 <= out.n_faces <= target
    assert topology(out) == topology(genus2) == (2, 0, 1)
    assert out.euler_characteristic == -2
    # the quadric path: its result is what decimate returns
    fast = quadric_simplify(genus2, target)
    assert fast is not None
    np.testing.assert_array_equal(out.faces, accept(*fast, (2, 0, 1), target).faces)


def test_genus2_surface_keeps_its_shape(genus2):
    out = decimate(genus2, 800)
    assert out.area == pytest.approx(genus2.area, rel=0.03)
    lo, hi = genus2.vertices.min(axis=0), genus2.vertices.max(axis=0)
    np.testing.assert_allclose(out.vertices.min(axis=0), lo, atol=0.05 * np.ptp(hi - lo))
    np.testing.assert_allclose(out.vertices.max(axis=0), hi, atol=0.05 * np.ptp(hi - lo))


def test_a_quadric_result_that_breaks_the_topology_falls_back_to_the_edge_collapse(genus2):
    # at 40 faces the default schedule glues faces onto each other; the gentler ones glue
    # faces too or stop above the target
    fast = quadric_simplify(genus2, 40)
    assert fast is not None and fast[1].shape[0] <= 40
    with pytest.raises(MeshError, match="duplicate|manifold"):
        SurfaceMesh(*fast)
    for aggressiveness in AGGRESSIVENESS:
        assert accept(*quadric_simplify(genus2, 40, aggressiveness), (2, 0, 1), 40) is None
    assert quadric_decimate(genus2, 40) is None
    out = decimate(genus2, 40)
    assert out.n_faces <= 40 and topology(out) == (2, 0, 1)
    v, f = collapse_edges(genus2.vertices, genus2.faces, 40)
    np.testing.assert_array_equal(out.faces, f)
    np.testing.assert_array_equal(out.vertices, v)


def test_neither_path_reaching_the_target_is_a_coded_error(genus2):
    with pytest.raises(MeshLoadError) as info:
        decimate(genus2, 30)  # the edge collapse stops at 36 faces on this surface
    assert info.value.code == "decimation_changes_topology" and info.value.status == 422
    assert "genus 2" in info.value.message and "30 faces" in info.value.message


def test_accept_refuses_each_kind_of_broken_result():
    v, f = shapes.torus(16, 8)
    torus = (1, 0, 1)
    assert accept(v, f, torus, len(f)) is not None
    # over the target
    assert accept(v, f, torus, len(f) - 1) is None
    # another genus: a sphere where a torus was
    assert accept(*shapes.sphere(1), torus, 10**6) is None
    # a boundary more: one face removed
    assert accept(v, f[1:], torus, len(f)) is None
    # another component count: a second torus beside the first
    two = (np.concatenate([v, v + 5.0]), np.concatenate([f, f + len(v)]))
    assert accept(*two, torus, 10**6) is None
    # non-manifold: a face doubled, an edge of three faces
    assert accept(v, np.concatenate([f, f[:1]]), torus, 10**6) is None
    fan = np.array([[0, 1, 2], [0, 1, 3], [0, 1, 4]])
    assert accept(np.eye(5, 3), fan, (0, 3, 1), 10) is None
    # inconsistent orientation, a degenerate face, an index out of range
    flipped = f.copy()
    flipped[0] = flipped[0, ::-1]
    assert accept(v, flipped, torus, len(f)) is None
    squashed = v.copy()
    squashed[f[0]] = squashed[f[0, 0]]
    assert accept(squashed, f, torus, len(f)) is None
    assert accept(v, np.concatenate([f[:-1], [[0, 1, len(v)]]]), torus, len(f)) is None


def test_unreferenced_vertices_of_a_result_are_dropped():
    v, f = shapes.torus(16, 8)
    extra = np.concatenate([v, [[9.0, 9.0, 9.0]]])
    out = accept(extra, f, (1, 0, 1), len(f))
    assert out is not None and out.n_vertices == len(v)


@pytest.mark.data
@pytest.mark.parametrize(
    "path",
    [
        "Hyperspectral-Inverse-Skinning/cheburashka/rest.obj",
        "Hyperspectral-Inverse-Skinning/horse-poses/rest.obj",
    ],
)
def test_a_gentler_quadric_schedule_where_the_default_folds_faces(path):
    if not (DATA / path).exists():
        pytest.skip("shared data folder absent")
    mesh = parse_mesh((DATA / path).read_bytes()).mesh
    topo = topology(mesh)
    # the library's default schedule doubles a face of these real meshes at 2000 faces ...
    assert accept(*quadric_simplify(mesh, 2000, AGGRESSIVENESS[0]), topo, 2000) is None
    # ... a gentler one does not, and that is what decimate returns
    fast = quadric_decimate(mesh, 2000)
    assert fast is not None and topology(fast) == topo and fast.n_faces <= 2000
    out = decimate(mesh, 2000)
    np.testing.assert_array_equal(out.faces, fast.faces)
    assert out.area == pytest.approx(mesh.area, rel=0.05)
