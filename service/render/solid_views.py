"""Pictures and fields of a tetrahedral solid, drawn on its boundary surface.

The eigenfunctions are those of the solid's bundle Laplacian with phases across the generator
surfaces of H_2(M, dM) (one per cocycle of :attr:`solver.solid.TetMesh.cocycles`); the pictures
show their values on the boundary. Isolated zeros and characteristic cycles are surface notions
and are refused for solids.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from service.render import fields, images
from solver import DescriptorConfig, PhasePlan
from solver.solid import TetMesh, solid_spectrum


def _json(value: Any) -> bytes:
    return json.dumps(value, separators=(",", ":"), allow_nan=False).encode()


def solid_sweep(mesh: TetMesh, config: DescriptorConfig, steps: int, k: int) -> dict[str, Any]:
    """Families plan over the cocycles at ``steps`` phases, first ``k`` eigenvalues per row."""
    n_cuts = int(mesh.b1)
    plan = PhasePlan("families", steps=steps, generators=min(config.generators, n_cuts))
    grid, fams = plan.grid(n_cuts)
    cocycles = mesh.cocycles if n_cuts else None
    eig = np.array(
        [
            solid_spectrum(
                mesh, k, cocycles, row if n_cuts else (), boundary=config.boundary, seed=config.seed
            ).eigenvalues
            for row in grid
        ]
    )
    topo = mesh.topology()
    return {
        "phases": grid.tolist(),
        "eigenvalues": eig.tolist(),
        "families": [
            {"generator": f.generator, "rows": list(f.rows), "betas": list(f.betas)} for f in fams
        ],
        "topology": {
            "genus": topo["b1"],
            "n_components": topo["n_components"],
            "n_vertices": topo["n_vertices"],
        },
    }


def solid_zero_modes(mesh: TetMesh, phases: np.ndarray) -> int:
    """Vanishing eigenvalues of the solid's Neumann bundle Laplacian at ``phases``: one per
    component on which no cocycle with a non-trivial phase is supported."""
    if not mesh.b1:
        return int(mesh.n_components)
    edge_component = np.asarray(mesh.vertex_component)[mesh.edges[:, 0]]
    twisted = np.abs(np.angle(np.exp(1j * np.asarray(phases, dtype=np.float64)))) > (
        fields.TRIVIAL_PHASE
    )
    support = np.asarray(mesh.cocycles)[twisted] != 0
    touched = np.unique(edge_component[support.any(axis=0)])
    return int(mesh.n_components - touched.size)


def render_solid(mesh: TetMesh, config: DescriptorConfig, request: Any) -> bytes:
    """The answer to a :class:`service.render.tasks.RenderRequest` for a solid."""
    surface = mesh.boundary_surface
    what = request.what
    if what in ("zeros", "nodal"):
        raise ValueError(f"{what} are computed for surfaces; this mesh is a tetrahedral solid")
    if what == "spectrum.png":
        from service.retrieval.plots import spectrum_png

        sweep = solid_sweep(mesh, config, request.steps, request.k)
        return spectrum_png(
            sweep, title=f"solid, spectral flow, {request.steps} phases per generator of H_2(M, ∂M)"
        )
    if surface is None:
        raise ValueError("this solid has no boundary surface to draw")
    if what == "geometry":
        return _json(fields.geometry("solid", surface.vertices, surface.faces))
    if what == "thumbnail.png":
        return images.thumbnail_png(surface.vertices, surface.faces, request.size)
    n_cuts = int(mesh.b1)
    b = fields.full_phases(request.phases, n_cuts)
    s = solid_spectrum(
        mesh,
        request.index + 1,
        mesh.cocycles if n_cuts else None,
        b if n_cuts else (),
        boundary=config.boundary,
        vectors=True,
        seed=config.seed,
    )
    assert s.eigenvectors is not None
    x = s.eigenvectors[mesh.boundary_vertices, request.index]
    field = fields.vertex_field(
        request.index, b, float(s.eigenvalues[request.index]), x, zeros=fields.no_zeros(), cuts=[]
    )
    field["n_components"] = int(mesh.n_components)
    field["zero_modes"] = solid_zero_modes(mesh, b) if config.boundary == "neumann" else 0
    if what == "eigenfunction":
        return _json(field)
    phase_text = ", ".join(f"{v:.2f}" for v in b) or "none"
    return images.eigenfunction_png(
        surface.vertices,
        surface.faces,
        x,
        zero_points=np.zeros((0, 3)),
        zero_indices=[],
        cuts=[],
        closed=[],
        size=request.size,
        title=(
            f"solid eigenfunction {request.index} on the boundary, "
            f"λ = {field['eigenvalue']:.4g}\nphases ({phase_text})"
        ),
    )
