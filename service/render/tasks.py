"""What the isolated child computes for the picture endpoints: mesh bytes in, bytes out.

:func:`render` is a module-level function of plain arguments, so a
:class:`service.jobs.child.ChildPool` can run it in a killable child process with a timeout; the
answer (PNG or JSON bytes) is what the API caches and sends.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import numpy as np

# Imported here so that the forkserver of the child pool preloads them (each render is a
# fork, not an import of matplotlib and the solver).
from service.ingest import parse_upload
from service.render import fields, images

#: What can be rendered, and its media type.
MEDIA_TYPES = {
    "geometry": "application/json",
    "eigenfunction": "application/json",
    "eigenfunction.png": "image/png",
    "zeros": "application/json",
    "nodal": "application/json",
    "spectrum.png": "image/png",
    "thumbnail.png": "image/png",
}


@dataclass(frozen=True)
class RenderRequest:
    """One picture or field of a mesh.

    Parameters
    ----------
    what : str
        A key of :data:`MEDIA_TYPES`.
    index : int
        Eigenfunction index, 0-based (eigenfunction, zeros).
    phases : tuple of float
        Phase per generator in radians, missing ones 0 (eigenfunction, zeros).
    size : int
        Picture width in pixels (PNGs).
    steps : int
        Phases per generator of a spectrum sweep, 0 and pi included.
    k : int
        Eigenvalues per phase of a spectrum sweep.
    """

    what: str
    index: int = 0
    phases: tuple[float, ...] = ()
    size: int = 640
    steps: int = 0
    k: int = 0

    def __post_init__(self) -> None:
        if self.what not in MEDIA_TYPES:
            raise ValueError(f"unknown render {self.what!r}; one of {sorted(MEDIA_TYPES)}")

    def key(self) -> tuple[Any, ...]:
        """The request part of a cache key."""
        return (self.what, self.index, self.phases, self.size, self.steps, self.k)


def _json(value: Any) -> bytes:
    return json.dumps(value, separators=(",", ":"), allow_nan=False).encode()


def render(
    data: bytes,
    filename: str,
    config_json: str,
    request: RenderRequest,
    max_vertices: int | None = None,
    max_faces: int | None = None,
) -> bytes:
    """Parse the stored mesh bytes and compute ``request`` (PNG or JSON bytes) on the mesh the
    descriptors are computed on: refined to the config's minimum resolution
    (:mod:`solver.refine`), so a coarse mesh shows the eigenfunctions its descriptor has."""
    from service.settings import load_config
    from solver.refine import refine_mesh
    from solver.solid import TetMesh
    from solver.solid_descriptors import refine_solid

    loaded = parse_upload(data, filename, max_vertices=max_vertices, max_faces=max_faces)
    cfg = load_config(config_json)
    if isinstance(loaded.mesh, TetMesh):
        from service.render import solid_views

        solid = refine_solid(loaded.mesh, cfg.refine_min_vertices, cfg.refine_max_edge)
        return solid_views.render_solid(solid, cfg, request)
    mesh, _ = refine_mesh(loaded.mesh, cfg.refine_min_vertices, cfg.refine_max_edge)
    what = request.what
    if what == "geometry":
        return _json(fields.geometry("surface", mesh.vertices, mesh.faces))
    if what == "thumbnail.png":
        return images.thumbnail_png(mesh.vertices, mesh.faces, request.size)
    cuts = fields.canonical_cuts(mesh, cfg)
    if what == "nodal":
        return _json(fields.nodal(mesh, cuts))
    if what == "spectrum.png":
        from service.retrieval.plots import spectrum_png

        sweep = fields.sweep(mesh, cuts, cfg, request.steps, request.k)
        return spectrum_png(sweep, title=f"spectral flow, {request.steps} phases per generator")
    field = fields.eigenfunction(mesh, cuts, request.phases, request.index)
    if what == "zeros":
        return _json(
            {
                "index": field["index"],
                "phases": field["phases"],
                "eigenvalue": field["eigenvalue"],
                **field["zeros"],
            }
        )
    if what == "eigenfunction":
        return _json(field)
    values = np.asarray(field["real"]) + 1j * np.asarray(field["imag"])
    phase_text = ", ".join(f"{b:.2f}" for b in field["phases"]) or "none"
    return images.eigenfunction_png(
        mesh.vertices,
        mesh.faces,
        values,
        zero_points=field["zeros"]["points"],
        zero_indices=field["zeros"]["indices"],
        cuts=[c["vertices"] for c in field["cuts"]],
        closed=[c["closed"] for c in field["cuts"]],
        title=(
            f"eigenfunction {request.index}, λ = {field['eigenvalue']:.4g}, phases "
            f"({phase_text})\n{field['zeros']['n_zeros']} isolated zeros, index sum "
            f"{field['zeros']['index_sum']}"
        ),
        size=request.size,
    )
