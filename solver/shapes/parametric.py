"""Parametric surfaces on (u, v) grids, the icosphere, and the exact projections onto them.

Grid shapes count segments (doubling a count halves the edge length); :func:`sphere` counts
refinements of an icosahedron. The ``*_projection`` maps move points onto the exact surface for
convergence studies with :func:`solver.shapes.subdivide`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from ..checks import check_count, check_positive
from .transforms import subdivide

Array = np.ndarray
Diagonal = Literal["same", "alternate"]


def _grid_faces(nu: int, nv: int, periodic_v: bool, diagonal: Diagonal) -> Array:
    """Triangles of a (u, v) grid that is periodic in u (and optionally in v).

    Grid vertex (i, j) has index ``i * nvv + j`` with ``nvv = nv`` if periodic in v, else
    ``nv + 1``. Triangles are counter-clockwise in the (u, v) parameter plane.
    """
    if diagonal not in ("same", "alternate"):
        raise ValueError(f"diagonal must be 'same' or 'alternate', got {diagonal!r}")
    nvv = nv if periodic_v else nv + 1
    i, j = (a.ravel() for a in np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij"))
    i1 = (i + 1) % nu
    j1 = (j + 1) % nvv
    a = i * nvv + j  # (i, j)
    b = i1 * nvv + j  # (i+1, j)
    c = i1 * nvv + j1  # (i+1, j+1)
    d = i * nvv + j1  # (i, j+1)
    # diagonal a-c ("same") or b-d, chosen per quad
    flip = ((i + j) % 2 == 1) if diagonal == "alternate" else np.zeros(i.shape, dtype=bool)
    t1 = np.where(flip[:, None], np.column_stack([a, b, d]), np.column_stack([a, b, c]))
    t2 = np.where(flip[:, None], np.column_stack([b, c, d]), np.column_stack([a, c, d]))
    return np.concatenate([t1, t2]).astype(np.int64)


def torus(
    R: float = 1.0,
    r: float = 0.4,
    nu: int = 64,
    nv: int = 32,
    diagonal: Diagonal = "same",
) -> tuple[Array, Array]:
    """Torus of revolution around the z axis.

    ``x = ((R + r cos v) cos u, (R + r cos v) sin u, r sin v)``, ``u`` around the big circle
    (``nu`` segments), ``v`` around the tube (``nv`` segments). Area ``4 pi^2 R r``, genus 1.

    Parameters
    ----------
    R, r : float
        Radius of the core circle and of the tube, ``R > r > 0``.
    nu, nv : int
        Segments along u (>= 3) and v (>= 3).
    diagonal : {"same", "alternate"}
        Split every grid quad along the same diagonal, or alternate in a checkerboard.

    Returns
    -------
    vertices : (nu * nv, 3) float64
    faces : (2 nu nv, 3) int64, outward normals.
    """
    R, r = check_positive("R", R), check_positive("r", r)
    if r >= R:
        raise ValueError(f"the tube radius r={r} must be smaller than R={R} for an embedded torus")
    nu, nv = check_count("nu", nu, 3), check_count("nv", nv, 3)
    u = 2 * np.pi * np.arange(nu) / nu
    v = 2 * np.pi * np.arange(nv) / nv
    U, V = np.meshgrid(u, v, indexing="ij")
    rho = R + r * np.cos(V)
    verts = np.column_stack(
        [(rho * np.cos(U)).ravel(), (rho * np.sin(U)).ravel(), (r * np.sin(V)).ravel()]
    )
    return verts, _grid_faces(nu, nv, True, diagonal)


def flat_torus_r4(
    r1: float = 1.0,
    r2: float = 2.0,
    nu: int | None = None,
    nv: int | None = None,
    diagonal: Diagonal = "same",
) -> tuple[Array, Array]:
    """Flat (Clifford-type) torus in R^4: ``(r1 cos u, r1 sin u, r2 cos v, r2 sin v)``.

    Intrinsically flat with periods ``2 pi r1`` and ``2 pi r2``; area ``4 pi^2 r1 r2``. Every
    vertex lies exactly on both circles. The parameter grid is split into right triangles.

    Parameters
    ----------
    r1, r2 : float
        Radii of the two circles.
    nu, nv : int, optional
        Segments along u and v (>= 3). If only one is given the other is chosen so that grid
        cells are near-square (``nu / nv ~ r1 / r2``); if neither, ``nu = 32`` and ``nv`` follows.
    diagonal : {"same", "alternate"}
        Triangulation variant (same intrinsic geometry, different connectivity).

    Returns
    -------
    vertices : (nu * nv, 4) float64
    faces : (2 nu nv, 3) int64
    """
    r1, r2 = check_positive("r1", r1), check_positive("r2", r2)
    if nu is None:
        nu = 32 if nv is None else max(3, round(nv * r1 / r2))
    if nv is None:
        nv = max(3, round(nu * r2 / r1))
    nu, nv = check_count("nu", nu, 3), check_count("nv", nv, 3)
    u = 2 * np.pi * np.arange(nu) / nu
    v = 2 * np.pi * np.arange(nv) / nv
    U, V = (a.ravel() for a in np.meshgrid(u, v, indexing="ij"))
    verts = np.column_stack([r1 * np.cos(U), r1 * np.sin(U), r2 * np.cos(V), r2 * np.sin(V)])
    return verts, _grid_faces(nu, nv, True, diagonal)


def cylinder(
    R: float = 1.0,
    h: float = 3.0,
    nu: int = 64,
    nv: int | None = None,
    diagonal: Diagonal = "same",
) -> tuple[Array, Array]:
    """Open cylinder ``(R cos u, R sin u, z)``, ``z`` in ``[0, h]``: two boundary loops.

    Parameters
    ----------
    R, h : float
        Radius and height. Area ``2 pi R h``.
    nu : int
        Segments around the axis (>= 3).
    nv : int, optional
        Segments along the axis (>= 1); default gives near-square cells,
        ``round(nu h / (2 pi R))``.
    diagonal : {"same", "alternate"}
        Triangulation variant.

    Returns
    -------
    vertices : (nu (nv + 1), 3) float64
    faces : (2 nu nv, 3) int64, normals pointing away from the axis.
    """
    R, h = check_positive("R", R), check_positive("h", h)
    nu = check_count("nu", nu, 3)
    if nv is None:
        nv = max(1, round(nu * h / (2 * np.pi * R)))
    nv = check_count("nv", nv, 1)
    u = 2 * np.pi * np.arange(nu) / nu
    z = h * np.arange(nv + 1) / nv
    U, Z = np.meshgrid(u, z, indexing="ij")
    verts = np.column_stack([(R * np.cos(U)).ravel(), (R * np.sin(U)).ravel(), Z.ravel()])
    return verts, _grid_faces(nu, nv, False, diagonal)


def uv_sphere(n_lat: int = 16, n_lon: int = 32, radius: float = 1.0) -> tuple[Array, Array]:
    """Latitude-longitude sphere with a vertex at each pole.

    Parameters
    ----------
    n_lat : int
        Segments from pole to pole (>= 2); ``n_lat - 1`` rings of ``n_lon`` vertices.
    n_lon : int
        Segments around the z axis (>= 3).
    radius : float
        Sphere radius.

    Returns
    -------
    vertices : (n_lon (n_lat - 1) + 2, 3) float64
    faces : (2 n_lon (n_lat - 1), 3) int64, outward normals.
    """
    n_lat, n_lon = check_count("n_lat", n_lat, 2), check_count("n_lon", n_lon, 3)
    radius = check_positive("radius", radius)
    theta = np.pi * np.arange(1, n_lat) / n_lat  # polar angle of the rings
    phi = 2 * np.pi * np.arange(n_lon) / n_lon
    T, P = np.meshgrid(theta, phi, indexing="ij")  # ring-major
    ring = np.column_stack(
        [(np.sin(T) * np.cos(P)).ravel(), (np.sin(T) * np.sin(P)).ravel(), np.cos(T).ravel()]
    )
    verts = radius * np.vstack([ring, [[0.0, 0.0, 1.0]], [[0.0, 0.0, -1.0]]])
    north, south = n_lon * (n_lat - 1), n_lon * (n_lat - 1) + 1
    k = np.arange(n_lon)
    k1 = (k + 1) % n_lon
    faces = [np.column_stack([np.full(n_lon, north), k, k1])]
    if n_lat > 2:
        i, kk = (a.ravel() for a in np.meshgrid(np.arange(n_lat - 2), k, indexing="ij"))
        a = i * n_lon + kk
        b = i * n_lon + (kk + 1) % n_lon
        c = (i + 1) * n_lon + (kk + 1) % n_lon
        d = (i + 1) * n_lon + kk
        faces += [np.column_stack([a, d, c]), np.column_stack([a, c, b])]
    last = (n_lat - 2) * n_lon
    faces.append(np.column_stack([np.full(n_lon, south), last + k1, last + k]))
    return verts, np.concatenate(faces).astype(np.int64)


def _icosahedron() -> tuple[Array, Array]:
    t = (1.0 + np.sqrt(5.0)) / 2.0
    v = np.array(
        [
            [-1, t, 0],
            [1, t, 0],
            [-1, -t, 0],
            [1, -t, 0],
            [0, -1, t],
            [0, 1, t],
            [0, -1, -t],
            [0, 1, -t],
            [t, 0, -1],
            [t, 0, 1],
            [-t, 0, -1],
            [-t, 0, 1],
        ],
        dtype=np.float64,
    )
    f = np.array(
        [
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ],
        dtype=np.int64,
    )
    return v / np.linalg.norm(v, axis=1, keepdims=True), f


def sphere_projection(
    radius: float = 1.0, center: ArrayLike | None = None
) -> Callable[[Array], Array]:
    """Closest-point map onto the sphere ``|x - center| = radius`` (for :func:`subdivide`)."""
    radius = check_positive("radius", radius)
    c = np.zeros(3) if center is None else np.asarray(center, dtype=np.float64)

    def project(x: Array) -> Array:
        d = x - c
        return c + radius * d / np.linalg.norm(d, axis=1, keepdims=True)

    return project


def sphere(subdivisions: int = 3, radius: float = 1.0) -> tuple[Array, Array]:
    """Icosphere: the icosahedron refined ``subdivisions`` times 1-to-4, projected to the sphere.

    Parameters
    ----------
    subdivisions : int
        Number of refinements (>= 0); ``10 * 4**s + 2`` vertices, ``20 * 4**s`` faces.
    radius : float
        Sphere radius.

    Returns
    -------
    vertices : (10 * 4**s + 2, 3) float64, all at distance ``radius`` from the origin.
    faces : (20 * 4**s, 3) int64, outward normals.
    """
    subdivisions = check_count("subdivisions", subdivisions, 0)
    radius = check_positive("radius", radius)
    v, f = _icosahedron()
    proj = sphere_projection(1.0)
    for _ in range(subdivisions):
        v, f = subdivide(v, f, project=proj)
    return radius * v, f


def torus_projection(R: float = 1.0, r: float = 0.4) -> Callable[[Array], Array]:
    """Closest-point map onto the torus of revolution of :func:`torus` (for :func:`subdivide`)."""
    R, r = check_positive("R", R), check_positive("r", r)

    def project(x: Array) -> Array:
        rho = np.hypot(x[:, 0], x[:, 1])
        core = np.column_stack([R * x[:, 0] / rho, R * x[:, 1] / rho, np.zeros(len(x))])
        d = x - core
        return core + r * d / np.linalg.norm(d, axis=1, keepdims=True)

    return project


def cylinder_projection(R: float = 1.0) -> Callable[[Array], Array]:
    """Closest-point map onto the infinite cylinder of radius ``R`` around the z axis."""
    R = check_positive("R", R)

    def project(x: Array) -> Array:
        rho = np.hypot(x[:, 0], x[:, 1])
        return np.column_stack([R * x[:, 0] / rho, R * x[:, 1] / rho, x[:, 2]])

    return project


def flat_torus_r4_projection(r1: float = 1.0, r2: float = 2.0) -> Callable[[Array], Array]:
    """Closest-point map onto the flat torus of :func:`flat_torus_r4`.

    A projected edge midpoint of a grid mesh is exactly the grid point at the mid parameter, so
    :func:`subdivide` with this map reproduces the grid mesh at twice the resolution.
    """
    r1, r2 = check_positive("r1", r1), check_positive("r2", r2)

    def project(x: Array) -> Array:
        a, b = x[:, :2], x[:, 2:]
        return np.column_stack(
            [
                r1 * a / np.linalg.norm(a, axis=1, keepdims=True),
                r2 * b / np.linalg.norm(b, axis=1, keepdims=True),
            ]
        )

    return project


def two_components(
    torus_kwargs: dict | None = None, sphere_subdivisions: int = 3
) -> tuple[Array, Array]:
    """A torus (:func:`torus`) and a unit sphere (:func:`sphere`) side by side, disjoint.

    The sphere is centred at ``(R + r + 2, 0, 0)``; torus vertices come first.

    Returns
    -------
    vertices : (n_t + n_s, 3) float64
    faces : (m_t + m_s, 3) int64, outward normals; two components, total genus 1.
    """
    kw = dict(torus_kwargs or {})
    vt, ft = torus(**kw)
    vs, fs = sphere(sphere_subdivisions)
    shift = np.abs(vt[:, 0]).max() + 2.0
    vs = vs + np.array([shift, 0.0, 0.0])
    return np.vstack([vt, vs]), np.vstack([ft, fs + len(vt)])
