"""Shape-DNA and HKS descriptors of a tetrahedral solid over a phase grid (paper §5).

The phases sit on a basis of H^1(M; Z) (:attr:`solver.solid.TetMesh.cocycles`), dual to the
generator surfaces of H_2(M, dM): a section picks up ``e^{i beta_k}`` across surface k. The
layout of the vectors is that of :func:`solver.descriptors.describe` (same kinds, same lengths
under one config), so solids and surfaces share the stored tables; eigenvalues are scaled by
``volume^(2/3)`` (Weyl's law in three dimensions) instead of the area.

>>> from solver.solid import TetMesh, solid_torus
>>> mesh = TetMesh(*solid_torus(cells=(10, 3, 2)))
>>> d = describe_solid(mesh, DescriptorConfig(k=4, ext_kinds=True))
>>> d.vector("ext_shapedna").shape == (4 * (1 + 2 * 2),), len(d.families)
(True, 1)
"""

from __future__ import annotations

import numpy as np

from .blocks import handle_feature
from .characters import cheap_count, cheap_twists, conductance_features, lattice_minima
from .descriptors import (
    Descriptor,
    DescriptorConfig,
    canon_vectors,
    ext_vectors,
    flat_section_counts,
    grid_point_features,
    packed_descriptor,
    si_hks_features,
)
from .phase_grid import PhasePlan
from .refine import refine_tetrahedra
from .solid import TetMesh, solid_spectrum

__all__ = ["describe_solid", "refine_solid", "solid_zero_modes"]


#: Phase of the finite differences that give the harmonic-form lattice of a solid.
GRAM_STEP = 0.05


def solid_gram(mesh: TetMesh, scale: float, boundary: str = "neumann", seed: int = 0) -> np.ndarray:
    """(b1, b1) dimensionless Gram matrix Q of the harmonic 1-forms dual to the cocycles:
    ``lambda_0(theta) * scale ~ theta^T Q theta`` near the trivial character (scale = volume^(2/3)),
    from the lowest lifted eigenvalue at theta = h e_i and h (e_i + e_j), h = GRAM_STEP (relative
    error O(h^2)). The solid counterpart of :func:`solver.characters.harmonic_gram`."""
    n = int(mesh.b1)
    if n == 0:
        return np.zeros((0, 0))
    cocycles = mesh.cocycles
    h = GRAM_STEP

    def lam0(theta: np.ndarray) -> float:
        z = int(solid_zero_modes(mesh, theta[None, :])[0])
        sp = solid_spectrum(mesh, z + 1, cocycles, theta, boundary=boundary, seed=seed)
        return float(sp.eigenvalues[z]) * scale

    eye = np.eye(n)
    diag = np.array([lam0(h * eye[i]) for i in range(n)])  # one solve per cocycle
    Q = np.diag(diag)
    for i in range(n):  # and one per pair of cocycles
        for j in range(i + 1, n):
            Q[i, j] = Q[j, i] = 0.5 * (lam0(h * (eye[i] + eye[j])) - diag[i] - diag[j])
    return Q / (h * h)


def _solid_canon(
    mesh: TetMesh, cfg: DescriptorConfig, scale: float, shapedna: np.ndarray, hks: np.ndarray
) -> dict[str, np.ndarray]:
    """canon_shapedna / canon_hks of a solid: as for surfaces, with the lattice of
    :func:`solid_gram` and the twisted spectra of :func:`solver.solid.solid_spectrum`."""
    kb = cfg.canon_band_count
    slots = np.zeros(cfg.canon_slots)
    handles = np.zeros(1)
    lam = np.zeros((1, kb))
    if mesh.b1:
        norms, M = lattice_minima(solid_gram(mesh, scale, cfg.boundary, cfg.seed))
        keep = cheap_count(len(norms), 0)  # H^1 of a solid has no pairing
        slots = conductance_features(norms, cfg.canon_slots, keep)
        handles = handle_feature(norms, keep)
        twists = cheap_twists(norms, M, cfg.canon_twists, keep)
        rows = [np.zeros(int(mesh.b1))] + [np.mod(np.pi * t, 2.0 * np.pi) for t in twists]
        lam = (
            np.array(
                [
                    solid_spectrum(
                        mesh, kb, mesh.cocycles, row, boundary=cfg.boundary, seed=cfg.seed
                    ).eigenvalues[:kb]
                    for row in rows
                ]
            )
            * scale
        )
    return canon_vectors(cfg, shapedna, hks, slots, lam, handles)


def solid_zero_modes(mesh: TetMesh, phases: np.ndarray) -> np.ndarray:
    """(S,) number of zero eigenvalues per phase row (Neumann): the components on which every
    cocycle phase is trivial."""
    cocycles = np.asarray(mesh.cocycles)
    edge_comp = mesh.vertex_component[mesh.edges[:, 0]]
    comp_of = np.array([edge_comp[np.flatnonzero(c)[0]] for c in cocycles], dtype=np.int64)
    return flat_section_counts(comp_of, mesh.n_components, phases)


def refine_solid(mesh: TetMesh, min_vertices: int, max_edge: float) -> TetMesh:
    """``mesh`` subdivided to the resolution of :func:`solver.refine.refine_tetrahedra` (the
    mesh itself when it is already there)."""
    if not (min_vertices or max_edge):
        return mesh
    v, t, levels = refine_tetrahedra(
        mesh.vertices, mesh.tets, min_vertices=min_vertices, max_edge=max_edge
    )
    return TetMesh(v, t) if levels else mesh


def describe_solid(mesh: TetMesh, config: DescriptorConfig | None = None) -> Descriptor:
    """Every descriptor kind of the solid ``mesh`` under ``config`` (P1 elements).

    The families plan sweeps the phase on each of the first G cocycles with the others 0; the
    lattice plan takes every {0, pi/m ...} character as for surfaces. ``torus_points`` is not
    available for solids.
    """
    cfg = config or DescriptorConfig()
    if cfg.torus_points:
        raise ValueError(
            "the torus descriptor kinds are computed for surfaces only; use a "
            "descriptor config with torus_points=0 for solids"
        )
    if cfg.order != 1:
        raise ValueError(f"solids use P1 elements; the config asks for order {cfg.order}")
    mesh = refine_solid(mesh, cfg.refine_min_vertices, cfg.refine_max_edge)
    n_cuts = int(mesh.b1)
    if cfg.plan == "families":
        n_fam = min(cfg.generators, n_cuts)
        plan = PhasePlan("families", steps=cfg.steps, generators=n_fam)
    else:
        plan = cfg.phase_plan
    grid, fams = plan.grid(n_cuts)
    if not cfg.needs_grid:  # only the phase-0 row: the kinds without ext_* need no grid
        grid, fams = grid[:1], []
    volume = float(mesh.volume)
    scale = volume ** (2.0 / 3.0) if cfg.normalisation == "area" else 1.0
    k_raw = cfg.k + mesh.n_components
    node_w = np.bincount(
        mesh.tets.ravel(), weights=np.repeat(mesh.tet_volumes / 4.0, 4), minlength=mesh.n_vertices
    )
    zeros = solid_zero_modes(mesh, grid) if n_cuts else np.full(grid.shape[0], mesh.n_components)
    cocycles = mesh.cocycles if n_cuts else None
    vals = np.zeros((grid.shape[0], k_raw))
    bounds = np.zeros_like(vals)
    paths, spectra, hks = [], [], []
    first_vecs = None
    for s, row in enumerate(grid):  # one eigensolve per phase vector
        sp = solid_spectrum(
            mesh,
            k_raw,
            cocycles,
            row if n_cuts else (),
            boundary=cfg.boundary,
            vectors=True,
            seed=cfg.seed,
        )
        assert sp.eigenvectors is not None
        vals[s], bounds[s] = sp.eigenvalues, sp.residuals
        paths.append(sp.solve_path)
        point_spectrum, point_hks = grid_point_features(
            cfg, vals[s : s + 1], [sp.eigenvectors], zeros[s : s + 1], node_w, volume, scale, scale
        )
        spectra.append(point_spectrum[0])
        hks.append(point_hks[0])
        if s == 0:
            first_vecs = sp.eigenvectors
    spectra_a, hks_a = np.array(spectra), np.array(hks)
    vectors: dict[str, np.ndarray] = {"shapedna": spectra_a[0], "hks": hks_a[0]}
    if cfg.ext_kinds:
        vectors.update(ext_vectors(cfg, spectra_a, hks_a, [f.rows[1:] for f in fams]))
    vectors.update(_solid_canon(mesh, cfg, scale, vectors["shapedna"], vectors["hks"]))
    if cfg.si_hks:
        assert first_vecs is not None
        sel = slice(0, int(zeros[0]) + cfg.k)
        vectors["si_hks"] = si_hks_features(vals[0, sel], first_vecs[:, sel], node_w, cfg)
    return packed_descriptor(cfg, vectors, mesh.topology(), grid, vals, bounds, fams, [], paths)
