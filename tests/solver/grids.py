"""Vertex ids and grid loops of the periodic grids of solver.shapes (torus, flat torus)."""

from __future__ import annotations

from solver.cuts import Cut


def grid_id(i: int, j: int, nu: int, nv: int) -> int:
    """Vertex (i, j) of a periodic nu x nv grid (indices taken modulo the grid)."""
    return (i % nu) * nv + (j % nv)


def u_loop(j: int, nu: int, nv: int) -> Cut:
    """Grid row j: a closed loop along u."""
    return Cut(tuple(grid_id(i, j, nu, nv) for i in range(nu)), closed=True)


def v_loop(i: int, nu: int, nv: int) -> Cut:
    """Grid column i: a closed loop along v."""
    return Cut(tuple(grid_id(i, j, nu, nv) for j in range(nv)), closed=True)
