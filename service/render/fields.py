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
    Zeros,
    characteristic_cycles,
    homology_basis,
    isolated_zeros,
    phase_grid,
    spectrum,
)

#: Largest number of generators for which characteristic cycles are computed over HTTP
#: (2^n - 1 eigensolves).
MAX_NODAL_CUTS = 6

#: A phase within this many radians of a multiple of 2π counts as trivial (zero modes).
TRIVIAL_PHASE = 1e-3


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
    z = live_zeros(mesh, x, isolated_zeros(mesh, x, cuts, b))
    components = cut_components(mesh, cuts)
    field = vertex_field(
        index,
        b,
        float(s.eigenvalues[index]),
        x,
        zeros=zeros_dict(z),
        cuts=[
            {"vertices": list(c.vertices), "closed": c.closed, "component": int(k)}
            for c, k in zip(cuts, components, strict=True)
        ],
    )
    field["n_components"] = int(mesh.n_components)
    field["zero_modes"] = zero_mode_count(mesh.n_components, components, b)
    return field


def live_zeros(mesh: SurfaceMesh, values: np.ndarray, zeros: Zeros) -> Zeros:
    """``zeros`` without those on components where ``values`` vanish to rounding (below
    :data:`service.retrieval.plots.OFF_MODULUS` of its largest modulus): an eigenfunction that
    lives on one component is ~1e-17 with a random phase on the others, whose "zeros" are
    noise."""
    from service.retrieval.plots import OFF_MODULUS

    if mesh.n_components == 1 or zeros.n_zeros == 0:
        return zeros
    modulus = np.abs(np.asarray(values))
    largest = np.zeros(mesh.n_components)
    np.maximum.at(largest, mesh.vertex_component, modulus)
    live = largest > OFF_MODULUS * float(modulus.max())
    keep = live[mesh.face_component[zeros.faces]]
    return Zeros(
        faces=zeros.faces[keep],
        points=zeros.points[keep],
        barycentric=zeros.barycentric[keep],
        indices=zeros.indices[keep],
    )


def cut_components(mesh: SurfaceMesh, cuts: Sequence[Cut]) -> np.ndarray:
    """(n_cuts,) int64: the connected component each cut lies on."""
    first = np.array([c.vertices[0] for c in cuts], dtype=np.int64)
    return np.asarray(mesh.vertex_component, dtype=np.int64)[first]


def zero_mode_count(n_components: int, components: Any, phases: Any) -> int:
    """How many eigenvalues of the flat bundle Laplacian (Neumann) vanish at ``phases``.

    The kernel has one dimension per connected component on which the bundle is trivial: a
    component without generators, or one where every generator's phase is a multiple of 2π
    (to :data:`TRIVIAL_PHASE` rad, the precision the page sends). Those modes are constants
    on their components; where several vanish together any mix of them is an eigenvector, so
    none of them is a picture worth drawing.
    """
    comp = np.asarray(components, dtype=np.int64).reshape(-1)
    b = np.asarray(phases, dtype=np.float64).reshape(-1)
    twisted = np.abs(np.angle(np.exp(1j * b))) > TRIVIAL_PHASE
    return int(n_components - np.unique(comp[twisted]).size)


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


def component_submesh(
    mesh: SurfaceMesh, component: int, cuts: Sequence[Cut]
) -> tuple[SurfaceMesh, list[Cut]]:
    """Component ``component`` of ``mesh`` as a mesh of its own, with ``cuts`` (which must lie
    on it) renumbered to its vertices."""
    faces = mesh.faces[mesh.face_component == component]
    used = np.unique(faces)
    renumber = np.full(mesh.n_vertices, -1, dtype=np.int64)
    renumber[used] = np.arange(used.size)
    sub = SurfaceMesh(mesh.vertices[used], renumber[faces])
    return sub, [Cut(tuple(renumber[list(c.vertices)].tolist()), c.closed) for c in cuts]


def _cycle_dict(c: Any, generators: np.ndarray, n_cuts: int, component: int) -> dict[str, Any]:
    """JSON of a :class:`solver.CharacteristicCycle` of one component, its per-generator
    arrays spread over all ``n_cuts`` generators of the mesh (0 on other components)."""

    def spread(values: Any) -> list[Any]:
        out = np.zeros(n_cuts, dtype=np.asarray(values).dtype)
        out[generators] = values
        return out.tolist()

    return {
        "component": component,
        "phases": spread(c.phases),
        "homology_class": spread(c.homology_class),
        "parity": spread(c.parity),
        "eigenvalue": float(c.eigenvalue),
        "length": float(c.length),
        "curves": [{"points": _rounded(cv.points), "closed": cv.closed} for cv in c.curves],
    }


def nodal(mesh: SurfaceMesh, cuts: Sequence[Cut]) -> dict[str, Any]:
    """Characteristic cycles (paper §4.5) of every component that has homology generators:
    for every real bundle of the component (phases 0 or pi), the zero set of its first
    eigenfunction; one cycle per generator, shortest first within a component, components
    largest first.

    A component with more than :data:`MAX_NODAL_CUTS` generators is listed in
    ``components`` without cycles (``skipped`` says why); when that is the only component with
    generators, it is an error instead (``ValueError``, a 422).
    """
    cuts = list(cuts)
    where = cut_components(mesh, cuts) if cuts else np.zeros(0, dtype=np.int64)
    areas = np.bincount(mesh.face_component, weights=mesh.face_areas, minlength=mesh.n_components)
    with_cuts = sorted(set(where.tolist()), key=lambda k: (-areas[k], k))
    if len(with_cuts) == 1 and len(cuts) > MAX_NODAL_CUTS:
        raise ValueError(
            f"the mesh has {len(cuts)} homology generators; characteristic cycles "
            f"are computed here for at most {MAX_NODAL_CUTS} "
            f"(2^{len(cuts)} - 1 eigensolves)"
        )
    cycles: list[dict[str, Any]] = []
    components: list[dict[str, Any]] = []
    for k in with_cuts:
        generators = np.flatnonzero(where == k)
        entry: dict[str, Any] = {
            "component": int(k),
            "n_vertices": int(np.count_nonzero(mesh.vertex_component == k)),
            "area": float(areas[k]),
            "generators": generators.tolist(),
            "skipped": None,
        }
        components.append(entry)
        if generators.size > MAX_NODAL_CUTS:
            entry["skipped"] = (
                f"{generators.size} homology generators; characteristic cycles are computed "
                f"here for at most {MAX_NODAL_CUTS} per component"
            )
            continue
        if mesh.n_components == 1:
            sub, sub_cuts = mesh, cuts
        else:
            sub, sub_cuts = component_submesh(mesh, int(k), [cuts[j] for j in generators])
        cycles += [
            _cycle_dict(c, generators, len(cuts), int(k))
            for c in characteristic_cycles(sub, sub_cuts)
        ]
    return {
        "n_generators": len(cuts),
        "n_components": int(mesh.n_components),
        "components": components,
        "cycles": cycles,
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
