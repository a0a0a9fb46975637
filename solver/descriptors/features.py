"""Spectral features of one mesh, shared by surfaces and solids: the normalised Shape-DNA
spectrum, the heat kernel features (HKS and scale-invariant HKS) and the kind vectors built from
them (``ext_*``, ``canon_*``, ``blocks``)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..tolerances import tol
from .config import LATTICE_STATS, DescriptorConfig


def flat_section_counts(
    cut_components: np.ndarray, n_components: int, phases: np.ndarray
) -> np.ndarray:
    """(S,) zero eigenvalues of each phase row under Neumann conditions: the components on which
    every cut phase is trivial (a component without cuts always counts).

    ``cut_components`` (n_cuts,): the component of each cut; ``phases`` (S, n_cuts) radians.
    """
    trivial = np.isclose(np.cos(phases), 1.0, atol=tol.trivial_phase)  # (S, n_cuts)
    out = np.zeros(phases.shape[0], dtype=np.int64)
    for c in range(n_components):  # loops over connected components
        sel = cut_components == c
        out += np.all(trivial[:, sel], axis=1) if sel.any() else 1
    return out


def normalised_spectrum(vals: np.ndarray, zeros: int, k: int, scale: float) -> np.ndarray:
    """Shape-DNA: the k eigenvalues after the ``zeros`` zero modes, times ``scale`` (area or 1),
    Weyl-weighted ``lambda_i scale / (4 pi i)``, i = 1 .. k."""
    lam = vals[zeros : zeros + k] * scale
    i = np.arange(1, k + 1)
    return lam / (4.0 * np.pi * i)


def weighted_quantiles(x: np.ndarray, w: np.ndarray, qs: Sequence[float]) -> np.ndarray:
    """Quantiles of the columns of x (n, t) with weights w (n,) -> (len(qs), t)."""
    order = np.argsort(x, axis=0)
    xs = np.take_along_axis(x, order, axis=0)
    cw = np.cumsum(w[order], axis=0)
    cw = (cw - 0.5 * w[order]) / w.sum()
    out = np.empty((len(qs), x.shape[1]))
    for j in range(x.shape[1]):  # loops over the handful of times
        out[:, j] = np.interp(qs, cw[:, j], xs[:, j])
    return out


def hks_features(
    vals: np.ndarray,
    vecs: np.ndarray,
    node_w: np.ndarray,
    measure: float,
    cfg: DescriptorConfig,
    scale_t: float,
) -> np.ndarray:
    """The ``hks`` vector of one spectrum: the heat trace at ``t = tau * scale_t`` for the
    config's times tau, then the ``node_w``-weighted quantiles of the normalised HKS
    ``measure * sum_i exp(-lambda_i t) |phi_i|^2 / trace`` (area or volume mean 1).

    ``vals`` (k,) positive eigenvalues, ``vecs`` (n, k) their vertex values, ``node_w`` (n,)
    lumped vertex weights (area or volume)."""
    t = np.asarray(cfg.hks_times) * scale_t
    e = np.exp(-np.outer(vals, t))  # (k, T)
    trace = e.sum(axis=0)
    h = (np.abs(vecs) ** 2) @ e  # (n, T)
    h = h * measure / trace[None, :]
    q = weighted_quantiles(h, node_w, cfg.hks_quantiles)
    return np.concatenate([trace, q.ravel()])


#: log2 of the heat times of the scale-invariant HKS: wide enough that the whole transition of
#: log HKS (flat at both ends for a truncated spectrum with its zero mode) lies inside the window
#: for shapes from 1e-6 to 1e6 in area.
SI_LOG2_TIMES = np.arange(-36.0, 36.0, 0.5)


def si_hks_features(
    vals: np.ndarray, vecs: np.ndarray, node_w: np.ndarray, cfg: DescriptorConfig
) -> np.ndarray:
    """Bronstein & Kokkinos: |DFT| of d/dtau log HKS(x, 2^tau); a scale change is a shift in tau,
    which the modulus of the DFT ignores. ``vals``/``vecs`` include the zero modes, so that log HKS
    is flat at large t as well as at small t (truncated spectrum)."""
    t = 2.0**SI_LOG2_TIMES
    e = np.exp(-np.outer(np.maximum(vals, 0.0), t))
    h = (np.abs(vecs) ** 2) @ e
    h = np.log(np.maximum(h, tol.log_floor))
    d = np.diff(h, axis=1)
    f = np.abs(np.fft.rfft(d, axis=1))[:, 1 : cfg.si_frequencies + 1]
    mean = (node_w[:, None] * f).sum(axis=0) / node_w.sum()
    q = weighted_quantiles(f, node_w, cfg.hks_quantiles)
    return np.concatenate([mean, q.ravel()])


def grid_point_features(
    cfg: DescriptorConfig,
    eigenvalues: np.ndarray,
    eigenvectors: Sequence[np.ndarray] | np.ndarray,
    zeros: np.ndarray,
    node_w: np.ndarray,
    measure: float,
    scale: float,
    scale_t: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Shape-DNA (S, k) and HKS (S, h) of every grid point: per row s the k eigenpairs after its
    ``zeros[s]`` zero modes (``eigenvalues`` (S, >= zeros + k), ``eigenvectors[s]`` (n, >= zeros +
    k) vertex values), eigenvalues scaled by ``scale``, heat times by ``scale_t``."""
    spectra, hks = [], []
    for s in range(eigenvalues.shape[0]):  # loops over grid points
        z = int(zeros[s])
        spectra.append(normalised_spectrum(eigenvalues[s], z, cfg.k, scale))
        sel = slice(z, z + cfg.k)
        hks.append(
            hks_features(
                eigenvalues[s, sel], eigenvectors[s][:, sel], node_w, measure, cfg, scale_t
            )
        )
    return np.array(spectra), np.array(hks)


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
