"""Refinement to a minimum resolution: midpoint subdivision of triangle and tetrahedral meshes.

A coarse mesh can describe its shape exactly (a cube of 12 triangles) while its finite-element
space is far too small for the first k eigenpairs. Midpoint subdivision splits every edge at its
midpoint: each triangle becomes four, each tetrahedron eight (Bey's rule, the interior octahedron
cut along its shortest diagonal). The new vertices lie on the old edges, so a piecewise-flat
surface (or solid) is kept exactly, and so are its topology, orientation and boundary; the P1
spectrum converges to that of the shape as O(h^2).

Arrays in, arrays out:

>>> import numpy as np
>>> v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
>>> v2, f2 = subdivide_triangles(v, np.array([[0, 1, 2]]))
>>> v2.shape, f2.shape
((6, 3), (4, 3))
>>> refinement_levels(3, 3, 1, 1.0, 1.0, min_vertices=40, max_edge=0.0)
3
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from .cuts import Cut
    from .mesh import SurfaceMesh

__all__ = [
    "MAX_LEVELS",
    "MAX_REFINED_FACES",
    "refine_mesh",
    "refine_tetrahedra",
    "refine_triangles",
    "refined_vertex_count",
    "refinement_levels",
    "subdivide_tetrahedra",
    "subdivide_triangles",
    "tet_levels",
    "unique_edges",
]

#: At most this many subdivision levels (a face becomes 4**MAX_LEVELS faces).
MAX_LEVELS = 6
#: A level is not applied when it would give more faces (tetrahedra) than this: refinement makes
#: coarse meshes describable, it never turns a large mesh into a huge one.
MAX_REFINED_FACES = 200_000


def unique_edges(cells: np.ndarray, pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique sorted edges of ``cells`` (m, c) and the edge of each local pair.

    Parameters
    ----------
    cells : (m, c) int
    pairs : (p, 2) int
        Local vertex pairs of a cell (the edges of a triangle or a tetrahedron).

    Returns
    -------
    edges : (E, 2) int64, sorted rows, lexicographic
    cell_edges : (m, p) int64, ``edges[cell_edges[t, j]]`` is the sorted pair ``pairs[j]`` of t
    """
    c = np.asarray(cells, dtype=np.int64)
    e = np.sort(c[:, pairs].reshape(-1, 2), axis=1)
    edges, inverse = np.unique(e, axis=0, return_inverse=True)
    return edges, inverse.reshape(c.shape[0], len(pairs))


_TRI_PAIRS = np.array([[0, 1], [1, 2], [2, 0]])


def subdivide_triangles(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One level of midpoint subdivision of a triangle mesh (each face into four).

    Parameters
    ----------
    vertices : (n, d) float
    faces : (m, 3) int

    Returns
    -------
    vertices : (n + E, d) float64
        The old vertices first (same indices), then one midpoint per edge.
    faces : (4m, 3) int64
        The three corner triangles then the middle one of each face, in the face's orientation.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    edges, fe = unique_edges(f, _TRI_PAIRS)
    mid = 0.5 * (v[edges[:, 0]] + v[edges[:, 1]])
    m = fe + v.shape[0]  # midpoint of edge (0,1), (1,2), (2,0)
    a, b, c = f[:, 0], f[:, 1], f[:, 2]
    m01, m12, m20 = m[:, 0], m[:, 1], m[:, 2]
    out = np.stack(
        [
            np.stack([a, m01, m20], axis=1),
            np.stack([m01, b, m12], axis=1),
            np.stack([m20, m12, c], axis=1),
            np.stack([m01, m12, m20], axis=1),
        ],
        axis=1,
    ).reshape(-1, 3)
    return np.vstack([v, mid]), out


_TET_PAIRS = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])


def subdivide_tetrahedra(vertices: np.ndarray, tets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One level of midpoint subdivision of a tetrahedral mesh (each tetrahedron into eight).

    The four corner tetrahedra keep a corner each; the octahedron left in the middle is cut along
    its shortest diagonal into four (Bey 1995 up to the choice of diagonal), so the children stay
    as well shaped as the geometry allows. Each child has the orientation (sign of its volume) of
    its parent.

    Parameters
    ----------
    vertices : (n, d) float, d >= 3
    tets : (m, 4) int

    Returns
    -------
    vertices : (n + E, d) float64
        The old vertices first, then one midpoint per edge.
    tets : (8m, 4) int64
    """
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(tets, dtype=np.int64)
    edges, te = unique_edges(t, _TET_PAIRS)
    mid = 0.5 * (v[edges[:, 0]] + v[edges[:, 1]])
    x = np.vstack([v, mid])
    m = te + v.shape[0]
    p0, p1, p2, p3 = (t[:, i] for i in range(4))
    m01, m02, m03, m12, m13, m23 = (m[:, j] for j in range(6))
    corners = [
        (p0, m01, m02, m03),
        (m01, p1, m12, m13),
        (m02, m12, p2, m23),
        (m03, m13, m23, p3),
    ]
    # the octahedron's three diagonals join midpoints of opposite edges
    diagonals = [(m01, m23), (m02, m13), (m03, m12)]
    length = np.stack([np.sum((x[i] - x[j]) ** 2, axis=1) for i, j in diagonals], axis=1)
    choice = np.argmin(length, axis=1)
    # octahedron vertices around each diagonal, as a cycle (consecutive ones share an edge)
    rings = [(m02, m03, m13, m12), (m01, m03, m23, m12), (m01, m02, m23, m13)]
    inner = []
    for d in range(4):  # the four tetrahedra of the octahedron around the chosen diagonal
        rows = []
        for (i, j), ring in zip(diagonals, rings, strict=True):
            rows.append(np.stack([i, j, ring[d], ring[(d + 1) % 4]], axis=1))
        stack = np.stack(rows, axis=0)  # (3, m, 4)
        inner.append(stack[choice, np.arange(t.shape[0])])
    children = np.stack([np.stack(c, axis=1) for c in corners] + inner, axis=1)  # (m, 8, 4)
    out = children.reshape(-1, 4)
    # give every child its parent's orientation
    parent_sign = np.sign(_signed_volumes(x, t))
    child_sign = np.sign(_signed_volumes(x, out))
    flip = child_sign != np.repeat(parent_sign, 8)
    out[flip] = out[flip][:, [1, 0, 2, 3]]
    return x, out


def _signed_volumes(x: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Signed volumes of the first three coordinates (the sign only orders the corners)."""
    p = x[:, :3]
    a = p[tets[:, 1]] - p[tets[:, 0]]
    b = p[tets[:, 2]] - p[tets[:, 0]]
    c = p[tets[:, 3]] - p[tets[:, 0]]
    return np.einsum("ij,ij->i", np.cross(a, b), c) / 6.0


def refinement_levels(
    n_vertices: int,
    n_edges: int,
    n_faces: int,
    longest_edge: float,
    diameter: float,
    *,
    min_vertices: int,
    max_edge: float,
) -> int:
    """Subdivision levels a triangle mesh needs for ``min_vertices`` vertices and no edge longer
    than ``max_edge * diameter`` (0 switches a criterion off), at most :data:`MAX_LEVELS` and
    :data:`MAX_REFINED_FACES` faces.

    One level gives V + E vertices, 2E + 3F edges and 4F faces, and halves every edge.
    """
    counts = (int(n_vertices), int(n_edges), int(n_faces))
    return _levels(counts, _triangle_level, longest_edge, diameter, min_vertices, max_edge)


def _triangle_level(counts: tuple[int, ...]) -> tuple[int, ...]:
    """(V, E, F) of a triangle mesh after one midpoint subdivision."""
    v, e, f = counts
    return v + e, 2 * e + 3 * f, 4 * f


def _tet_level(counts: tuple[int, ...]) -> tuple[int, ...]:
    """(V, E, F, T) of a tetrahedral mesh after one subdivision."""
    v, e, f, t = counts
    return v + e, 2 * e + 3 * f + t, 4 * f + 8 * t, 8 * t


def _levels(
    counts: tuple[int, ...],
    level: Callable[[tuple[int, ...]], tuple[int, ...]],
    longest_edge: float,
    diameter: float,
    min_vertices: int,
    max_edge: float,
) -> int:
    """Subdivision levels until ``counts[0]`` (vertices) reaches ``min_vertices`` and the longest
    edge, halved by each level, is at most ``max_edge * diameter``: at most :data:`MAX_LEVELS`,
    and none that would give more than :data:`MAX_REFINED_FACES` elements (the last count)."""
    levels = 0
    edge = float(longest_edge)
    while levels < MAX_LEVELS:  # loops over levels
        few = min_vertices > 0 and counts[0] < min_vertices
        long = max_edge > 0 and edge > max_edge * diameter
        finer = level(counts)
        if not (few or long) or finer[-1] > MAX_REFINED_FACES:
            break
        counts = finer
        edge *= 0.5
        levels += 1
    return levels


def refined_vertex_count(n_vertices: int, n_edges: int, n_faces: int, levels: int) -> int:
    """Vertices of a triangle mesh after ``levels`` midpoint subdivisions."""
    counts: tuple[int, ...] = (int(n_vertices), int(n_edges), int(n_faces))
    for _ in range(levels):
        counts = _triangle_level(counts)
    return counts[0]


def _longest_and_diameter(v: np.ndarray, edges: np.ndarray) -> tuple[float, float]:
    if edges.size == 0:
        return 0.0, 0.0
    longest = float(np.sqrt(np.max(np.sum((v[edges[:, 0]] - v[edges[:, 1]]) ** 2, axis=1))))
    diameter = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
    return longest, diameter


def refine_triangles(
    vertices: np.ndarray, faces: np.ndarray, *, min_vertices: int, max_edge: float
) -> tuple[np.ndarray, np.ndarray, int]:
    """Subdivide a triangle mesh until it has ``min_vertices`` vertices and no edge longer than
    ``max_edge`` times its diameter (bounding-box diagonal); at most :data:`MAX_LEVELS` levels.

    Returns ``(vertices, faces, levels)``; with ``levels == 0`` the input arrays themselves.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    edges, _ = unique_edges(f, _TRI_PAIRS)
    longest, diameter = _longest_and_diameter(v, edges)
    levels = refinement_levels(
        v.shape[0], edges.shape[0], f.shape[0], longest, diameter,
        min_vertices=min_vertices, max_edge=max_edge,
    )  # fmt: skip
    for _ in range(levels):
        v, f = subdivide_triangles(v, f)
    return v, f, levels


def tet_levels(
    n_vertices: int,
    n_edges: int,
    n_faces: int,
    n_tets: int,
    longest_edge: float,
    diameter: float,
    *,
    min_vertices: int,
    max_edge: float,
) -> int:
    """:func:`refinement_levels` for a tetrahedral mesh (V, E, F triangles, T tetrahedra): one
    level gives V + E vertices, 2E + 3F + T edges, 4F triangles, 8T tetrahedra."""
    counts = (int(n_vertices), int(n_edges), int(n_faces), int(n_tets))
    return _levels(counts, _tet_level, longest_edge, diameter, min_vertices, max_edge)


def refine_tetrahedra(
    vertices: np.ndarray, tets: np.ndarray, *, min_vertices: int, max_edge: float
) -> tuple[np.ndarray, np.ndarray, int]:
    """Subdivide a tetrahedral mesh as :func:`refine_triangles` does a surface.

    Returns ``(vertices, tets, levels)``; with ``levels == 0`` the input arrays themselves.
    """
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(tets, dtype=np.int64)
    edges, _ = unique_edges(t, _TET_PAIRS)
    tri = np.sort(t[:, [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]]].reshape(-1, 3), axis=1)
    n_faces = int(np.unique(tri, axis=0).shape[0])
    longest, diameter = _longest_and_diameter(v, edges)
    levels = tet_levels(
        v.shape[0], edges.shape[0], n_faces, t.shape[0], longest, diameter,
        min_vertices=min_vertices, max_edge=max_edge,
    )  # fmt: skip
    for _ in range(levels):
        v, t = subdivide_tetrahedra(v, t)
    return v, t, levels


def _refined_cut(cut: Cut, edges: np.ndarray, n_vertices: int) -> Cut:
    """The cut on the subdivided mesh: the midpoint inserted into every step."""
    from .cuts import Cut

    steps = np.sort(cut.edge_array, axis=1)
    key = steps[:, 0] * np.int64(n_vertices) + steps[:, 1]
    edge_key = edges[:, 0] * np.int64(n_vertices) + edges[:, 1]
    mid = np.searchsorted(edge_key, key) + n_vertices  # edges are sorted lexicographically
    path = np.column_stack([cut.edge_array[:, 0], mid]).ravel()
    if not cut.closed:
        path = np.append(path, cut.vertices[-1])
    return Cut(tuple(int(x) for x in path), cut.closed)


def refine_mesh(
    mesh: SurfaceMesh,
    min_vertices: int,
    max_edge: float,
    cuts: Sequence[Cut] | None = None,
) -> tuple[SurfaceMesh, Sequence[Cut] | None]:
    """``mesh`` subdivided to the resolution of :func:`refine_triangles`, with ``cuts`` carried
    over (each step through its edge's midpoint, so lengths and homology classes are kept).

    A mesh already at resolution (or ``min_vertices == max_edge == 0``) is returned as it is,
    with its cuts.
    """
    if not (min_vertices or max_edge):
        return mesh, cuts
    longest = float(np.max(mesh.edge_lengths)) if mesh.n_edges else 0.0
    v = mesh.vertices
    diameter = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
    levels = refinement_levels(
        mesh.n_vertices, mesh.n_edges, mesh.n_faces, longest, diameter,
        min_vertices=min_vertices, max_edge=max_edge,
    )  # fmt: skip
    if levels == 0:
        return mesh, cuts
    from .mesh import SurfaceMesh

    faces = mesh.faces
    out_cuts = None if cuts is None else list(cuts)
    for _ in range(levels):
        edges, _ = unique_edges(faces, _TRI_PAIRS)
        if out_cuts is not None:
            out_cuts = [_refined_cut(c, edges, v.shape[0]) for c in out_cuts]
        v, faces = subdivide_triangles(v, faces)
    return SurfaceMesh(v, faces), out_cuts
