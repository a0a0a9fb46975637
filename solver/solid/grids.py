"""Tetrahedral solids on Kuhn-split grids: boxes, voxel masks, solid tori and flat 3-tori."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..level_sets import kuhn_tets

# the tets of a grid cell, oriented by exchanging the first two corners of a negative walk
_KUHN = kuhn_tets(swap=(0, 1))


def _check_cells(cells: Any, periodic: Sequence[bool]) -> np.ndarray:
    c = np.asarray(cells)
    if c.shape != (3,) or not np.issubdtype(c.dtype, np.integer):
        raise ValueError(f"cells must be 3 integers, got {cells!r}")
    for i in range(3):
        need = 3 if periodic[i] else 1
        if c[i] < need:
            what = "a periodic axis needs at least 3" if periodic[i] else "at least 1"
            raise ValueError(f"cells[{i}] = {int(c[i])}: {what} cells per axis")
    return c.astype(np.int64)


def kuhn_grid(
    cells: Any, periodic: Sequence[bool] = (False, False, False), mask: Any = None
) -> tuple[np.ndarray, np.ndarray]:
    """Tetrahedra of a Kuhn-split grid of cells, in index space.

    Parameters
    ----------
    cells : (3,) int
        Cells per axis (>= 3 on a periodic axis).
    periodic : (3,) bool
        Axes whose last node layer is identified with the first.
    mask : (c0, c1, c2) bool, optional
        Cells to keep (default all).

    Returns
    -------
    nodes : (n, 3) int64
        Grid index of every used node (unused nodes are dropped).
    tets : (6 * kept cells, 4) int64
        Indices into ``nodes``; positively oriented in index space (before wrapping).
    """
    per = tuple(bool(p) for p in periodic)
    c = _check_cells(cells, per)
    keep = np.ones(tuple(c), dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    if keep.shape != tuple(c):
        raise ValueError(f"mask has shape {keep.shape}; expected {tuple(c.tolist())}")
    if not keep.any():
        raise ValueError("mask keeps no cell; keep at least one")
    dims = np.where(per, c, c + 1)
    cell = np.argwhere(keep)
    corner = cell[:, None, None, :] + _KUHN[None]  # (k, 6, 4, 3)
    corner = np.where(per, corner % dims, corner).reshape(-1, 3)
    flat = np.ravel_multi_index(corner.T, tuple(dims))
    used, local = np.unique(flat, return_inverse=True)
    nodes = np.column_stack(np.unravel_index(used, tuple(dims))).astype(np.int64)
    return nodes, local.reshape(-1, 4).astype(np.int64)


def box(
    size: Sequence[float] = (1.0, 1.0, 1.0), cells: Sequence[int] = (4, 4, 4)
) -> tuple[np.ndarray, np.ndarray]:
    """The box [0, a] x [0, b] x [0, c], each grid cell split into 6 Kuhn tetrahedra.

    Neumann eigenvalues (pi l / a)^2 + (pi m / b)^2 + (pi n / c)^2, l, m, n >= 0 (>= 1 for
    Dirichlet). Returns vertices (n, 3) and tets (6 * prod(cells), 4).
    """
    s = np.asarray(size, dtype=np.float64)
    if s.shape != (3,) or not np.all(s > 0) or not np.all(np.isfinite(s)):
        raise ValueError(f"size must be 3 positive lengths, got {size!r}")
    c = np.asarray(cells)
    nodes, tets = kuhn_grid(c)
    return nodes * (s / c), tets


def voxel_solid(mask: Any, spacing: float | Sequence[float] = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Union of the cells of a boolean voxel grid, each split into 6 Kuhn tetrahedra.

    ``mask[i, j, k]`` keeps the cube ``[i, i+1] x [j, j+1] x [k, k+1] * spacing``. The union must
    be a 3-manifold (no two kept cubes touching only along an edge or at a corner), else
    :class:`TetMesh` refuses it. Returns vertices (n, 3) and tets (m, 4).
    """
    keep = np.asarray(mask, dtype=bool)
    if keep.ndim != 3:
        raise ValueError(f"mask must be a 3-D boolean array, got shape {keep.shape}")
    h = np.broadcast_to(np.asarray(spacing, dtype=np.float64), (3,))
    if not np.all(h > 0):
        raise ValueError(f"spacing must be positive, got {h.tolist()}")
    nodes, tets = kuhn_grid(np.array(keep.shape), mask=keep)
    return nodes * h, tets


def solid_torus(
    inner: float = 0.6, outer: float = 1.4, height: float = 0.8, cells: Sequence[int] = (4, 24, 4)
) -> tuple[np.ndarray, np.ndarray]:
    """Solid torus D^2 x S^1 with rectangular cross-section: the annulus inner <= rho <= outer
    swept over 0 <= z <= height.

    A (rho, theta, z) grid, periodic in theta, Kuhn split, mapped to
    (rho cos theta, rho sin theta, z). b1 = 1; the generator of H_2(M, dM) is a meridian rectangle
    of area (outer - inner) * height. ``cells`` = (radial, around >= 3, height).
    """
    if not 0 < inner < outer or height <= 0:
        raise ValueError(
            f"need 0 < inner < outer and height > 0, got inner={inner}, "
            f"outer={outer}, height={height}"
        )
    c = np.asarray(cells)
    nodes, tets = kuhn_grid(c, periodic=(False, True, False))
    rho = inner + (outer - inner) * nodes[:, 0] / c[0]
    th = 2 * np.pi * nodes[:, 1] / c[1]
    z = height * nodes[:, 2] / c[2]
    return np.column_stack([rho * np.cos(th), rho * np.sin(th), z]), tets


def periodic_slab_r4(
    radius: float = 1.0, a: float = 1.0, b: float = 1.0, cells: Sequence[int] = (24, 4, 4)
) -> tuple[np.ndarray, np.ndarray]:
    """Intrinsically flat S^1 x [0, a] x [0, b] in R^4: (R cos(x/R), R sin(x/R), y, z).

    Straight tetrahedra between points of the circle carry the chordal metric, so the discrete
    solid is exactly flat with period ``L = n * 2 R sin(pi / n)`` (n = cells[0] >= 3). b1 = 1.
    Neumann eigenvalues (2 pi (m + beta / 2 pi) / L)^2 + (pi j / a)^2 + (pi l / b)^2 with phase
    beta on the generator, m in Z, j, l >= 0 (>= 1 for Dirichlet).
    """
    if radius <= 0 or a <= 0 or b <= 0:
        raise ValueError(f"radius, a and b must be positive, got {radius}, {a}, {b}")
    c = np.asarray(cells)
    nodes, tets = kuhn_grid(c, periodic=(True, False, False))
    th = 2 * np.pi * nodes[:, 0] / c[0]
    return np.column_stack(
        [radius * np.cos(th), radius * np.sin(th), a * nodes[:, 1] / c[1], b * nodes[:, 2] / c[2]]
    ), tets


def flat_torus3_r6(
    radii: Sequence[float] = (1.0, 1.0, 1.0), cells: Sequence[int] = (6, 6, 6)
) -> tuple[np.ndarray, np.ndarray]:
    """Flat 3-torus S^1 x S^1 x S^1 in R^6 (each factor a circle of radius r_i), closed.

    Exactly flat with periods ``L_i = n_i * 2 r_i sin(pi / n_i)``; b = (1, 3, 3, 1).
    """
    r = np.asarray(radii, dtype=np.float64)
    if r.shape != (3,) or not np.all(r > 0):
        raise ValueError(f"radii must be 3 positive numbers, got {radii!r}")
    c = np.asarray(cells)
    nodes, tets = kuhn_grid(c, periodic=(True, True, True))
    th = 2 * np.pi * nodes / c
    cols = []
    for i in range(3):
        cols += [r[i] * np.cos(th[:, i]), r[i] * np.sin(th[:, i])]
    return np.column_stack(cols), tets
