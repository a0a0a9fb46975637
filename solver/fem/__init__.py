"""Finite-element assembly of (bundle) Laplacians on triangle meshes.

Element matrices are computed from edge vectors only (through dot products), so a surface in any
ambient dimension d >= 2 is handled and a rigid motion or an isometric embedding into a higher
dimension leaves them unchanged.

Bundle matrices follow the paper (§3.2): on element T the basis function of local node a is
multiplied by a unit corner phase p_a^T, so

    A_ij = sum_T sum_{a,b: n_T(a)=i, n_T(b)=j} p_a^T conj(p_b^T) K_T[a, b],

and likewise B with the mass matrices M_T. Both are Hermitian and B is positive definite. The
sparsity pattern depends only on the elements, never on the phases, so an :class:`Assembler`
computes it once and every matrix it makes shares ``indptr`` / ``indices`` (sorted). Only elements
touching a cut see a phase; :meth:`Assembler.split` and :class:`FourierExpansion` exploit that so that
A(beta) for many phase vectors costs O(#cut elements) each.

One module per piece: :mod:`.elements` (element matrices, nodes), :mod:`.pattern` (shared CSR
patterns, restriction), :mod:`.assembly` (:class:`Assembler`) and :mod:`.expansions` (split and
Fourier-expanded matrices, projections).

Local node order: P1 ``[v0, v1, v2]``; P2 ``[v0, v1, v2, e01, e12, e20]`` where edge node ``3 + j``
sits on the edge joining local vertices ``j`` and ``(j + 1) % 3``.
"""

from __future__ import annotations

from .assembly import Assembler
from .elements import (
    boundary_nodes,
    dirichlet_keep,
    element_nodes,
    p1_element_matrices,
    p2_element_matrices,
)
from .expansions import FourierExpansion, SplitMatrix, project_fourier
from .pattern import Restriction, SparsityPattern

__all__ = [
    "Assembler",
    "FourierExpansion",
    "Restriction",
    "SparsityPattern",
    "SplitMatrix",
    "boundary_nodes",
    "dirichlet_keep",
    "element_nodes",
    "p1_element_matrices",
    "p2_element_matrices",
    "project_fourier",
]
