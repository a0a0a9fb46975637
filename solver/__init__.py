"""phasedna numerical core: spectra of flat complex line bundle Laplacians on triangle meshes.

Arrays in, arrays out; numpy and scipy only. The pipeline, one module per step::

    SurfaceMesh (mesh) -> homology_basis (homology) -> corner phases (connection)
    -> A(beta), B(beta) (fem, discretize) -> eigenpairs (eigen, spectrum, phase_grid)
    -> descriptors (descriptors)

>>> import numpy as np, solver
>>> from solver import shapes
>>> mesh = solver.SurfaceMesh(*shapes.torus(nu=48, nv=16))
>>> cuts = solver.homology_basis(mesh)
>>> len(cuts), mesh.genus
(2, 1)
>>> s = solver.spectrum(mesh, 5, cuts=cuts, phases=[np.pi, 0.0])
>>> bool(s.eigenvalues[0] > 0)
True
"""

from __future__ import annotations

from .cuts import Cut
from .descriptors import (
    DESCRIPTOR_VERSION,
    Descriptor,
    DescriptorConfig,
    describe,
    descriptor_distance,
)
from .discretize import BundleOperator
from .eigen import (
    EigenNoConvergence,
    EigenResult,
    Factor,
    eigenpairs,
    factorize,
    shift_invert_eigsh,
)
from .homology import homology_basis, homology_classes, homology_rank, z2_homology_classes
from .mesh import MeshError, SurfaceMesh
from .nodal import CharacteristicCycle, ZeroSet, characteristic_cycles, zero_set
from .phase_grid import Family, PhaseGrid, PhasePlan, phase_grid
from .spectrum import Spectrum, TooFewNodesError, spectrum
from .tolerances import tol
from .zeros import Zeros, isolated_zeros

__all__ = [
    "DESCRIPTOR_VERSION",
    "BundleOperator",
    "CharacteristicCycle",
    "Cut",
    "Descriptor",
    "DescriptorConfig",
    "EigenNoConvergence",
    "EigenResult",
    "Factor",
    "Family",
    "MeshError",
    "PhaseGrid",
    "PhasePlan",
    "Spectrum",
    "TooFewNodesError",
    "SurfaceMesh",
    "ZeroSet",
    "Zeros",
    "characteristic_cycles",
    "describe",
    "eigenpairs",
    "descriptor_distance",
    "factorize",
    "homology_basis",
    "homology_classes",
    "homology_rank",
    "isolated_zeros",
    "phase_grid",
    "shift_invert_eigsh",
    "spectrum",
    "tol",
    "z2_homology_classes",
    "zero_set",
]
