"""Zero level sets of P1 functions on tetrahedra (marching tetrahedra), and the Kuhn split of a cube.

Inside a tetrahedron the zero set of a linear function is empty, a triangle or a quad, determined
by which vertices are negative. :data:`CYCLES` lists, for each of the 16 sign patterns, the
crossed local edges in cycle order with the normal pointing from the negative to the positive
side; :func:`cycle_triangles` turns the cycles into triangles. The grid extractor
:func:`marching_tetrahedra` and the zero surfaces of real sections on solids
(:func:`solver.solid.zero_surface`) both build on them.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "CYCLES",
    "CYCLE_SIZES",
    "LOCAL_EDGES",
    "cycle_triangles",
    "kuhn_tets",
    "marching_cycles",
    "marching_tetrahedra",
]

#: Local vertex pairs of the 6 edges of a tetrahedron.
LOCAL_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]], dtype=np.int64)


def marching_cycles() -> tuple[np.ndarray, np.ndarray]:
    """Crossed-edge cycles of a positively oriented tetrahedron for every sign pattern.

    Returns
    -------
    cycles : (16, 4) int64
        Row ``code`` (bit k set: local vertex k is negative) lists the crossed local edges
        (indices into :data:`LOCAL_EDGES`) in cycle order, padded with -1, ordered so that the
        polygon's normal points from the negative to the positive side.
    sizes : (16,) int64
        Cycle lengths: 0 (no crossing), 3 (a triangle) or 4 (a quad).
    """
    ref = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)
    cycles = -np.ones((16, 4), dtype=np.int64)
    sizes = np.zeros(16, dtype=np.int64)
    for code in range(16):
        neg = np.array([(code >> k) & 1 for k in range(4)], dtype=bool)
        crossed = [e for e in range(6) if neg[LOCAL_EDGES[e, 0]] != neg[LOCAL_EDGES[e, 1]]]
        if not crossed:
            continue
        order = [crossed.pop(0)]  # walk the polygon: consecutive crossed edges share a tet face
        while crossed:
            prev = set(LOCAL_EDGES[order[-1]].tolist())
            nxt = next(e for e in crossed if len(prev & set(LOCAL_EDGES[e].tolist())) == 1)
            crossed.remove(nxt)
            order.append(nxt)
        mid = ref[LOCAL_EDGES[order]].mean(axis=1)
        normal = np.zeros(3)
        for k in range(len(order)):  # Newell's polygon normal
            normal += np.cross(mid[k], mid[(k + 1) % len(order)])
        outward = ref[~neg].mean(axis=0) - ref[neg].mean(axis=0)
        if normal @ outward < 0:
            order = order[::-1]
        cycles[code, : len(order)] = order
        sizes[code] = len(order)
    return cycles, sizes


CYCLES, CYCLE_SIZES = marching_cycles()


def cycle_triangles(corner: np.ndarray, sizes: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Triangles of crossing cycles: triangles as they are, quads split along the shorter diagonal.

    Parameters
    ----------
    corner : (t, 4) int
        Vertex ids (rows of ``points``) of each cycle, in cycle order, padded with -1.
    sizes : (t,) int
        Cycle lengths, 3 or 4.
    points : (n, d) float
        Vertex positions (they decide the diagonal of each quad).

    Returns
    -------
    (f, 3) int64
        The triangles of all 3-cycles, then both halves of every quad, orientation kept.
    """
    tri = corner[sizes == 3, :3]
    quad = corner[sizes == 4]
    d02 = np.linalg.norm(points[quad[:, 0]] - points[quad[:, 2]], axis=1)
    d13 = np.linalg.norm(points[quad[:, 1]] - points[quad[:, 3]], axis=1)
    use02 = (d02 <= d13)[:, None]
    q1 = np.where(use02, quad[:, [0, 1, 2]], quad[:, [0, 1, 3]])
    q2 = np.where(use02, quad[:, [0, 2, 3]], quad[:, [1, 2, 3]])
    return np.concatenate([tri, q1, q2]).astype(np.int64)


def kuhn_tets(swap: tuple[int, int] = (1, 2)) -> np.ndarray:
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


def marching_tetrahedra(
    values: np.ndarray,
    origin: ArrayLike = (0.0, 0.0, 0.0),
    spacing: ArrayLike = 1.0,
    clamp: float = 0.05,
) -> tuple[np.ndarray, np.ndarray]:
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
        raise ValueError(
            f"values must be a 3-D grid with at least 2 nodes per axis, got shape {values.shape}"
        )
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
    corners = [
        inside[i : i + shape[0] - 1, j : j + shape[1] - 1, k : k + shape[2] - 1]
        for i in (0, 1)
        for j in (0, 1)
        for k in (0, 1)
    ]
    any_in = np.logical_or.reduce(corners)
    all_in = np.logical_and.reduce(corners)
    cell = np.argwhere(any_in & ~all_in)  # (c, 3)
    if len(cell) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    # node ids of the corners of the 6 tets of each active cell: (c * 6, 4)
    node = ((cell[:, None, None, :] + _KUHN[None]) @ strides).reshape(-1, 4)
    flat_in = inside.ravel()
    code = (flat_in[node] * np.array([1, 2, 4, 8])).sum(axis=1)
    size = CYCLE_SIZES[code]
    active = size > 0
    node, code, size = node[active], code[active], size[active]
    cyc = CYCLES[code]  # (t, 4) local edge ids
    # global crossing-edge keys: (lower node id, higher node id) of each local edge
    ea = np.take_along_axis(node, LOCAL_EDGES[np.maximum(cyc, 0), 0], axis=1)
    eb = np.take_along_axis(node, LOCAL_EDGES[np.maximum(cyc, 0), 1], axis=1)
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
    return verts, cycle_triangles(corner, size, verts)
