"""Tests for solver.characters and the torus and canon descriptor kinds."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from solver import SurfaceMesh, describe, homology_basis, shapes
from solver.characters import (
    band_features,
    character_points,
    cheap_count,
    cheap_twists,
    conductance_features,
    cut_loads,
    gram_schmidt_coefficients,
    harmonic_gram,
    heat_features,
    lattice_minima,
    lll_reduce,
    pinned_solve,
    shifted_cg,
)
from solver.descriptors import DescriptorConfig
from solver.discretize import BundleOperator
from solver.phase_grid import phase_zero


@pytest.mark.parametrize("n", [1, 2, 10, 40])
def test_character_points_cover_the_torus_evenly(n: int) -> None:
    pts = character_points(n, 64)
    assert pts.shape == (64, n)
    assert np.all((pts >= 0) & (pts < 2 * np.pi))
    np.testing.assert_array_equal(pts, character_points(n, 64))  # deterministic
    # the first Fourier modes of the empirical measure are small (uniform measure: 0)
    assert np.abs(np.exp(1j * pts).mean(axis=0)).max() < 0.1
    # distinct points
    assert len({tuple(np.round(p, 9)) for p in pts}) == 64


def test_the_one_point_torus_of_genus_zero() -> None:
    assert character_points(0, 5).shape == (5, 0)
    lam = np.array([[0.0, 2.0, 2.0, 2.0, 6.0]])
    f = band_features(lam, 1.0, 5)
    # mean and every quantile are the spectrum itself, Weyl-weighted (band 0 as band 1)
    w = lam[0] / (4 * np.pi * np.array([1, 1, 2, 3, 4]))
    np.testing.assert_allclose(f.reshape(4, 5), np.tile(w, (4, 1)))
    h = heat_features(lam, [0.1])
    np.testing.assert_allclose(h, np.exp(-lam[0] * 0.1).sum() * 4 * np.pi * 0.1)


FAST = DescriptorConfig(k=10, torus_points=8, torus_bands=6)


def test_genus_zero_torus_kinds_add_nothing_to_the_plain_ones() -> None:
    a = describe(SurfaceMesh(*shapes.sphere(3)), FAST)
    b = describe(
        SurfaceMesh(
            *shapes.implicit_surface(
                lambda x, y, z: (x / 1.3) ** 2 + y**2 + (z / 0.8) ** 2 - 1,
                [[-2, -2, -2], [2, 2, 2]],
                24,
            )
        ),
        FAST,
    )
    for d in (a, b):
        k, kh = FAST.lengths()["shapedna"], FAST.lengths()["hks"]
        np.testing.assert_array_equal(d.vector("torus_shapedna")[:k], d.vector("shapedna"))
        assert not np.any(d.vector("torus_shapedna")[k:])
        assert not np.any(d.vector("torus_hks")[kh:])
        for kind, n in FAST.lengths().items():
            assert d.vector(kind).shape == (n,)
    # so distances, and any ranking of genus-0 shapes, equal the plain ones
    plain = np.linalg.norm(a.vector("shapedna") - b.vector("shapedna"))
    torus = np.linalg.norm(a.vector("torus_shapedna") - b.vector("torus_shapedna"))
    assert torus == pytest.approx(plain, rel=1e-6)


def test_torus_kinds_do_not_depend_on_the_homology_basis() -> None:
    """Tree-cotree and shortest bases differ by a GL(2, Z) change of torus coordinates; the
    sample points live in the LLL-reduced coordinates of the harmonic-form lattice, so both give
    the same characters up to the lattice's symmetries."""
    v, f = shapes.torus(R=1.0, r=0.45, nu=48, nv=24)
    mesh = SurfaceMesh(v, f)
    tc_cuts = homology_basis(mesh, method="tree-cotree", seed=3)
    other = SurfaceMesh(*shapes.torus(R=1.0, r=0.3, nu=48, nv=24))
    k = FAST.k
    a, b, c = describe(mesh, FAST), describe(mesh, FAST, cuts=tc_cuts), describe(other, FAST)
    assert a.cut_lengths != b.cut_lengths  # really another basis
    for kind, head in (("torus_shapedna", k), ("torus_hks", FAST.lengths()["hks"])):
        x, y, z = (d.vector(kind)[head:] for d in (a, b, c))
        assert np.any(x != 0)  # a genus-1 shape has a real block
        assert np.linalg.norm(x - y) < 0.02 * np.linalg.norm(x - z), kind


def test_harmonic_gram_of_a_flat_torus() -> None:
    """Flat torus with loops of lengths L1 = 2 pi r1, L2 = 2 pi r2: the potential that jumps by
    1 across the cut along loop a grows by 1 over the other loop's length, so its energy is
    L_a / L_b; Q = diag(L_a / L_b, L_b / L_a) in the shortest basis, det Q = 1."""
    mesh = SurfaceMesh(*shapes.flat_torus_r4(1.0, 2.0, nu=64, nv=128))
    cuts = homology_basis(mesh)
    Q = harmonic_gram(BundleOperator(mesh, cuts))
    ratio = cuts[0].length(mesh) / cuts[1].length(mesh)
    np.testing.assert_allclose(np.diag(Q), [ratio, 1 / ratio], rtol=0.01)
    assert abs(Q[0, 1]) < 0.01 and abs(np.linalg.det(Q) - 1) < 0.01


@pytest.mark.parametrize(
    "surface, boundary",
    [
        ("genus2", "neumann"),
        ("two components", "neumann"),
        ("cylinder", "dirichlet"),
    ],
)
def test_harmonic_gram_by_cg_with_the_phase_zero_factor_is_the_pinned_solve(
    surface: str, boundary: str
) -> None:
    """With the shifted phase-0 factorisation the potentials are iterated by preconditioned CG,
    not solved with a new pinned factorisation: Q is the same to rounding (singular A_0 on every
    Neumann component, or regular under Dirichlet conditions), in a few steps."""
    mesh = {
        "genus2": lambda: SurfaceMesh(*shapes.genus_surface(2, resolution=10)),
        "two components": lambda: SurfaceMesh(*shapes.two_components({"nu": 40, "nv": 20})),
        "cylinder": lambda: SurfaceMesh(*shapes.cylinder(nu=40, nv=30)),
    }[surface]()
    op = BundleOperator(mesh, homology_basis(mesh), boundary=boundary)
    assert op.n_cuts >= 1
    _grid, shifted = phase_zero(op, 8, buffer=1)
    A0 = op.matrices(np.zeros(op.n_cuts))[0]
    A0 = A0.real.tocsr() if np.iscomplexobj(A0.data) else A0.tocsr()
    rhs = -cut_loads(op)[op.free]
    X = shifted_cg(A0, rhs, shifted.factor)
    assert X is not None  # converged: no pinned factorisation needed
    np.testing.assert_allclose(A0 @ X, rhs, atol=1e-9 * np.abs(rhs).max())
    exact = pinned_solve(A0, rhs)
    # the solutions differ by a constant per component (the kernel), which Q does not see
    Q_cg, Q_pinned = harmonic_gram(op, shifted), harmonic_gram(op)
    np.testing.assert_allclose(Q_cg, Q_pinned, rtol=1e-10, atol=1e-12 * np.abs(Q_pinned).max())
    assert np.linalg.norm(A0 @ exact - rhs) <= 1e-9 * np.linalg.norm(rhs)


def test_shifted_cg_gives_up_where_the_shift_is_far_above_the_spectrum() -> None:
    """A factorisation of A_0 + s I with s far above the low spectrum preconditions badly: CG
    says so (None) within its step limit instead of returning unconverged potentials."""
    import scipy.sparse as sp

    from solver import eigen

    n = 400
    A0 = sp.diags([-np.ones(n - 1), 2 * np.ones(n), -np.ones(n - 1)], [-1, 0, 1]).tocsr()
    A0 = A0 - sp.diags(np.asarray(A0.sum(axis=1)).ravel())  # a path graph Laplacian
    rhs = np.zeros((n, 1))
    rhs[0, 0], rhs[-1, 0] = 1.0, -1.0
    far = eigen.factorize((A0 + 10.0 * sp.identity(n)).tocsr())
    assert shifted_cg(A0.tocsr(), rhs, far) is None
    near = eigen.factorize((A0 + 1e-9 * sp.identity(n)).tocsr())
    X = shifted_cg(A0.tocsr(), rhs, near)
    assert X is not None and np.linalg.norm(A0 @ X - rhs) < 1e-9


def test_gram_schmidt_coefficients_from_cholesky_are_the_recurrence() -> None:
    rng = np.random.default_rng(3)
    for n in (2, 6, 18):
        X = rng.standard_normal((n, n))
        G = X @ X.T
        mu, bstar = gram_schmidt_coefficients(G)
        # b*_j = b_j - sum_{i<j} mu[j, i] b*_i: rebuild the basis from orthogonal rows
        L = mu + np.eye(n)
        np.testing.assert_allclose(L @ np.diag(bstar) @ L.T, G, rtol=1e-10, atol=1e-10)
        assert np.all(np.triu(mu) == 0)
    # not positive definite (a repeated vector): the recurrence, no exception
    G = np.ones((3, 3)) + np.diag([1.0, 0.0, 0.0])
    with np.errstate(divide="ignore", invalid="ignore"):
        mu, bstar = gram_schmidt_coefficients(G)
    assert bstar.shape == (3,) and mu.shape == (3, 3)


def test_lll_undoes_a_unimodular_change_of_basis() -> None:
    Q = np.diag([0.5, 2.0, 3.0])
    P = np.array([[2, 1, 0], [1, 1, 3], [0, 0, 1]])  # det 1
    Qp = P.T @ Q @ P
    M = lll_reduce(Qp)
    assert round(abs(np.linalg.det(M))) == 1
    np.testing.assert_allclose(M.T @ Qp @ M, Q, atol=1e-9)


@pytest.mark.parametrize("family", ["torus", "canon"])
def test_basis_free_kinds_are_scale_and_translation_invariant(family: str) -> None:
    cfg = FAST if family == "torus" else DescriptorConfig(k=10, canon_bands=6)
    v, f = shapes.torus(R=1.0, r=0.4, nu=40, nv=20)
    a = describe(SurfaceMesh(v, f), cfg)
    b = describe(SurfaceMesh(7.0 * v + 3.0, f), cfg)
    for kind in (f"{family}_shapedna", f"{family}_hks"):
        np.testing.assert_allclose(a.vector(kind), b.vector(kind), rtol=1e-4, atol=1e-5)


# -- canon kinds: handle conductances and the cheapest twists -------------------------------------

CANON = DescriptorConfig(k=10, canon_bands=6)


@pytest.mark.parametrize("r", [0.2, 0.35, 0.5])
def test_conductance_of_a_torus_of_revolution(r: float) -> None:
    """The torus (R, r) is conformal to the flat torus 2 pi x 2 pi r / sqrt(R^2 - r^2) (psi = the
    integral of r dv / (R + r cos v)), so its cheapest conductance is r / sqrt(R^2 - r^2) and the
    other one the inverse."""
    mesh = SurfaceMesh(*shapes.torus(R=1.0, r=r, nu=96, nv=48))
    norms, M = lattice_minima(harmonic_gram(BundleOperator(mesh, homology_basis(mesh))))
    exact = r / np.sqrt(1.0 - r * r)
    np.testing.assert_allclose(norms, [exact, 1.0 / exact], rtol=0.01)
    assert round(abs(np.linalg.det(M))) == 1
    feats = conductance_features(norms, 3, keep=1)
    np.testing.assert_allclose(feats, [norms[0] ** 2, 0.0, 0.0])


def test_conductance_features_keep_the_largest_of_the_cheap_ones_first() -> None:
    norms = np.array([0.09, 0.25, 0.36, 1 / 0.36, 1 / 0.25, 1 / 0.09])  # genus 3
    np.testing.assert_allclose(conductance_features(norms, 4, 3), [0.36**2, 0.25**2, 0.09**2, 0.0])
    np.testing.assert_allclose(conductance_features(norms, 2, 3), [0.36**2, 0.25**2])
    # a handle pinching off (conductance -> 0) tends to the vector of the shape without it
    pinched = np.array([1e-8, 0.25, 0.36, 1 / 0.36, 1 / 0.25, 1e8])
    genus2 = np.array([0.25, 0.36, 1 / 0.36, 1 / 0.25])
    np.testing.assert_allclose(
        conductance_features(pinched, 4, 3), conductance_features(genus2, 4, 2), atol=1e-4
    )
    M = np.eye(6, dtype=np.int64)
    np.testing.assert_array_equal(cheap_twists(norms, M, 2, 3), M[:, [1, 0]].T)
    assert cheap_twists(norms[:0], M[:0, :0], 2, 0).shape[0] == 0
    # one per handle on a surface, every arc, every direction of a solid
    assert (cheap_count(6, 3), cheap_count(5, 2), cheap_count(3, 0)) == (3, 3, 3)


def test_canon_kinds_of_genus_zero_add_nothing_to_the_plain_ones() -> None:
    d = describe(SurfaceMesh(*shapes.sphere(3)), CANON)
    k, kh = CANON.k, CANON.lengths()["hks"]
    np.testing.assert_array_equal(d.vector("canon_shapedna")[:k], d.vector("shapedna"))
    np.testing.assert_array_equal(d.vector("canon_hks")[:kh], d.vector("hks"))
    assert not np.any(d.vector("canon_shapedna")[k:]) and not np.any(d.vector("canon_hks")[kh:])
    for kind in ("canon_shapedna", "canon_hks", "blocks"):
        assert d.vector(kind).shape == (CANON.lengths()[kind],)
    kb = k + kh
    np.testing.assert_array_equal(
        d.vector("blocks")[:kb], np.concatenate([d.vector("shapedna"), d.vector("hks")])
    )
    assert not np.any(d.vector("blocks")[kb:])


def test_canon_kinds_do_not_depend_on_the_homology_basis() -> None:
    mesh = SurfaceMesh(*shapes.torus(R=1.0, r=0.45, nu=48, nv=24))
    other = SurfaceMesh(*shapes.torus(R=1.0, r=0.4, nu=48, nv=24))
    tc_cuts = homology_basis(mesh, method="tree-cotree", seed=3)
    a, b, c = describe(mesh, CANON), describe(mesh, CANON, cuts=tc_cuts), describe(other, CANON)
    assert a.cut_lengths != b.cut_lengths  # really another basis
    for kind in ("canon_shapedna", "canon_hks", "blocks"):
        x, y, z = (d.vector(kind) for d in (a, b, c))
        assert np.linalg.norm(x - y) < 0.02 * np.linalg.norm(x - z), kind


def test_canon_kinds_see_a_thinner_tube_more_than_plain_shapedna() -> None:
    """Tori r = 0.40 and 0.44 (R = 1): the conductance moves by 12 % (exactly as the conformal
    modulus), and the blocks added to plain Shape-DNA move more than the plain block does."""
    a, b = (
        describe(SurfaceMesh(*shapes.torus(R=1.0, r=r, nu=48, nv=24)), CANON) for r in (0.40, 0.44)
    )
    k = CANON.k
    plain = np.linalg.norm(a.vector("shapedna") - b.vector("shapedna"))
    canon = np.linalg.norm(a.vector("canon_shapedna") - b.vector("canon_shapedna"))
    slots = slice(k, k + CANON.canon_slots)
    cond = a.vector("canon_shapedna")[slots][0] / b.vector("canon_shapedna")[slots][0]
    exact = ((0.40 / np.sqrt(1 - 0.40**2)) / (0.44 / np.sqrt(1 - 0.44**2))) ** 2
    assert cond == pytest.approx(exact, rel=0.01)
    extra = np.sqrt(canon**2 - plain**2)  # the conductance and twisted-spectra blocks
    assert extra > plain


def test_a_thin_strap_keeps_the_canon_kinds_near_the_shape_without_it() -> None:
    """Continuity across a change of topology: an ellipsoid and the same ellipsoid with a thin
    strap glued on (genus 1, conductance ~0.03) stay closer in canon_shapedna than two
    ellipsoids of slightly different axes, while the families of ext_shapedna jump."""

    def ellipsoid(a: float, c: float):
        return shapes.implicit_surface(
            lambda x, y, z: (x / a) ** 2 + y**2 + (z / c) ** 2 - 1, [[-2, -2, -2], [2, 2, 2]], 28
        )

    base = ellipsoid(1.3, 0.8)
    strapped = SurfaceMesh(*shapes.add_strap(*base, seed=1))
    assert strapped.genus == 1
    cfg = replace(CANON, ext_kinds=True)
    a, s, b = (
        describe(m, cfg)
        for m in (SurfaceMesh(*base), strapped, SurfaceMesh(*ellipsoid(1.25, 0.85)))
    )
    k = CANON.k
    assert 0 < s.vector("canon_shapedna")[k] < 0.05 * CANON.canon_lattice_weight

    def dist(x, y, kind):
        return float(np.linalg.norm(x.vector(kind) - y.vector(kind)))

    assert dist(a, s, "canon_shapedna") < 0.5 * dist(a, b, "canon_shapedna")
    assert dist(a, s, "ext_shapedna") > dist(a, b, "ext_shapedna")


def test_the_conductance_of_a_torus_with_a_sliver_face_is_still_exact() -> None:
    """One face squashed almost flat (its apex 1e-5 of its height from the opposite edge) makes
    the pencil's trace-sized shift far larger than the low spectrum; the harmonic potentials
    are solved exactly (one node pinned), so the conductance stays r / sqrt(R^2 - r^2)."""
    v, f = shapes.torus(R=1.0, r=0.3, nu=48, nv=20)
    v = v.copy()
    a, b, c = f[0]
    mid = 0.5 * (v[a] + v[b])
    v[c] = mid + 1e-5 * (v[c] - mid)
    mesh = SurfaceMesh(v, f)
    norms, _ = lattice_minima(harmonic_gram(BundleOperator(mesh, homology_basis(mesh))))
    assert norms[0] == pytest.approx(0.3 / np.sqrt(1 - 0.3**2), rel=0.01)
