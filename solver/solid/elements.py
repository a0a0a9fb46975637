"""Linear (P1) tetrahedral element matrices in any ambient dimension d >= 3, and tetrahedron volumes."""

from __future__ import annotations

from itertools import combinations
from typing import Any

import numpy as np

from ..level_sets import LOCAL_EDGES
from ..tolerances import tol

#: A tetrahedron whose volume is at most ``VOLUME_REL * (longest edge)^3`` is degenerate.
VOLUME_REL = tol.volume_rel


def edge_vectors(x: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(m, 3, d) edge vectors x_k - x_0, k = 1, 2, 3."""
    p = x[t[:, 0]]
    return np.stack([x[t[:, 1]] - p, x[t[:, 2]] - p, x[t[:, 3]] - p], axis=1)


def _volumes(ev: np.ndarray) -> np.ndarray:
    """Unsigned volumes from edge vectors (m, 3, d), any d >= 3.

    ``36 vol^2 = det(E^T E)`` equals the sum of the squared 3x3 minors of E (Cauchy-Binet); summing
    minors keeps full accuracy for flat tetrahedra, where det of the Gram matrix cancels.
    """
    d = ev.shape[2]
    if d > 8:
        G = np.einsum("mik,mjk->mij", ev, ev)
        return np.sqrt(np.maximum(np.linalg.det(G), 0.0)) / 6.0
    s = np.zeros(ev.shape[0])
    for cols in combinations(range(d), 3):
        s += np.linalg.det(ev[:, :, cols]) ** 2
    return np.sqrt(s) / 6.0


def _gram_adjugate(ev: np.ndarray) -> np.ndarray:
    """Adjugate of the Gram matrix G = E^T E, (m, 3, 3); ``G^-1 = adj(G) / (36 vol^2)``."""
    G = np.einsum("mik,mjk->mij", ev, ev)
    a, b, c = G[:, 0, 0], G[:, 1, 1], G[:, 2, 2]
    p, q, r = G[:, 0, 1], G[:, 0, 2], G[:, 1, 2]
    adj = np.empty_like(G)
    adj[:, 0, 0] = b * c - r * r
    adj[:, 1, 1] = a * c - q * q
    adj[:, 2, 2] = a * b - p * p
    adj[:, 0, 1] = adj[:, 1, 0] = q * r - p * c
    adj[:, 0, 2] = adj[:, 2, 0] = p * r - b * q
    adj[:, 1, 2] = adj[:, 2, 1] = p * q - a * r
    return adj


#: Gradients of the barycentric coordinates in the edge-vector frame: grad l = E G^-1 D.
_D = np.array([[-1.0, 1.0, 0.0, 0.0], [-1.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 1.0]])
_MASS_REF = (np.ones((4, 4)) + np.eye(4)) / 20.0


def p1_tet_element_matrices(vertices: Any, tets: Any) -> tuple[np.ndarray, np.ndarray]:
    """Linear (P1) tetrahedral stiffness and consistent mass matrices, any ambient dimension.

    Parameters
    ----------
    vertices : (n, d) float, d >= 3
    tets : (m, 4) int
        Either orientation.

    Returns
    -------
    K : (m, 4, 4) float64
        ``K_T[a, b] = int_T grad l_a . grad l_b = vol * (D^T G^-1 D)[a, b]`` with G the Gram matrix
        of the edge vectors x_k - x_0 and D the barycentric-gradient map; rows sum to zero.
    M : (m, 4, 4) float64
        ``M_T = vol / 20 * (1 + delta_ab)``; entries sum to ``vol``.

    Examples
    --------
    >>> K, M = p1_tet_element_matrices(np.eye(4, 3, -1), [[0, 1, 2, 3]])
    >>> (K[0] * 6).round(12).tolist()[1], round(float(M.sum()) * 6, 12)
    ([-1.0, 1.0, 0.0, 0.0], 1.0)
    """
    x = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(tets)
    if x.ndim != 2 or x.shape[1] < 3:
        raise ValueError(f"vertices must have shape (n, d) with d >= 3, got shape {x.shape}")
    if t.ndim != 2 or t.shape[1] != 4 or (t.size and not np.issubdtype(t.dtype, np.integer)):
        raise ValueError(f"tets must be an integer array of shape (m, 4), got {t.dtype} {t.shape}")
    t = t.astype(np.int64, copy=False)
    if t.size and (t.min() < 0 or t.max() >= x.shape[0]):
        bad = int(np.flatnonzero(((t < 0) | (t >= x.shape[0])).any(axis=1))[0])
        raise ValueError(
            f"tet {bad} references vertex {t[bad].tolist()}, but there are {x.shape[0]} vertices"
        )
    ev = edge_vectors(x, t)
    vol, _, flat = flat_tets(x, t, ev)
    if flat.size:
        k = int(flat[0])
        raise ValueError(
            f"tet {k} (vertices {t[k].tolist()}) is degenerate: volume {vol[k]:.3e}; remove or "
            "repair flat tetrahedra before assembly"
        )
    adj = _gram_adjugate(ev)
    K = np.einsum("ia,mij,jb->mab", _D, adj, _D) / (36.0 * vol)[:, None, None]
    K = 0.5 * (K + K.transpose(0, 2, 1))
    M = vol[:, None, None] * _MASS_REF
    return K, M


def flat_tets(
    x: np.ndarray, t: np.ndarray, ev: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Volumes (m,), longest edge lengths (m,) and the ids of flat tetrahedra
    (volume <= VOLUME_REL * longest^3, or not finite)."""
    vol = _volumes(ev)
    ae = x[t[:, LOCAL_EDGES[:, 1]]] - x[t[:, LOCAL_EDGES[:, 0]]]
    longest = np.sqrt(np.einsum("mjk,mjk->mj", ae, ae).max(axis=1))
    return vol, longest, np.flatnonzero(~(vol > VOLUME_REL * longest**3))
