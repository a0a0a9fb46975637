"""The describe pipeline of a surface: refine, rank the generators, solve the spectra the
configured kinds need, and turn them into the kind vectors of a :class:`Descriptor`."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..blocks import handle_feature
from ..characters import (
    band_features,
    canonical_points,
    cheap_count,
    cheap_twists,
    conductance_features,
    harmonic_gram,
    heat_features,
    lattice_minima,
)
from ..cuts import Cut
from ..discretize import BundleOperator
from ..homology import homology_basis
from ..mesh import SurfaceMesh
from ..phase_grid import PhaseGrid, PhasePlan, ShiftedFactor, phase_grid, phase_zero
from ..profiling import stage
from ..refine import refine_mesh
from .archive import Descriptor, packed_descriptor
from .config import DescriptorConfig
from .features import (
    canon_vectors,
    ext_vectors,
    flat_section_counts,
    grid_point_features,
    si_hks_features,
)
from .twists import twisted_eigenvalues

#: Cuts whose length is within this fraction of the G-th shortest one are swept too.
TIE_MARGIN = 0.1
#: At most this many such extra phase families.
MAX_TIED_EXTRA = 2
#: Extra phase-0 eigenpairs solved for when no grid is computed: the (k+1)-th Ritz value is the
#: neighbour that the certified error bound of the k-th eigenvalue needs.
PHASE_ZERO_BUFFER = 1


@dataclass(frozen=True, eq=False)
class PhaseZero:
    """What the canon and torus kinds start from: the (refined) mesh, every generator (shortest
    first), the config, the eigenvalue scale (area or 1), the plain ``shapedna`` / ``hks``
    vectors, the phase-0 eigenvalues (k_raw,) and eigenvectors on all nodes (n_nodes, k_raw)
    (zero modes included), the operator over exactly ``cuts`` and, when the phase-0 spectrum was
    solved alone, its shifted factorisation."""

    mesh: SurfaceMesh
    cuts: list[Cut]
    cfg: DescriptorConfig
    scale: float
    shapedna: np.ndarray
    hks: np.ndarray
    eigenvalues: np.ndarray
    eigenvectors: np.ndarray | None
    operator: BundleOperator
    factor: ShiftedFactor | None


@dataclass(frozen=True, eq=False)
class GridFeatures:
    """Per grid point (S rows): the number of zero modes ``zeros`` (S,), the vertex values of the
    eigenvectors ``vertex_vectors`` (S, n_vertices, k_raw), the lumped vertex areas ``node_w``
    (n_vertices,), and the Shape-DNA (S, k) and HKS (S, h) vectors."""

    zeros: np.ndarray
    vertex_vectors: np.ndarray
    node_w: np.ndarray
    spectra: np.ndarray
    hks: np.ndarray


def _family_count(lengths: Sequence[float], g: int) -> int:
    """How many of the cuts (lengths ascending) get a phase family: the G shortest plus those
    tied with the G-th in length (within TIE_MARGIN, at most MAX_TIED_EXTRA more), since which
    of several nearly equally long loops comes G-th depends on remeshing and noise."""
    if len(lengths) <= g or g == 0:
        return min(len(lengths), g)
    limit = lengths[g - 1] * (1.0 + TIE_MARGIN)
    n = g
    while n < min(len(lengths), g + MAX_TIED_EXTRA) and lengths[n] <= limit:
        n += 1
    return n


def _torus_kinds(base: PhaseZero) -> dict[str, np.ndarray]:
    """torus_shapedna and torus_hks (see the module docs): spectra at ``cfg.torus_points``
    characters on all generators, certified to ``cfg.torus_tol`` by the reduced-basis grid
    (reusing the phase-0 factorisation when there is one). The extra blocks are the band
    statistics and averaged heat trace minus their values at the trivial character, weighted by
    ``cfg.torus_weight``."""
    mesh, cuts, cfg, scale = base.mesh, base.cuts, base.cfg, base.scale
    kb = cfg.torus_bands  # bands 0 .. kb - 1, band 0 the lifted zero mode
    lam_0 = np.asarray(base.eigenvalues)[None, :kb]
    lam = lam_0  # the one-point torus of a shape without generators: the phase-0 spectrum
    if cuts:
        # the trivial character first: a real anchor of the reduced basis (phase-0 factor)
        pts = np.vstack(
            [
                np.zeros(len(cuts)),
                canonical_points(harmonic_gram(base.operator, base.factor), cfg.torus_points),
            ]
        )
        plan = PhasePlan("explicit", phases=tuple(map(tuple, pts)))
        grid = phase_grid(
            mesh,
            kb + mesh.n_components - 1,
            cuts,
            plan,
            order=cfg.order,
            boundary=cfg.boundary,
            seed=cfg.seed,
            tol=cfg.torus_tol,
            operator=base.operator,
            base_factor=base.factor,
        )
        lam = grid.eigenvalues[1:, :kb]
    w = cfg.torus_weight
    # relative to the trivial character: what the bundles add to plain Shape-DNA / HKS (zero for
    # genus 0, and tending to zero as a handle pinches off)
    bands = band_features(lam, scale, kb) - band_features(lam_0, scale, kb)
    heat = heat_features(lam * scale, cfg.hks_times) - heat_features(lam_0 * scale, cfg.hks_times)
    return {
        "torus_shapedna": np.concatenate([base.shapedna, w * bands]),
        "torus_hks": np.concatenate([base.hks, w * heat]),
    }


def _canon_kinds(base: PhaseZero) -> dict[str, np.ndarray]:
    """canon_shapedna, canon_hks and blocks (see the module docs) from the lattice of harmonic
    1-forms over every generator; the phase-0 eigenvectors are the start block of the twisted
    solves.

    The twisted characters move the phase on many generators at once, so a reduced basis from
    phase 0 rarely certifies them: each is one direct certified solve, real (phases 0 or pi)."""
    mesh, cuts, cfg, scale, op = base.mesh, base.cuts, base.cfg, base.scale, base.operator
    kb = cfg.canon_band_count
    slots = np.zeros(cfg.canon_slots)
    handles = np.zeros(1)
    lam = np.asarray(base.eigenvalues, dtype=np.float64)[None, :kb] * scale
    if cuts:
        with stage("harmonic gram"):
            norms, M = lattice_minima(harmonic_gram(op, base.factor))
        keep = cheap_count(len(cuts), mesh.genus)
        slots = conductance_features(norms, cfg.canon_slots, keep)
        handles = handle_feature(norms, keep)
        twists = cheap_twists(norms, M, cfg.canon_twists, keep)
        if twists.size:
            pts = np.mod(np.pi * twists, 2.0 * np.pi)
            vecs0 = base.eigenvectors
            start = None if vecs0 is None else vecs0[op.free, :kb].real
            with stage("twists"):
                lam_t = twisted_eigenvalues(
                    mesh, cuts, op, pts, kb, start=start, shifted=base.factor, seed=cfg.seed
                )
            lam = np.vstack([lam, lam_t * scale])
    return canon_vectors(cfg, base.shapedna, base.hks, slots, lam, handles)


def _ranked_generators(
    mesh: SurfaceMesh, cfg: DescriptorConfig, cuts: Sequence[Cut] | None
) -> tuple[list[Cut], list[float]]:
    """The homology generators (``cuts``, else the config's basis of ``mesh``) in canonical
    order, shortest first and ties by vertex list, with their lengths."""
    if cuts is None:
        with stage("homology"):
            cuts = homology_basis(mesh, method=cfg.homology, seed=cfg.seed)
    with stage("cuts"):
        ranked = sorted(((c.length(mesh), c.vertices, c) for c in cuts), key=lambda t: t[:2])
    return [t[2] for t in ranked], [t[0] for t in ranked]


def _solved_spectra(
    mesh: SurfaceMesh,
    cfg: DescriptorConfig,
    cuts: list[Cut],
    lengths: list[float],
    op_all: BundleOperator,
    k_raw: int,
) -> tuple[PhaseGrid, list[Cut], list[float], ShiftedFactor | None]:
    """The spectra the kinds read, with the generators they sweep and their lengths: the phase
    grid of the config's plan (the ext kinds; families plan: the families of
    :func:`_family_count`), else the phase-0 spectrum alone and its shifted factorisation."""
    if not cfg.needs_grid:
        with stage("phase-0 spectrum"):
            # one pair beyond the wanted ones bounds the gap of the last (certification);
            # the buffer of a grid anchor only serves the reduced basis
            grid, factor = phase_zero(
                op_all, k_raw, vectors=True, seed=cfg.seed, buffer=PHASE_ZERO_BUFFER
            )
        return grid, cuts, lengths, factor
    plan, swept, swept_lengths, op = cfg.phase_plan, cuts, lengths, op_all
    if cfg.plan == "families":
        n_fam = _family_count(lengths, cfg.generators)
        swept, swept_lengths = cuts[:n_fam], lengths[:n_fam]
        plan = PhasePlan("families", steps=cfg.steps, generators=n_fam)
    if len(swept) != len(cuts):
        with stage("operator assembly"):
            op = BundleOperator(mesh, swept, order=cfg.order, boundary=cfg.boundary)
    with stage("phase grid"):
        grid = phase_grid(
            mesh,
            k_raw,
            swept,
            plan,
            order=cfg.order,
            boundary=cfg.boundary,
            vectors=True,
            seed=cfg.seed,
            operator=op,
        )
    return grid, swept, swept_lengths, None


def _grid_features(
    mesh: SurfaceMesh, cfg: DescriptorConfig, grid: PhaseGrid, swept: Sequence[Cut]
) -> GridFeatures:
    """Shape-DNA and HKS of every grid point (zero modes dropped: the components whose swept
    cut phases are all trivial, none under Dirichlet conditions)."""
    if cfg.boundary == "dirichlet":
        zeros = np.zeros(grid.n_points, dtype=np.int64)
    else:
        comp_of_cut = np.array(
            [mesh.vertex_component[c.vertices[0]] for c in swept], dtype=np.int64
        )
        zeros = flat_section_counts(comp_of_cut, mesh.n_components, grid.phases)
    nv = mesh.n_vertices
    assert grid.eigenvectors is not None
    vecs = grid.eigenvectors[:, :nv, :]  # vertex values (P2 edge nodes are not needed here)
    node_w = np.bincount(
        mesh.faces.ravel(), weights=np.repeat(mesh.face_areas / 3.0, 3), minlength=nv
    )
    area = mesh.area
    scale = area if cfg.normalisation == "area" else 1.0
    spectra, hks = grid_point_features(
        cfg, grid.eigenvalues, vecs, zeros, node_w, area, scale, area
    )
    return GridFeatures(zeros, vecs, node_w, spectra, hks)


def _kind_vectors(base: PhaseZero, grid: PhaseGrid, feats: GridFeatures) -> dict[str, np.ndarray]:
    """Every configured kind's vector, in the order of :attr:`DescriptorConfig.kinds`."""
    cfg = base.cfg
    vectors: dict[str, np.ndarray] = {"shapedna": base.shapedna, "hks": base.hks}
    if cfg.ext_kinds:
        rows = [fam.rows[1:] for fam in grid.families]
        vectors.update(ext_vectors(cfg, feats.spectra, feats.hks, rows))
    vectors.update(_canon_kinds(base))
    if cfg.torus_points:
        with stage("torus grid"):
            vectors.update(_torus_kinds(base))
    if cfg.si_hks:
        with stage("si_hks"):
            sel = slice(0, int(feats.zeros[0]) + cfg.k)
            vectors["si_hks"] = si_hks_features(
                grid.eigenvalues[0, sel], feats.vertex_vectors[0][:, sel], feats.node_w, cfg
            )
    return vectors


def describe(
    mesh: SurfaceMesh, config: DescriptorConfig | None = None, cuts: Sequence[Cut] | None = None
) -> Descriptor:
    """Compute every descriptor kind of ``mesh`` under ``config`` (:attr:`DescriptorConfig.kinds`).

    Parameters
    ----------
    mesh : SurfaceMesh
    config : DescriptorConfig, optional (default: ``DescriptorConfig()``)
    cuts : sequence of Cut, optional
        Homology generators to use (default: ``homology_basis(mesh, config.homology)``). They are
        put in canonical shortest-first order, so passing the same cuts in another order changes
        nothing.

    Notes
    -----
    Only what the configured kinds need is computed: without ``ext_kinds`` no phase grid, only
    the phase-0 spectrum (:func:`solver.phase_grid.phase_zero`), whose factorisation of
    ``A_0 - sigma B_0`` is reused by the harmonic Gram (the preconditioner of its potentials,
    :func:`solver.characters.harmonic_gram`), the twisted bundles (each factored as an update
    of it, :mod:`solver.descriptors.twists`) and the torus grid. The stages are timed under
    :func:`solver.profiling.profiling`.
    """
    cfg = config or DescriptorConfig()
    mesh, given = refine_mesh(mesh, cfg.refine_min_vertices, cfg.refine_max_edge, cuts)
    all_cuts, lengths = _ranked_generators(mesh, cfg, given)
    k_raw = cfg.k + mesh.n_components  # extra eigenpairs cover the dropped zero modes
    with stage("operator assembly"):
        op_all = BundleOperator(mesh, all_cuts, order=cfg.order, boundary=cfg.boundary)
    grid, swept, swept_lengths, factor = _solved_spectra(
        mesh, cfg, all_cuts, lengths, op_all, k_raw
    )
    with stage("hks"):
        feats = _grid_features(mesh, cfg, grid, swept)
    base = PhaseZero(
        mesh=mesh,
        cuts=all_cuts,
        cfg=cfg,
        scale=mesh.area if cfg.normalisation == "area" else 1.0,
        shapedna=feats.spectra[0],
        hks=feats.hks[0],
        eigenvalues=grid.eigenvalues[0],
        eigenvectors=None if grid.eigenvectors is None else grid.eigenvectors[0],
        operator=op_all,
        factor=factor,
    )
    vectors = _kind_vectors(base, grid, feats)
    with stage("packing"):
        return packed_descriptor(
            cfg,
            vectors,
            mesh.topology(),
            grid.phases,
            grid.eigenvalues,
            grid.error_bounds,
            grid.families,
            swept_lengths,
            grid.solve_paths,
        )
