"""Spectra over the whole character torus, summarised by statistics no choice of basis changes.

A flat unitary line bundle is a character of H_1(M, dM; Z): one phase per generator, a point of
the torus T^n (n = 2g + arcs). A change of homology basis acts on T^n by an integer unimodular
matrix, which preserves the Haar measure, so an *integral over the torus* of a function of the
spectrum is a shape invariant: the per-band means and quantiles of lambda_j(theta) (the
integrated density of states of the maximal abelian cover, band by band) and the heat trace
averaged over characters. The integrals are estimated on a fixed number of points of a
quasi-random (Kronecker) sequence on T^n, the same number whatever the genus.

Conventions for the vectors (:func:`band_features`, :func:`heat_features`):

* band j = 0, 1, ... counts every eigenvalue of a character from the bottom, the zero mode of the
  trivial bundle included; band 0 is the "lifted zero mode", lambda_0(theta) ~ theta^T Q theta / area
  near theta = 0, the band a thin handle changes first;
* eigenvalues are area-normalised and Weyl-weighted as Shape-DNA, band j divided by 4 pi max(j, 1);
* a shape without generators (genus 0, one boundary) has a one-point torus: every statistic is
  its phase-0 spectrum, so these blocks add the same to every genus-0 shape and a genus-0
  collection ranks exactly as with plain Shape-DNA; as a handle pinches off, the bundle
  spectra tend to the phase-0 one, and so do these statistics (continuity across a change of
  topology).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

#: Quantile levels of each band over the characters.
BAND_QUANTILES = (0.1, 0.5, 0.9)


def _phi(d: int) -> float:
    """The unique positive root of x^(d+1) = x + 1 (the golden ratio for d = 1)."""
    x = 2.0
    for _ in range(60):
        x = (1.0 + x) ** (1.0 / (d + 1))
    return x


def character_points(n: int, count: int, offset: float = 0.5) -> np.ndarray:
    """``count`` quasi-random points of the torus T^n in radians, shape (count, n).

    The additive recurrence (Kronecker) sequence with the generalised golden ratio of dimension n
    (Roberts' R_n sequence): point i is ``2 pi frac(offset + (i + 1) alpha)``, alpha_j = phi_n^-j.
    Its discrepancy is among the lowest of any sequence in every dimension, so the point set
    samples the torus evenly at the same count for every genus. ``n = 0`` gives ``count`` empty
    rows (the one-point torus).
    """
    if n < 0 or count < 1:
        raise ValueError(f"need n >= 0 and count >= 1, got n={n}, count={count}")
    if n == 0:
        return np.zeros((count, 0))
    g = _phi(n)
    alpha = g ** -np.arange(1, n + 1)
    i = np.arange(1, count + 1)[:, None]
    return 2.0 * np.pi * np.mod(offset + i * alpha[None, :], 1.0)


def band_features(lam: np.ndarray, area_scale: float, k: int) -> np.ndarray:
    """Per-band mean and quantiles over characters.

    Parameters
    ----------
    lam : (S, >= k) eigenvalues at S characters (ascending per row, zero modes included)
    area_scale : float
        Multiplier that makes eigenvalues scale-free (the area, or 1).
    k : int
        Bands kept (0 .. k - 1).

    Returns
    -------
    (k * (1 + len(BAND_QUANTILES)),) float64: the k band means, then per quantile level the k
    band quantiles.
    """
    x = np.asarray(lam, dtype=np.float64)[:, :k] * area_scale
    x = x / (4.0 * np.pi * np.maximum(np.arange(k), 1))[None, :]
    mean = x.mean(axis=0)
    q = np.quantile(x, BAND_QUANTILES, axis=0)
    return np.concatenate([mean, q.ravel()])


def heat_features(lam: np.ndarray, times: Sequence[float]) -> np.ndarray:
    """Heat trace averaged over characters, at dimensionless times (``t * area`` already folded
    into ``lam`` by the caller: pass area-normalised eigenvalues), divided by that of a disk of
    the same area's Weyl term so that every entry is O(1).

    Parameters
    ----------
    lam : (S, k) area-normalised eigenvalues (zero modes included)
    times : dimensionless heat times tau

    Returns
    -------
    (len(times),) float64: mean over characters of sum_j exp(-lambda_j tau), times 4 pi tau
    (Weyl: the trace of a surface of unit area is ~ 1 / (4 pi tau) at small tau).
    """
    tau = np.asarray(times, dtype=np.float64)
    e = np.exp(-np.maximum(np.asarray(lam, dtype=np.float64), 0.0)[:, :, None] * tau[None, None, :])
    return e.sum(axis=1).mean(axis=0) * 4.0 * np.pi * tau

