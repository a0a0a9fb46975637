"""Synthetic triangle meshes built in code, and small mesh transformations for tests.

Every shape function returns ``(vertices, faces)``:

* ``vertices`` : (n, 3) float64 (``flat_torus_r4``: (n, 4)),
* ``faces`` : (m, 3) int64, counter-clockwise seen from outside (outward normals for closed
  surfaces in R^3, normals pointing to +z for planar shapes), consistently oriented, manifold,
  every vertex referenced, no zero-area face.

Parametric shapes (:func:`torus`, :func:`flat_torus_r4`, :func:`cylinder`, :func:`uv_sphere`)
count grid segments, :func:`sphere` counts refinements, the planar shapes count edge lengths per
radius; doubling a count halves the edge length. Implicit surfaces (:func:`implicit_surface`,
:func:`genus_surface`) come from marching tetrahedra on a grid followed by smoothing on the exact
level set. :func:`subdivide` with a ``*_projection`` map refines a mesh onto the exact surface for
convergence studies.

>>> v, f = torus(nu=16, nv=8)
>>> v.shape, f.shape
((128, 3), (256, 3))
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike
from scipy.sparse import coo_matrix
from scipy.spatial import Delaunay

Array = np.ndarray
Diagonal = Literal["same", "alternate"]

__all__ = [
    "cylinder",
    "cylinder_projection",
    "deform",
    "disk",
    "disk_with_holes",
    "distance_along_edges",
    "flat_torus_r4",
    "flat_torus_r4_projection",
    "genus_surface",
    "implicit_surface",
    "kuhn_tets",
    "marching_tetrahedra",
    "pair_of_pants",
    "permute",
    "rigid_motion",
    "sphere",
    "sphere_projection",
    "subdivide",
    "thicken_loop",
    "torus",
    "torus_projection",
    "two_components",
    "uv_sphere",
    "vertex_normals",
]


# --------------------------------------------------------------------------------------------
# structured grids
# --------------------------------------------------------------------------------------------


def _check_count(name: str, value: int, minimum: int) -> int:
    if int(value) != value or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _check_positive(name: str, value: float) -> float:
    if not np.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return float(value)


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
    R, r = _check_positive("R", R), _check_positive("r", r)
    if r >= R:
        raise ValueError(f"the tube radius r={r} must be smaller than R={R} for an embedded torus")
    nu, nv = _check_count("nu", nu, 3), _check_count("nv", nv, 3)
    u = 2 * np.pi * np.arange(nu) / nu
    v = 2 * np.pi * np.arange(nv) / nv
    U, V = np.meshgrid(u, v, indexing="ij")
    rho = R + r * np.cos(V)
    verts = np.column_stack([(rho * np.cos(U)).ravel(), (rho * np.sin(U)).ravel(),
                             (r * np.sin(V)).ravel()])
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
    r1, r2 = _check_positive("r1", r1), _check_positive("r2", r2)
    if nu is None:
        nu = 32 if nv is None else max(3, round(nv * r1 / r2))
    if nv is None:
        nv = max(3, round(nu * r2 / r1))
    nu, nv = _check_count("nu", nu, 3), _check_count("nv", nv, 3)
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
    R, h = _check_positive("R", R), _check_positive("h", h)
    nu = _check_count("nu", nu, 3)
    if nv is None:
        nv = max(1, round(nu * h / (2 * np.pi * R)))
    nv = _check_count("nv", nv, 1)
    u = 2 * np.pi * np.arange(nu) / nu
    z = h * np.arange(nv + 1) / nv
    U, Z = np.meshgrid(u, z, indexing="ij")
    verts = np.column_stack([(R * np.cos(U)).ravel(), (R * np.sin(U)).ravel(), Z.ravel()])
    return verts, _grid_faces(nu, nv, False, diagonal)


def uv_sphere(
    n_lat: int = 16, n_lon: int = 32, radius: float = 1.0
) -> tuple[Array, Array]:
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
    n_lat, n_lon = _check_count("n_lat", n_lat, 2), _check_count("n_lon", n_lon, 3)
    radius = _check_positive("radius", radius)
    theta = np.pi * np.arange(1, n_lat) / n_lat  # polar angle of the rings
    phi = 2 * np.pi * np.arange(n_lon) / n_lon
    T, P = np.meshgrid(theta, phi, indexing="ij")  # ring-major
    ring = np.column_stack([(np.sin(T) * np.cos(P)).ravel(), (np.sin(T) * np.sin(P)).ravel(),
                            np.cos(T).ravel()])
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
        [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0],
         [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
         [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]],
        dtype=np.float64,
    )
    f = np.array(
        [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
         [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
         [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
         [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]],
        dtype=np.int64,
    )
    return v / np.linalg.norm(v, axis=1, keepdims=True), f


def sphere_projection(radius: float = 1.0, center: ArrayLike | None = None) -> Callable[[Array], Array]:
    """Closest-point map onto the sphere ``|x - center| = radius`` (for :func:`subdivide`)."""
    radius = _check_positive("radius", radius)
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
    subdivisions = _check_count("subdivisions", subdivisions, 0)
    radius = _check_positive("radius", radius)
    v, f = _icosahedron()
    proj = sphere_projection(1.0)
    for _ in range(subdivisions):
        v, f = subdivide(v, f, project=proj)
    return radius * v, f


def torus_projection(R: float = 1.0, r: float = 0.4) -> Callable[[Array], Array]:
    """Closest-point map onto the torus of revolution of :func:`torus` (for :func:`subdivide`)."""
    R, r = _check_positive("R", R), _check_positive("r", r)

    def project(x: Array) -> Array:
        rho = np.hypot(x[:, 0], x[:, 1])
        core = np.column_stack([R * x[:, 0] / rho, R * x[:, 1] / rho, np.zeros(len(x))])
        d = x - core
        return core + r * d / np.linalg.norm(d, axis=1, keepdims=True)

    return project


def cylinder_projection(R: float = 1.0) -> Callable[[Array], Array]:
    """Closest-point map onto the infinite cylinder of radius ``R`` around the z axis."""
    R = _check_positive("R", R)

    def project(x: Array) -> Array:
        rho = np.hypot(x[:, 0], x[:, 1])
        return np.column_stack([R * x[:, 0] / rho, R * x[:, 1] / rho, x[:, 2]])

    return project


def flat_torus_r4_projection(r1: float = 1.0, r2: float = 2.0) -> Callable[[Array], Array]:
    """Closest-point map onto the flat torus of :func:`flat_torus_r4`.

    A projected edge midpoint of a grid mesh is exactly the grid point at the mid parameter, so
    :func:`subdivide` with this map reproduces the grid mesh at twice the resolution.
    """
    r1, r2 = _check_positive("r1", r1), _check_positive("r2", r2)

    def project(x: Array) -> Array:
        a, b = x[:, :2], x[:, 2:]
        return np.column_stack([r1 * a / np.linalg.norm(a, axis=1, keepdims=True),
                                r2 * b / np.linalg.norm(b, axis=1, keepdims=True)])

    return project


# --------------------------------------------------------------------------------------------
# planar shapes
# --------------------------------------------------------------------------------------------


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
    und, count = np.unique(np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]),
                                   axis=1), axis=0, return_counts=True)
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
    radius = _check_positive("radius", radius)
    n = _check_count("n", n, 2)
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
    n_holes = _check_count("n_holes", n_holes, 0)
    radius, hole_radius = _check_positive("radius", radius), _check_positive("hole_radius", hole_radius)
    n = _check_count("n", n, 2)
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


def pair_of_pants(radius: float = 1.0, hole_radius: float = 0.25, n: int = 24) -> tuple[Array, Array]:
    """Pair of pants (sphere minus three disks), realised as a planar disk with two holes.

    Same parameters as :func:`disk_with_holes` with ``n_holes=2``: three boundary loops,
    Euler characteristic -1.
    """
    return disk_with_holes(2, radius=radius, hole_radius=hole_radius, n=n)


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


# --------------------------------------------------------------------------------------------
# transformations
# --------------------------------------------------------------------------------------------


def _as_vertices(vertices: Array) -> Array:
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] < 1:
        raise ValueError(f"vertices must be an (n, d) array, got shape {v.shape}")
    return v


def _as_faces(faces: Array, n_vertices: int) -> Array:
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"faces must be an (m, 3) integer array, got shape {f.shape} ({f.dtype})")
    f = f.astype(np.int64)
    if f.size and (f.min() < 0 or f.max() >= n_vertices):
        raise ValueError(
            f"faces reference vertex {int(f.max() if f.max() >= n_vertices else f.min())}, "
            f"but there are {n_vertices} vertices"
        )
    return f


def rigid_motion(vertices: Array, seed: int = 0, scale: float = 1.0) -> Array:
    """Apply a random proper rotation, a random translation and optionally a uniform scale.

    ``x -> scale * Q x + t`` with ``Q`` uniform (Haar) in SO(d), ``t ~ N(0, L^2 I)`` where ``L``
    is the bounding-box diagonal. Works in any dimension d; orientation is preserved.

    Parameters
    ----------
    vertices : (n, d) array
    seed : int
        Seed of ``numpy.random.default_rng``.
    scale : float
        Uniform scale factor (> 0).

    Returns
    -------
    (n, d) float64
    """
    v = _as_vertices(vertices)
    scale = _check_positive("scale", scale)
    d = v.shape[1]
    rng = np.random.default_rng(seed)
    q, rr = np.linalg.qr(rng.standard_normal((d, d)))
    q = q * np.sign(np.diag(rr))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    size = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0))) if len(v) else 1.0
    t = rng.standard_normal(d) * size
    return scale * (v @ q.T) + t


def permute(vertices: Array, faces: Array, seed: int = 0) -> tuple[Array, Array, Array]:
    """Randomly renumber vertices, reorder faces and rotate each face's corners cyclically.

    The surface and its orientation are unchanged.

    Parameters
    ----------
    vertices : (n, d) array
    faces : (m, 3) int array
    seed : int
        Seed of ``numpy.random.default_rng``.

    Returns
    -------
    vertices : (n, d) float64
        ``new_vertices[i] == vertices[vertex_perm[i]]``.
    faces : (m, 3) int64
        Every new face, mapped back through ``vertex_perm``, is an old face up to a cyclic
        rotation of its corners.
    vertex_perm : (n,) int64
        New vertex ``i`` is old vertex ``vertex_perm[i]``; an old per-vertex array ``x`` becomes
        ``x[vertex_perm]``.
    """
    v = _as_vertices(vertices)
    f = _as_faces(faces, len(v))
    rng = np.random.default_rng(seed)
    perm = rng.permutation(len(v)).astype(np.int64)
    inverse = np.empty_like(perm)
    inverse[perm] = np.arange(len(perm))
    nf = inverse[f][rng.permutation(len(f))]
    shift = rng.integers(0, 3, size=len(nf))
    nf = np.take_along_axis(nf, (np.arange(3)[None, :] + shift[:, None]) % 3, axis=1)
    return v[perm], nf, perm


def subdivide(
    vertices: Array,
    faces: Array,
    project: Callable[[Array], Array] | None = None,
) -> tuple[Array, Array]:
    """1-to-4 midpoint subdivision.

    Old vertices keep their indices; the midpoint of edge ``k`` of the sorted unique edge list
    (pairs ``i < j``, lexicographic) becomes vertex ``n + k``. Face ``(a, b, c)`` is replaced by
    ``(a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca)`` so orientation is kept.

    Parameters
    ----------
    vertices : (n, d) array
    faces : (m, 3) int array
    project : callable, optional
        Maps the (k, d) array of new midpoints to points on the exact surface, e.g.
        :func:`sphere_projection`; old vertices are not moved.

    Returns
    -------
    vertices : (n + E, d) float64
    faces : (4 m, 3) int64
    """
    v = _as_vertices(vertices)
    f = _as_faces(faces, len(v))
    half = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    edges, inv = np.unique(np.sort(half, axis=1), axis=0, return_inverse=True)
    inv = inv.reshape(3, -1).T + len(v)  # (m, 3): midpoint of edges (01, 12, 20)
    mid = 0.5 * (v[edges[:, 0]] + v[edges[:, 1]])
    if project is not None:
        mid = np.asarray(project(mid), dtype=np.float64)
        if mid.shape != (len(edges), v.shape[1]):
            raise ValueError(
                f"project must return an array of shape {(len(edges), v.shape[1])}, got {mid.shape}"
            )
    a, b, c = f[:, 0], f[:, 1], f[:, 2]
    ab, bc, ca = inv[:, 0], inv[:, 1], inv[:, 2]
    nf = np.concatenate([
        np.column_stack([a, ab, ca]),
        np.column_stack([ab, b, bc]),
        np.column_stack([ca, bc, c]),
        np.column_stack([ab, bc, ca]),
    ])
    return np.vstack([v, mid]), nf.astype(np.int64)


def deform(vertices: Array, amplitude: float = 0.02, seed: int = 0, modes: int = 3) -> Array:
    """Mild smooth non-rigid deformation by a low-frequency displacement field.

    ``x -> x + amplitude * L * sum_k c_k sin(2 pi w_k . (x - x0) / L + phi_k)`` with ``L`` the
    bounding-box diagonal, ``x0`` the centroid, random unit directions ``w_k``, random phases and
    coefficient vectors ``c_k`` normalised so that ``sum_k |c_k| = 1``. Displacements are at most
    ``amplitude * L`` and the displacement gradient is below ``2 pi amplitude``, so for
    ``amplitude < 0.1`` the map stays a smooth bijection close to the identity.

    Parameters
    ----------
    vertices : (n, d) array
    amplitude : float
        Relative size of the displacement (>= 0; 0 returns a copy).
    seed : int
        Seed of ``numpy.random.default_rng``.
    modes : int
        Number of sinusoidal modes (>= 1).

    Returns
    -------
    (n, d) float64
    """
    v = _as_vertices(vertices)
    if not np.isfinite(amplitude) or amplitude < 0:
        raise ValueError(f"amplitude must be a finite number >= 0, got {amplitude!r}")
    modes = _check_count("modes", modes, 1)
    d = v.shape[1]
    rng = np.random.default_rng(seed)
    size = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
    w = rng.standard_normal((modes, d))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    phase = rng.uniform(0, 2 * np.pi, modes)
    c = rng.standard_normal((modes, d))
    c /= np.linalg.norm(c, axis=1).sum()
    arg = 2 * np.pi * ((v - v.mean(axis=0)) @ w.T) / size + phase  # (n, modes)
    return v + amplitude * size * (np.sin(arg) @ c)


# --------------------------------------------------------------------------------------------
# implicit surfaces: marching tetrahedra
# --------------------------------------------------------------------------------------------

ScalarField = Callable[[Array, Array, Array], Array]

#: Local edges of a tetrahedron (vertex pairs).
_TET_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]], dtype=np.int64)


def _marching_table() -> tuple[Array, Array]:
    """For each of the 16 inside/outside patterns of a positively oriented tetrahedron, the cycle
    of crossed local edges (padded with -1) ordered so that its normal points from inside (f < 0)
    to outside (f > 0), and the cycle length (0, 3 or 4)."""
    ref = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)
    cycles = -np.ones((16, 4), dtype=np.int64)
    sizes = np.zeros(16, dtype=np.int64)
    for code in range(16):
        inside = np.array([(code >> k) & 1 for k in range(4)], dtype=bool)
        crossed = [e for e in range(6) if inside[_TET_EDGES[e, 0]] != inside[_TET_EDGES[e, 1]]]
        if not crossed:
            continue
        order = [crossed.pop(0)]  # walk the polygon: consecutive crossed edges share a tet face
        while crossed:
            prev = set(_TET_EDGES[order[-1]].tolist())
            nxt = next(e for e in crossed if len(prev & set(_TET_EDGES[e].tolist())) == 1)
            crossed.remove(nxt)
            order.append(nxt)
        mid = ref[_TET_EDGES[order]].mean(axis=1)
        normal = np.zeros(3)
        for k in range(len(order)):  # Newell's polygon normal
            normal += np.cross(mid[k], mid[(k + 1) % len(order)])
        outward = ref[~inside].mean(axis=0) - ref[inside].mean(axis=0)
        if normal @ outward < 0:
            order = order[::-1]
        cycles[code, : len(order)] = order
        sizes[code] = len(order)
    return cycles, sizes


_CYCLES, _CYCLE_SIZES = _marching_table()


def kuhn_tets(swap: tuple[int, int] = (1, 2)) -> Array:
    """The 6 tetrahedra of the Kuhn (Freudenthal) split of the unit cube as corner offsets.

    Tetrahedron ``t`` walks from corner (0, 0, 0) to (1, 1, 1) one axis step at a time, the axes
    in the ``t``-th permutation of (0, 1, 2) in lexicographic order. The split is translation
    invariant, so neighbouring cubes agree on their shared faces.

    Parameters
    ----------
    swap : (2,) int
        The two corners exchanged in a negatively oriented walk to orient it positively (this only
        fixes the corner order within those tetrahedra).

    Returns
    -------
    (6, 4, 3) int64
        Corner offsets, every tetrahedron positively oriented.
    """
    i, j = swap
    fix = np.arange(4)
    fix[[i, j]] = fix[[j, i]]
    tets = []
    for perm in ([0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]):
        p = np.zeros((4, 3), dtype=np.int64)
        for k, axis in enumerate(perm):
            p[k + 1] = p[k]
            p[k + 1, axis] += 1
        if np.linalg.det((p[1:] - p[0]).astype(float)) < 0:
            p = p[fix]
        tets.append(p)
    return np.array(tets)


_KUHN = kuhn_tets()


def _grid_spec(bounds: ArrayLike, resolution: int | tuple[int, int, int]) -> tuple[Array, Array, Array]:
    b = np.asarray(bounds, dtype=np.float64)
    if b.shape != (2, 3) or not np.all(np.isfinite(b)) or np.any(b[1] <= b[0]):
        raise ValueError(
            f"bounds must be [[xmin, ymin, zmin], [xmax, ymax, zmax]] with max > min, got {b.tolist()}"
        )
    lo, ext = b[0], b[1] - b[0]
    if np.ndim(resolution) == 0:
        res = _check_count("resolution", resolution, 2)  # type: ignore[arg-type]
        h = ext.max() / res
        cells = np.maximum(np.ceil(ext / h - 1e-9).astype(np.int64), 2)
        spacing = np.full(3, h)
        lo = lo - 0.5 * (cells * h - ext)  # centre the grid on the box
    else:
        cells = np.array([_check_count("resolution", r, 2) for r in resolution], dtype=np.int64)  # type: ignore[union-attr]
        if cells.shape != (3,):
            raise ValueError(f"resolution must be an int or 3 ints, got {resolution!r}")
        spacing = ext / cells
    return lo, spacing, cells


def _evaluate(f: ScalarField, x: Array) -> Array:
    val = np.asarray(f(x[:, 0], x[:, 1], x[:, 2]), dtype=np.float64)
    if val.shape != (len(x),):
        raise ValueError(
            f"the scalar field must return one value per point: called with {len(x)} points, "
            f"returned shape {val.shape}"
        )
    return val


def _value_and_gradient(f: ScalarField, x: Array, step: float) -> tuple[Array, Array]:
    """f and its forward-difference gradient at the (n, 3) points x, in one call of f."""
    n = len(x)
    probe = np.concatenate([x, x + [step, 0.0, 0.0], x + [0.0, step, 0.0], x + [0.0, 0.0, step]])
    val = _evaluate(f, probe).reshape(4, n)
    return val[0], ((val[1:] - val[0]) / step).T


def marching_tetrahedra(
    values: Array,
    origin: ArrayLike = (0.0, 0.0, 0.0),
    spacing: ArrayLike = 1.0,
    clamp: float = 0.05,
) -> tuple[Array, Array]:
    """Zero level set of values sampled on a regular grid, by marching tetrahedra.

    Every grid cube is split into the 6 Kuhn tetrahedra around its main diagonal (the same split
    in every cube, so neighbouring pieces match), each tetrahedron crossed by the level set gives
    a triangle or a quad (split along its shorter diagonal), and vertices on shared grid edges are
    welded. Inside is ``values < 0`` (a value of exactly 0 counts as outside). If the values on the grid boundary are >= 0 the result is a closed,
    consistently oriented 2-manifold (possibly with several components) whose normals point from
    inside to outside.

    Parameters
    ----------
    values : (nx + 1, ny + 1, nz + 1) array
        Samples at nodes ``origin + (i, j, k) * spacing``.
    origin : (3,) array_like
        Position of node (0, 0, 0).
    spacing : float or (3,) array_like
        Grid step per axis (> 0).
    clamp : float
        Crossings are linearly interpolated along grid edges and then kept at least ``clamp``
        edge lengths away from both nodes (0 <= clamp < 0.5). This never changes the
        connectivity and bounds every triangle away from degeneracy, at a geometric cost of at
        most ``clamp`` grid steps.

    Returns
    -------
    vertices : (n, 3) float64
        One vertex per crossed grid edge.
    faces : (m, 3) int64

    A single inside node is wrapped by one vertex on each of its 14 Kuhn-grid edges:

    >>> g = np.indices((3, 3, 3)).astype(float) - 1.0
    >>> v, f = marching_tetrahedra((g**2).sum(axis=0) - 0.5, origin=(-1, -1, -1))
    >>> v.shape, f.shape
    ((14, 3), (24, 3))
    """
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 3 or min(values.shape) < 2:
        raise ValueError(f"values must be a 3-D grid with at least 2 nodes per axis, got shape "
                         f"{values.shape}")
    if not np.all(np.isfinite(values)):
        raise ValueError(f"values contain {int((~np.isfinite(values)).sum())} NaN or inf entries")
    if not 0 <= clamp < 0.5:
        raise ValueError(f"clamp must be in [0, 0.5), got {clamp!r}")
    lo = np.broadcast_to(np.asarray(origin, dtype=np.float64), (3,))
    spacing = np.broadcast_to(np.asarray(spacing, dtype=np.float64), (3,))
    if np.any(spacing <= 0) or not np.all(np.isfinite(spacing)):
        raise ValueError(f"spacing must be positive, got {spacing.tolist()}")
    shape = np.array(values.shape)
    strides = np.array([shape[1] * shape[2], shape[2], 1], dtype=np.int64)
    inside = values < 0
    # cells whose 8 corners do not all agree
    corners = [inside[i : i + shape[0] - 1, j : j + shape[1] - 1, k : k + shape[2] - 1]
               for i in (0, 1) for j in (0, 1) for k in (0, 1)]
    any_in = np.logical_or.reduce(corners)
    all_in = np.logical_and.reduce(corners)
    cell = np.argwhere(any_in & ~all_in)  # (c, 3)
    if len(cell) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    # node ids of the corners of the 6 tets of each active cell: (c * 6, 4)
    node = ((cell[:, None, None, :] + _KUHN[None]) @ strides).reshape(-1, 4)
    flat_in = inside.ravel()
    code = (flat_in[node] * np.array([1, 2, 4, 8])).sum(axis=1)
    size = _CYCLE_SIZES[code]
    active = size > 0
    node, code, size = node[active], code[active], size[active]
    cyc = _CYCLES[code]  # (t, 4) local edge ids
    # global crossing-edge keys: (lower node id, higher node id) of each local edge
    ea = np.take_along_axis(node, _TET_EDGES[np.maximum(cyc, 0), 0], axis=1)
    eb = np.take_along_axis(node, _TET_EDGES[np.maximum(cyc, 0), 1], axis=1)
    lo_id, hi_id = np.minimum(ea, eb), np.maximum(ea, eb)
    n_nodes = int(np.prod(shape))
    key = np.where(cyc >= 0, lo_id * n_nodes + hi_id, -1)
    valid = cyc >= 0
    ukey, vid = np.unique(key[valid], return_inverse=True)
    corner = -np.ones(key.shape, dtype=np.int64)
    corner[valid] = vid
    # vertex positions on the crossing edges
    a, b = ukey // n_nodes, ukey % n_nodes
    flat = values.ravel()
    t = np.clip(flat[a] / (flat[a] - flat[b]), clamp, 1 - clamp)
    pa = lo + np.column_stack(np.unravel_index(a, values.shape)) * spacing
    pb = lo + np.column_stack(np.unravel_index(b, values.shape)) * spacing
    verts = pa + t[:, None] * (pb - pa)
    tri = corner[size == 3, :3]
    quad = corner[size == 4]
    # split each quad along its shorter diagonal
    d02 = np.linalg.norm(verts[quad[:, 0]] - verts[quad[:, 2]], axis=1)
    d13 = np.linalg.norm(verts[quad[:, 1]] - verts[quad[:, 3]], axis=1)
    use02 = (d02 <= d13)[:, None]
    q1 = np.where(use02, quad[:, [0, 1, 2]], quad[:, [0, 1, 3]])
    q2 = np.where(use02, quad[:, [0, 2, 3]], quad[:, [1, 2, 3]])
    return verts, np.concatenate([tri, q1, q2]).astype(np.int64)


def _check_closed_manifold(faces: Array) -> None:
    he = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    n = int(faces.max()) + 1
    key = np.sort(he[:, 0] * n + he[:, 1])
    twin = np.sort(he[:, 1] * n + he[:, 0])
    # every directed edge once and its reverse present: each edge lies in exactly two faces,
    # which traverse it in opposite directions
    if np.any(key[1:] == key[:-1]) or not np.array_equal(key, twin):
        raise RuntimeError(  # pragma: no cover - guards the marching table
            "marching tetrahedra produced a surface that is not a closed oriented manifold"
        )


def _smooth_on_level_set(
    f: ScalarField,
    verts: Array,
    faces: Array,
    steps: int,
    h: float,
    newton_steps: int,
) -> Array:
    """Tangential umbrella smoothing on ``f = 0``.

    Vertices are first projected by ``newton_steps`` Newton steps. Each smoothing step moves
    every vertex half-way to the mean of its neighbours within the tangent plane (normal
    ``grad f``), then takes one Newton step (the tangential move leaves the surface only to
    second order). ``newton_steps`` final steps bring every vertex back onto ``f = 0``.
    """
    n = len(verts)
    he = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    adj = coo_matrix((np.ones(len(he)), (he[:, 0], he[:, 1])), shape=(n, n)).tocsr()
    adj = adj + adj.T
    adj.data[:] = 1.0
    deg = np.asarray(adj.sum(axis=1)).ravel()
    fd = 1e-6 * h
    x = verts
    for _ in range(newton_steps):
        x = _newton_step(x, *_value_and_gradient(f, x, fd), h)
    for _ in range(steps):
        val, g = _value_and_gradient(f, x, fd)
        nrm = g / np.linalg.norm(g, axis=1, keepdims=True)
        lap = adj @ x / deg[:, None] - x
        move = 0.5 * (lap - (lap * nrm).sum(axis=1, keepdims=True) * nrm)
        # Newton step at the moved point with the linearisation taken at the old point
        x = _newton_step(x + move, val + (g * move).sum(axis=1), g, h)
    for _ in range(newton_steps):
        x = _newton_step(x, *_value_and_gradient(f, x, fd), h)
    return x


def _newton_step(x: Array, val: Array, grad: Array, h: float) -> Array:
    """``x -= f grad f / |grad f|^2``, each move limited to length ``h / 2``."""
    d = -(val / np.maximum((grad * grad).sum(axis=1), 1e-300))[:, None] * grad
    ln = np.linalg.norm(d, axis=1, keepdims=True)
    return x + d * np.minimum(1.0, 0.5 * h / np.maximum(ln, 1e-300))


def implicit_surface(
    f: ScalarField,
    bounds: ArrayLike,
    resolution: int | tuple[int, int, int] = 64,
    *,
    smoothing_steps: int = 10,
    newton_steps: int = 3,
    clamp: float = 0.05,
) -> tuple[Array, Array]:
    """Triangulate the zero level set of a scalar field by marching tetrahedra.

    The box is sampled on a regular grid, every cube split into the 6 Kuhn tetrahedra (the same
    split in every cube, so the pieces match across faces), and each tetrahedron contributes a
    triangle or a quad. Vertices on shared grid edges are welded, so the result is a closed,
    consistently oriented 2-manifold. The vertices are then smoothed tangentially and projected
    back onto ``f = 0`` by Newton steps (connectivity is never changed).

    Parameters
    ----------
    f : callable
        Vectorised ``f(x, y, z) -> values`` on 1-D arrays. Inside is ``f < 0``; face normals
        point along the gradient (outward).
    bounds : (2, 3) array_like
        ``[[xmin, ymin, zmin], [xmax, ymax, zmax]]``; f must be > 0 on the box boundary.
    resolution : int or (int, int, int)
        Grid cells along the longest box side (cubic cells; the grid is centred on the box and
        may overhang it by less than a cell), or cells per axis (the grid spans the box exactly).
        Mean edge length is about 0.5 to 0.6 grid steps.
    smoothing_steps : int
        Tangential umbrella smoothing steps, each followed by projection onto ``f = 0``. With 0
        the raw marching-tetrahedra vertices (linear interpolation on grid edges, within
        ``clamp`` grid steps of it) are returned and ``newton_steps`` is ignored.
    newton_steps : int
        Newton steps ``x -= f grad f / |grad f|^2`` (gradient by central differences) after
        extraction and after each smoothing step; 3 reach machine precision for smooth fields.
    clamp : float
        See :func:`marching_tetrahedra`.

    Raises
    ------
    ValueError
        If f is not finite on the grid, is <= 0 on the box boundary, or has no sign change.
    RuntimeError
        If smoothing folded a face against the gradient of f (resolution too coarse for f).

    Returns
    -------
    vertices : (n, 3) float64
    faces : (m, 3) int64, outward normals.

    >>> v, f = implicit_surface(lambda x, y, z: x**2 + y**2 + z**2 - 1, [[-1.5] * 3, [1.5] * 3], 12)
    >>> bool(np.allclose(np.linalg.norm(v, axis=1), 1.0))
    True
    """
    smoothing_steps = _check_count("smoothing_steps", smoothing_steps, 0)
    newton_steps = _check_count("newton_steps", newton_steps, 0)
    lo, spacing, cells = _grid_spec(bounds, resolution)
    axes = [lo[k] + spacing[k] * np.arange(cells[k] + 1) for k in range(3)]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    values = _evaluate(f, np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])).reshape(X.shape)
    if not np.all(np.isfinite(values)):
        bad = np.argwhere(~np.isfinite(values))[0]
        raise ValueError(
            f"the scalar field is not finite at grid point {[float(a[i]) for a, i in zip(axes, bad, strict=True)]}"
        )
    faces_of_box = np.concatenate([values[[0, -1]].ravel(), values[:, [0, -1]].ravel(),
                                   values[:, :, [0, -1]].ravel()])
    if np.any(faces_of_box <= 0):
        raise ValueError(
            f"the surface is not enclosed by bounds: f <= 0 at {(faces_of_box <= 0).sum()} grid "
            "points on the box boundary; enlarge the bounds"
        )
    verts, faces = marching_tetrahedra(values, lo, spacing, clamp)
    if len(faces) == 0:
        raise ValueError("f has no sign change on the grid: the zero level set is empty or "
                         "thinner than a grid cell; refine the resolution or check f")
    _check_closed_manifold(faces)
    if smoothing_steps:
        h = float(spacing.min())
        verts = _smooth_on_level_set(f, verts, faces, smoothing_steps, h, newton_steps)
        _check_normals_follow_gradient(f, verts, faces, h)
    return verts, faces


def _check_normals_follow_gradient(f: ScalarField, verts: Array, faces: Array, h: float) -> None:
    p = verts[faces]
    centroid = p.mean(axis=1)
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    grad = _value_and_gradient(f, centroid, 1e-6 * h)[1]
    bad = np.flatnonzero((normal * grad).sum(axis=1) <= 0)
    if len(bad):
        where = np.array2string(centroid[bad[0]], precision=4)
        raise RuntimeError(
            f"{len(bad)} faces of the smoothed surface point against the gradient of f (first "
            f"near {where}): the grid step {h:.4g} does not resolve f there (features, gaps or "
            "necks thinner than a few grid cells); raise the resolution"
        )


def _torus_sdf(x: Array, y: Array, z: Array, cx: float, R: float, r: float) -> Array:
    return np.sqrt((np.hypot(x - cx, y) - R) ** 2 + z**2) - r


def genus_surface(
    g: int = 2,
    resolution: int = 8,
    *,
    R: float = 1.0,
    r: float = 0.5,
    blend: float | None = None,
    smoothing_steps: int = 10,
) -> tuple[Array, Array]:
    """Closed surface of genus ``g``: ``g`` tori in a row along x, fused by a smooth union.

    Torus ``k`` has core circle radius ``R`` and tube radius ``r`` in the plane z = 0, centred at
    ``x_k = (k - (g - 1) / 2) (2 R + r)``, so neighbouring tubes overlap by ``r``. The field is
    the smooth minimum ``-b log sum_k exp(-d_k / b)`` of the torus signed distances ``d_k``
    (blend radius ``b``), triangulated by :func:`implicit_surface`. ``g = 0`` gives the sphere
    of radius ``R``.

    Parameters
    ----------
    g : int
        Genus (>= 0).
    resolution : int
        Grid cells across the tube diameter ``2 r`` (>= 3). Edge lengths are ~0.6 of the grid
        spacing; ``resolution=8`` gives ~5k vertices per handle.
    R, r : float
        Core and tube radii, ``R > r``. ``R - r`` is the radius of each hole.
    blend : float, optional
        Smooth-union radius; default ``0.2 r``.
    smoothing_steps : int
        Tangential smoothing steps (see :func:`implicit_surface`).

    Returns
    -------
    vertices : (n, 3) float64
    faces : (m, 3) int64, outward normals, Euler characteristic ``2 - 2 g``.
    """
    g = _check_count("g", g, 0)
    resolution = _check_count("resolution", resolution, 3)
    R, r = _check_positive("R", R), _check_positive("r", r)
    if r >= R:
        raise ValueError(f"the tube radius r={r} must be smaller than R={R} to leave a hole")
    b = 0.2 * r if blend is None else _check_positive("blend", blend)
    h = 2 * r / resolution
    if g == 0:
        half = np.full(3, R + 2 * h)
        field = _sphere_sdf(R)
    else:
        centers = (np.arange(g) - (g - 1) / 2) * (2 * R + r)
        pad = b * np.log(g) + 2 * h
        half = np.array([centers[-1] + R + r + pad, R + r + pad, r + pad])
        field = _torus_union(centers, R, r, b)
    nx, ny, nz = (int(c) for c in np.ceil(2 * half / h))
    return implicit_surface(field, np.array([-half, half]), resolution=(nx, ny, nz),
                            smoothing_steps=smoothing_steps)


def _sphere_sdf(radius: float) -> ScalarField:
    def field(x: Array, y: Array, z: Array) -> Array:
        return np.sqrt(x * x + y * y + z * z) - radius

    return field


def _torus_union(centers: Array, R: float, r: float, blend: float) -> ScalarField:
    """Smooth minimum ``-b log sum_k exp(-d_k / b)`` of torus signed distances (stable form)."""

    def field(x: Array, y: Array, z: Array) -> Array:
        d = np.stack([_torus_sdf(x, y, z, float(c), R, r) for c in centers])
        m = d.min(axis=0)
        return m - blend * np.log(np.exp(-(d - m) / blend).sum(axis=0))

    return field


# --------------------------------------------------------------------------------------------
# thickening a handle around a loop
# --------------------------------------------------------------------------------------------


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
    v = _as_vertices(vertices)
    if v.shape[1] != 3:
        raise ValueError(f"vertex normals need vertices in R^3, got dimension {v.shape[1]}")
    f = _as_faces(faces, len(v))
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # length = 2 * area
    n = np.column_stack([np.bincount(f.ravel(), weights=np.repeat(fn[:, j], 3), minlength=len(v))
                         for j in range(3)])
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

    v = _as_vertices(vertices)
    f = _as_faces(faces, len(v))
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
    v = _as_vertices(vertices)
    if v.shape[1] != 3:
        raise ValueError(f"thicken_loop needs vertices in R^3, got dimension {v.shape[1]}")
    f = _as_faces(faces, len(v))
    ring = np.asarray(loop, dtype=np.int64).ravel()
    if ring.size < 3:
        raise ValueError(f"a loop needs at least 3 vertices, got {ring.size}")
    if ring.min() < 0 or ring.max() >= len(v):
        bad = int(ring.min() if ring.min() < 0 else ring.max())
        raise ValueError(f"loop vertex {bad} is out of range: there are {len(v)} vertices")
    if not (np.isfinite(amount) and -1.0 < amount < 1.0):
        raise ValueError(f"amount must be in (-1, 1) (a relative change of the radius), got "
                         f"{amount!r}")
    if not (np.isfinite(plateau) and plateau >= 0):
        raise ValueError(f"plateau must be a finite number >= 0, got {plateau!r}")
    falloff = _check_positive("falloff", falloff)
    if not isinstance(smoothing, int | np.integer) or smoothing < 0:
        raise ValueError(f"smoothing must be an integer >= 0, got {smoothing!r}")
    if radius is None:
        radius = float(np.linalg.norm(v[np.roll(ring, -1)] - v[ring], axis=1).sum()) / (2 * np.pi)
    r = _check_positive("radius", radius)
    outer = (plateau + falloff) * r
    d = distance_along_edges(v, f, ring, limit=outer)
    t = np.clip((d - plateau * r) / (falloff * r), 0.0, 1.0)
    weight = np.where(t < 1.0, np.cos(0.5 * np.pi * t) ** 2, 0.0)
    normals = vertex_normals(v, f)
    if smoothing:
        half = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        adjacency = coo_matrix((np.ones(len(half)), (half[:, 0], half[:, 1])),
                               shape=(len(v), len(v)))
        adjacency = (adjacency + adjacency.T).tocsr()
        adjacency.data[:] = 1.0  # an interior edge is in two faces
        for _ in range(smoothing):
            normals = normals + adjacency @ normals
            normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    out = v + (amount * r * weight)[:, None] * normals
    before = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    after = np.cross(out[f[:, 1]] - out[f[:, 0]], out[f[:, 2]] - out[f[:, 0]])
    flipped = np.flatnonzero((before * after).sum(axis=1) <= 0)
    if flipped.size:
        raise ValueError(
            f"thickening by amount={amount} (tube radius {r:.4g}) turns {flipped.size} faces over "
            f"(first: face {int(flipped[0])}); reduce |amount| or widen falloff={falloff}"
        )
    return out
