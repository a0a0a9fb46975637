"""Validated, immutable triangle surface meshes and their topology.

:class:`SurfaceMesh` checks its input once, at construction, and raises :class:`MeshError` with a
message that names the problem, the offending index or value, and what to do about it. After that
the object never changes: its arrays are read-only and derived quantities (edges, boundary loops,
components, genus, areas) are computed once, vectorised, and cached.

Error codes (``MeshError.code``), stable and mapped by the HTTP service:

``"empty_mesh"``
    no vertices or no faces.
``"invalid_mesh"``
    malformed arrays (shape, dtype, NaN/inf, indices out of range), unreferenced vertices, and
    orientation problems: faces of an orientable surface that are not consistently oriented
    (fixable by flipping faces), and non-orientable (Moebius-like) surfaces. Orientation problems
    are reported here rather than as ``"non_manifold"`` because such surfaces are manifolds.
``"non_manifold"``
    an edge shared by three or more faces, a vertex whose faces form more than one fan (bow-tie),
    or two faces on the same three vertices.
``"degenerate_faces"``
    a face that repeats a vertex or whose area is (numerically) zero.

Conventions: faces are kept exactly as given and must be consistently oriented; with
counter-clockwise faces the boundary loops run with the surface on their left.
"""

from __future__ import annotations

from functools import cached_property
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from .checks import degenerate_area, degenerate_faces, triangle_areas
from .mesh_input import MESH_ERROR_CODES, SURFACE, MeshError, check_cells, coerce_arrays
from .tolerances import tol

__all__ = ["MESH_ERROR_CODES", "MeshError", "SurfaceMesh"]


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def pair_index(keys: np.ndarray, n_vertices: int, pairs: Any) -> np.ndarray:
    """Position in ``keys`` of each vertex pair, -1 where it is absent.

    ``keys`` are the sorted codes ``i * n_vertices + j`` (i < j) of a mesh's edges; ``pairs`` is
    (p, 2) in either order. Out-of-range vertices and repeated ones (i == j) give -1.
    """
    p = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    n = n_vertices
    lo, hi = p.min(axis=1), p.max(axis=1)
    ok = (lo >= 0) & (hi < n) & (lo != hi)
    key = np.where(ok, lo * n + hi, -1)
    if keys.size == 0:
        return np.full(key.shape, -1, dtype=np.int64)
    pos = np.minimum(np.searchsorted(keys, key), keys.size - 1)
    return np.where(ok & (keys[pos] == key), pos, -1).astype(np.int64)


class SurfaceMesh:
    """A validated triangle surface mesh in R^d (d >= 2), with its topology.

    Parameters
    ----------
    vertices : array_like, shape (n, d)
        Vertex coordinates, float, d >= 2 (units are the caller's; areas are in units squared).
    faces : array_like, shape (m, 3)
        Vertex indices of each triangle. Orientation is kept as given and must be consistent
        (each interior edge traversed once in each direction). Every vertex must be referenced.

    Raises
    ------
    MeshError
        If the input is empty, malformed, non-manifold, inconsistently oriented, non-orientable
        or has degenerate faces; ``err.code`` classifies the problem.

    Notes
    -----
    Edges are the unique sorted vertex pairs ``(i, j)``, ``i < j``, in lexicographic order.
    ``face_edges[f, k]`` is the edge ``{faces[f, k], faces[f, (k + 1) % 3]}``. For an interior edge
    ``e = (i, j)``, ``edge_faces[e, 0]`` is the face containing the directed edge ``i -> j`` (left
    of ``i -> j``) and ``edge_faces[e, 1]`` the face containing ``j -> i``; for a boundary edge
    column 0 holds its only face and column 1 is -1.

    Examples
    --------
    >>> import numpy as np
    >>> v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    >>> f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    >>> m = SurfaceMesh(v, f)
    >>> m.genus, m.euler_characteristic, m.n_boundaries, m.edges.shape
    (0, 2, 0, (6, 2))
    >>> SurfaceMesh(v, f[:3]).n_boundaries
    1
    """

    _frozen: bool = False

    def __init__(self, vertices: Any, faces: Any) -> None:
        v, f = coerce_arrays(vertices, faces, SURFACE)
        self._vertices = _readonly(v)
        self._faces = _readonly(f)
        check_cells(self._faces, self._vertices.shape[0], SURFACE)
        self._build_edges()
        self._validate_topology()
        self._validate_geometry()
        self._frozen = True

    def __setattr__(self, name: str, value: Any) -> None:
        if self._frozen:
            raise AttributeError(f"SurfaceMesh is immutable; cannot set attribute {name!r}")
        object.__setattr__(self, name, value)

    def __getstate__(self) -> dict[str, Any]:
        return dict(self.__dict__)

    def __setstate__(self, state: dict[str, Any]) -> None:
        # unpickled arrays come back writeable: make them read-only again (already validated)
        def freeze(x: Any) -> Any:
            if isinstance(x, np.ndarray):
                x.setflags(write=False)
            elif isinstance(x, list | tuple):
                for y in x:
                    freeze(y)
            return x

        for value in state.values():
            freeze(value)
        self.__dict__.update(state)

    # ------------------------------------------------------------------ validation
    def _build_edges(self) -> None:
        f, n = self._faces, self._vertices.shape[0]
        m = f.shape[0]
        # half-edge h = 3*face + k runs faces[face, k] -> faces[face, (k + 1) % 3]
        tail = f.ravel()
        head = f[:, [1, 2, 0]].ravel()
        lo, hi = np.minimum(tail, head), np.maximum(tail, head)
        # one stable sort of the undirected keys gives the edges, each half-edge's edge and the
        # half-edges of each edge (in half-edge order)
        allkeys = lo * n + hi
        order = np.argsort(allkeys, kind="stable")
        sk = allkeys[order]
        new_edge = np.concatenate([[True], sk[1:] != sk[:-1]])
        keys = sk[new_edge]
        inv = np.empty_like(order)
        inv[order] = np.cumsum(new_edge) - 1
        edges = np.column_stack([keys // n, keys % n]).astype(np.int64)
        starts = np.flatnonzero(new_edge)
        counts = np.diff(np.append(starts, sk.size))
        self._he_tail, self._he_head, self._he_edge = tail, head, inv
        self._he_order, self._edge_he_start = order, starts
        self._edge_keys = _readonly(keys)
        self._edge_counts = counts
        self._edges = _readonly(edges)
        self._face_edges = _readonly(inv.reshape(m, 3).astype(np.int64))

    def _validate_topology(self) -> None:
        f, n = self._faces, self._vertices.shape[0]
        m = f.shape[0]
        counts, edges = self._edge_counts, self._edges
        over = counts > 2
        if over.any():
            e = int(np.flatnonzero(over)[0])
            fs = self._he_order[self._edge_he_start[e] : self._edge_he_start[e] + counts[e]] // 3
            raise MeshError(
                f"edge ({edges[e, 0]}, {edges[e, 1]}) is shared by {counts[e]} faces "
                f"({', '.join(str(int(x)) for x in fs)}); a manifold edge has at most 2 faces "
                f"({int(over.sum())} non-manifold edges)",
                "non_manifold",
            )
        # the two half-edges of each interior edge
        interior = np.flatnonzero(counts == 2)
        h0 = self._he_order[self._edge_he_start[interior]]
        h1 = self._he_order[self._edge_he_start[interior] + 1]
        same = self._he_tail[h0] == self._he_tail[h1]
        if same.any():
            self._raise_orientation(interior, h0, h1, same)
        # edge_faces: column 0 holds the face traversing i -> j (i < j)
        ef = np.full((edges.shape[0], 2), -1, dtype=np.int64)
        boundary = np.flatnonzero(counts == 1)
        ef[boundary, 0] = self._he_order[self._edge_he_start[boundary]] // 3
        fwd0 = self._he_tail[h0] == edges[interior, 0]
        ef[interior, 0] = np.where(fwd0, h0, h1) // 3
        ef[interior, 1] = np.where(fwd0, h1, h0) // 3
        self._edge_faces = _readonly(ef)
        # bow-ties: corners around a vertex, joined across interior edges, must form one fan.
        # corner c = 3*face + k sits at faces[face, k]; half-edge h starts at corner h and ends at
        # corner next(h). Across an interior edge (h0 = u->v, h1 = v->u): join start(h0)~end(h1)
        # (both at u) and end(h0)~start(h1) (both at v).
        nxt = lambda h: 3 * (h // 3) + (h % 3 + 1) % 3  # noqa: E731
        a = np.concatenate([h0, nxt(h0)])
        b = np.concatenate([nxt(h1), h1])
        g = sp.coo_matrix((np.ones(a.size, dtype=np.int8), (a, b)), shape=(3 * m, 3 * m))
        n_fans, fan = connected_components(g, directed=False)
        if n_fans != n:
            _, rep = np.unique(fan, return_index=True)
            fans_per_vertex = np.bincount(f.ravel()[rep], minlength=n)
            bad = np.flatnonzero(fans_per_vertex > 1)
            vtx = int(bad[0])
            raise MeshError(
                f"vertex {vtx} is non-manifold: its faces form {fans_per_vertex[vtx]} separate "
                f"fans (a bow-tie); split the vertex or remove faces ({bad.size} such vertices)",
                "non_manifold",
            )

    def _raise_orientation(
        self, interior: np.ndarray, h0: np.ndarray, h1: np.ndarray, same: np.ndarray
    ) -> None:
        m = self._faces.shape[0]
        f0, f1 = h0 // 3, h1 // 3
        # doubled face graph: node f = face as given, node f + m = face flipped
        s = same
        a = np.concatenate([f0[~s], f0[~s] + m, f0[s], f0[s] + m])
        b = np.concatenate([f1[~s], f1[~s] + m, f1[s] + m, f1[s]])
        g = sp.coo_matrix((np.ones(a.size, dtype=np.int8), (a, b)), shape=(2 * m, 2 * m))
        _, lab = connected_components(g, directed=False)
        twisted = lab[:m] == lab[m:]
        if twisted.any():
            face = int(np.flatnonzero(twisted)[0])
            raise MeshError(
                "the surface is non-orientable (Moebius-like): faces cannot be oriented "
                f"consistently (in the component containing face {face}); only orientable "
                "surfaces are supported",
                "invalid_mesh",
            )
        k = int(np.flatnonzero(same)[0])
        e = interior[k]
        u, w = int(self._he_tail[h0[k]]), int(self._he_head[h0[k]])
        # faces whose class label is the larger of the two form one consistent side; per face
        # component flip the smaller side
        key = np.minimum(lab[:m], lab[m:])
        flip = lab[:m] != key
        n_flip_side = np.bincount(key, weights=flip, minlength=2 * m)
        n_total = np.bincount(key, minlength=2 * m)
        flip_small = np.where(n_flip_side[key] <= n_total[key] - n_flip_side[key], flip, ~flip)
        n_flip = int(flip_small.sum())
        example = int(np.flatnonzero(flip_small)[0])
        raise MeshError(
            f"faces are not consistently oriented: faces {int(f0[k])} and {int(f1[k])} both "
            f"traverse edge {u} -> {w} (edge {int(e)}) in the same direction; re-orient the faces "
            f"so that every interior edge is traversed once in each direction (reversing "
            f"{n_flip} face{'s' if n_flip != 1 else ''}, e.g. face {example}, fixes it)",
            "invalid_mesh",
        )

    def _validate_geometry(self) -> None:
        areas = self.face_areas
        bad = degenerate_faces(self._vertices, self._faces, areas)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            thresh = degenerate_area(self._vertices, self._faces)
            raise MeshError(
                f"face {i} (vertices {self._faces[i].tolist()}) has zero area ({areas[i]:.3g}, "
                f"threshold {thresh:.3g} = {tol.area_rel:g} x mean face side length squared); "
                f"remove degenerate faces ({int(bad.sum())} found)",
                "degenerate_faces",
            )

    # ------------------------------------------------------------------ basic arrays
    @property
    def vertices(self) -> np.ndarray:
        """Vertex coordinates, shape (n, d), float64, read-only."""
        return self._vertices

    @property
    def faces(self) -> np.ndarray:
        """Triangles, shape (m, 3), int64, read-only, orientation as given."""
        return self._faces

    @property
    def n_vertices(self) -> int:
        """Number of vertices n."""
        return int(self._vertices.shape[0])

    @property
    def n_faces(self) -> int:
        """Number of faces m."""
        return int(self._faces.shape[0])

    @property
    def n_edges(self) -> int:
        """Number of (undirected) edges E."""
        return int(self._edges.shape[0])

    @property
    def dim(self) -> int:
        """Ambient dimension d."""
        return int(self._vertices.shape[1])

    @property
    def edges(self) -> np.ndarray:
        """Unique edges (E, 2) int64, rows ``(i, j)`` with ``i < j``, lexicographically sorted."""
        return self._edges

    @property
    def face_edges(self) -> np.ndarray:
        """(m, 3) int64: ``face_edges[f, k]`` indexes the edge ``{faces[f,k], faces[f,(k+1)%3]}``."""
        return self._face_edges

    @property
    def edge_faces(self) -> np.ndarray:
        """(E, 2) int64 adjacent faces; column 0 contains ``i -> j`` (for ``edges[e] = (i, j)``),
        column 1 contains ``j -> i``; a boundary edge has its face in column 0 and -1 in column 1."""
        return self._edge_faces

    @cached_property
    def is_boundary_edge(self) -> np.ndarray:
        """(E,) bool, True for edges with a single face."""
        return _readonly(self._edge_counts == 1)

    def edge_index(self, pairs: Any) -> np.ndarray:
        """Index into :attr:`edges` of each vertex pair.

        Parameters
        ----------
        pairs : array_like, shape (p, 2)
            Vertex pairs, in either order.

        Returns
        -------
        ndarray, shape (p,), int64
            Edge index, or -1 where the pair is not an edge (including out-of-range vertices).
        """
        return pair_index(self._edge_keys, self.n_vertices, pairs)

    # ------------------------------------------------------------------ geometry
    @cached_property
    def edge_lengths(self) -> np.ndarray:
        """(E,) Euclidean edge lengths (coordinate units)."""
        d = self._vertices[self._edges[:, 0]] - self._vertices[self._edges[:, 1]]
        return _readonly(np.sqrt(np.einsum("ij,ij->i", d, d)))

    @cached_property
    def mean_edge_length(self) -> float:
        """Mean of :attr:`edge_lengths`."""
        return float(self.edge_lengths.mean())

    @cached_property
    def face_areas(self) -> np.ndarray:
        """(m,) triangle areas (coordinate units squared), valid in any ambient dimension."""
        return _readonly(triangle_areas(self._vertices, self._faces))

    @cached_property
    def area(self) -> float:
        """Total surface area."""
        return float(self.face_areas.sum())

    # ------------------------------------------------------------------ topology
    @cached_property
    def _vertex_components(self) -> tuple[int, np.ndarray]:
        n = self.n_vertices
        e = self._edges
        g = sp.coo_matrix((np.ones(e.shape[0], dtype=np.int8), (e[:, 0], e[:, 1])), shape=(n, n))
        k, lab = connected_components(g, directed=False)
        return int(k), lab.astype(np.int64)

    @property
    def n_components(self) -> int:
        """Number of connected components."""
        return self._vertex_components[0]

    @cached_property
    def vertex_component(self) -> np.ndarray:
        """(n,) int64 component id of each vertex (0..n_components-1)."""
        return _readonly(self._vertex_components[1].copy())

    @cached_property
    def face_component(self) -> np.ndarray:
        """(m,) int64 component id of each face."""
        return _readonly(self.vertex_component[self._faces[:, 0]])

    @cached_property
    def euler_characteristic(self) -> int:
        """V - E + F (summed over components)."""
        return self.n_vertices - self.n_edges + self.n_faces

    @cached_property
    def _boundary(self) -> tuple[list[np.ndarray], np.ndarray]:
        n = self.n_vertices
        hb = np.flatnonzero(self._edge_counts[self._he_edge] == 1)
        label = np.full(n, -1, dtype=np.int64)
        if hb.size == 0:
            return [], label
        tail, head = self._he_tail[hb], self._he_head[hb]
        # compress boundary vertices to 0..k-1; each has exactly one outgoing boundary half-edge
        bv = np.sort(tail)
        k = bv.size
        local = np.full(n, -1, dtype=np.int64)
        local[bv] = np.arange(k)
        succ = np.empty(k, dtype=np.int64)
        succ[local[tail]] = local[head]
        g = sp.coo_matrix((np.ones(k, dtype=np.int8), (np.arange(k), succ)), shape=(k, k))
        n_loops, comp = connected_components(g, directed=True, connection="weak")
        # loop start = its smallest vertex; bv is sorted so the first local index per component
        start_of = np.full(n_loops, k, dtype=np.int64)
        np.minimum.at(start_of, comp, np.arange(k))
        # loops numbered by their smallest vertex
        loop_rank = np.empty(n_loops, dtype=np.int64)
        loop_rank[np.argsort(start_of, kind="stable")] = np.arange(n_loops)
        comp = loop_rank[comp]
        start_of = np.sort(start_of)
        size = np.bincount(comp, minlength=n_loops)
        # list ranking by pointer jumping: distance from each vertex to the loop's last vertex
        nxt = succ.copy()
        last = succ == start_of[comp]
        nxt[last] = np.flatnonzero(last)
        dist = (~last).astype(np.int64)
        while True:
            nn = nxt[nxt]
            if np.array_equal(nn, nxt):
                break
            dist = dist + dist[nxt]
            nxt = nn
        pos = size[comp] - 1 - dist
        order = np.lexsort((pos, comp))
        bounds = np.concatenate([[0], np.cumsum(size)])
        loops = [_readonly(bv[order[bounds[i] : bounds[i + 1]]].copy()) for i in range(n_loops)]
        label[bv] = comp
        return loops, label

    @property
    def boundary_loops(self) -> list[np.ndarray]:
        """Boundary loops as vertex cycles (int64 arrays, first vertex not repeated), each running
        in the direction of its boundary half-edges (surface on the left for CCW faces); loop i
        starts at its smallest vertex and loops are numbered by that vertex."""
        return list(self._boundary[0])

    @property
    def n_boundaries(self) -> int:
        """Number of boundary loops."""
        return len(self._boundary[0])

    @cached_property
    def boundary_loop_of_vertex(self) -> np.ndarray:
        """(n,) int64 boundary loop id of each vertex, -1 for interior vertices."""
        return _readonly(self._boundary[1].copy())

    @cached_property
    def boundary_loop_component(self) -> np.ndarray:
        """(n_boundaries,) int64 component id of each boundary loop."""
        loops = self._boundary[0]
        first = np.array([lp[0] for lp in loops], dtype=np.int64)
        return _readonly(self.vertex_component[first])

    @cached_property
    def component_euler_characteristic(self) -> np.ndarray:
        """(n_components,) int64 Euler characteristic of each component."""
        k, vc = self._vertex_components
        nv = np.bincount(vc, minlength=k)
        ne = np.bincount(vc[self._edges[:, 0]], minlength=k)
        nf = np.bincount(vc[self._faces[:, 0]], minlength=k)
        return _readonly((nv - ne + nf).astype(np.int64))

    @cached_property
    def component_n_boundaries(self) -> np.ndarray:
        """(n_components,) int64 number of boundary loops of each component."""
        return _readonly(
            np.bincount(self.boundary_loop_component, minlength=self.n_components).astype(np.int64)
        )

    @cached_property
    def component_genus(self) -> np.ndarray:
        """(n_components,) int64 genus of each component, g = (2 - chi - b) / 2."""
        twice = 2 - self.component_euler_characteristic - self.component_n_boundaries
        if np.any(twice % 2) or np.any(twice < 0):  # pragma: no cover - excluded by validation
            raise MeshError("inconsistent topology: 2 - chi - b is odd or negative", "invalid_mesh")
        return _readonly(twice // 2)

    @property
    def genus(self) -> int:
        """Total genus (sum over components)."""
        return int(self.component_genus.sum())

    def topology(self) -> dict[str, int | float]:
        """Summary dict: n_vertices, n_faces, genus, n_boundaries, n_components,
        euler_characteristic, area."""
        return {
            "n_vertices": self.n_vertices,
            "n_faces": self.n_faces,
            "genus": self.genus,
            "n_boundaries": self.n_boundaries,
            "n_components": self.n_components,
            "euler_characteristic": self.euler_characteristic,
            "area": self.area,
        }

    def __repr__(self) -> str:
        return (
            f"SurfaceMesh(n_vertices={self.n_vertices}, n_faces={self.n_faces}, dim={self.dim}, "
            f"genus={self.genus}, n_boundaries={self.n_boundaries}, "
            f"n_components={self.n_components}, area={self.area:.6g})"
        )
