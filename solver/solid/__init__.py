"""Tetrahedral solids: validated meshes, P1 element matrices and flat-bundle spectra (paper §4.6).

One module per step; each imports only the ones before it::

    elements (P1 tet matrices, volumes) -> complex (TetComplex: validated combinatorics and
    geometry) -> cohomology (cocycle bases, generator surfaces) -> mesh (TetMesh: a complex
    that caches its cohomology) -> spectrum (SolidOperator, solid_spectrum) and zero_sets
    (zero_surface); grids (Kuhn-split boxes, voxels, solid tori) stand apart.

On a solid M the phases sit on generators of H_2(M, dM) (surfaces whose boundary lies in dM)
instead of on cut paths. Discretely a flat bundle is an integer 1-cocycle ``w`` on the edges
(closed: its signed sum around every triangle is 0) together with a phase ``beta``: the P1 bundle
matrices are ``A_ab = exp(i beta w_ab) K_ab`` and ``B_ab = exp(i beta w_ab) M_ab``, with ``w_ab`` the
value on the edge directed a -> b (``w_ba = -w_ab``). This is exactly the corner-phase construction of
the surface pipeline: inside one tetrahedron ``w`` is a difference of a local potential, so
``p_a conj(p_b)`` only depends on the edge. Cocycles that differ by a coboundary (an integer vertex
function's differences) give unitarily equivalent matrices and the same spectrum; integer bases of
H^1(M; Z) come from :func:`solver.solid.cocycle_basis`.

Conventions: ``tets`` may be given with either orientation; :attr:`TetMesh.oriented_tets` reorders
them consistently (positively in R^3), and the boundary surface is oriented outward in R^3. Volumes
and element matrices use edge vectors only through inner products, so an intrinsically flat solid
embedded in R^4 (see :func:`periodic_slab_r4`) is a valid input.

Error codes follow :class:`solver.mesh.MeshError`: ``"empty_mesh"``, ``"invalid_mesh"`` (malformed
arrays, unreferenced vertices, non-orientable solids), ``"non_manifold"`` (a triangle in three or
more tetrahedra, duplicate tetrahedra, a vertex whose star is not a ball or half-ball) and
``"degenerate_faces"`` (a tetrahedron repeating a vertex or of zero volume).
"""

from __future__ import annotations

from ..level_sets import LOCAL_EDGES
from .cohomology import (
    check_cocycles,
    coboundary,
    cocycle_basis,
    generator_surface,
    integer_kernel,
)
from .complex import OUTWARD_FACES, TetComplex
from .elements import VOLUME_REL, p1_tet_element_matrices
from .grids import box, flat_torus3_r6, kuhn_grid, periodic_slab_r4, solid_torus, voxel_solid
from .mesh import TetMesh
from .spectrum import DEFAULT_BLOCK_SIZE, SolidOperator, solid_spectrum
from .zero_sets import zero_surface

__all__ = [
    "DEFAULT_BLOCK_SIZE",
    "LOCAL_EDGES",
    "OUTWARD_FACES",
    "VOLUME_REL",
    "SolidOperator",
    "TetComplex",
    "TetMesh",
    "box",
    "check_cocycles",
    "coboundary",
    "cocycle_basis",
    "flat_torus3_r6",
    "generator_surface",
    "integer_kernel",
    "kuhn_grid",
    "p1_tet_element_matrices",
    "periodic_slab_r4",
    "solid_spectrum",
    "solid_torus",
    "voxel_solid",
    "zero_surface",
]
