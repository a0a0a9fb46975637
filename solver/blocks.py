"""Named blocks of the descriptor vectors: which slice of a kind's vector means what.

Every kind is a concatenation of blocks, each a fixed slice under one
:class:`~solver.descriptors.DescriptorConfig` whatever the mesh's topology. A block has a name
(the same name means the same quantity in every kind: ``spectrum`` is the plain Shape-DNA block of
``shapedna``, ``canon_shapedna`` and ``blocks``), a meaning, and whether a collection's calibration
scales it (:mod:`service.store.calibrated_metric`): the calibrated kinds are compared block by
block, each block in units of its own typical distance over the collection.

>>> from solver.descriptors import DescriptorConfig
>>> [(b.name, b.start, b.stop) for b in kind_blocks(DescriptorConfig(), "canon_shapedna")]
[('spectrum', 0, 20), ('conductance', 20, 28), ('twisted_spectra', 28, 52)]

The ``blocks`` kind
-------------------
Plain Shape-DNA, plain HKS, the handle conductances (:func:`solver.characters.conductance_features`),
the spectra twisted across the cheapest handles and the handle count (:func:`handle_feature`),
unweighted: a calibrated kind, searched under its collection's calibration (equal weight per
block, each block divided by its mean pairwise distance over the collection, but never by less
than the block's size for one substantial handle, :data:`BLOCK_FLOORS`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np


class DescriptorConfig(Protocol):
    """What the block layout reads of a :class:`solver.descriptors.DescriptorConfig` (a protocol,
    so that this module does not import the one that imports it)."""

    @property
    def k(self) -> int: ...

    @property
    def plan(self) -> str: ...

    @property
    def steps(self) -> int: ...

    @property
    def generators(self) -> int: ...

    @property
    def hks_times(self) -> Sequence[float]: ...

    @property
    def hks_quantiles(self) -> Sequence[float]: ...

    @property
    def torus_points(self) -> int: ...

    @property
    def torus_bands(self) -> int: ...

    @property
    def canon_slots(self) -> int: ...

    @property
    def canon_twists(self) -> int: ...

    @property
    def canon_lattice_weight(self) -> float: ...

    @property
    def canon_twist_weight(self) -> float: ...

    @property
    def canon_band_count(self) -> int: ...

    @property
    def kinds(self) -> tuple[str, ...]: ...

    def lengths(self) -> dict[str, int]: ...


#: Conductance below which a handle counts as thin (a strap, a defect closing a gap: m ~ 0.03;
#: a substantial handle m ~ 0.3-0.5; :func:`solver.characters.conductance_features`).
THIN_CONDUCTANCE = 0.1

#: The kinds whose blocks a collection's calibration scales one by one.
CALIBRATED_KINDS = ("blocks",)

#: Smallest unit of each topology block: its norm for one substantial handle, the reference
#: torus (tube radius 0.3 x centre radius; conductance m = 0.31) that
#: tests/solver/test_blocks.py recomputes. A block that is zero on most of a collection (genus 0
#: with a few thin handles) has a tiny mean pairwise distance; dividing by it would make a
#: strap the largest difference in the collection. Geometric blocks have no floor.
REFERENCE_CONDUCTANCE = 0.098
BLOCK_FLOORS = {
    "conductance": REFERENCE_CONDUCTANCE,
    "twisted_spectra": 1.35,
    "handles": float(
        np.log1p(REFERENCE_CONDUCTANCE / (REFERENCE_CONDUCTANCE + THIN_CONDUCTANCE**2))
    ),
}


@dataclass(frozen=True)
class Block:
    """One named slice ``[start, stop)`` of a kind's vector.

    Attributes
    ----------
    name : str
        Same name, same quantity, in every kind.
    start, stop : int
    meaning : str
        What the entries are (units, order, padding).
    calibrated : bool
        Whether a collection calibration scales this block on its own.
    """

    name: str
    start: int
    stop: int
    meaning: str
    calibrated: bool = False

    @property
    def size(self) -> int:
        return self.stop - self.start

    @property
    def slice(self) -> slice:
        return slice(self.start, self.stop)

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "start": self.start,
            "stop": self.stop,
            "meaning": self.meaning,
            "calibrated": self.calibrated,
        }


def _layout(parts: list[tuple[str, int, str]], calibrated: bool) -> tuple[Block, ...]:
    out, start = [], 0
    for name, size, meaning in parts:
        out.append(Block(name, start, start + size, meaning, calibrated))
        start += size
    return tuple(out)


def block_meanings(cfg: DescriptorConfig) -> dict[str, str]:
    """Meaning of every block name under ``cfg``."""
    k, nt, nq = cfg.k, len(cfg.hks_times), len(cfg.hks_quantiles)
    return {
        "spectrum": f"phase-0 Shape-DNA: the first {k} positive eigenvalues, "
        "lambda_i * area / (4 pi i)",
        "heat": f"phase-0 heat features at {nt} dimensionless times: heat trace, then "
        f"{nq} area-weighted quantiles of the normalised HKS per time",
        "conductance": f"squared conductances of the {cfg.canon_slots} largest cheap handles "
        "(Q-norms of the reduced lattice of harmonic 1-forms), largest first, zero-padded",
        "twisted_spectra": f"lowest {cfg.canon_band_count} bands of the bundles twisted by pi "
        f"across the {cfg.canon_twists} cheapest handles, minus their phase-0 values, "
        "Weyl-weighted; zero-padded",
        "twisted_heat": f"heat trace of the {cfg.canon_twists} twisted bundles minus the "
        "phase-0 heat trace, Weyl-normalised; zero-padded",
        "handles": "log(1 + handle count), each cheap handle counted m^2 / (m^2 + "
        f"{THIN_CONDUCTANCE}^2) (m its conductance): thin handles count little",
        "torus_bands": f"band means and quantiles of the lowest {cfg.torus_bands} bands over "
        f"{cfg.torus_points} characters of the whole torus, minus their trivial-character values",
        "torus_heat": "heat trace averaged over the torus characters minus the phase-0 one",
        "si_heat": "scale-invariant HKS: area-weighted mean and quantiles of |DFT| of "
        "d/dtau log HKS",
        "lattice_spectra": "per-eigenvalue order statistics (min, quartiles, max) over the "
        "lattice characters",
        "lattice_heat": "per-feature order statistics over the lattice characters",
    }


def kind_blocks(cfg: DescriptorConfig, kind: str) -> tuple[Block, ...]:
    """The blocks of ``kind`` under ``cfg``, in vector order; they tile the whole vector.

    ``KeyError`` for a kind ``cfg`` does not produce."""
    lengths = cfg.lengths()
    if kind not in lengths:
        raise KeyError(f"kind {kind!r} is not produced by this configuration: {sorted(lengths)}")
    mean = block_meanings(cfg)
    k, nt = cfg.k, len(cfg.hks_times)
    hks = lengths["hks"]
    slots, twists, kb = cfg.canon_slots, cfg.canon_twists, cfg.canon_band_count
    calibrated = kind in CALIBRATED_KINDS
    if kind in ("shapedna", "hks"):
        name = "spectrum" if kind == "shapedna" else "heat"
        return _layout([(name, lengths[kind], mean[name])], False)
    if kind in ("ext_shapedna", "ext_hks"):
        base, size = ("spectrum", k) if kind == "ext_shapedna" else ("heat", hks)
        if cfg.plan != "families":
            name = "lattice_spectra" if kind == "ext_shapedna" else "lattice_heat"
            return _layout([(name, lengths[kind], mean[name])], False)
        per = cfg.steps - 1
        parts = [(base, size, mean[base])]
        for j in range(cfg.generators):
            parts.append(
                (
                    f"family_{j + 1}",
                    per * size,
                    f"{'spectra' if base == 'spectrum' else 'heat features'} at the {per} "
                    f"nonzero phases of family {j + 1} (families ordered by their beta = pi "
                    "spectrum; a missing generator repeats phase 0)",
                )
            )
        return _layout(parts, False)
    if kind == "canon_shapedna":
        return _layout(
            [
                ("spectrum", k, mean["spectrum"]),
                ("conductance", slots, mean["conductance"] + f" (x {cfg.canon_lattice_weight:g})"),
                (
                    "twisted_spectra",
                    twists * kb,
                    mean["twisted_spectra"] + f" (x {cfg.canon_twist_weight:g})",
                ),
            ],
            calibrated,
        )
    if kind == "canon_hks":
        return _layout(
            [
                ("heat", hks, mean["heat"]),
                ("conductance", slots, mean["conductance"] + f" (x {cfg.canon_lattice_weight:g})"),
                (
                    "twisted_heat",
                    twists * nt,
                    mean["twisted_heat"] + f" (x {cfg.canon_twist_weight:g})",
                ),
            ],
            calibrated,
        )
    if kind == "blocks":
        return _layout(
            [
                ("spectrum", k, mean["spectrum"]),
                ("heat", hks, mean["heat"]),
                ("conductance", slots, mean["conductance"]),
                ("twisted_spectra", twists * kb, mean["twisted_spectra"]),
                ("handles", 1, mean["handles"]),
            ],
            calibrated,
        )
    if kind in ("torus_shapedna", "torus_hks"):
        head, size = ("spectrum", k) if kind == "torus_shapedna" else ("heat", hks)
        tail = "torus_bands" if kind == "torus_shapedna" else "torus_heat"
        return _layout([(head, size, mean[head]), (tail, lengths[kind] - size, mean[tail])], False)
    if kind == "si_hks":
        return _layout([("si_heat", lengths[kind], mean["si_heat"])], False)
    raise KeyError(f"no block layout for kind {kind!r}")  # pragma: no cover - every kind above


def all_blocks(cfg: DescriptorConfig) -> dict[str, tuple[Block, ...]]:
    """Blocks of every kind ``cfg`` produces."""
    return {kind: kind_blocks(cfg, kind) for kind in cfg.kinds}


def handle_feature(norms: np.ndarray, keep: int) -> np.ndarray:
    """(1,) float64: ``log(1 + h)``, h the handle count with each of the ``keep`` cheapest
    lattice norms m (:func:`solver.characters.cheap_count`) counted ``m^2 / (m^2 + m_t^2)``,
    ``m_t`` = :data:`THIN_CONDUCTANCE`.

    A substantial handle (m >= 0.3) counts about one, a strap (m ~ 0.03) about 0.1, and a handle
    that pinches off (m -> 0) nothing: the feature is continuous across a change of topology,
    zero for genus 0, and on a log scale, so one handle more weighs more on a genus-1 part than
    on a genus-30 one.
    """
    m = np.sort(np.maximum(np.asarray(norms, dtype=np.float64), 0.0))[:keep]
    m2 = m**2
    h = float(np.sum(m2 / (m2 + THIN_CONDUCTANCE**2)))
    return np.array([np.log1p(h)])
