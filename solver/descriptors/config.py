"""The descriptor configuration: every parameter that decides a descriptor, its validation, its
canonical JSON and hash, and the kinds and vector lengths it gives."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from ..characters import BAND_QUANTILES
from ..phase_grid import PhasePlan
from ..tolerances import tol

DESCRIPTOR_VERSION = "2"
CANON_KINDS = ("canon_shapedna", "canon_hks")
#: The per-generator phase-grid kinds, computed only with ``DescriptorConfig(ext_kinds=True)``.
EXT_KINDS = ("ext_shapedna", "ext_hks")
BASE_KINDS = ("shapedna", "hks") + CANON_KINDS + ("blocks",)
TORUS_KINDS = ("torus_shapedna", "torus_hks")
#: Order statistics over the characters of the lattice plan (min, quartiles, max).
LATTICE_STATS = (0.0, 0.25, 0.5, 0.75, 1.0)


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
    torus_tol: float = tol.torus_eigenvalue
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
        if self.torus_points and self.torus_bands > self.k + 1:
            raise ValueError(
                f"torus_bands ({self.torus_bands}) must be <= k + 1 = {self.k + 1}: the torus "
                "bands are read from the k + 1 lowest eigenvalues of each character; lower "
                "torus_bands or raise k"
            )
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
