"""Synthetic triangle meshes built in code, and small mesh transformations for tests.

One module per family: :mod:`.parametric` (grid surfaces, icosphere, projections),
:mod:`.planar` (disks with holes), :mod:`.implicit` (level sets of scalar fields),
:mod:`.transforms` (rigid motions, permutations, subdivision, deformations) and :mod:`.surgery`
(a thin strap glued on: one extra handle). The geometry that
production code uses lives outside this package and is re-exported here:
:func:`~solver.level_sets.marching_tetrahedra` and :func:`~solver.level_sets.kuhn_tets`
(:mod:`solver.level_sets`), :func:`~solver.thicken.thicken_loop` and its helpers
(:mod:`solver.thicken`). Nothing outside tests, benchmarks and doctests imports this package.

Every shape function returns ``(vertices, faces)``:

* ``vertices`` : (n, 3) float64 (``flat_torus_r4``: (n, 4)),
* ``faces`` : (m, 3) int64, counter-clockwise seen from outside (outward normals for closed
  surfaces in R^3, normals pointing to +z for planar shapes), consistently oriented, manifold,
  every vertex referenced, no zero-area face.

Parametric shapes (:func:`torus`, :func:`flat_torus_r4`, :func:`cylinder`, :func:`uv_sphere`)
count grid segments, :func:`sphere` counts refinements, the planar shapes count edge lengths per
radius; doubling a count halves the edge length. Implicit surfaces (:func:`implicit_surface`,
:func:`genus_surface`) come from marching tetrahedra on a grid followed by smoothing on the exact
level set. :func:`subdivide` with a ``*_projection`` map refines a mesh onto the exact surface for
convergence studies.

>>> v, f = torus(nu=16, nv=8)
>>> v.shape, f.shape
((128, 3), (256, 3))
"""

from __future__ import annotations

from ..level_sets import kuhn_tets, marching_tetrahedra
from ..thicken import distance_along_edges, thicken_loop, vertex_normals
from .implicit import ScalarField, genus_surface, implicit_surface
from .parametric import (
    Diagonal,
    cylinder,
    cylinder_projection,
    flat_torus_r4,
    flat_torus_r4_projection,
    sphere,
    sphere_projection,
    torus,
    torus_projection,
    two_components,
    uv_sphere,
)
from .planar import disk, disk_with_holes, pair_of_pants
from .surgery import add_strap
from .transforms import deform, permute, rigid_motion, subdivide

__all__ = [
    "Diagonal",
    "add_strap",
    "ScalarField",
    "cylinder",
    "cylinder_projection",
    "deform",
    "disk",
    "disk_with_holes",
    "distance_along_edges",
    "flat_torus_r4",
    "flat_torus_r4_projection",
    "genus_surface",
    "implicit_surface",
    "kuhn_tets",
    "marching_tetrahedra",
    "pair_of_pants",
    "permute",
    "rigid_motion",
    "sphere",
    "sphere_projection",
    "subdivide",
    "thicken_loop",
    "torus",
    "torus_projection",
    "two_components",
    "uv_sphere",
    "vertex_normals",
]
