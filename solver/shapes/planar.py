"""Planar triangulated domains: disks, disks with holes and the pair of pants (Delaunay on a
hexagonal lattice), normals pointing to +z."""

from __future__ import annotations

import numpy as np
from scipy.spatial import Delaunay

from ..checks import check_count, check_positive

Array = np.ndarray


def _circle(center: Array, radius: float, h: float, minimum: int = 8) -> Array:
    k = max(minimum, int(np.ceil(2 * np.pi * radius / h)))
    a = 2 * np.pi * np.arange(k) / k
    return center + radius * np.column_stack([np.cos(a), np.sin(a)])


def _hex_lattice(radius: float, h: float) -> Array:
    dy = h * np.sqrt(3.0) / 2.0
    rows = np.arange(-np.ceil(radius / dy), np.ceil(radius / dy) + 1)
    cols = np.arange(-np.ceil(radius / h) - 1, np.ceil(radius / h) + 2)
    ri, cj = np.meshgrid(rows, cols, indexing="ij")
    x = (cj + 0.5 * (ri % 2)) * h
    y = ri * dy
    return np.column_stack([x.ravel(), y.ravel()])


def _planar_domain(
    radius: float, holes: list[tuple[Array, float]], h: float
) -> tuple[Array, Array]:
    """Delaunay mesh of a disk minus round holes, from a hexagonal lattice and boundary circles."""
    margin = 0.5 * h
    inner = _hex_lattice(radius, h)
    keep = np.linalg.norm(inner, axis=1) < radius - margin
    for c, rh in holes:
        keep &= np.linalg.norm(inner - c, axis=1) > rh + margin
    pts = [_circle(np.zeros(2), radius, h), inner[keep]]
    owner = [np.full(len(pts[0]), -1), np.full(len(pts[1]), -1)]
    for k, (c, rh) in enumerate(holes):
        ring = _circle(c, rh, h)
        pts.append(ring)
        owner.append(np.full(len(ring), k))
    p = np.concatenate(pts)
    hole_of = np.concatenate(owner)
    n_rim = len(p) - len(pts[1])  # points on the circles
    tri = Delaunay(p).simplices.astype(np.int64)
    # a triangle spanned by three vertices of one hole polygon lies inside that hole
    ho = hole_of[tri]
    inside = (ho[:, 0] >= 0) & (ho[:, 0] == ho[:, 1]) & (ho[:, 1] == ho[:, 2])
    tri = tri[~inside]
    e1 = p[tri[:, 1]] - p[tri[:, 0]]
    e2 = p[tri[:, 2]] - p[tri[:, 0]]
    cw = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] < 0
    tri[cw] = tri[cw][:, [0, 2, 1]]
    used = np.zeros(len(p), dtype=bool)
    used[tri.ravel()] = True
    und, count = np.unique(
        np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1),
        axis=0,
        return_counts=True,
    )
    # the boundary must be exactly the circle polygons: one boundary edge per circle point
    if not used.all() or count.max() > 2 or int((count == 1).sum()) != n_rim:  # pragma: no cover
        raise RuntimeError(
            f"the Delaunay mesh of the planar domain (edge length {h:.3g}) does not follow its "
            "boundary circles; use a finer n"
        )
    return np.column_stack([p, np.zeros(len(p))]), tri


def disk(radius: float = 1.0, n: int = 16) -> tuple[Array, Array]:
    """Planar disk in z = 0 centred at the origin: one boundary loop.

    Parameters
    ----------
    radius : float
        Disk radius. Area ``pi radius^2`` (the mesh area is that of the inscribed polygon).
    n : int
        Target number of edge lengths per radius (>= 2): edge length ~ ``radius / n``.

    Returns
    -------
    vertices : (n_v, 3) float64, z = 0
    faces : (m, 3) int64, normals pointing to +z (boundary traversed counter-clockwise).
    """
    radius = check_positive("radius", radius)
    n = check_count("n", n, 2)
    return _planar_domain(radius, [], radius / n)


def disk_with_holes(
    n_holes: int = 3,
    radius: float = 1.0,
    hole_radius: float = 0.2,
    n: int = 24,
) -> tuple[Array, Array]:
    """Planar disk with ``n_holes`` round holes: ``n_holes + 1`` boundary loops, genus 0.

    Hole ``k`` is centred at ``radius / 2 * (cos a_k, sin a_k)``, ``a_k = 2 pi k / n_holes``
    (a single hole sits at the centre).

    Parameters
    ----------
    n_holes : int
        Number of holes (>= 0).
    radius, hole_radius : float
        Radii of the disk and of every hole.
    n : int
        Edge lengths per disk radius (>= 2): edge length ~ ``radius / n``.

    Returns
    -------
    vertices : (n_v, 3) float64, z = 0
    faces : (m, 3) int64, normals pointing to +z.
    """
    n_holes = check_count("n_holes", n_holes, 0)
    radius, hole_radius = (
        check_positive("radius", radius),
        check_positive("hole_radius", hole_radius),
    )
    n = check_count("n", n, 2)
    h = radius / n
    if n_holes == 1:
        centers = np.zeros((1, 2))
    else:
        a = 2 * np.pi * np.arange(n_holes) / max(n_holes, 1)
        centers = 0.5 * radius * np.column_stack([np.cos(a), np.sin(a)])
    gap = 2 * h
    room = radius - gap - float(np.linalg.norm(centers, axis=1).max()) if n_holes else radius
    if hole_radius >= room:
        raise ValueError(
            f"hole_radius={hole_radius} leaves no room between the holes and the rim of the "
            f"disk of radius {radius} at n={n}; use hole_radius < {room:.3g}"
        )
    if n_holes >= 2:
        spacing = np.linalg.norm(centers[0] - centers[1])
        if 2 * hole_radius > spacing - gap:
            raise ValueError(
                f"hole_radius={hole_radius} makes {n_holes} holes overlap (centre spacing "
                f"{spacing:.3g}); use hole_radius < {(spacing - gap) / 2:.3g}"
            )
    return _planar_domain(radius, [(c, hole_radius) for c in centers], h)


def pair_of_pants(
    radius: float = 1.0, hole_radius: float = 0.25, n: int = 24
) -> tuple[Array, Array]:
    """Pair of pants (sphere minus three disks), realised as a planar disk with two holes.

    Same parameters as :func:`disk_with_holes` with ``n_holes=2``: three boundary loops,
    Euler characteristic -1.
    """
    return disk_with_holes(2, radius=radius, hole_radius=hole_radius, n=n)
