"""Tests for solver.eigenpairs: the fallback ladder keeps every solvable pencil solvable."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from solver import SurfaceMesh, eigenpairs, shapes
from solver.discretize import BundleOperator
from solver.eigen import EigenNoConvergence, shift_invert_eigsh
from solver.tolerances import tol


@pytest.fixture(scope="module")
def torus_pencil():
    m = SurfaceMesh(*shapes.torus(R=1.0, r=0.35, nu=96, nv=48))
    A, B = BundleOperator(m, []).matrices(np.zeros(0))
    return A, B


@pytest.fixture(scope="module")
def small_pencil():
    m = SurfaceMesh(*shapes.torus(R=1.0, r=0.4, nu=48, nv=32))  # n > DENSE_MAX_AUTO
    A, B = BundleOperator(m, []).matrices(np.zeros(0))
    w = sla.eigh(A.toarray(), B.toarray(), eigvals_only=True, subset_by_index=(0, 20))
    return A, B, w


def test_a_warm_start_from_converged_vectors_breaks_lanczos_but_not_eigenpairs(torus_pencil):
    """The regression of the phase grid: a second, tighter solve started from the block of the
    first solve's eigenvectors (an invariant subspace, so the Krylov space breaks down)."""
    A, B = torus_pencil
    k = 31
    first = shift_invert_eigsh(A, B, k, tol=1e-8)
    with pytest.raises(EigenNoConvergence):
        shift_invert_eigsh(A, B, k, tol=1e-9, v0=first.vectors)
    res = eigenpairs(A, B, k, tol=1e-9, v0=first.vectors)
    assert res.converged and res.path == "lanczos>cold-start"
    assert np.all(res.residuals <= 1e-9)
    np.testing.assert_allclose(res.values[1:], first.values[1:], rtol=1e-7)


def test_a_plain_success_takes_one_step(small_pencil):
    A, B, w = small_pencil
    res = eigenpairs(A, B, 12, tol=tol.eig_residual)
    assert res.converged and res.path in ("lanczos", "dense")
    np.testing.assert_allclose(res.values[1:], w[1:12], rtol=1e-8)


def test_an_unreachable_tolerance_keeps_the_best_pairs_at_their_achieved_residuals(small_pencil):
    A, B, w = small_pencil
    with pytest.raises(EigenNoConvergence):
        shift_invert_eigsh(A, B, 12, tol=1e-17, method="lanczos")
    res = eigenpairs(A, B, 12, tol=1e-17)
    # at the rounding floor: no wider basis; a better conditioned shift, then the best is kept
    assert not res.converged and res.path == "lanczos>shift>kept"
    # the pairs kept are good ones, at the rounding level, and say so
    assert np.all(res.residuals > 1e-17) and np.all(res.residuals < 1e-10)
    np.testing.assert_allclose(res.values[1:], w[1:12], rtol=1e-9)
    gram = res.vectors.conj().T @ (B @ res.vectors)
    assert np.abs(gram - np.eye(12)).max() < 1e-8


def test_no_usable_pair_raises_with_every_step_and_what_to_do(small_pencil):
    A, B, _ = small_pencil
    with pytest.raises(EigenNoConvergence) as info:
        eigenpairs(A, B, 12, tol=1e-17, usable=1e-30)
    msg = str(info.value)
    for step in ("lanczos:", "shift:", "superlu:", "dense:"):
        assert step in msg
    assert "remesh" in msg and "fewer eigenpairs" in msg
    assert info.value.best is not None  # the best attempt is still handed out


def test_bad_arguments_are_not_masked_by_the_ladder(small_pencil):
    A, B, _ = small_pencil
    with pytest.raises(ValueError, match="tol"):
        eigenpairs(A, B, 5, tol=2.0)
