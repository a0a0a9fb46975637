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

import importlib
from typing import TYPE_CHECKING, Any

# Public name -> submodule. Loaded on first use, so ``import solver.mesh`` stays light.
_EXPORTS = {
    "Cut": "cuts",
    "DESCRIPTOR_VERSION": "descriptors",
    "Descriptor": "descriptors",
    "DescriptorConfig": "descriptors",
    "describe": "descriptors",
    "descriptor_distance": "descriptors",
    "BundleOperator": "discretize",
    "EigenNoConvergence": "eigen",
    "homology_basis": "homology",
    "MeshError": "mesh",
    "SurfaceMesh": "mesh",
    "Family": "phase_grid",
    "PhaseGrid": "phase_grid",
    "PhasePlan": "phase_grid",
    "phase_grid": "phase_grid",
    "Spectrum": "spectrum",
    "spectrum": "spectrum",
    "tol": "tolerances",
}

__all__ = [
    "BundleOperator",
    "Cut",
    "DESCRIPTOR_VERSION",
    "Descriptor",
    "DescriptorConfig",
    "EigenNoConvergence",
    "Family",
    "MeshError",
    "PhaseGrid",
    "PhasePlan",
    "Spectrum",
    "SurfaceMesh",
    "describe",
    "descriptor_distance",
    "homology_basis",
    "phase_grid",
    "spectrum",
    "tol",
]


def __getattr__(name: str) -> Any:
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module 'solver' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{mod}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))


if TYPE_CHECKING:  # pragma: no cover
    from .cuts import Cut
    from .descriptors import (
        DESCRIPTOR_VERSION,
        Descriptor,
        DescriptorConfig,
        describe,
        descriptor_distance,
    )
    from .discretize import BundleOperator
    from .eigen import EigenNoConvergence
    from .homology import homology_basis
    from .mesh import MeshError, SurfaceMesh
    from .phase_grid import Family, PhaseGrid, PhasePlan, phase_grid
    from .spectrum import Spectrum, spectrum
    from .tolerances import tol
