"""Eigenfunctions, isolated zeros, characteristic cycles and phase sweeps of one surface, as
JSON-ready dicts (the numerics of the picture endpoints).

The generators are those of the descriptors (``homology_basis`` under the server's descriptor
config, shortest first), so phase j here is phase j of the stored spectrum.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from service.render import images
from solver import (
    Cut,
    DescriptorConfig,
    PhasePlan,
    SurfaceMesh,
    characteristic_cycles,
    homology_basis,
    isolated_zeros,
    phase_grid,
    spectrum,
)

#: Largest number of generators for which characteristic cycles are computed over HTTP
#: (2^n - 1 eigensolves).
MAX_NODAL_CUTS = 6


def canonical_cuts(mesh: SurfaceMesh, config: DescriptorConfig) -> list[Cut]:
    """The homology generators in the descriptors' order (shortest first, ties by vertices)."""
    cuts = homology_basis(mesh, method=config.homology, seed=config.seed)
    return [
        c
        for _, _, c in sorted(((c.length(mesh), c.vertices, c) for c in cuts), key=lambda t: t[:2])
    ]


def full_phases(phases: Sequence[float], n_cuts: int) -> np.ndarray:
    """One phase per generator: ``phases`` padded with zeros; more than ``n_cuts`` is an error."""
    b = np.asarray(list(phases), dtype=np.float64).reshape(-1)
    if b.size > n_cuts:
        raise ValueError(
            f"got {b.size} phases but the mesh has {n_cuts} homology generator(s); "
            f"pass at most {n_cuts}"
        )
    return np.concatenate([b, np.zeros(n_cuts - b.size)])


def _rounded(a: np.ndarray, digits: int = 6) -> list[Any]:
    return np.round(np.asarray(a, dtype=np.float64), digits).tolist()


def eigenfunction(
    mesh: SurfaceMesh, cuts: Sequence[Cut], phases: Sequence[float], index: int
) -> dict[str, Any]:
    """Eigenfunction ``index`` (0-based, ascending eigenvalue) of the bundle Laplacian (P1,
    Neumann) at ``phases``: values per vertex (real, imaginary, modulus, phase), its isolated
    zeros with their indices, and the cuts as vertex paths."""
    b = full_phases(phases, len(cuts))
    s = spectrum(mesh, index + 1, cuts, b, vectors=True)
    assert s.eigenvectors is not None
    x = s.eigenvectors[: mesh.n_vertices, index]
    z = isolated_zeros(mesh, x, cuts, b)
    return vertex_field(
        index,
        b,
        float(s.eigenvalues[index]),
        x,
        zeros=zeros_dict(z),
        cuts=[{"vertices": list(c.vertices), "closed": c.closed} for c in cuts],
    )


def vertex_field(
    index: int,
    phases: np.ndarray,
    eigenvalue: float,
    values: np.ndarray,
    *,
    zeros: dict[str, Any],
    cuts: list[dict[str, Any]],
) -> dict[str, Any]:
    """The JSON of eigenfunction ``index`` with ``values`` (n,) complex at its vertices: real
    and imaginary parts, modulus and phase per vertex (6 decimals), with its zeros and cuts."""
    x = np.asarray(values)
    return {
        "index": int(index),
        "phases": np.asarray(phases, dtype=np.float64).tolist(),
        "eigenvalue": float(eigenvalue),
        "n_vertices": int(x.size),
        "real": _rounded(x.real),
        "imag": _rounded(x.imag),
        "modulus": _rounded(np.abs(x)),
        "phase": _rounded(np.angle(x)),
        "zeros": zeros,
        "cuts": cuts,
    }


def no_zeros() -> dict[str, Any]:
    """The zeros JSON of a field that has none (a solid's)."""
    return {"points": [], "faces": [], "indices": [], "index_sum": 0, "n_zeros": 0}


def geometry(kind: str, vertices: np.ndarray, faces: np.ndarray) -> dict[str, Any]:
    """Flat vertex (display coordinates, 6 decimals) and face arrays for a 3D view of a
    ``kind`` (``"surface"`` or ``"solid"``, whose boundary ``vertices``/``faces`` are given)."""
    v = images.display_vertices(vertices)
    return {
        "kind": kind,
        "n_vertices": int(len(vertices)),
        "n_faces": int(len(faces)),
        "vertices": np.round(v, 6).ravel().tolist(),
        "faces": np.asarray(faces).ravel().tolist(),
    }


def zeros_dict(z: Any) -> dict[str, Any]:
    """JSON of a :class:`solver.Zeros`."""
    return {
        "points": _rounded(z.points),
        "faces": z.faces.tolist(),
        "indices": z.indices.tolist(),
        "index_sum": z.index_sum,
        "n_zeros": z.n_zeros,
    }


def nodal(mesh: SurfaceMesh, cuts: Sequence[Cut]) -> dict[str, Any]:
    """Characteristic cycles (paper §4.5): for every real bundle (phases 0 or pi), the zero set
    of its first eigenfunction; one cycle per generator, shortest first."""
    if len(cuts) > MAX_NODAL_CUTS:
        raise ValueError(
            f"the mesh has {len(cuts)} homology generators; characteristic cycles "
            f"are computed here for at most {MAX_NODAL_CUTS} "
            f"(2^{len(cuts)} - 1 eigensolves)"
        )
    cycles = characteristic_cycles(mesh, list(cuts)) if cuts else []
    return {
        "n_generators": len(cuts),
        "cycles": [
            {
                "phases": c.phases.tolist(),
                "homology_class": c.homology_class.tolist(),
                "parity": c.parity.tolist(),
                "eigenvalue": float(c.eigenvalue),
                "length": float(c.length),
                "curves": [{"points": _rounded(cv.points), "closed": cv.closed} for cv in c.curves],
            }
            for c in cycles
        ],
    }


def sweep(
    mesh: SurfaceMesh, cuts: Sequence[Cut], config: DescriptorConfig, steps: int, k: int
) -> dict[str, Any]:
    """The families plan of the descriptors at ``steps`` phases per generator: phases (S, G) and
    the first ``k`` eigenvalues (S, k), in the layout of ``Descriptor.spectrum_json()``."""
    g = min(config.generators, len(cuts))
    plan = PhasePlan("families", steps=steps, generators=g)
    grid = phase_grid(
        mesh, k, list(cuts), plan, order=config.order, boundary=config.boundary, seed=config.seed
    )
    return {
        "phases": grid.phases.tolist(),
        "eigenvalues": grid.eigenvalues.tolist(),
        "families": [
            {"generator": f.generator, "rows": list(f.rows), "betas": list(f.betas)}
            for f in grid.families
        ],
        "topology": mesh.topology(),
    }
