"""Analytic spectra used as references (DESIGN.md, "Correctness references")."""

from __future__ import annotations

import numpy as np


def flat_torus(
    k: int, L1: float, L2: float, shift1: float = 0.0, shift2: float = 0.0
) -> np.ndarray:
    """Smallest k eigenvalues of the flat torus with periods L1 (u) and L2 (v).

    ``shift1`` / ``shift2`` are the holonomy fractions beta / 2 pi of the u- and v-momentum:
    lambda = (2 pi (m + shift1) / L1)^2 + (2 pi (n + shift2) / L2)^2, m, n in Z.
    """
    m = np.arange(-40, 41)
    a = (2 * np.pi * (m + shift1) / L1) ** 2
    b = (2 * np.pi * (m + shift2) / L2) ** 2
    return np.sort((a[:, None] + b[None, :]).ravel())[:k]


def cylinder(k: int, R: float, h: float, shift: float = 0.0, dirichlet: bool = False) -> np.ndarray:
    """((m + shift) / R)^2 + (pi n / h)^2, m in Z, n >= 0 (n >= 1 for Dirichlet)."""
    m = np.arange(-40, 41)
    n = np.arange(1 if dirichlet else 0, 60)
    vals = ((m + shift) / R)[:, None] ** 2 + (np.pi * n / h)[None, :] ** 2
    return np.sort(vals.ravel())[:k]


def sphere(k: int) -> np.ndarray:
    """l (l + 1) with multiplicity 2 l + 1 on the unit sphere."""
    out = np.concatenate([np.full(2 * d + 1, d * (d + 1.0)) for d in range(20)])
    return out[:k]


def chord(radius: float, segments: int) -> float:
    """Perimeter of the regular polygon with ``segments`` sides inscribed in a circle."""
    return segments * 2 * radius * np.sin(np.pi / segments)


def fitted_slope(h: np.ndarray, err: np.ndarray) -> float:
    """Least-squares slope of log(err) against log(h)."""
    return float(np.polyfit(np.log(h), np.log(err), 1)[0])
