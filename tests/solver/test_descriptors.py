"""Descriptors: invariances, fixed lengths, remeshing stability, plan properties."""

from __future__ import annotations

import numpy as np
import pytest

import solver
from solver import DescriptorConfig, SurfaceMesh, shapes
from solver.phase_grid import GRID_TOL

CFG = DescriptorConfig(k=12, steps=4, generators=2, ext_kinds=True)


def tor(R=1.0, r=0.4, nu=48, nv=18, diagonal="same"):
    return SurfaceMesh(*shapes.torus(R=R, r=r, nu=nu, nv=nv, diagonal=diagonal))


@pytest.fixture(scope="module")
def base():
    mesh = tor()
    return mesh, solver.describe(mesh, CFG)


def close(a, b, rtol=1e-6):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return np.max(np.abs(a - b)) <= rtol * np.max(np.abs(b))


@pytest.mark.parametrize("scale", [0.1, 7.0])
def test_scale_and_rigid_motion_invariance(base, scale):
    mesh, d = base
    moved = SurfaceMesh(shapes.rigid_motion(mesh.vertices, seed=2, scale=scale), mesh.faces)
    e = solver.describe(moved, CFG)
    for kind in d.kinds:
        assert close(e.vector(kind), d.vector(kind)), kind


def test_permutation_invariance(base):
    mesh, d = base
    pv, pf, _ = shapes.permute(mesh.vertices, mesh.faces, seed=4)
    e = solver.describe(SurfaceMesh(pv, pf), CFG)
    for kind in d.kinds:
        assert close(e.vector(kind), d.vector(kind)), kind


def test_same_lengths_for_every_topology(base):
    meshes = {
        "sphere": SurfaceMesh(*shapes.sphere(subdivisions=3)),
        "cylinder": SurfaceMesh(*shapes.cylinder(nu=32, nv=16)),
        "torus": base[0],
        "genus3": SurfaceMesh(*shapes.genus_surface(3, resolution=4)),
    }
    lengths = CFG.lengths()
    for name, mesh in meshes.items():
        d = base[1] if name == "torus" else solver.describe(mesh, CFG)
        for kind in CFG.kinds:
            assert d.vector(kind).shape == (lengths[kind],), (name, kind)
            assert d.vector(kind).dtype == np.float32
        if name == "sphere":
            blocks = d.vector("ext_shapedna").reshape(-1, CFG.k)
            assert np.all(blocks == blocks[0])


def test_remeshing_is_far_closer_than_other_aspect_ratio(base):
    mesh, d = base
    remeshed = solver.describe(tor(nu=64, nv=24, diagonal="alternate"), CFG)
    other = solver.describe(tor(r=0.25, nu=64, nv=14), CFG)
    for kind in d.kinds:
        same = solver.descriptor_distance(d, remeshed, kind)
        diff = solver.descriptor_distance(d, other, kind)
        assert same < diff / 5, (kind, same, diff)


def test_lattice_plan_independent_of_basis():
    mesh = tor()
    cfg = DescriptorConfig(k=10, plan="lattice", roots=2, ext_kinds=True)
    a = solver.describe(mesh, cfg, cuts=solver.homology_basis(mesh, method="tree-cotree"))
    b = solver.describe(mesh, cfg, cuts=solver.homology_basis(mesh, method="shortest"))
    for kind in ("ext_shapedna", "ext_hks"):
        assert close(a.vector(kind), b.vector(kind), rtol=1e-6), kind


def test_families_plan_independent_of_cut_order(base):
    mesh, d = base
    cuts = solver.homology_basis(mesh)
    e = solver.describe(mesh, CFG, cuts=cuts[::-1])
    assert close(e.vector("ext_shapedna"), d.vector("ext_shapedna"))


def test_extended_kinds_continuous_when_loop_lengths_tie():
    """On a torus with r = 0.5, R ~ 0.98 the meridian and the inner equator are almost equally
    long, and which one is shortest flips between R = 0.98 and 0.985. With one phase family
    the extended vectors must still move only as much as the plain spectrum does (a sweep of
    whichever loop happens to be shortest would jump by about 100x the plain distance here)."""
    cfg = DescriptorConfig(k=12, steps=3, generators=1, ext_kinds=True)
    a = SurfaceMesh(*shapes.torus(R=0.98, r=0.5, nu=96, nv=48))
    b = SurfaceMesh(*shapes.torus(R=0.985, r=0.5, nu=96, nv=48))
    first = [len(solver.homology_basis(m)[0].vertices) for m in (a, b)]
    assert first[0] != first[1]  # the shortest loop is a different one on the two tori
    da, db = solver.describe(a, cfg), solver.describe(b, cfg)
    for ext, plain in (("ext_shapedna", "shapedna"), ("ext_hks", "hks")):
        d_ext = solver.descriptor_distance(da, db, ext)
        d_plain = solver.descriptor_distance(da, db, plain)
        assert 0 < d_ext <= 3 * d_plain, (ext, d_ext, d_plain)


def test_hks_unchanged_by_homologous_cut():
    nu, nv = 48, 18
    mesh = tor(nu=nu, nv=nv)
    cuts = solver.homology_basis(mesh)
    # replace the meridian (tube loop) by another one at a different column
    lengths = [c.length(mesh) for c in cuts]
    i = int(np.argmin(lengths))
    moved = solver.Cut(tuple(23 * nv + j for j in range(nv)), closed=True)
    original = solver.Cut(tuple(0 * nv + j for j in range(nv)), closed=True)
    a = solver.describe(mesh, CFG, cuts=[original if j == i else c for j, c in enumerate(cuts)])
    b = solver.describe(mesh, CFG, cuts=[moved if j == i else c for j, c in enumerate(cuts)])
    for kind in ("hks", "ext_hks", "ext_shapedna"):
        assert close(a.vector(kind), b.vector(kind), rtol=1e-6), kind


def test_config_round_trip_and_hash():
    cfg = DescriptorConfig(k=20, steps=7, hks_times=(0.01, 0.1))
    again = DescriptorConfig.from_json(cfg.to_json())
    assert again == cfg and again.config_hash == cfg.config_hash
    assert DescriptorConfig(k=21).config_hash != DescriptorConfig().config_hash
    with pytest.raises(ValueError, match="unknown"):
        DescriptorConfig.from_json('{"k": 3, "colour": 1}')
    with pytest.raises(ValueError, match="plan"):
        DescriptorConfig(plan="spiral")


def test_config_refuses_more_torus_bands_than_eigenvalues():
    with pytest.raises(ValueError, match=r"torus_bands \(10\) must be <= k \+ 1 = 9"):
        DescriptorConfig(k=8, torus_points=4)
    # without torus kinds the band count is not read; at k + 1 bands the torus kinds compute
    assert DescriptorConfig(k=8).torus_bands == 10
    d = solver.describe(tor(nu=24, nv=10), DescriptorConfig(k=8, torus_points=4, torus_bands=9))
    assert np.all(np.isfinite(d.vector("torus_shapedna")))


def test_descriptor_bytes_round_trip(base):
    _, d = base
    e = solver.Descriptor.from_bytes(d.to_bytes())
    assert e.kinds == d.kinds and e.config == d.config
    for kind in d.kinds:
        np.testing.assert_array_equal(e.vector(kind), d.vector(kind))
    np.testing.assert_array_equal(e.eigenvalues, d.eigenvalues)
    assert e.topology == d.topology
    assert set(d.to_json()) >= {"config", "config_hash", "vectors", "phases", "eigenvalues"}


def test_shapedna_drops_flat_sections_and_is_weyl_normalised(base):
    from solver.refine import refine_mesh

    mesh, d = base
    mesh, _ = refine_mesh(mesh, CFG.refine_min_vertices, CFG.refine_max_edge)  # as describe does
    raw = solver.spectrum(mesh, CFG.k + 1).eigenvalues
    expected = raw[1:] * mesh.area / (4 * np.pi * np.arange(1, CFG.k + 1))
    np.testing.assert_allclose(d.vector("shapedna"), expected, rtol=1e-5)


def test_si_hks_scale_invariant():
    cfg = DescriptorConfig(k=20, steps=3, generators=1, si_hks=True)
    mesh = tor()
    a = solver.describe(mesh, cfg)
    b = solver.describe(SurfaceMesh(mesh.vertices * 3.0, mesh.faces), cfg)
    other = solver.describe(tor(r=0.2, nu=64, nv=12), cfg)
    same = solver.descriptor_distance(a, b, "si_hks")
    diff = solver.descriptor_distance(a, other, "si_hks")
    assert same < diff / 3


def test_default_kinds_need_no_grid_and_match_the_grid_path():
    """Without ext_kinds only the phase-0 spectrum is solved (one row, no families), and every
    kind both configs share agrees with the descriptor computed beside the grid: the phase-0
    solve is the grid's phase-0 anchor, up to the pairs solved beyond the wanted ones."""
    mesh = tor()
    plain = DescriptorConfig(k=12)
    ext = DescriptorConfig(k=12, ext_kinds=True)
    assert plain.kinds == ("shapedna", "hks", "canon_shapedna", "canon_hks", "blocks")
    assert ext.kinds == (
        "shapedna",
        "ext_shapedna",
        "hks",
        "ext_hks",
        "canon_shapedna",
        "canon_hks",
        "blocks",
    )
    assert set(plain.lengths()) == set(plain.kinds) and set(ext.lengths()) == set(ext.kinds)
    a, b = solver.describe(mesh, plain), solver.describe(mesh, ext)
    assert set(a.kinds) == set(plain.kinds) and set(b.kinds) == set(ext.kinds)
    assert a.eigenvalues.shape[0] == 1 and a.families == [] and len(a.solve_paths) == 1
    assert b.eigenvalues.shape[0] > 1
    np.testing.assert_allclose(a.eigenvalues[0], b.eigenvalues[0], rtol=1e-10, atol=1e-12)
    for kind in plain.kinds:
        assert a.vector(kind).shape == (plain.lengths()[kind],)
        np.testing.assert_allclose(a.vector(kind), b.vector(kind), rtol=1e-5, atol=1e-6)
    assert a.error_bounds.max() <= GRID_TOL * 2


def test_the_descriptors_package_keeps_every_public_name_of_the_old_module() -> None:
    import solver.descriptors as d

    names = [
        "BASE_KINDS", "CANON_KINDS", "DESCRIPTOR_VERSION", "EXT_KINDS", "LATTICE_STATS",
        "MAX_TIED_EXTRA", "PHASE_ZERO_BUFFER", "SI_LOG2_TIMES", "TIE_MARGIN", "TORUS_KINDS",
        "Descriptor", "DescriptorConfig", "canon_vectors", "describe", "descriptor_distance",
        "ext_vectors",
    ]  # fmt: skip
    missing = [n for n in names if not hasattr(d, n)]
    assert missing == []
    assert set(names) <= set(d.__all__)
    assert d.describe is solver.describe and d.DescriptorConfig is solver.DescriptorConfig
    assert d.TIE_MARGIN == 0.1 and d.DESCRIPTOR_VERSION == "2"


def test_twisted_spectra_from_an_update_of_the_phase_zero_factor_match_new_factorisations():
    """The bundles twisted by pi across one generator: their matrices factored as updates of the
    phase-0 factorisation (the sign flips touch only the rows next to the cut) solve like new
    factorisations, and give the same certified eigenvalues."""
    from solver import eigen
    from solver.characters import cheap_count, cheap_twists, harmonic_gram, lattice_minima
    from solver.descriptors.twists import SignFlipFactor, twist_factor, twisted_eigenvalues
    from solver.discretize import BundleOperator
    from solver.phase_grid import phase_zero

    mesh = SurfaceMesh(*shapes.genus_surface(2, resolution=8))
    cuts = solver.homology_basis(mesh)
    op = BundleOperator(mesh, cuts)
    grid, shifted = phase_zero(op, 12, vectors=True, buffer=1)
    norms, M = lattice_minima(harmonic_gram(op, shifted))
    twists = cheap_twists(norms, M, 2, cheap_count(len(cuts), mesh.genus))
    assert twists.shape == (2, len(cuts))
    phases = np.mod(np.pi * twists, 2 * np.pi)
    rng = np.random.default_rng(0)
    for ph in phases:
        factor = twist_factor(op, ph, shifted)
        assert isinstance(factor, SignFlipFactor)
        A, B = op.matrices(ph)
        fresh = eigen.factorize((A - shifted.sigma * B).tocsr())
        b = rng.standard_normal((op.n_free, 3))
        np.testing.assert_allclose(
            factor.solve(b), fresh.solve(b), rtol=0, atol=1e-9 * np.abs(fresh.solve(b)).max()
        )
    start = grid.eigenvectors[0][op.free, :8].real
    kw = {"start": start, "seed": 0}
    updated = twisted_eigenvalues(mesh, cuts, op, phases, 8, shifted=shifted, **kw)
    direct = twisted_eigenvalues(mesh, cuts, op, phases, 8, shifted=None, **kw)
    np.testing.assert_allclose(updated, direct, rtol=1e-9)
    assert np.all(updated[:, 0] > 1e-3 * updated[:, 1])  # twisted: no zero mode


def test_a_twist_across_many_rows_is_factored_anew(monkeypatch):
    """Where the sign flips touch more than the update's share of the nodes, a new
    factorisation is cheaper: twist_factor declines (None)."""
    from solver.descriptors import twists as tw
    from solver.discretize import BundleOperator
    from solver.phase_grid import phase_zero

    mesh = SurfaceMesh(*shapes.genus_surface(2, resolution=8))
    op = BundleOperator(mesh, solver.homology_basis(mesh))
    _grid, shifted = phase_zero(op, 8, buffer=1)
    ph = np.zeros(op.n_cuts)
    ph[0] = np.pi
    assert tw.twist_factor(op, ph, shifted) is not None
    monkeypatch.setattr(tw, "TWIST_LOWRANK_MAX_FRACTION", 1.0 / op.n_free)
    assert tw.twist_factor(op, ph, shifted) is None
