"""The phase-0 spectrum alone, solved exactly as the phase-0 anchor of :func:`phase_grid`.

A descriptor whose kinds need no grid (plain and canonical Shape-DNA / HKS) needs the phase-0
eigenpairs and, for the harmonic Gram and the twisted bundles, the factorisation of
``A_0 - sigma B_0``: :func:`phase_zero` returns both, so the factorisation is made once. The
eigenpairs are those of the grid's phase-0 row (same pair count with its buffer, seed, shift
and factor, the same certification), so a descriptor has the same plain vectors whether or not
a grid is computed beside them.
"""

from __future__ import annotations

import numpy as np

from ..discretize import BundleOperator
from ..spectrum import check_k
from .plan import PhaseGrid
from .sweep import (
    GRID_TOL,
    ShiftedFactor,
    anchor_size,
    certified_solve,
    grid_result,
    on_one_blas_thread,
    phase_zero_factor,
)


@on_one_blas_thread
def phase_zero(
    op: BundleOperator,
    k: int,
    *,
    vectors: bool = False,
    seed: int = 0,
    tol: float = GRID_TOL,
    buffer: int | None = None,
    base_factor: ShiftedFactor | None = None,
) -> tuple[PhaseGrid, ShiftedFactor]:
    """The k smallest eigenpairs of the trivial bundle as a one-row :class:`PhaseGrid`, and the
    factorisation of ``A_0 - sigma B_0`` it was solved with.

    Parameters
    ----------
    op : BundleOperator
        Any cuts: at phase 0 they change nothing.
    k : int
        Eigenpairs kept (zero modes included); k + buffer are solved for, as at a grid anchor.
    vectors : bool
        Keep the eigenvectors (rotated to the reference node, all nodes).
    seed, tol, buffer
        As in :func:`phase_grid`.
    base_factor : ShiftedFactor, optional
        A factorisation to reuse; made here otherwise.
    """
    k = check_k(k, op.n_free)
    zero = np.zeros(op.n_cuts)
    A0, B0 = op.matrices(zero)
    if base_factor is None:
        base_factor = phase_zero_factor(A0, B0)
    kk = anchor_size(k, op.n_free, buffer)
    res, rel, bnd = certified_solve(
        op,
        zero,
        k,
        kk,
        tol=tol,
        seed=seed,
        abs_a0=abs(A0).tocsr(),
        factor=base_factor.factor,
        sigma=base_factor.sigma,
    )
    vecs = None
    if vectors:
        vecs = np.zeros((1, op.n_free, k), dtype=np.complex128)
        vecs[0] = res.vectors[:, :k]
    grid = grid_result(
        zero[None, :],
        res.values[None, :k],
        vecs,
        bnd[None, :],
        rel[None, :k],
        np.ones(1, dtype=bool),
        [],
        op,
        paths=[res.path],
    )
    return grid, base_factor
