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
    calibration (:mod:`service.store.calibrated_metric`: each block divided by its mean pairwise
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

Modules: :mod:`.config` (:class:`DescriptorConfig`), :mod:`.features` (Shape-DNA, HKS and the
kind vectors, shared with :mod:`solver.solid_descriptors`), :mod:`.pipeline` (:func:`describe`),
:mod:`.archive` (:class:`Descriptor`, its JSON and archive forms, :func:`descriptor_distance`).
"""

from __future__ import annotations

from .archive import Descriptor, descriptor_distance, packed_descriptor
from .config import (
    BASE_KINDS,
    CANON_KINDS,
    DESCRIPTOR_VERSION,
    EXT_KINDS,
    LATTICE_STATS,
    TORUS_KINDS,
    DescriptorConfig,
)
from .features import (
    SI_LOG2_TIMES,
    canon_vectors,
    ext_vectors,
    flat_section_counts,
    grid_point_features,
    hks_features,
    normalised_spectrum,
    si_hks_features,
    weighted_quantiles,
)
from .pipeline import MAX_TIED_EXTRA, PHASE_ZERO_BUFFER, TIE_MARGIN, describe

__all__ = [
    "BASE_KINDS",
    "CANON_KINDS",
    "DESCRIPTOR_VERSION",
    "EXT_KINDS",
    "LATTICE_STATS",
    "MAX_TIED_EXTRA",
    "PHASE_ZERO_BUFFER",
    "SI_LOG2_TIMES",
    "TIE_MARGIN",
    "TORUS_KINDS",
    "Descriptor",
    "DescriptorConfig",
    "canon_vectors",
    "describe",
    "descriptor_distance",
    "ext_vectors",
    "flat_section_counts",
    "grid_point_features",
    "hks_features",
    "normalised_spectrum",
    "packed_descriptor",
    "si_hks_features",
    "weighted_quantiles",
]
