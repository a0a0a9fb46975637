"""Thickening or thinning the tube that a closed loop goes around, and its helpers: vertex normals
and distances along mesh edges."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.sparse import coo_matrix

from .checks import as_faces, as_vertices, check_positive
from .tolerances import tol

Array = np.ndarray


def vertex_normals(vertices: Array, faces: Array) -> Array:
    """Unit vertex normals: the area-weighted mean of the normals of the incident faces.

    Parameters
    ----------
    vertices : (n, 3) array
    faces : (m, 3) int array, consistently oriented (counter-clockwise seen from outside gives
        outward normals).

    Returns
    -------
    (n, 3) float64
        Unit vectors; a vertex whose face normals cancel (or that no face references) gets 0.
    """
    v = as_vertices(vertices)
    if v.shape[1] != 3:
        raise ValueError(f"vertex normals need vertices in R^3, got dimension {v.shape[1]}")
    f = as_faces(faces, len(v))
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # length = 2 * area
    n = np.column_stack(
        [np.bincount(f.ravel(), weights=np.repeat(fn[:, j], 3), minlength=len(v)) for j in range(3)]
    )
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)


def distance_along_edges(
    vertices: Array, faces: Array, sources: ArrayLike, limit: float = np.inf
) -> Array:
    """Shortest-path distance along mesh edges from the nearest of ``sources`` (Dijkstra).

    Parameters
    ----------
    vertices : (n, d) array
    faces : (m, 3) int array
    sources : (s,) int array-like
        Source vertex indices (at least one).
    limit : float
        Stop the search at this distance (units of the coordinates); vertices farther away get
        ``inf``. A finite limit makes the cost proportional to the region reached.

    Returns
    -------
    (n,) float64
        0 at the sources, ``inf`` beyond ``limit`` or in other components.
    """
    from scipy.sparse.csgraph import dijkstra

    v = as_vertices(vertices)
    f = as_faces(faces, len(v))
    src = np.unique(np.asarray(sources, dtype=np.int64).ravel())
    if src.size == 0:
        raise ValueError("sources is empty: give at least one vertex index")
    if src[0] < 0 or src[-1] >= len(v):
        bad = int(src[0] if src[0] < 0 else src[-1])
        raise ValueError(f"source vertex {bad} is out of range: there are {len(v)} vertices")
    if not limit > 0:
        raise ValueError(f"limit must be > 0, got {limit!r}")
    half = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e = np.unique(np.sort(half, axis=1), axis=0)
    w = np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1)
    graph = coo_matrix((w, (e[:, 0], e[:, 1])), shape=(len(v), len(v))).tocsr()
    return np.asarray(dijkstra(graph, directed=False, indices=src, limit=limit, min_only=True))


def thicken_loop(
    vertices: Array,
    faces: Array,
    loop: ArrayLike,
    amount: float,
    plateau: float = 1.0,
    falloff: float = 2.0,
    radius: float | None = None,
    smoothing: int = 2,
) -> Array:
    """Thicken (``amount > 0``) or thin (``amount < 0``) the tube that a closed loop goes around.

    Every vertex moves along its unit normal ``n`` by ``amount * r * w(d)``: ``r`` is the tube
    radius, estimated as the loop length over 2 pi (exact for a circular tube cut by a plane),
    ``d`` the distance along edges from the loop (:func:`distance_along_edges`) and ``w`` a
    smooth (C^1) profile: 1 for ``d <= plateau * r``, ``cos^2`` decay to 0 at
    ``d = (plateau + falloff) * r``, 0 beyond. On a round tube the radius near the loop becomes
    ``(1 + amount) r``. Around a hole (a loop on the hole's wall, a tunnel) the wall moves into
    the hole: ``amount > 0`` narrows the hole and thickens the material around it. The mesh
    connectivity, and so the topology, is unchanged.

    Parameters
    ----------
    vertices : (n, 3) array
    faces : (m, 3) int array, consistently oriented with outward normals.
    loop : (p,) int array-like
        The loop's vertices in order, the first not repeated (e.g. ``Cut.vertices`` of a loop of
        ``solver.homology.homology_basis``: its shortest loop goes around the thinnest handle).
    amount : float
        Relative change of the tube radius, ``-1 < amount < 1`` (0.25: 25 % thicker).
    plateau, falloff : float
        Widths of the fully displaced band and of the decay, in units of ``r`` (>= 0, > 0).
    radius : float, optional
        Tube radius ``r`` (units of the coordinates) instead of the estimate from the loop.
    smoothing : int
        Passes of averaging the vertex normals (:func:`vertex_normals`) over each vertex and its
        edge neighbours (>= 0), so that the directions vary smoothly across creases and noise and
        neighbouring vertices do not fold a face between them.

    Returns
    -------
    (n, 3) float64
        The moved vertices.

    Raises
    ------
    ValueError
        For a bad argument, or when the displacement turns a face over (its normal reverses):
        the tube is too thin or curved for that amount; reduce ``|amount|`` or widen ``falloff``.

    Examples
    --------
    >>> v, f = torus(R=1.0, r=0.4, nu=64, nv=32)
    >>> meridian = np.arange(32)  # vertex iu * nv + iv: the ring u = 0 around the tube
    >>> w = thicken_loop(v, f, meridian, 0.2)
    >>> core = np.array([1.0, 0.0, 0.0])
    >>> round(float(np.linalg.norm(w[meridian] - core, axis=1).mean() / 0.4), 3)
    1.2
    """
    v = as_vertices(vertices)
    if v.shape[1] != 3:
        raise ValueError(f"thicken_loop needs vertices in R^3, got dimension {v.shape[1]}")
    f = as_faces(faces, len(v))
    ring = _checked_loop(loop, len(v))
    falloff = _check_profile(amount, plateau, falloff, smoothing)
    if radius is None:
        radius = float(np.linalg.norm(v[np.roll(ring, -1)] - v[ring], axis=1).sum()) / (2 * np.pi)
    r = check_positive("radius", radius)
    d = distance_along_edges(v, f, ring, limit=(plateau + falloff) * r)
    weight = _profile(d, plateau * r, falloff * r)
    normals = _smoothed(vertex_normals(v, f), f, smoothing)
    out = v + (amount * r * weight)[:, None] * normals
    flipped = _flipped_faces(v, out, f)
    if flipped.size:
        raise ValueError(
            f"thickening by amount={amount} (tube radius {r:.4g}) turns {flipped.size} faces over "
            f"(first: face {int(flipped[0])}); reduce |amount| or widen falloff={falloff}"
        )
    return out


def _checked_loop(loop: ArrayLike, n_vertices: int) -> Array:
    """The loop's vertex ids as (p,) int64, or ValueError (fewer than 3, out of range)."""
    ring = np.asarray(loop, dtype=np.int64).ravel()
    if ring.size < 3:
        raise ValueError(f"a loop needs at least 3 vertices, got {ring.size}")
    if ring.min() < 0 or ring.max() >= n_vertices:
        bad = int(ring.min() if ring.min() < 0 else ring.max())
        raise ValueError(f"loop vertex {bad} is out of range: there are {n_vertices} vertices")
    return ring


def _check_profile(amount: float, plateau: float, falloff: float, smoothing: int) -> float:
    """ValueError for an amount outside (-1, 1), a negative plateau or smoothing, a falloff that
    is not positive; the falloff as a float."""
    if not (np.isfinite(amount) and -1.0 < amount < 1.0):
        raise ValueError(
            f"amount must be in (-1, 1) (a relative change of the radius), got {amount!r}"
        )
    if not (np.isfinite(plateau) and plateau >= 0):
        raise ValueError(f"plateau must be a finite number >= 0, got {plateau!r}")
    out = check_positive("falloff", falloff)
    if not isinstance(smoothing, int | np.integer) or smoothing < 0:
        raise ValueError(f"smoothing must be an integer >= 0, got {smoothing!r}")
    return out


def _profile(d: Array, plateau: float, falloff: float) -> Array:
    """The C^1 displacement profile of distances ``d``: 1 up to ``plateau``, ``cos^2`` decay to 0
    over ``falloff`` (both in units of the coordinates), 0 beyond."""
    t = np.clip((d - plateau) / falloff, 0.0, 1.0)
    return np.where(t < 1.0, np.cos(0.5 * np.pi * t) ** 2, 0.0)


def _smoothed(normals: Array, f: Array, passes: int) -> Array:
    """Unit normals averaged ``passes`` times over each vertex and its edge neighbours."""
    if not passes:
        return normals
    n = len(normals)
    half = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    adjacency = coo_matrix((np.ones(len(half)), (half[:, 0], half[:, 1])), shape=(n, n))
    adjacency = (adjacency + adjacency.T).tocsr()
    adjacency.data[:] = 1.0  # an interior edge is in two faces
    for _ in range(passes):
        normals = normals + adjacency @ normals
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), tol.tiny_norm)
    return normals


def _flipped_faces(before: Array, after: Array, f: Array) -> Array:
    """Ids of the faces whose normal reverses (or vanishes) between two vertex positions."""
    n0 = np.cross(before[f[:, 1]] - before[f[:, 0]], before[f[:, 2]] - before[f[:, 0]])
    n1 = np.cross(after[f[:, 1]] - after[f[:, 0]], after[f[:, 2]] - after[f[:, 0]])
    return np.flatnonzero((n0 * n1).sum(axis=1) <= 0)
