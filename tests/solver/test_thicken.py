"""Thickening a tube around a loop (solver.shapes.thicken_loop) and its helpers, on tori of
revolution where the offset surface is known exactly: the outward normal of the torus points away
from the core circle, so moving every vertex by delta along it gives the torus with tube radius
r + delta."""

from __future__ import annotations

import numpy as np
import pytest

from solver import shapes
from solver.homology import homology_basis, homology_rank
from solver.mesh import SurfaceMesh
from solver.spectrum import spectrum

from .grids import grid_id, v_loop

R, r = 1.0, 0.4
NU, NV = 64, 32


@pytest.fixture(scope="module")
def torus() -> tuple[np.ndarray, np.ndarray]:
    return shapes.torus(R, r, NU, NV)


def core_distance(x: np.ndarray) -> np.ndarray:
    """Distance of each point from the core circle (radius R in the xy plane)."""
    return np.hypot(np.hypot(x[:, 0], x[:, 1]) - R, x[:, 2])


def loop_radius(v: np.ndarray, loop: np.ndarray) -> float:
    return float(np.linalg.norm(v[np.roll(loop, -1)] - v[loop], axis=1).sum() / (2 * np.pi))


def test_vertex_normals_point_away_from_the_core_circle(torus) -> None:
    v, f = torus
    n = shapes.vertex_normals(v, f)
    rho = np.hypot(v[:, 0], v[:, 1])
    radial = np.column_stack([v[:, 0] / rho * (rho - R), v[:, 1] / rho * (rho - R), v[:, 2]])
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, rtol=1e-12)
    assert (n * radial).sum(axis=1).min() > 1 - 1e-4


def test_distance_along_edges_runs_along_the_inner_equator(torus) -> None:
    v, f = torus
    d = shapes.distance_along_edges(v, f, v_loop(0, NU, NV).vertices)
    inner = 2 * (R - r) * np.sin(np.pi / NU)  # u-edge on the inner equator, the shortest u-step
    for j in (1, 5, 12):
        assert d[grid_id(j, NV // 2, NU, NV)] == pytest.approx(j * inner, rel=1e-12)
        assert d[grid_id(-j, NV // 2, NU, NV)] == pytest.approx(j * inner, rel=1e-12)
    assert np.all(d[np.arange(NV)] == 0.0)
    limited = shapes.distance_along_edges(v, f, np.arange(NV), limit=5.5 * inner)
    reached = np.isfinite(limited)
    np.testing.assert_array_equal(limited[reached], d[reached])
    assert np.all(d[~reached] > 5.5 * inner)
    assert reached.sum() < len(v) / 4


def test_thickening_the_whole_tube_gives_the_thicker_torus(torus) -> None:
    v, f = torus
    w = shapes.thicken_loop(v, f, np.arange(NV), 0.2, plateau=100.0, radius=r)
    thicker, _ = shapes.torus(R, 1.2 * r, NU, NV)
    # discrete normals deviate from the exact ones by O(h^2): ~1 % of the offset 0.08 here
    assert np.abs(w - thicker).max() < 0.02 * 0.2 * r
    k = 12
    got = spectrum(SurfaceMesh(w, f), k).eigenvalues[1:]
    want = spectrum(SurfaceMesh(thicker, f), k).eigenvalues[1:]
    before = spectrum(SurfaceMesh(v, f), k).eigenvalues[1:]
    np.testing.assert_allclose(got, want, rtol=1e-3)
    assert np.abs(before / want - 1).max() > 0.1  # the change is real: tube modes scale as 1/r^2


@pytest.mark.parametrize("amount", [0.2, -0.2])
def test_band_around_the_shortest_loop(torus, amount: float) -> None:
    v, f = torus
    mesh = SurfaceMesh(v, f)
    loop = np.array(homology_basis(mesh, "shortest")[0].vertices)
    assert len(set(loop // NV)) == 1 and len(loop) == NV  # the shortest loop is a meridian
    w = shapes.thicken_loop(v, f, loop, amount)
    rad = loop_radius(v, loop)
    d = shapes.distance_along_edges(v, f, loop)
    plateau, far = d <= rad, d >= 3 * rad
    assert plateau.sum() > 3 * NV and far.sum() > len(v) / 2
    # fully displaced band: the tube radius becomes r + amount * r_est (r_est = loop length / 2pi)
    np.testing.assert_allclose(core_distance(w[plateau]), r + amount * rad, rtol=1e-3)
    # far away: untouched, bit for bit
    np.testing.assert_array_equal(w[far], v[far])
    # in between: monotone in the profile, between the two radii
    mid = core_distance(w[~plateau & ~far])
    lo, hi = sorted((r, r + amount * rad))
    assert mid.min() > lo - 1e-9 and mid.max() < hi + 1e-9
    # the fully displaced faces are those of the torus with tube radius r + delta, up to the
    # O(h^2) tilt of the discrete normals (0.2 % of the face area here, against a 20 % change)
    moved = SurfaceMesh(w, f)
    faces = plateau[f].all(axis=1)
    offset = SurfaceMesh(shapes.torus(R, r + amount * rad, NU, NV)[0], f)
    np.testing.assert_allclose(moved.face_areas[faces], offset.face_areas[faces], rtol=4e-3)
    assert abs(moved.face_areas[faces].sum() / mesh.face_areas[faces].sum() - 1) > 0.15
    # same topology, different spectrum
    assert (moved.genus, moved.n_components, moved.n_boundaries) == (1, 1, 0)
    assert homology_rank(moved) == 2
    lam0 = spectrum(mesh, 8).eigenvalues[1:]
    lam1 = spectrum(moved, 8).eigenvalues[1:]
    assert np.abs(lam1 / lam0 - 1).max() > 1e-2


def test_thickening_into_the_hole_of_a_fat_torus_is_refused() -> None:
    # R - r = 0.1: moving the inner equator 0.45 towards the axis turns the faces there over
    v, f = shapes.torus(1.0, 0.9, NU, NV)
    with pytest.raises(
        ValueError,
        match=r"amount=0.5 \(tube radius 0.89\d*\) turns \d+ faces "
        r"over .*reduce \|amount\| or widen falloff",
    ):
        shapes.thicken_loop(v, f, np.arange(NV), 0.5, plateau=100.0)
    w = shapes.thicken_loop(v, f, np.arange(NV), 0.05, plateau=100.0)  # 0.045 < 0.1: fine
    assert SurfaceMesh(w, f).genus == 1


def test_smoothing_the_normals_keeps_the_round_tube_round(torus) -> None:
    v, f = torus
    rough = shapes.thicken_loop(v, f, np.arange(NV), 0.2, plateau=100.0, radius=r, smoothing=0)
    smooth = shapes.thicken_loop(v, f, np.arange(NV), 0.2, plateau=100.0, radius=r, smoothing=5)
    for w in (rough, smooth):
        np.testing.assert_allclose(core_distance(w), 1.2 * r, rtol=2e-3)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"amount": 1.0}, r"amount must be in \(-1, 1\).*got 1.0"),
        ({"amount": float("nan")}, r"amount must be in \(-1, 1\)"),
        ({"loop": [0, 1]}, r"a loop needs at least 3 vertices, got 2"),
        ({"loop": [0, 1, 99999]}, r"loop vertex 99999 is out of range: there are 2048 vertices"),
        ({"falloff": 0.0}, r"falloff"),
        ({"plateau": -1.0}, r"plateau must be a finite number >= 0, got -1.0"),
        ({"smoothing": -1}, r"smoothing must be an integer >= 0, got -1"),
        ({"radius": -0.1}, r"radius"),
    ],
)
def test_bad_arguments_are_named(torus, kwargs: dict, message: str) -> None:
    v, f = torus
    args = {"loop": np.arange(NV), "amount": 0.1} | kwargs
    with pytest.raises(ValueError, match=message):
        shapes.thicken_loop(v, f, **args)


def test_distance_along_edges_checks_its_sources(torus) -> None:
    v, f = torus
    with pytest.raises(ValueError, match="sources is empty"):
        shapes.distance_along_edges(v, f, [])
    with pytest.raises(ValueError, match="source vertex -1 is out of range: there are 2048"):
        shapes.distance_along_edges(v, f, [-1, 3])
    with pytest.raises(ValueError, match="limit must be > 0"):
        shapes.distance_along_edges(v, f, [0], limit=0.0)
    with pytest.raises(ValueError, match="vertex normals need vertices in R\\^3"):
        shapes.vertex_normals(v[:, :2], f)
