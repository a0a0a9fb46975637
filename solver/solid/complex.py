"""Validated tetrahedral complexes: combinatorics, orientation, boundary and geometry of a solid."""

from __future__ import annotations

from functools import cached_property
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..level_sets import LOCAL_EDGES
from ..mesh import MeshError, SurfaceMesh, pair_index
from ..mesh_input import SOLID, check_cells, coerce_arrays
from .elements import edge_vectors, flat_tets

#: Face opposite local vertex k, ordered counter-clockwise seen from outside for a positively
#: oriented tetrahedron (det[x1 - x0, x2 - x0, x3 - x0] > 0).
OUTWARD_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]], dtype=np.int64)


def readonly(a: np.ndarray) -> np.ndarray:
    """``a``, made read-only in place."""
    a.setflags(write=False)
    return a


def _unique_rows(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sorted unique int64 keys, inverse (ravelled) and counts."""
    u, inv, cnt = np.unique(keys, return_inverse=True, return_counts=True)
    return u, inv.ravel(), cnt


def _perm3_parity(g: np.ndarray) -> np.ndarray:
    """Parity (0 even / 1 odd) of the permutation sorting each row of a (k, 3) array."""
    return ((g[:, 0] > g[:, 1]).astype(np.int64) + (g[:, 0] > g[:, 2]) + (g[:, 1] > g[:, 2])) % 2


class TetComplex:
    """The validated combinatorics and geometry of a tetrahedral solid, without its cohomology.

    Validation, edges, faces, orientation, boundary, volumes and components of a solid (see
    :class:`solver.solid.TetMesh` for the parameters, errors and array conventions). The
    cohomology functions of :mod:`solver.solid.cohomology` take a complex;
    :class:`~solver.solid.TetMesh` adds the integer cohomology basis, cached on the mesh.
    """

    _frozen: bool = False

    def __init__(self, vertices: Any, tets: Any) -> None:
        v, t = coerce_arrays(vertices, tets, SOLID)
        self._vertices = readonly(v)
        self._tets = readonly(t)
        check_cells(self._tets, self._vertices.shape[0], SOLID)
        self._build_faces()
        self._validate_geometry()
        self._validate_vertex_stars()
        self._orient()
        self._build_boundary()
        self._frozen = True

    def __setattr__(self, name: str, value: Any) -> None:
        if self._frozen:
            raise AttributeError(
                f"{type(self).__name__} is immutable; cannot set attribute {name!r}"
            )
        object.__setattr__(self, name, value)

    # ------------------------------------------------------------------ validation
    def _build_faces(self) -> None:
        t, n = self._tets, self._vertices.shape[0]
        m = t.shape[0]
        # edges
        ea = t[:, LOCAL_EDGES[:, 0]].ravel()
        eb = t[:, LOCAL_EDGES[:, 1]].ravel()
        lo, hi = np.minimum(ea, eb), np.maximum(ea, eb)
        ekeys, einv, _ = _unique_rows(lo * n + hi)
        self._edge_keys = readonly(ekeys)
        self._edges = readonly(np.column_stack([ekeys // n, ekeys % n]).astype(np.int64))
        self._tet_edges = readonly(einv.reshape(m, 6).astype(np.int64))
        # faces: incidence i = 4 t + k is the face opposite local vertex k
        g = t[:, OUTWARD_FACES].reshape(-1, 3)
        gs = np.sort(g, axis=1)
        if n < 2**21:  # n^3 fits in int64: one integer key per triangle
            fkeys, finv, fcnt = _unique_rows((gs[:, 0] * n + gs[:, 1]) * n + gs[:, 2])
            faces = np.column_stack([fkeys // (n * n), (fkeys // n) % n, fkeys % n])
        else:  # pragma: no cover - beyond two million vertices
            faces, finv, fcnt = np.unique(gs, axis=0, return_inverse=True, return_counts=True)
            finv = finv.ravel()
        faces = faces.astype(np.int64)
        over = fcnt > 2
        if over.any():
            f = int(np.flatnonzero(over)[0])
            ts = np.flatnonzero(finv == f) // 4
            raise MeshError(
                f"triangle {faces[f].tolist()} is shared by {fcnt[f]} tetrahedra "
                f"({', '.join(str(int(x)) for x in ts)}); a manifold solid has at most 2 "
                f"tetrahedra per triangle ({int(over.sum())} such triangles)",
                "non_manifold",
            )
        self._faces = readonly(faces)
        self._face_counts = fcnt
        self._tet_faces = readonly(finv.reshape(m, 4).astype(np.int64))
        self._incidence_parity = _perm3_parity(g)
        order = np.argsort(finv, kind="stable")
        start = np.concatenate([[0], np.cumsum(fcnt)[:-1]])
        ft = np.full((faces.shape[0], 2), -1, dtype=np.int64)
        ft[:, 0] = order[start] // 4
        two = np.flatnonzero(fcnt == 2)
        ft[two, 1] = order[start[two] + 1] // 4
        self._face_tets = readonly(ft)
        self._face_incidences = (order[start], np.where(fcnt == 2, order[start + (fcnt == 2)], -1))
        fe = np.stack([gs[:, [0, 1]], gs[:, [1, 2]], gs[:, [0, 2]]], axis=1)  # (4m, 3, 2)
        first_inc = order[start]
        pairs = fe[first_inc]
        self._face_edges = readonly(
            np.searchsorted(ekeys, pairs[:, :, 0] * n + pairs[:, :, 1]).astype(np.int64)
        )

    def _validate_geometry(self) -> None:
        x, t = self._vertices, self._tets
        vol, longest, bad = flat_tets(x, t, edge_vectors(x, t))
        if bad.size:
            i = int(bad[0])
            raise MeshError(
                f"tet {i} (vertices {t[i].tolist()}) has zero volume ({vol[i]:.3e}, longest edge "
                f"{longest[i]:.3e}); remove or repair flat tetrahedra ({bad.size} such)",
                "degenerate_faces",
            )
        self._tet_volumes = readonly(vol)

    def _validate_vertex_stars(self) -> None:
        """Every vertex star must be a ball (interior) or a half-ball (boundary vertex).

        The tetrahedra around a vertex must be connected through shared triangles, and its link
        (the triangles opposite it) a sphere or a disc: connected with Euler characteristic
        2 resp. 1 (chi(link) = #edges - #faces + #tets at the vertex).
        """
        t, n = self._tets, self._vertices.shape[0]
        m = t.shape[0]
        inc0, inc1 = self._face_incidences
        interior = inc1 >= 0
        a, b = inc0[interior], inc1[interior]
        # corners 4 t + j; across an interior face join the corners at its three vertices
        la = OUTWARD_FACES[a % 4]
        lb = OUTWARD_FACES[b % 4]
        ga = t[a // 4][np.arange(a.size)[:, None], la]
        gb = t[b // 4][np.arange(b.size)[:, None], lb]
        # match local corners by global vertex id
        oa = np.argsort(ga, axis=1)
        ob = np.argsort(gb, axis=1)
        ca = 4 * (a // 4)[:, None] + np.take_along_axis(la, oa, axis=1)
        cb = 4 * (b // 4)[:, None] + np.take_along_axis(lb, ob, axis=1)
        g = sp.coo_matrix(
            (np.ones(ca.size, dtype=np.int8), (ca.ravel(), cb.ravel())), shape=(4 * m, 4 * m)
        )
        n_stars, star = connected_components(g, directed=False)
        if n_stars != n:
            _, rep = np.unique(star, return_index=True)
            per_vertex = np.bincount(t.ravel()[rep], minlength=n)
            bad = np.flatnonzero(per_vertex > 1)
            i = int(bad[0])
            raise MeshError(
                f"vertex {i} is non-manifold: its tetrahedra form {per_vertex[i]} groups that "
                "share no triangle (solids touching at a vertex or an edge); split the vertex or "
                f"remove tetrahedra ({bad.size} such vertices)",
                "non_manifold",
            )
        on_boundary = np.zeros(n, dtype=bool)
        on_boundary[self._faces[self._face_counts == 1].ravel()] = True
        chi = (
            np.bincount(self._edges.ravel(), minlength=n)
            - np.bincount(self._faces.ravel(), minlength=n)
            + np.bincount(t.ravel(), minlength=n)
        )
        want = np.where(on_boundary, 1, 2)
        bad = np.flatnonzero(chi != want)
        if bad.size:
            i = int(bad[0])
            kind = (
                "a boundary vertex (link a disc)"
                if on_boundary[i]
                else "an interior vertex (link a sphere)"
            )
            raise MeshError(
                f"vertex {i} is non-manifold: its link has Euler characteristic {int(chi[i])}, "
                f"expected {int(want[i])} for {kind}; the solid is not a 3-manifold there "
                f"({bad.size} such vertices)",
                "non_manifold",
            )
        self._on_boundary = readonly(on_boundary)

    def _orient(self) -> None:
        t, m = self._tets, self._tets.shape[0]
        inc0, inc1 = self._face_incidences
        interior = inc1 >= 0
        a, b = inc0[interior], inc1[interior]
        pa, pb = self._incidence_parity[a], self._incidence_parity[b]
        ta, tb = a // 4, b // 4
        # consistently oriented neighbours induce opposite orientations on their shared face
        same = pa == pb
        src = np.concatenate([ta[~same], ta[~same] + m, ta[same], ta[same] + m])
        dst = np.concatenate([tb[~same], tb[~same] + m, tb[same] + m, tb[same]])
        g = sp.coo_matrix((np.ones(src.size, dtype=np.int8), (src, dst)), shape=(2 * m, 2 * m))
        _, lab = connected_components(g, directed=False)
        twisted = lab[:m] == lab[m:]
        if twisted.any():
            i = int(np.flatnonzero(twisted)[0])
            raise MeshError(
                "the solid is non-orientable: its tetrahedra cannot be oriented consistently "
                f"(in the component containing tet {i}); only orientable solids are supported"
            )
        flip = lab[:m] > lab[m:]
        n_comp, comp = connected_components(
            sp.coo_matrix((np.ones(ta.size, dtype=np.int8), (ta, tb)), shape=(m, m)), directed=False
        )
        if self.dim == 3:
            ev = edge_vectors(self._vertices, t)
            signed = np.einsum("mk,mk->m", ev[:, 0], np.cross(ev[:, 1], ev[:, 2]))
            signed = np.where(flip, -signed, signed)
            total = np.bincount(comp, weights=signed, minlength=n_comp)
            flip ^= total[comp] < 0
        else:
            first = np.full(n_comp, m, dtype=np.int64)
            np.minimum.at(first, comp, np.arange(m))
            flip ^= flip[first][comp]
        ot = t.copy()
        ot[flip] = ot[flip][:, [1, 0, 2, 3]]
        self._oriented = readonly(ot)
        self._flipped = readonly(flip)
        self._tet_component = readonly(comp.astype(np.int64))
        self._n_components = int(n_comp)

    def _build_boundary(self) -> None:
        bf = np.flatnonzero(self._face_counts == 1)
        self._boundary_faces = readonly(bf)
        if bf.size == 0:
            self._boundary_vertices = readonly(np.zeros(0, dtype=np.int64))
            self._boundary_surface = None
            return
        inc = self._face_incidences[0][bf]
        # the oriented tet is the given one with local 0 and 1 swapped where flipped; the face
        # opposite given local vertex k is opposite oriented local vertex swap(k)
        k = inc % 4
        k = np.where(self._flipped[inc // 4], np.array([1, 0, 2, 3])[k], k)
        tri = self._oriented[inc // 4][np.arange(bf.size)[:, None], OUTWARD_FACES[k]]
        bv, local = np.unique(tri, return_inverse=True)
        try:
            surf = SurfaceMesh(self._vertices[bv], local.reshape(-1, 3))
        except MeshError as exc:  # pragma: no cover - excluded by the vertex-star checks
            raise MeshError(
                f"the boundary surface of the solid is invalid: {exc}", exc.code
            ) from None
        self._boundary_vertices = readonly(bv.astype(np.int64))
        self._boundary_surface = surf

    # ------------------------------------------------------------------ basic properties
    @property
    def vertices(self) -> np.ndarray:
        """(n, d) float64 coordinates (read-only)."""
        return self._vertices

    @property
    def tets(self) -> np.ndarray:
        """(m, 4) int64 tetrahedra as given (read-only)."""
        return self._tets

    @property
    def oriented_tets(self) -> np.ndarray:
        """(m, 4) int64 tetrahedra consistently oriented (local vertices 0 and 1 swapped where
        needed); in R^3 every component has positive total signed volume."""
        return self._oriented

    @property
    def dim(self) -> int:
        """Ambient dimension d."""
        return int(self._vertices.shape[1])

    @property
    def n_vertices(self) -> int:
        return int(self._vertices.shape[0])

    @property
    def n_tets(self) -> int:
        return int(self._tets.shape[0])

    @property
    def n_edges(self) -> int:
        return int(self._edges.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self._faces.shape[0])

    @property
    def edges(self) -> np.ndarray:
        """(E, 2) int64 unique sorted vertex pairs, lexicographic."""
        return self._edges

    @property
    def tet_edges(self) -> np.ndarray:
        """(m, 6) int64: edge index of local pair ``LOCAL_EDGES[j]`` of ``tets[t]``."""
        return self._tet_edges

    @property
    def faces(self) -> np.ndarray:
        """(F, 3) int64 unique sorted vertex triples (all triangles), lexicographic."""
        return self._faces

    @property
    def tet_faces(self) -> np.ndarray:
        """(m, 4) int64: face opposite local vertex k of ``tets[t]``."""
        return self._tet_faces

    @property
    def face_edges(self) -> np.ndarray:
        """(F, 3) int64 edges ``[ab, bc, ac]`` of each face ``(a, b, c)``."""
        return self._face_edges

    @property
    def face_tets(self) -> np.ndarray:
        """(F, 2) int64 tetrahedra of each face; column 1 is -1 on boundary faces."""
        return self._face_tets

    @property
    def boundary_faces(self) -> np.ndarray:
        """(b,) int64 indices into ``faces`` of the faces in exactly one tetrahedron."""
        return self._boundary_faces

    @property
    def is_boundary_vertex(self) -> np.ndarray:
        """(n,) bool: vertex lies on a boundary face."""
        return self._on_boundary

    @property
    def boundary_vertices(self) -> np.ndarray:
        """(nb,) int64 solid vertex of each boundary-surface vertex (sorted)."""
        return self._boundary_vertices

    @property
    def boundary_surface(self) -> SurfaceMesh | None:
        """The boundary as a :class:`SurfaceMesh` (vertex i is solid vertex
        ``boundary_vertices[i]``), oriented outward in R^3 and consistently for d > 3; None for a
        closed solid."""
        return self._boundary_surface

    @property
    def tet_volumes(self) -> np.ndarray:
        """(m,) float64 volumes (units cubed)."""
        return self._tet_volumes

    @cached_property
    def volume(self) -> float:
        """Total volume."""
        return float(self._tet_volumes.sum())

    @cached_property
    def edge_lengths(self) -> np.ndarray:
        """(E,) float64 edge lengths."""
        d = self._vertices[self._edges[:, 1]] - self._vertices[self._edges[:, 0]]
        return readonly(np.sqrt(np.einsum("ek,ek->e", d, d)))

    @property
    def mean_edge_length(self) -> float:
        return float(self.edge_lengths.mean())

    def edge_index(self, pairs: Any) -> np.ndarray:
        """(p,) int64 index into ``edges`` of each (sorted or unsorted) vertex pair, -1 if absent."""
        return pair_index(self._edge_keys, self.n_vertices, pairs)

    # ------------------------------------------------------------------ topology
    @property
    def n_components(self) -> int:
        return self._n_components

    @property
    def tet_component(self) -> np.ndarray:
        """(m,) int64 component id of each tetrahedron."""
        return self._tet_component

    @cached_property
    def vertex_component(self) -> np.ndarray:
        """(n,) int64 component id of each vertex."""
        out = np.empty(self.n_vertices, dtype=np.int64)
        out[self._tets.ravel()] = np.repeat(self._tet_component, 4)
        return readonly(out)

    @cached_property
    def euler_characteristic(self) -> int:
        """V - E + F - T."""
        return self.n_vertices - self.n_edges + self.n_faces - self.n_tets

    @property
    def b0(self) -> int:
        """Number of connected components."""
        return self._n_components
