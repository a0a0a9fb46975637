"""Extended Shape-DNA and Heat Kernel Signatures over a phase grid (paper §4.3).

:func:`describe` turns a mesh into a :class:`Descriptor`: named fixed-length float32 vectors, one
per kind, the same length for every mesh under one :class:`DescriptorConfig` whatever its topology.

Kinds
-----
``shapedna``
    Phase-0 eigenvalues, scale-normalised and Weyl-weighted: ``lambda_i * area / (4 pi i)``,
    i = 1 .. k, which is ~1 for every i by Weyl's law, so all entries weigh alike in the Euclidean
    distance. The zero eigenvalues of the flat sections (one per connected component whose
    holonomy is trivial: every component at phase 0 under Neumann conditions) carry no shape
    information and are dropped: the vector holds the first k *positive* eigenvalues.
``ext_shapedna``
    The same normalised spectrum at every grid point of the plan, concatenated. Families plan:
    the phase-0 block, then G blocks of (steps - 1) spectra, one per family. The families swept
    are the G shortest cuts plus up to MAX_TIED_EXTRA more whose length is within TIE_MARGIN of
    the G-th (a near-tie in length must not decide which handle is probed); they are ordered by
    their own spectrum (ascending normalised eigenvalue sum at beta = pi), not by cut length, and
    the first G are kept, so cut order and near-equal lengths cannot swap blocks between
    near-identical shapes. Missing generators (fewer than G cuts) count as families with the
    phase-0 spectrum, which is what a phase across a cut that does not exist gives. Lattice plan: per-eigenvalue order statistics
    (min, quartiles, max) over all characters, a basis-independent summary.
``hks``
    Global heat kernel features at phase 0 at dimensionless times ``t = tau * area``: the
    normalised heat trace ``sum_i exp(-lambda_i t)`` and area-weighted quantiles of the
    normalised HKS ``h(x, t) = area * sum_i exp(-lambda_i t) |phi_i(x)|^2 / sum_i exp(-lambda_i t)``
    (area-mean 1). Uses |phi|, so it is gauge and cut invariant.
``ext_hks``
    The same features at every grid point (families ordered and padded as in ext_shapedna;
    lattice: order statistics over characters).
``canon_shapedna``
    Plain Shape-DNA, then two blocks that are functions of the shape alone, not of a choice of
    homology generators (:mod:`solver.characters`): the *conductances* of the handles -- the
    Q-norms of the LLL-reduced basis of the lattice of harmonic 1-forms (Q: lambda_0(theta) ~
    theta^T Q theta / area near the trivial bundle; for a tube about circumference / length,
    scale and isometry invariant), the cheap ones (one per handle -- around its tube or
    through it, whichever is cheaper -- and every arc between boundaries), squared,
    largest first, ``canon_slots`` of them, zero-padded -- and the lowest ``canon_bands``
    eigenvalues of the bundles twisted by pi (real) along the ``canon_twists`` cheapest reduced
    directions (each the twist across one handle), minus their phase-0 values, Weyl-weighted as
    Shape-DNA. A thin handle is the cheapest twist and changes
    its conductance first, which is what a thickness change moves most. Genus 0: both blocks are
    zero, so a genus-0 collection ranks exactly as with ``shapedna``; as a handle pinches off its
    conductance and its twisted spectra tend to the padding (continuity across a change of
    topology). Weights ``canon_lattice_weight`` / ``canon_twist_weight``.
``canon_hks``
    Plain ``hks``, the conductance block, then per twisted bundle the heat trace minus the
    phase-0 heat trace (Weyl-normalised as in :func:`solver.characters.heat_features`).
``blocks``
    Plain ``shapedna``, plain ``hks``, the conductance and twisted-spectra blocks of
    ``canon_shapedna`` (unweighted) and the handle count (:func:`solver.blocks.handle_feature`):
    the default kind, searched under its collection's
    calibration (:mod:`service.retrieval.calibration`: each block divided by its mean pairwise
    distance over the collection, floored), so that no fixed weight decides which block counts.
    Genus 0: the last two blocks are zero.
``torus_shapedna`` (optional, ``config.torus_points > 0``)
    Basis-independent: the spectra at ``torus_points`` characters spread evenly over the whole
    character torus (phases on every generator at once; a Kronecker sequence in the LLL-reduced
    coordinates of the lattice of harmonic 1-forms, so the sample set does not depend on the
    basis the generators come in; :mod:`solver.characters`), summarised per
    band by the mean and quantiles over the characters (band j counts from the bottom, zero mode
    included) minus their values at the trivial character, after the plain Shape-DNA block.
    Genus 0 (a one-point torus): the block is zero, so a genus-0 collection ranks exactly as
    with ``shapedna``; as a handle pinches off the bundle spectra tend to the phase-0 one and
    the block to zero.
``torus_hks`` (optional, as ``torus_shapedna``)
    Plain ``hks``, then the heat trace averaged over the characters of ``torus_shapedna`` minus
    the phase-0 heat trace.
``si_hks`` (optional, ``config.si_hks``)
    Scale-invariant HKS (Bronstein & Kokkinos 2010) at phase 0: per vertex, log HKS sampled at
    t = 2^tau (zero modes included), differentiated in tau, modulus of the DFT (the first
    ``si_frequencies`` non-constant bins), aggregated by area-weighted mean and quantiles.
    Needs no area normalisation: scaling the shape only shifts tau.

Every kind is a concatenation of named blocks (:mod:`solver.blocks`, :attr:`Descriptor.blocks`).
Distances: :func:`descriptor_distance` is the Euclidean distance of two vectors of one kind; the
weighting is built into the vectors, except for the calibrated kinds, which the service searches
under a collection's calibration.
"""

from __future__ import annotations

import hashlib
import io
import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, cast

import numpy as np

from .blocks import Block, all_blocks, handle_feature
from .characters import (
    BAND_QUANTILES,
    band_features,
    canonical_points,
    cheap_count,
    cheap_twists,
    conductance_features,
    harmonic_gram,
    heat_features,
    lattice_minima,
)
from .cuts import Cut
from .discretize import BundleOperator
from .homology import homology_basis
from .mesh import SurfaceMesh
from .phase_grid import PhasePlan, ShiftedFactor, phase_grid, phase_zero
from .profiling import stage
from .refine import refine_mesh

DESCRIPTOR_VERSION = "2"
#: Cuts whose length is within this fraction of the G-th shortest one are swept too.
TIE_MARGIN = 0.1
#: At most this many such extra phase families.
MAX_TIED_EXTRA = 2
CANON_KINDS = ("canon_shapedna", "canon_hks")
#: The per-generator phase-grid kinds, computed only with ``DescriptorConfig(ext_kinds=True)``.
EXT_KINDS = ("ext_shapedna", "ext_hks")
BASE_KINDS = ("shapedna", "hks") + CANON_KINDS + ("blocks",)
TORUS_KINDS = ("torus_shapedna", "torus_hks")
LATTICE_STATS = (0.0, 0.25, 0.5, 0.75, 1.0)
#: Extra phase-0 eigenpairs solved for when no grid is computed: the (k+1)-th Ritz value is the
#: neighbour that the certified error bound of the k-th eigenvalue needs.
PHASE_ZERO_BUFFER = 1


@dataclass(frozen=True)
class DescriptorConfig:
    """Everything that determines a descriptor. Immutable, JSON round-trippable, hashed.

    Parameters
    ----------
    k : int
        Eigenvalues per spectrum (positive ones for Shape-DNA).
    plan : {"families", "lattice"}
    steps : int
        Phases per family in [0, pi] including 0 (families plan).
    generators : int
        G: number of phase families (families plan).
    roots : int
        m of the lattice plan.
    order : {1, 2}
        Finite element order.
    boundary : {"neumann", "dirichlet"}
    normalisation : {"area", "none"}
        "area" scales eigenvalues by the surface area (scale invariant); "none" keeps 1/length^2.
    hks_times : tuple of float
        Dimensionless times tau; the heat kernel is evaluated at t = tau * area.
    hks_quantiles : tuple of float
        Area-weighted quantile levels of the normalised HKS.
    si_hks : bool
        Also compute the scale-invariant HKS part.
    homology : {"shortest", "tree-cotree"}
        Generator method.
    seed : int
    ext_kinds : bool
        Also compute the per-generator kinds ``ext_shapedna`` / ``ext_hks`` and the phase grid
        they need (default False: kept for comparison, they cost a grid of G (steps - 1) more
        spectra, several times the rest of a describe on a surface with handles).
    torus_points : int
        Characters sampled on the whole character torus for the kinds ``torus_shapedna`` /
        ``torus_hks`` (0, the default: those kinds are not computed). They cost a reduced-basis
        grid over every generator at once: several times a default describe on genus >= 2.
    torus_bands : int
        Lowest bands summarised per character (band 0 the lifted zero mode).
    torus_weight : float
        Weight of the torus blocks against the plain block.
    torus_tol : float
        Relative eigenvalue tolerance the torus grid is certified to.
    canon_twists : int
        Cheapest twists of the harmonic-form lattice whose bundles (phase pi: real, the most
        twisted) enter ``canon_shapedna`` / ``canon_hks``.
    canon_bands : int
        Lowest bands of each twisted spectrum kept (band 0 the lifted zero mode); at most k + 1
        are used (:attr:`canon_band_count`), the phase-0 spectrum being the reference.
    canon_slots : int
        Handle conductances kept (the largest of the cheap half).
    canon_lattice_weight, canon_twist_weight : float
        Weights of the conductance block and of the twisted-spectra block against the plain one.
    refine_min_vertices : int
        A mesh with fewer vertices is refined by midpoint subdivision (:mod:`solver.refine`, the
        shape kept exactly) until it has at least this many; 0: no minimum.
    refine_max_edge : float
        Likewise until no edge is longer than this fraction of the bounding-box diagonal; 0: no
        maximum. Both 0 switch refinement off (and leave the config JSON as it was before these
        fields existed).
    """

    # Default chosen by the retrieval benchmark (bench/README.md, "Retrieval"): k=20 with the
    # phases 0, pi/2, pi on the two shortest generators (and those tied with the second) is
    # within 0.02 mAP of the best configuration on every set at the lowest cost; one family (G=1)
    # loses on one-handle classes, three lose on real models with many equal holes.
    k: int = 20
    plan: str = "families"
    steps: int = 3
    generators: int = 2
    roots: int = 2
    order: int = 1
    boundary: str = "neumann"
    normalisation: str = "area"
    hks_times: tuple[float, ...] = (0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1)
    hks_quantiles: tuple[float, ...] = (0.05, 0.25, 0.5, 0.75, 0.95)
    si_hks: bool = False
    si_frequencies: int = 8
    homology: str = "shortest"
    seed: int = 0
    ext_kinds: bool = False
    torus_points: int = 0
    torus_bands: int = 10
    torus_weight: float = 1.0
    torus_tol: float = 1e-6
    # Weights chosen by the retrieval benchmark (bench/README.md, "Retrieval"), inside a plateau
    # of width about 2x on both the synthetic and the real-model thickness sets.
    canon_twists: int = 2
    canon_bands: int = 12
    canon_slots: int = 8
    canon_lattice_weight: float = 8.0
    canon_twist_weight: float = 1.0
    # Refinement to a minimum resolution: 1000 vertices put the first 12 eigenvalues of a cube of
    # 12 triangles within 1 % of the converged ones (tests/solver/test_refine.py); every mesh of
    # the shared data with at least 1000 vertices is left as it is.
    refine_min_vertices: int = 1000
    refine_max_edge: float = 0.25

    def __post_init__(self) -> None:
        object.__setattr__(self, "hks_times", tuple(float(t) for t in self.hks_times))
        object.__setattr__(self, "hks_quantiles", tuple(float(q) for q in self.hks_quantiles))
        if self.k < 1:
            raise ValueError(f"k must be >= 1, got {self.k}")
        if self.plan not in ("families", "lattice"):
            raise ValueError(f"plan must be 'families' or 'lattice', got {self.plan!r}")
        if self.normalisation not in ("area", "none"):
            raise ValueError(f"normalisation must be 'area' or 'none', got {self.normalisation!r}")
        if self.homology not in ("shortest", "tree-cotree"):
            raise ValueError(f"homology must be 'shortest' or 'tree-cotree', got {self.homology!r}")
        if not self.hks_times or min(self.hks_times) <= 0:
            raise ValueError("hks_times must be a non-empty tuple of positive dimensionless times")
        if any(not 0.0 <= q <= 1.0 for q in self.hks_quantiles):
            raise ValueError("hks_quantiles must lie in [0, 1]")
        PhasePlan(self.plan, steps=self.steps, generators=self.generators, roots=self.roots)
        if self.torus_points < 0:
            raise ValueError(
                f"torus_points must be >= 0 (0: no torus kinds), got {self.torus_points}"
            )
        if not (self.torus_weight >= 0 and np.isfinite(self.torus_weight)):
            raise ValueError(f"torus_weight must be a finite number >= 0, got {self.torus_weight}")
        if self.torus_bands < 1:
            raise ValueError(f"torus_bands must be >= 1, got {self.torus_bands}")
        if not 0 < self.torus_tol < 1:
            raise ValueError(f"torus_tol must lie in (0, 1), got {self.torus_tol}")
        for name in ("canon_twists", "canon_slots"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.canon_bands < 1:
            raise ValueError(f"canon_bands must be >= 1, got {self.canon_bands}")
        for name in ("canon_lattice_weight", "canon_twist_weight"):
            w = getattr(self, name)
            if not (w >= 0 and np.isfinite(w)):
                raise ValueError(f"{name} must be a finite number >= 0, got {w}")
        if self.refine_min_vertices < 0:
            raise ValueError(f"refine_min_vertices must be >= 0, got {self.refine_min_vertices}")
        if not (0 <= self.refine_max_edge < np.inf):
            raise ValueError(
                f"refine_max_edge must be a finite number >= 0, got {self.refine_max_edge}"
            )

    @property
    def version(self) -> str:
        return DESCRIPTOR_VERSION

    @property
    def kinds(self) -> tuple[str, ...]:
        """The kinds computed under this config: shapedna, [ext_shapedna,] hks, [ext_hks,]
        canon_shapedna, canon_hks, blocks, [torus_shapedna, torus_hks,] [si_hks]."""
        base: tuple[str, ...] = BASE_KINDS
        if self.ext_kinds:
            base = ("shapedna", "ext_shapedna", "hks", "ext_hks") + CANON_KINDS + ("blocks",)
        torus = TORUS_KINDS if self.torus_points else ()
        return base + torus + (("si_hks",) if self.si_hks else ())

    @property
    def needs_grid(self) -> bool:
        """Whether the phase grid of :attr:`phase_plan` is solved (the ext kinds need it)."""
        return self.ext_kinds

    @property
    def canon_band_count(self) -> int:
        """Bands of each twisted spectrum in the canon kinds: canon_bands, at most k + 1."""
        return min(self.canon_bands, self.k + 1)

    @property
    def phase_plan(self) -> PhasePlan:
        return PhasePlan(self.plan, steps=self.steps, generators=self.generators, roots=self.roots)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["hks_times"] = list(self.hks_times)
        d["hks_quantiles"] = list(self.hks_quantiles)
        if not (self.refine_min_vertices or self.refine_max_edge):
            del d["refine_min_vertices"], d["refine_max_edge"]  # the JSON of configs before them
        return d

    def to_json(self) -> str:
        """Canonical JSON (sorted keys) including the version."""
        return json.dumps({"version": self.version, **self.to_dict()}, sort_keys=True)

    @classmethod
    def from_json(cls, text: str | dict[str, Any]) -> DescriptorConfig:
        d = dict(json.loads(text) if isinstance(text, str) else text)
        version = d.pop("version", DESCRIPTOR_VERSION)
        if str(version) != DESCRIPTOR_VERSION:
            raise ValueError(
                f"descriptor config version {version} is not supported (this is version "
                f"{DESCRIPTOR_VERSION})"
            )
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown descriptor config fields: {sorted(unknown)}")
        d.setdefault("refine_min_vertices", 0)  # stored before refinement existed: none
        d.setdefault("refine_max_edge", 0.0)
        return cls(**d)

    @property
    def config_hash(self) -> str:
        """Stable 16-hex-digit hash of the canonical JSON."""
        return hashlib.sha256(self.to_json().encode()).hexdigest()[:16]

    def lengths(self) -> dict[str, int]:
        """Vector length per kind."""
        k, nt, nq = self.k, len(self.hks_times), len(self.hks_quantiles)
        hks = nt * (1 + nq)
        if self.plan == "families":
            rows = 1 + self.generators * (self.steps - 1)
            ext, ext_h = rows * k, rows * hks
        else:
            ext, ext_h = len(LATTICE_STATS) * k, len(LATTICE_STATS) * hks
        out = {"shapedna": k, "hks": hks}
        if self.ext_kinds:
            out = {"shapedna": k, "ext_shapedna": ext, "hks": hks, "ext_hks": ext_h}
        out["canon_shapedna"] = k + self.canon_slots + self.canon_twists * self.canon_band_count
        out["canon_hks"] = hks + self.canon_slots + self.canon_twists * nt
        out["blocks"] = k + hks + self.canon_slots + self.canon_twists * self.canon_band_count + 1
        if self.torus_points:
            out["torus_shapedna"] = k + self.torus_bands * (1 + len(BAND_QUANTILES))
            out["torus_hks"] = hks + nt
        if self.si_hks:
            out["si_hks"] = self.si_frequencies * (1 + nq)
        return out


@dataclass(frozen=True, eq=False)
class Descriptor:
    """Descriptor vectors of one mesh, with the grid spectra they came from.

    Attributes
    ----------
    config : DescriptorConfig
    vectors : dict kind -> (length,) float32
    topology : dict (n_vertices, n_faces, genus, n_boundaries, n_components,
        euler_characteristic, area)
    phases : (S, n_cuts) grid phases in radians (n_cuts = generators actually used)
    eigenvalues : (S, k_raw) raw eigenvalues (1 / length^2, zeros included)
    error_bounds : (S, k_raw) certified relative error bounds
    families : list of dicts {"generator", "rows", "betas"}
    cut_lengths : lengths of the generators used
    solve_paths : per grid point, how it was solved (:attr:`solver.PhaseGrid.solve_paths`)
    """

    config: DescriptorConfig
    vectors: dict[str, np.ndarray]
    topology: dict[str, Any]
    phases: np.ndarray
    eigenvalues: np.ndarray
    error_bounds: np.ndarray
    families: list[dict[str, Any]] = field(default_factory=list)
    cut_lengths: list[float] = field(default_factory=list)
    solve_paths: list[str] = field(default_factory=list)

    @property
    def kinds(self) -> tuple[str, ...]:
        return tuple(self.vectors)

    @property
    def blocks(self) -> dict[str, tuple[Block, ...]]:
        """Named blocks (slice and meaning) of every kind (:func:`solver.blocks.kind_blocks`)."""
        return {k: v for k, v in all_blocks(self.config).items() if k in self.vectors}

    def vector(self, kind: str) -> np.ndarray:
        """The float32 vector of ``kind``; KeyError names the available kinds."""
        try:
            return self.vectors[kind]
        except KeyError:
            raise KeyError(
                f"unknown descriptor kind {kind!r}; available: {', '.join(self.kinds)}"
            ) from None

    def spectrum_json(self) -> dict[str, Any]:
        return {
            "phases": self.phases.tolist(),
            "eigenvalues": self.eigenvalues.tolist(),
            "error_bounds": self.error_bounds.tolist(),
            "families": self.families,
            "cut_lengths": self.cut_lengths,
            "topology": self.topology,
            "solve_paths": self.solve_paths,
            "max_error_bound": float(self.error_bounds.max(initial=0.0)),
        }

    def to_json(self) -> dict[str, Any]:
        return {
            "config": json.loads(self.config.to_json()),
            "config_hash": self.config.config_hash,
            "vectors": {k: v.tolist() for k, v in self.vectors.items()},
            "blocks": {k: [b.to_json() for b in bs] for k, bs in self.blocks.items()},
            **self.spectrum_json(),
        }

    def to_bytes(self) -> bytes:
        buf = io.BytesIO()
        meta = {
            "config": self.config.to_json(),
            "topology": self.topology,
            "families": self.families,
            "cut_lengths": self.cut_lengths,
            "kinds": list(self.kinds),
            "solve_paths": self.solve_paths,
        }
        arrays = {f"v_{k}": v for k, v in self.vectors.items()}
        np.savez_compressed(
            buf,
            meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8),
            phases=self.phases,
            eigenvalues=self.eigenvalues,
            error_bounds=self.error_bounds,
            **cast("dict[str, Any]", arrays),
        )
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> Descriptor:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            meta = json.loads(z["meta"].tobytes().decode())
            return cls(
                config=DescriptorConfig.from_json(meta["config"]),
                vectors={k: z[f"v_{k}"].astype(np.float32) for k in meta["kinds"]},
                topology=meta["topology"],
                phases=z["phases"],
                eigenvalues=z["eigenvalues"],
                error_bounds=z["error_bounds"],
                families=meta["families"],
                cut_lengths=meta["cut_lengths"],
                solve_paths=list(meta.get("solve_paths", [])),
            )


def descriptor_distance(a: Any, b: Any, kind: str | None = None) -> float:
    """Retrieval distance of two descriptors (or two vectors) of one kind: Euclidean.

    ``a`` and ``b`` are :class:`Descriptor` (then ``kind`` is required) or 1-D arrays.
    """
    if isinstance(a, Descriptor) or isinstance(b, Descriptor):
        if kind is None:
            raise ValueError("pass kind= when comparing Descriptor objects")
        a = a.vector(kind) if isinstance(a, Descriptor) else a
        b = b.vector(kind) if isinstance(b, Descriptor) else b
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if x.shape != y.shape:
        raise ValueError(
            f"descriptor vectors have different lengths {x.shape} and {y.shape}; "
            "they come from different configs or kinds"
        )
    return float(np.linalg.norm(x - y))


# --------------------------------------------------------------------------------------------------
# features


def _n_flat_sections(mesh: SurfaceMesh, cuts: Sequence[Cut], phases: np.ndarray, boundary: str):
    """Number of zero eigenvalues: components where every cut phase is trivial (Neumann)."""
    if boundary == "dirichlet":
        return np.zeros(phases.shape[0], dtype=np.int64)
    comp_of_cut = np.array([mesh.vertex_component[c.vertices[0]] for c in cuts], dtype=np.int64)
    trivial = np.isclose(np.cos(phases), 1.0, atol=1e-12)  # (S, n_cuts)
    out = np.zeros(phases.shape[0], dtype=np.int64)
    for c in range(mesh.n_components):  # loops over connected components
        sel = comp_of_cut == c
        out += np.all(trivial[:, sel], axis=1) if sel.any() else 1
    return out


def _normalised(vals: np.ndarray, zeros: int, k: int, scale: float) -> np.ndarray:
    lam = vals[zeros : zeros + k] * scale
    i = np.arange(1, k + 1)
    return lam / (4.0 * np.pi * i)


def _weighted_quantiles(x: np.ndarray, w: np.ndarray, qs: Sequence[float]) -> np.ndarray:
    """Quantiles of the columns of x (n, t) with weights w (n,) -> (len(qs), t)."""
    order = np.argsort(x, axis=0)
    xs = np.take_along_axis(x, order, axis=0)
    cw = np.cumsum(w[order], axis=0)
    cw = (cw - 0.5 * w[order]) / w.sum()
    out = np.empty((len(qs), x.shape[1]))
    for j in range(x.shape[1]):  # loops over the handful of times
        out[:, j] = np.interp(qs, cw[:, j], xs[:, j])
    return out


def _hks_features(vals, vecs, node_w, area, cfg: DescriptorConfig, scale_t: float) -> np.ndarray:
    t = np.asarray(cfg.hks_times) * scale_t
    e = np.exp(-np.outer(vals, t))  # (k, T)
    trace = e.sum(axis=0)
    h = (np.abs(vecs) ** 2) @ e  # (n, T)
    h = h * area / trace[None, :]
    q = _weighted_quantiles(h, node_w, cfg.hks_quantiles)
    return np.concatenate([trace, q.ravel()])


#: log2 of the heat times of the scale-invariant HKS: wide enough that the whole transition of
#: log HKS (flat at both ends for a truncated spectrum with its zero mode) lies inside the window
#: for shapes from 1e-6 to 1e6 in area.
SI_LOG2_TIMES = np.arange(-36.0, 36.0, 0.5)


def _si_hks(vals, vecs, node_w, cfg: DescriptorConfig) -> np.ndarray:
    """Bronstein & Kokkinos: |DFT| of d/dtau log HKS(x, 2^tau); a scale change is a shift in tau,
    which the modulus of the DFT ignores. ``vals``/``vecs`` include the zero modes, so that log HKS
    is flat at large t as well as at small t (truncated spectrum)."""
    t = 2.0**SI_LOG2_TIMES
    e = np.exp(-np.outer(np.maximum(vals, 0.0), t))
    h = (np.abs(vecs) ** 2) @ e
    h = np.log(np.maximum(h, 1e-300))
    d = np.diff(h, axis=1)
    f = np.abs(np.fft.rfft(d, axis=1))[:, 1 : cfg.si_frequencies + 1]
    mean = (node_w[:, None] * f).sum(axis=0) / node_w.sum()
    q = _weighted_quantiles(f, node_w, cfg.hks_quantiles)
    return np.concatenate([mean, q.ravel()])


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


def _torus_kinds(
    mesh: SurfaceMesh,
    cuts: Sequence[Cut],
    cfg: DescriptorConfig,
    scale: float,
    shapedna: np.ndarray,
    hks: np.ndarray,
    lam0: np.ndarray,
    op: BundleOperator | None = None,
    base_factor: ShiftedFactor | None = None,
) -> dict[str, np.ndarray]:
    """torus_shapedna and torus_hks (see the module docs): spectra at ``cfg.torus_points``
    characters on all generators, certified to ``cfg.torus_tol`` by the reduced-basis grid.
    The extra blocks are the band statistics and averaged heat trace minus their values at the
    trivial character, weighted by ``cfg.torus_weight``. ``op``: a prepared operator over
    exactly ``cuts``, if one exists, and ``base_factor`` its phase-0 factorisation."""
    kb = cfg.torus_bands  # bands 0 .. kb - 1, band 0 the lifted zero mode
    lam_0 = np.asarray(lam0)[None, :kb]
    lam = lam_0  # the one-point torus of a shape without generators: the phase-0 spectrum
    if cuts:
        # the trivial character first: a real anchor of the reduced basis (phase-0 factor)
        op = op or BundleOperator(mesh, cuts, order=cfg.order, boundary=cfg.boundary)
        pts = np.vstack(
            [
                np.zeros(len(cuts)),
                canonical_points(harmonic_gram(op), cfg.torus_points),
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
            operator=op,
            base_factor=base_factor,
        )
        lam = grid.eigenvalues[1:, :kb]
    w = cfg.torus_weight
    # relative to the trivial character: what the bundles add to plain Shape-DNA / HKS (zero for
    # genus 0, and tending to zero as a handle pinches off)
    bands = band_features(lam, scale, kb) - band_features(lam_0, scale, kb)
    heat = heat_features(lam * scale, cfg.hks_times) - heat_features(lam_0 * scale, cfg.hks_times)
    return {
        "torus_shapedna": np.concatenate([shapedna, w * bands]),
        "torus_hks": np.concatenate([hks, w * heat]),
    }


def ext_vectors(
    cfg: DescriptorConfig,
    spectra: np.ndarray,
    hks: np.ndarray,
    family_rows: Sequence[Sequence[int]],
) -> dict[str, np.ndarray]:
    """ext_shapedna and ext_hks from the per-grid-point vectors ``spectra`` (S, k) and ``hks``
    (S, h), row 0 at phase 0; ``family_rows``: per family, its rows other than phase 0 (families
    plan; ignored by the lattice plan)."""
    if cfg.plan != "families":
        return {
            "ext_shapedna": np.quantile(spectra, LATTICE_STATS, axis=0).ravel(),
            "ext_hks": np.quantile(hks, LATTICE_STATS, axis=0).ravel(),
        }
    per = cfg.steps - 1
    blocks_s = [spectra[list(rows)] for rows in family_rows]
    blocks_h = [hks[list(rows)] for rows in family_rows]
    for _ in range(cfg.generators - len(family_rows)):  # missing generators: phase 0 repeated
        blocks_s.append(np.repeat(spectra[:1], per, axis=0))
        blocks_h.append(np.repeat(hks[:1], per, axis=0))
    # Families ordered by their own spectrum (normalised eigenvalue sum at beta = pi), not by
    # cut length, and the first G kept: the order of the cuts, and which of several tied
    # cuts came G-th, do not decide which blocks are compared.
    order = sorted(range(len(blocks_s)), key=lambda j: (blocks_s[j][-1].sum(), j))
    keep = order[: cfg.generators]
    return {
        "ext_shapedna": np.concatenate([spectra[0]] + [blocks_s[j].ravel() for j in keep]),
        "ext_hks": np.concatenate([hks[0]] + [blocks_h[j].ravel() for j in keep]),
    }


def canon_vectors(
    cfg: DescriptorConfig,
    shapedna: np.ndarray,
    hks: np.ndarray,
    slots: np.ndarray,
    lam: np.ndarray,
    handles: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """canon_shapedna, canon_hks and blocks from the conductance block ``slots``, the
    scale-free eigenvalues ``lam`` (1 + t, >= canon_bands): row 0 the trivial character, then
    the t twisted bundles (phase pi along the cheapest twists), and the handle count block
    ``handles`` (:func:`solver.blocks.handle_feature`; None: no handle)."""
    kb, nt = cfg.canon_band_count, len(cfg.hks_times)
    n_rows = cfg.canon_twists
    lam = np.asarray(lam, dtype=np.float64)[:, :kb]
    bands = np.zeros((n_rows, kb))
    heat = np.zeros((n_rows, nt))
    rows = lam.shape[0] - 1
    bands[:rows] = (lam[1:] - lam[:1]) / (4.0 * np.pi * np.maximum(np.arange(kb), 1))
    tau = np.asarray(cfg.hks_times)
    trace = np.exp(-np.maximum(lam, 0.0)[:, :, None] * tau).sum(axis=1) * 4.0 * np.pi * tau
    heat[:rows] = trace[1:] - trace[:1]
    wl, wt = cfg.canon_lattice_weight, cfg.canon_twist_weight
    return {
        "canon_shapedna": np.concatenate([shapedna, wl * slots, wt * bands.ravel()]),
        "canon_hks": np.concatenate([hks, wl * slots, wt * heat.ravel()]),
        "blocks": np.concatenate(
            [shapedna, hks, slots, bands.ravel(), np.zeros(1) if handles is None else handles]
        ),
    }


def _canon_kinds(
    mesh: SurfaceMesh,
    cuts: Sequence[Cut],
    cfg: DescriptorConfig,
    scale: float,
    shapedna: np.ndarray,
    hks: np.ndarray,
    lam0: np.ndarray,
    op: BundleOperator | None = None,
    vecs0: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """canon_shapedna and canon_hks (see the module docs) from the lattice of harmonic 1-forms
    over every generator in ``cuts``. ``lam0``: the phase-0 eigenvalues (>= canon_bands, zero
    modes included); ``op``: a prepared operator over exactly ``cuts``; ``vecs0``: phase-0 eigenvectors on all nodes
    (n_nodes, >= 1), the start block of the twisted solves.

    The twisted characters move the phase on many generators at once, so a reduced basis from
    phase 0 rarely certifies them: each is one direct certified solve, real (phases 0 or pi)."""
    kb = cfg.canon_band_count
    slots = np.zeros(cfg.canon_slots)
    handles = np.zeros(1)
    lam = np.asarray(lam0, dtype=np.float64)[None, :kb] * scale
    if cuts:
        op = op or BundleOperator(mesh, cuts, order=cfg.order, boundary=cfg.boundary)
        with stage("harmonic gram"):
            norms, M = lattice_minima(harmonic_gram(op))
        keep = cheap_count(len(cuts), mesh.genus)
        slots = conductance_features(norms, cfg.canon_slots, keep)
        handles = handle_feature(norms, keep)
        twists = cheap_twists(norms, M, cfg.canon_twists, keep)
        if twists.size:
            pts = np.mod(np.pi * twists, 2.0 * np.pi)
            with stage("twists"):
                grid = phase_grid(
                    mesh,
                    kb,
                    cuts,
                    PhasePlan("explicit", phases=tuple(map(tuple, pts))),
                    order=cfg.order,
                    boundary=cfg.boundary,
                    seed=cfg.seed,
                    operator=op,
                    method="full",
                    start=None if vecs0 is None else vecs0[op.free, :kb].real,
                )
            lam = np.vstack([lam, grid.eigenvalues[:, :kb] * scale])
    return canon_vectors(cfg, shapedna, hks, slots, lam, handles)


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
    ``A_0 - sigma B_0`` the torus grid reuses (the harmonic Gram solves the unshifted, pinned
    ``A_0`` exactly). The stages are timed under
    :func:`solver.profiling.profiling`.
    """
    cfg = config or DescriptorConfig()
    mesh, cuts = refine_mesh(mesh, cfg.refine_min_vertices, cfg.refine_max_edge, cuts)
    if cuts is None:
        with stage("homology"):
            cuts = homology_basis(mesh, method=cfg.homology, seed=cfg.seed)
    with stage("cuts"):
        ranked = sorted(((c.length(mesh), c.vertices, c) for c in cuts), key=lambda t: t[:2])
    lengths = [t[0] for t in ranked]
    cuts = [t[2] for t in ranked]
    all_cuts = list(cuts)
    area = mesh.area
    scale = area if cfg.normalisation == "area" else 1.0
    # Extra eigenpairs cover the dropped zero modes.
    k_raw = cfg.k + mesh.n_components
    with stage("operator assembly"):
        op_all = BundleOperator(mesh, all_cuts, order=cfg.order, boundary=cfg.boundary)
    base_factor: ShiftedFactor | None = None
    if cfg.needs_grid:
        plan = cfg.phase_plan
        if cfg.plan == "families":
            n_fam = _family_count(lengths, cfg.generators)
            cuts, lengths = cuts[:n_fam], lengths[:n_fam]
            plan = PhasePlan("families", steps=cfg.steps, generators=n_fam)
        op = op_all
        if len(cuts) != len(all_cuts):
            with stage("operator assembly"):
                op = BundleOperator(mesh, cuts, order=cfg.order, boundary=cfg.boundary)
        with stage("phase grid"):
            grid = phase_grid(
                mesh,
                k_raw,
                cuts,
                plan,
                order=cfg.order,
                boundary=cfg.boundary,
                vectors=True,
                seed=cfg.seed,
                operator=op,
            )
    else:
        with stage("phase-0 spectrum"):
            # one pair beyond the wanted ones bounds the gap of the last (certification);
            # the buffer of a grid anchor only serves the reduced basis
            grid, base_factor = phase_zero(
                op_all, k_raw, vectors=True, seed=cfg.seed, buffer=PHASE_ZERO_BUFFER
            )
    with stage("hks"):
        zeros = _n_flat_sections(mesh, cuts, grid.phases, cfg.boundary)
        nv = mesh.n_vertices
        assert grid.eigenvectors is not None  # solved with vectors=True
        vecs = grid.eigenvectors[:, :nv, :]  # vertex values (P2 edge nodes are not needed here)
        node_w = np.bincount(
            mesh.faces.ravel(), weights=np.repeat(mesh.face_areas / 3.0, 3), minlength=nv
        )
        spectra, hks = [], []
        for s in range(grid.n_points):  # loops over grid points
            z = int(zeros[s])
            spectra.append(_normalised(grid.eigenvalues[s], z, cfg.k, scale))
            sel = slice(z, z + cfg.k)
            hks.append(
                _hks_features(grid.eigenvalues[s, sel], vecs[s][:, sel], node_w, area, cfg, area)
            )
        spectra_a, hks_a = np.array(spectra), np.array(hks)
    vectors: dict[str, np.ndarray] = {"shapedna": spectra_a[0], "hks": hks_a[0]}
    if cfg.ext_kinds:
        vectors.update(ext_vectors(cfg, spectra_a, hks_a, [fam.rows[1:] for fam in grid.families]))
    vectors.update(
        _canon_kinds(
            mesh,
            all_cuts,
            cfg,
            scale,
            vectors["shapedna"],
            vectors["hks"],
            grid.eigenvalues[0],
            op_all,
            None if grid.eigenvectors is None else grid.eigenvectors[0],
        )
    )
    if cfg.torus_points:
        with stage("torus grid"):
            vectors.update(
                _torus_kinds(
                    mesh,
                    all_cuts,
                    cfg,
                    scale,
                    vectors["shapedna"],
                    vectors["hks"],
                    grid.eigenvalues[0],
                    op_all,
                    base_factor,
                )
            )
    if cfg.si_hks:
        with stage("si_hks"):
            sel = slice(0, int(zeros[0]) + cfg.k)
            vectors["si_hks"] = _si_hks(grid.eigenvalues[0, sel], vecs[0][:, sel], node_w, cfg)
    with stage("packing"):
        vectors = {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in vectors.items()}
        families = [
            {"generator": f.generator, "rows": list(f.rows), "betas": list(f.betas)}
            for f in grid.families
        ]
        return Descriptor(
            config=cfg,
            vectors=vectors,
            topology=mesh.topology(),
            phases=grid.phases,
            eigenvalues=grid.eigenvalues,
            error_bounds=grid.error_bounds,
            families=families,
            cut_lengths=lengths,
            solve_paths=list(grid.solve_paths),
        )
