"""Implicit surfaces: marching tetrahedra on a grid, then smoothing on the exact level set;
genus-g surfaces as smooth unions of tori."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike
from scipy.sparse import coo_matrix

from ..checks import check_count, check_positive
from ..level_sets import marching_tetrahedra
from ..tolerances import tol

Array = np.ndarray
ScalarField = Callable[[Array, Array, Array], Array]


def _grid_spec(
    bounds: ArrayLike, resolution: int | tuple[int, int, int]
) -> tuple[Array, Array, Array]:
    b = np.asarray(bounds, dtype=np.float64)
    if b.shape != (2, 3) or not np.all(np.isfinite(b)) or np.any(b[1] <= b[0]):
        raise ValueError(
            f"bounds must be [[xmin, ymin, zmin], [xmax, ymax, zmax]] with max > min, got {b.tolist()}"
        )
    lo, ext = b[0], b[1] - b[0]
    if np.ndim(resolution) == 0:
        res = check_count("resolution", resolution, 2)  # type: ignore[arg-type]
        h = ext.max() / res
        cells = np.maximum(np.ceil(ext / h - tol.ceil_slack).astype(np.int64), 2)
        spacing = np.full(3, h)
        lo = lo - 0.5 * (cells * h - ext)  # centre the grid on the box
    else:
        cells = np.array([check_count("resolution", r, 2) for r in resolution], dtype=np.int64)  # type: ignore[union-attr]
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
    fd = tol.gradient_step * h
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
    d = -(val / np.maximum((grad * grad).sum(axis=1), tol.tiny_norm))[:, None] * grad
    ln = np.linalg.norm(d, axis=1, keepdims=True)
    return x + d * np.minimum(1.0, 0.5 * h / np.maximum(ln, tol.tiny_norm))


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
    smoothing_steps = check_count("smoothing_steps", smoothing_steps, 0)
    newton_steps = check_count("newton_steps", newton_steps, 0)
    lo, spacing, cells = _grid_spec(bounds, resolution)
    axes = [lo[k] + spacing[k] * np.arange(cells[k] + 1) for k in range(3)]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    values = _evaluate(f, np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])).reshape(X.shape)
    if not np.all(np.isfinite(values)):
        bad = np.argwhere(~np.isfinite(values))[0]
        raise ValueError(
            f"the scalar field is not finite at grid point {[float(a[i]) for a, i in zip(axes, bad, strict=True)]}"
        )
    faces_of_box = np.concatenate(
        [values[[0, -1]].ravel(), values[:, [0, -1]].ravel(), values[:, :, [0, -1]].ravel()]
    )
    if np.any(faces_of_box <= 0):
        raise ValueError(
            f"the surface is not enclosed by bounds: f <= 0 at {(faces_of_box <= 0).sum()} grid "
            "points on the box boundary; enlarge the bounds"
        )
    verts, faces = marching_tetrahedra(values, lo, spacing, clamp)
    if len(faces) == 0:
        raise ValueError(
            "f has no sign change on the grid: the zero level set is empty or "
            "thinner than a grid cell; refine the resolution or check f"
        )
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
    grad = _value_and_gradient(f, centroid, tol.gradient_step * h)[1]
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
    g = check_count("g", g, 0)
    resolution = check_count("resolution", resolution, 3)
    R, r = check_positive("R", R), check_positive("r", r)
    if r >= R:
        raise ValueError(f"the tube radius r={r} must be smaller than R={R} to leave a hole")
    b = 0.2 * r if blend is None else check_positive("blend", blend)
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
    return implicit_surface(
        field, np.array([-half, half]), resolution=(nx, ny, nz), smoothing_steps=smoothing_steps
    )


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
