"""Tetrahedral solids: validated meshes, P1 element matrices and flat-bundle spectra (paper §4.6).

On a solid M the phases sit on generators of H_2(M, dM) (surfaces whose boundary lies in dM)
instead of on cut paths. Discretely a flat bundle is an integer 1-cocycle ``w`` on the edges
(closed: its signed sum around every triangle is 0) together with a phase ``beta``: the P1 bundle
matrices are ``A_ab = exp(i beta w_ab) K_ab`` and ``B_ab = exp(i beta w_ab) M_ab``, with ``w_ab`` the
value on the edge directed a -> b (``w_ba = -w_ab``). This is exactly the corner-phase construction of
the surface pipeline: inside one tetrahedron ``w`` is a difference of a local potential, so
``p_a conj(p_b)`` only depends on the edge. Cocycles that differ by a coboundary (an integer vertex
function's differences) give unitarily equivalent matrices and the same spectrum; integer bases of
H^1(M; Z) come from :func:`solver.solid_homology.cocycle_basis`.

Conventions: ``tets`` may be given with either orientation; :attr:`TetMesh.oriented_tets` reorders
them consistently (positively in R^3), and the boundary surface is oriented outward in R^3. Volumes
and element matrices use edge vectors only through inner products, so an intrinsically flat solid
embedded in R^4 (see :func:`periodic_slab_r4`) is a valid input.

Error codes follow :class:`solver.mesh.MeshError`: ``"empty_mesh"``, ``"invalid_mesh"`` (malformed
arrays, unreferenced vertices, non-orientable solids), ``"non_manifold"`` (a triangle in three or
more tetrahedra, duplicate tetrahedra, a vertex whose star is not a ball or half-ball) and
``"degenerate_faces"`` (a tetrahedron repeating a vertex or of zero volume).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cached_property
from itertools import combinations
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from . import fem
from .discretize import check_boundary, check_phases, lift_free
from .eigen import eigenpairs
from .level_sets import kuhn_tets
from .mesh import MeshError, SurfaceMesh
from .solid_homology import check_cocycles, cocycle_basis, generator_surface, zero_surface
from .spectrum import Spectrum, check_k, rotate_to_reference

__all__ = [
    "DEFAULT_BLOCK_SIZE",
    "VOLUME_REL",
    "SolidOperator",
    "TetMesh",
    "box",
    "cocycle_basis",
    "flat_torus3_r6",
    "generator_surface",
    "p1_tet_element_matrices",
    "periodic_slab_r4",
    "solid_spectrum",
    "solid_torus",
    "voxel_solid",
    "zero_surface",
]

#: Default Lanczos block size of :func:`solid_spectrum` (see there).
DEFAULT_BLOCK_SIZE = 3
#: A tetrahedron whose volume is at most ``VOLUME_REL * (longest edge)^3`` is degenerate.
VOLUME_REL = 1e-13

#: Local vertex pairs of the 6 edges of a tetrahedron.
LOCAL_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]], dtype=np.int64)
#: Face opposite local vertex k, ordered counter-clockwise seen from outside for a positively
#: oriented tetrahedron (det[x1 - x0, x2 - x0, x3 - x0] > 0).
OUTWARD_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]], dtype=np.int64)


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _edge_vectors(x: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(m, 3, d) edge vectors x_k - x_0, k = 1, 2, 3."""
    p = x[t[:, 0]]
    return np.stack([x[t[:, 1]] - p, x[t[:, 2]] - p, x[t[:, 3]] - p], axis=1)


def _volumes(ev: np.ndarray) -> np.ndarray:
    """Unsigned volumes from edge vectors (m, 3, d), any d >= 3.

    ``36 vol^2 = det(E^T E)`` equals the sum of the squared 3x3 minors of E (Cauchy-Binet); summing
    minors keeps full accuracy for flat tetrahedra, where det of the Gram matrix cancels.
    """
    d = ev.shape[2]
    if d > 8:
        G = np.einsum("mik,mjk->mij", ev, ev)
        return np.sqrt(np.maximum(np.linalg.det(G), 0.0)) / 6.0
    s = np.zeros(ev.shape[0])
    for cols in combinations(range(d), 3):
        s += np.linalg.det(ev[:, :, cols]) ** 2
    return np.sqrt(s) / 6.0


def _gram_adjugate(ev: np.ndarray) -> np.ndarray:
    """Adjugate of the Gram matrix G = E^T E, (m, 3, 3); ``G^-1 = adj(G) / (36 vol^2)``."""
    G = np.einsum("mik,mjk->mij", ev, ev)
    a, b, c = G[:, 0, 0], G[:, 1, 1], G[:, 2, 2]
    p, q, r = G[:, 0, 1], G[:, 0, 2], G[:, 1, 2]
    adj = np.empty_like(G)
    adj[:, 0, 0] = b * c - r * r
    adj[:, 1, 1] = a * c - q * q
    adj[:, 2, 2] = a * b - p * p
    adj[:, 0, 1] = adj[:, 1, 0] = q * r - p * c
    adj[:, 0, 2] = adj[:, 2, 0] = p * r - b * q
    adj[:, 1, 2] = adj[:, 2, 1] = p * q - a * r
    return adj


#: Gradients of the barycentric coordinates in the edge-vector frame: grad l = E G^-1 D.
_D = np.array([[-1.0, 1.0, 0.0, 0.0], [-1.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 1.0]])
_MASS_REF = (np.ones((4, 4)) + np.eye(4)) / 20.0


def p1_tet_element_matrices(vertices: Any, tets: Any) -> tuple[np.ndarray, np.ndarray]:
    """Linear (P1) tetrahedral stiffness and consistent mass matrices, any ambient dimension.

    Parameters
    ----------
    vertices : (n, d) float, d >= 3
    tets : (m, 4) int
        Either orientation.

    Returns
    -------
    K : (m, 4, 4) float64
        ``K_T[a, b] = int_T grad l_a . grad l_b = vol * (D^T G^-1 D)[a, b]`` with G the Gram matrix
        of the edge vectors x_k - x_0 and D the barycentric-gradient map; rows sum to zero.
    M : (m, 4, 4) float64
        ``M_T = vol / 20 * (1 + delta_ab)``; entries sum to ``vol``.

    Examples
    --------
    >>> K, M = p1_tet_element_matrices(np.eye(4, 3, -1), [[0, 1, 2, 3]])
    >>> (K[0] * 6).round(12).tolist()[1], round(float(M.sum()) * 6, 12)
    ([-1.0, 1.0, 0.0, 0.0], 1.0)
    """
    x = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(tets)
    if x.ndim != 2 or x.shape[1] < 3:
        raise ValueError(f"vertices must have shape (n, d) with d >= 3, got shape {x.shape}")
    if t.ndim != 2 or t.shape[1] != 4 or (t.size and not np.issubdtype(t.dtype, np.integer)):
        raise ValueError(f"tets must be an integer array of shape (m, 4), got {t.dtype} {t.shape}")
    t = t.astype(np.int64, copy=False)
    if t.size and (t.min() < 0 or t.max() >= x.shape[0]):
        bad = int(np.flatnonzero(((t < 0) | (t >= x.shape[0])).any(axis=1))[0])
        raise ValueError(
            f"tet {bad} references vertex {t[bad].tolist()}, but there are {x.shape[0]} vertices"
        )
    ev = _edge_vectors(x, t)
    vol, _, flat = _flat_tets(x, t, ev)
    if flat.size:
        k = int(flat[0])
        raise ValueError(
            f"tet {k} (vertices {t[k].tolist()}) is degenerate: volume {vol[k]:.3e}; remove or "
            "repair flat tetrahedra before assembly"
        )
    adj = _gram_adjugate(ev)
    K = np.einsum("ia,mij,jb->mab", _D, adj, _D) / (36.0 * vol)[:, None, None]
    K = 0.5 * (K + K.transpose(0, 2, 1))
    M = vol[:, None, None] * _MASS_REF
    return K, M


def _flat_tets(x: np.ndarray, t: np.ndarray, ev: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Volumes (m,), longest edge lengths (m,) and the ids of flat tetrahedra
    (volume <= VOLUME_REL * longest^3, or not finite)."""
    vol = _volumes(ev)
    ae = x[t[:, LOCAL_EDGES[:, 1]]] - x[t[:, LOCAL_EDGES[:, 0]]]
    longest = np.sqrt(np.einsum("mjk,mjk->mj", ae, ae).max(axis=1))
    return vol, longest, np.flatnonzero(~(vol > VOLUME_REL * longest**3))


def _unique_rows(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sorted unique int64 keys, inverse (ravelled) and counts."""
    u, inv, cnt = np.unique(keys, return_inverse=True, return_counts=True)
    return u, inv.ravel(), cnt


def _perm3_parity(g: np.ndarray) -> np.ndarray:
    """Parity (0 even / 1 odd) of the permutation sorting each row of a (k, 3) array."""
    return ((g[:, 0] > g[:, 1]).astype(np.int64) + (g[:, 0] > g[:, 2]) + (g[:, 1] > g[:, 2])) % 2


class TetMesh:
    """A validated tetrahedral solid in R^d (d >= 3): a compact orientable 3-manifold with boundary.

    Parameters
    ----------
    vertices : array_like, shape (n, d)
        Coordinates, d >= 3 (volumes in units cubed). Only inner products of edge vectors are
        used, so the metric is that of straight tetrahedra in R^d.
    tets : array_like, shape (m, 4)
        Vertex indices; each tetrahedron may have either orientation. Every vertex must be used.

    Raises
    ------
    MeshError
        Empty or malformed input, out-of-range or repeated vertices, unreferenced vertices,
        zero-volume or duplicate tetrahedra, a triangle shared by three or more tetrahedra, a vertex
        whose star is not a ball (interior) or half-ball (boundary), or a non-orientable solid.

    Notes
    -----
    ``edges`` are the unique sorted vertex pairs, ``faces`` the unique sorted vertex triples, both
    lexicographic. ``tet_edges[t, j]`` is the edge of local pair ``LOCAL_EDGES[j]`` of
    ``tets[t]``, ``tet_faces[t, k]`` the face opposite local vertex k of ``tets[t]``.
    ``face_edges[f] = [ab, bc, ac]`` for ``faces[f] = (a, b, c)``, so a 1-cochain w is closed on f
    iff ``w[ab] + w[bc] - w[ac] == 0``. ``face_tets[f]`` holds its one or two tetrahedra (-1 for
    the second of a boundary face).

    Examples
    --------
    >>> v, t = box((1.0, 1.0, 1.0), (2, 2, 2))
    >>> m = TetMesh(v, t)
    >>> m.n_tets, round(m.volume, 12), m.betti_numbers, m.boundary_surface.genus
    (48, 1.0, (1, 0, 0, 0), 0)
    """

    _frozen: bool = False

    def __init__(self, vertices: Any, tets: Any) -> None:
        v, t = self._coerce(vertices, tets)
        self._vertices = _readonly(v)
        self._tets = _readonly(t)
        self._validate_indices()
        self._build_faces()
        self._validate_geometry()
        self._validate_vertex_stars()
        self._orient()
        self._build_boundary()
        self._frozen = True

    def __setattr__(self, name: str, value: Any) -> None:
        if self._frozen:
            raise AttributeError(f"TetMesh is immutable; cannot set attribute {name!r}")
        object.__setattr__(self, name, value)

    # ------------------------------------------------------------------ validation
    @staticmethod
    def _coerce(vertices: Any, tets: Any) -> tuple[np.ndarray, np.ndarray]:
        try:
            v = np.array(vertices, dtype=np.float64, copy=True)
        except (TypeError, ValueError) as exc:
            raise MeshError(f"vertices must be a numeric (n, d) array: {exc}") from None
        tr = np.asarray(tets)
        if v.size == 0:
            raise MeshError("the solid has no vertices; provide at least one tetrahedron",
                            "empty_mesh")
        if tr.size == 0:
            raise MeshError("the solid has no tetrahedra; provide at least one", "empty_mesh")
        if v.ndim != 2 or v.shape[1] < 3:
            raise MeshError(f"vertices must have shape (n, d) with d >= 3, got shape {v.shape}")
        if tr.ndim != 2 or tr.shape[1] != 4:
            raise MeshError(f"tets must have shape (m, 4), got shape {tr.shape}")
        if tr.dtype.kind == "f":
            bad = ~np.isfinite(tr) | (tr != np.round(tr))
            if bad.any():
                i = int(np.flatnonzero(bad.any(axis=1))[0])
                raise MeshError(f"tet {i} has non-integer vertex indices {tr[i].tolist()}; "
                                "tet indices must be integers")
            t = tr.astype(np.int64)
        elif tr.dtype.kind in "iu":
            if tr.dtype.kind == "u" and int(tr.max()) > np.iinfo(np.int64).max:
                raise MeshError(f"tet index {int(tr.max())} is too large")
            t = tr.astype(np.int64, copy=True)
        else:
            raise MeshError(f"tets must be an integer array of vertex indices, got dtype {tr.dtype}")
        finite = np.isfinite(v).all(axis=1)
        if not finite.all():
            i = int(np.flatnonzero(~finite)[0])
            raise MeshError(
                f"vertex {i} has a non-finite coordinate {v[i].tolist()} (NaN or inf); "
                f"{int((~finite).sum())} vertices are affected; fix or remove them"
            )
        return v, t

    def _validate_indices(self) -> None:
        t, n = self._tets, self._vertices.shape[0]
        bad = (t < 0) | (t >= n)
        if bad.any():
            i, j = (int(x) for x in np.argwhere(bad)[0])
            val = int(t[i, j])
            why = "a negative index" if val < 0 else f"the solid has {n} vertices"
            raise MeshError(f"tet {i} references vertex {val}, but {why} (valid indices are "
                            f"0..{n - 1})")
        st = np.sort(t, axis=1)
        rep = (np.diff(st, axis=1) == 0).any(axis=1)
        if rep.any():
            i = int(np.flatnonzero(rep)[0])
            raise MeshError(f"tet {i} repeats a vertex ({t[i].tolist()}); it is degenerate: "
                            f"remove it ({int(rep.sum())} such tetrahedra)", "degenerate_faces")
        used = np.zeros(n, dtype=bool)
        used[t.ravel()] = True
        if not used.all():
            i = int(np.flatnonzero(~used)[0])
            raise MeshError(f"vertex {i} is not referenced by any tetrahedron "
                            f"({int((~used).sum())} unreferenced vertices); remove unreferenced "
                            "vertices first")
        _, first, inv, cnt = np.unique(st, axis=0, return_index=True, return_inverse=True,
                                       return_counts=True)
        inv = inv.ravel()
        dup = (cnt[inv] > 1) & (np.arange(t.shape[0]) != first[inv])
        if dup.any():
            i = int(np.flatnonzero(dup)[0])
            raise MeshError(f"tets {int(first[inv[i]])} and {i} are duplicates (both use vertices "
                            f"{st[i].tolist()}); remove duplicate tetrahedra", "non_manifold")

    def _build_faces(self) -> None:
        t, n = self._tets, self._vertices.shape[0]
        m = t.shape[0]
        # edges
        ea = t[:, LOCAL_EDGES[:, 0]].ravel()
        eb = t[:, LOCAL_EDGES[:, 1]].ravel()
        lo, hi = np.minimum(ea, eb), np.maximum(ea, eb)
        ekeys, einv, _ = _unique_rows(lo * n + hi)
        self._edge_keys = _readonly(ekeys)
        self._edges = _readonly(np.column_stack([ekeys // n, ekeys % n]).astype(np.int64))
        self._tet_edges = _readonly(einv.reshape(m, 6).astype(np.int64))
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
                f"tetrahedra per triangle ({int(over.sum())} such triangles)", "non_manifold")
        self._faces = _readonly(faces)
        self._face_counts = fcnt
        self._tet_faces = _readonly(finv.reshape(m, 4).astype(np.int64))
        self._incidence_parity = _perm3_parity(g)
        order = np.argsort(finv, kind="stable")
        start = np.concatenate([[0], np.cumsum(fcnt)[:-1]])
        ft = np.full((faces.shape[0], 2), -1, dtype=np.int64)
        ft[:, 0] = order[start] // 4
        two = np.flatnonzero(fcnt == 2)
        ft[two, 1] = order[start[two] + 1] // 4
        self._face_tets = _readonly(ft)
        self._face_incidences = (order[start], np.where(fcnt == 2, order[start + (fcnt == 2)], -1))
        fe = np.stack([gs[:, [0, 1]], gs[:, [1, 2]], gs[:, [0, 2]]], axis=1)  # (4m, 3, 2)
        first_inc = order[start]
        pairs = fe[first_inc]
        self._face_edges = _readonly(
            np.searchsorted(ekeys, pairs[:, :, 0] * n + pairs[:, :, 1]).astype(np.int64))

    def _validate_geometry(self) -> None:
        x, t = self._vertices, self._tets
        vol, longest, bad = _flat_tets(x, t, _edge_vectors(x, t))
        if bad.size:
            i = int(bad[0])
            raise MeshError(
                f"tet {i} (vertices {t[i].tolist()}) has zero volume ({vol[i]:.3e}, longest edge "
                f"{longest[i]:.3e}); remove or repair flat tetrahedra ({bad.size} such)",
                "degenerate_faces")
        self._tet_volumes = _readonly(vol)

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
        g = sp.coo_matrix((np.ones(ca.size, dtype=np.int8), (ca.ravel(), cb.ravel())),
                          shape=(4 * m, 4 * m))
        n_stars, star = connected_components(g, directed=False)
        if n_stars != n:
            _, rep = np.unique(star, return_index=True)
            per_vertex = np.bincount(t.ravel()[rep], minlength=n)
            bad = np.flatnonzero(per_vertex > 1)
            i = int(bad[0])
            raise MeshError(
                f"vertex {i} is non-manifold: its tetrahedra form {per_vertex[i]} groups that "
                "share no triangle (solids touching at a vertex or an edge); split the vertex or "
                f"remove tetrahedra ({bad.size} such vertices)", "non_manifold")
        on_boundary = np.zeros(n, dtype=bool)
        on_boundary[self._faces[self._face_counts == 1].ravel()] = True
        chi = (np.bincount(self._edges.ravel(), minlength=n)
               - np.bincount(self._faces.ravel(), minlength=n)
               + np.bincount(t.ravel(), minlength=n))
        want = np.where(on_boundary, 1, 2)
        bad = np.flatnonzero(chi != want)
        if bad.size:
            i = int(bad[0])
            kind = "a boundary vertex (link a disc)" if on_boundary[i] else \
                "an interior vertex (link a sphere)"
            raise MeshError(
                f"vertex {i} is non-manifold: its link has Euler characteristic {int(chi[i])}, "
                f"expected {int(want[i])} for {kind}; the solid is not a 3-manifold there "
                f"({bad.size} such vertices)", "non_manifold")
        self._on_boundary = _readonly(on_boundary)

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
                f"(in the component containing tet {i}); only orientable solids are supported")
        flip = lab[:m] > lab[m:]
        n_comp, comp = connected_components(
            sp.coo_matrix((np.ones(ta.size, dtype=np.int8), (ta, tb)), shape=(m, m)),
            directed=False)
        if self.dim == 3:
            ev = _edge_vectors(self._vertices, t)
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
        self._oriented = _readonly(ot)
        self._flipped = _readonly(flip)
        self._tet_component = _readonly(comp.astype(np.int64))
        self._n_components = int(n_comp)

    def _build_boundary(self) -> None:
        bf = np.flatnonzero(self._face_counts == 1)
        self._boundary_faces = _readonly(bf)
        if bf.size == 0:
            self._boundary_vertices = _readonly(np.zeros(0, dtype=np.int64))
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
            raise MeshError(f"the boundary surface of the solid is invalid: {exc}",
                            exc.code) from None
        self._boundary_vertices = _readonly(bv.astype(np.int64))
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
        return _readonly(np.sqrt(np.einsum("ek,ek->e", d, d)))

    @property
    def mean_edge_length(self) -> float:
        return float(self.edge_lengths.mean())

    def edge_index(self, pairs: Any) -> np.ndarray:
        """(p,) int64 index into ``edges`` of each (sorted or unsorted) vertex pair, -1 if absent."""
        p = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        n = self.n_vertices
        lo, hi = np.minimum(p[:, 0], p[:, 1]), np.maximum(p[:, 0], p[:, 1])
        ok = (lo >= 0) & (hi < n)
        key = np.where(ok, lo * n + hi, -1)
        pos = np.searchsorted(self._edge_keys, key)
        pos = np.minimum(pos, self._edge_keys.size - 1)
        found = ok & (self._edge_keys[pos] == key)
        return np.where(found, pos, -1).astype(np.int64)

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
        return _readonly(out)

    @cached_property
    def euler_characteristic(self) -> int:
        """V - E + F - T."""
        return self.n_vertices - self.n_edges + self.n_faces - self.n_tets

    @cached_property
    def cocycles(self) -> np.ndarray:
        """(b1, E) int8 integer basis of H^1(M; Z), see :func:`cocycle_basis` (cached)."""
        return _readonly(cocycle_basis(self))

    @property
    def b0(self) -> int:
        """Number of connected components."""
        return self._n_components

    @property
    def b1(self) -> int:
        """rank H_1(M) = rank H^1(M) = rank H_2(M, dM) (Lefschetz duality)."""
        return int(self.cocycles.shape[0])

    @cached_property
    def betti_numbers(self) -> tuple[int, int, int, int]:
        """(b0, b1, b2, b3): b3 counts closed components, b2 follows from
        chi = b0 - b1 + b2 - b3."""
        closed = np.ones(self._n_components, dtype=bool)
        closed[self._tet_component[self._face_tets[self._boundary_faces, 0]]] = False
        b3 = int(closed.sum())
        b2 = self.euler_characteristic - self.b0 + self.b1 + b3
        return (self.b0, self.b1, int(b2), b3)

    def topology(self) -> dict[str, int | float]:
        """Summary dict: n_vertices, n_tets, n_components, b0, b1, b2, b3,
        euler_characteristic, volume."""
        b0, b1, b2, b3 = self.betti_numbers
        return {"n_vertices": self.n_vertices, "n_tets": self.n_tets,
                "n_components": self.n_components, "b0": b0, "b1": b1, "b2": b2, "b3": b3,
                "euler_characteristic": self.euler_characteristic, "volume": self.volume}

    def __repr__(self) -> str:
        return (f"TetMesh(n_vertices={self.n_vertices}, n_tets={self.n_tets}, dim={self.dim}, "
                f"n_components={self.n_components}, volume={self.volume:.6g})")


# --------------------------------------------------------------------------------------------------
# bundle operator and spectrum


class SolidOperator:
    """P1 bundle matrices ``A(beta), B(beta)`` of a solid with integer cocycles.

    Parameters
    ----------
    mesh : TetMesh
    cocycles : (c, E) int, optional
        Closed integer 1-cochains (value on edge ``edges[e]`` directed low -> high vertex); None for
        none (the Laplace-Beltrami operator).
    boundary : {"neumann", "dirichlet"}
        Dirichlet removes the boundary vertices.

    Notes
    -----
    ``A_ab(beta) = exp(i sum_k beta_k w_k,ab) K_ab`` (likewise B) with K, M the assembled real P1
    matrices. The attributes mirror :class:`solver.discretize.BundleOperator` (``stiffness``,
    ``mass`` as :class:`solver.fem.FourierExpansion`, ``free``, ``lift``, ``matrices``,
    ``mass_lower_bound``), so :func:`solver.spectrum.solve` and the phase-grid solver accept it.
    """

    order = 1

    def __init__(self, mesh: TetMesh, cocycles: Any = None, boundary: str = "neumann") -> None:
        if not isinstance(mesh, TetMesh):
            raise ValueError(f"mesh must be a TetMesh, got {type(mesh).__name__}")
        self.mesh = mesh
        self.boundary = check_boundary(boundary)
        w = np.zeros((0, mesh.n_edges), dtype=np.int64) if cocycles is None else \
            check_cocycles(mesh, cocycles)
        self.cocycles = w
        n = mesh.n_vertices
        self.n_nodes = n
        K, M = p1_tet_element_matrices(mesh.vertices, mesh.tets)
        asm = fem.Assembler(mesh.tets, n)
        self.pattern = asm.pattern
        rows = self.pattern.rows
        cols = self.pattern.indices.astype(np.int64)
        expo = np.zeros((rows.size, w.shape[0]), dtype=np.int64)
        off = np.flatnonzero(rows != cols)
        if w.shape[0]:
            e = mesh.edge_index(np.column_stack([rows[off], cols[off]]))
            sign = np.where(rows[off] < cols[off], 1, -1)
            expo[off] = (w[:, e] * sign).T
        self.stiffness = _fourier(self.pattern, asm.data(K), expo)
        self.mass = _fourier(self.pattern, asm.data(M), expo)
        if self.boundary == "dirichlet":
            fixed = np.flatnonzero(mesh.is_boundary_vertex)
            if fixed.size == 0:
                raise ValueError("boundary='dirichlet' needs a solid with boundary; this one is "
                                 "closed (use boundary='neumann')")
            self.free = fem.dirichlet_keep(n, fixed)
            self._restriction: fem.Restriction | None = fem.Restriction(self.pattern, self.free)
        else:
            self.free = np.arange(n)
            self._restriction = None
        # B >= diag(d): the smallest eigenvalue of the P1 tet mass matrix is vol / 20
        d = np.bincount(mesh.tets.ravel(), weights=np.repeat(mesh.tet_volumes / 20.0, 4),
                        minlength=n)
        self.mass_lower_bound = d[self.free]

    @property
    def n_cuts(self) -> int:
        """Number of cocycles (one phase each)."""
        return int(self.cocycles.shape[0])

    @property
    def n_free(self) -> int:
        return int(self.free.size)

    def matrices(self, phases: Any = ()) -> tuple[sp.csr_matrix, sp.csr_matrix]:
        """A(beta), B(beta) on the free nodes for phases (n_cuts,) in radians."""
        b = check_phases(phases, self.n_cuts)
        A, B = self.stiffness.matrix(b), self.mass.matrix(b)
        if self._restriction is not None:
            return self._restriction(A), self._restriction(B)
        return A, B

    def lift(self, x: np.ndarray) -> np.ndarray:
        """Values on free nodes (n_free, ...) -> all vertices (n, ...), zero on fixed ones."""
        return lift_free(x, self.free, self.n_nodes)


def _fourier(pattern: fem.SparsityPattern, data: np.ndarray, expo: np.ndarray
             ) -> fem.FourierExpansion:
    """Group pattern entries by their exponent vector: ``A(beta) = A_0 + sum_t e^{i beta.d_t} A_t``."""
    c = expo.shape[1]
    nz = np.flatnonzero(expo.any(axis=1)) if c else np.zeros(0, dtype=np.int64)
    const = data.copy()
    const[nz] = 0.0
    if nz.size == 0:
        return fem.FourierExpansion(pattern, const, np.zeros((0, c), dtype=np.int64), (), ())
    u, inv = np.unique(expo[nz], axis=0, return_inverse=True)
    inv = inv.ravel()
    order = np.argsort(inv, kind="stable")
    bounds = np.concatenate([[0], np.cumsum(np.bincount(inv, minlength=u.shape[0]))])
    positions = tuple(nz[order[bounds[i]:bounds[i + 1]]] for i in range(u.shape[0]))
    return fem.FourierExpansion(pattern, const, u.astype(np.int64), positions,
                                tuple(data[p] for p in positions))


def solid_spectrum(
    mesh: TetMesh,
    k: int,
    cocycles: Any = None,
    phases: Sequence[float] | np.ndarray = (),
    boundary: str = "neumann",
    vectors: bool = False,
    *,
    seed: int = 0,
    block_size: int = DEFAULT_BLOCK_SIZE,
) -> Spectrum:
    """Smallest ``k`` eigenpairs of the flat-bundle Laplacian of a solid (P1 elements).

    Parameters
    ----------
    mesh : TetMesh
    k : int
        Number of eigenpairs, 1 <= k < number of free vertices.
    cocycles : (c, E) int, optional
        Integer cocycles carrying the phases; None means ``mesh.cocycles`` (a basis of
        H^1(M; Z)) when phases are given, and none when ``phases`` is empty.
    phases : sequence of float
        One phase beta_k (radians) per cocycle: a section picks up e^{i beta_k} across the
        generator surface dual to cocycle k.
    boundary : {"neumann", "dirichlet"}
    vectors : bool
        Also return the eigenvectors (rotated to be real and >= 0 at a reference vertex).
    seed : int
        Seed of the Lanczos start vector.
    block_size : int
        Block size of the Lanczos iteration. Solids with symmetries (boxes, solids of revolution,
        slabs with equal sides) have eigenvalues of multiplicity 2 to 4, and a Lanczos block
        smaller than the multiplicity can miss copies; the default finds up to 3 reliably.

    Returns
    -------
    Spectrum
        Eigenvalues in 1 / length^2, ``order=1``.

    Examples
    --------
    >>> m = TetMesh(*box((1.0, 1.0, 1.0), (4, 4, 4)))
    >>> s = solid_spectrum(m, 2)
    >>> round(abs(float(s.eigenvalues[0])), 9), bool(abs(s.eigenvalues[1] / np.pi**2 - 1) < 0.1)
    (0.0, True)
    """
    b = np.asarray(phases, dtype=np.float64).ravel()
    if cocycles is None:
        cocycles = mesh.cocycles if b.size else None
    op = SolidOperator(mesh, cocycles, boundary=boundary)
    k = check_k(k, op.n_free)
    A, B = op.matrices(b)
    res = eigenpairs(A, B, k, seed=seed, block_size=block_size)
    vecs = rotate_to_reference(op.lift(res.vectors)) if vectors else None
    return Spectrum(eigenvalues=res.values, eigenvectors=vecs, phases=check_phases(b, op.n_cuts),
                    order=1, boundary=op.boundary, residuals=res.residuals,
                    converged=res.converged, solve_path=res.path)


# --------------------------------------------------------------------------------------------------
# shapes


# the tets of a grid cell, oriented by exchanging the first two corners of a negative walk
_KUHN = kuhn_tets(swap=(0, 1))


def _check_cells(cells: Any, periodic: Sequence[bool]) -> np.ndarray:
    c = np.asarray(cells)
    if c.shape != (3,) or not np.issubdtype(c.dtype, np.integer):
        raise ValueError(f"cells must be 3 integers, got {cells!r}")
    for i in range(3):
        need = 3 if periodic[i] else 1
        if c[i] < need:
            what = "a periodic axis needs at least 3" if periodic[i] else "at least 1"
            raise ValueError(f"cells[{i}] = {int(c[i])}: {what} cells per axis")
    return c.astype(np.int64)


def kuhn_grid(cells: Any, periodic: Sequence[bool] = (False, False, False),
              mask: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """Tetrahedra of a Kuhn-split grid of cells, in index space.

    Parameters
    ----------
    cells : (3,) int
        Cells per axis (>= 3 on a periodic axis).
    periodic : (3,) bool
        Axes whose last node layer is identified with the first.
    mask : (c0, c1, c2) bool, optional
        Cells to keep (default all).

    Returns
    -------
    nodes : (n, 3) int64
        Grid index of every used node (unused nodes are dropped).
    tets : (6 * kept cells, 4) int64
        Indices into ``nodes``; positively oriented in index space (before wrapping).
    """
    per = tuple(bool(p) for p in periodic)
    c = _check_cells(cells, per)
    keep = np.ones(tuple(c), dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    if keep.shape != tuple(c):
        raise ValueError(f"mask has shape {keep.shape}; expected {tuple(c.tolist())}")
    if not keep.any():
        raise ValueError("mask keeps no cell; keep at least one")
    dims = np.where(per, c, c + 1)
    cell = np.argwhere(keep)
    corner = cell[:, None, None, :] + _KUHN[None]  # (k, 6, 4, 3)
    corner = np.where(per, corner % dims, corner).reshape(-1, 3)
    flat = np.ravel_multi_index(corner.T, tuple(dims))
    used, local = np.unique(flat, return_inverse=True)
    nodes = np.column_stack(np.unravel_index(used, tuple(dims))).astype(np.int64)
    return nodes, local.reshape(-1, 4).astype(np.int64)


def box(size: Sequence[float] = (1.0, 1.0, 1.0), cells: Sequence[int] = (4, 4, 4)
        ) -> tuple[np.ndarray, np.ndarray]:
    """The box [0, a] x [0, b] x [0, c], each grid cell split into 6 Kuhn tetrahedra.

    Neumann eigenvalues (pi l / a)^2 + (pi m / b)^2 + (pi n / c)^2, l, m, n >= 0 (>= 1 for
    Dirichlet). Returns vertices (n, 3) and tets (6 * prod(cells), 4).
    """
    s = np.asarray(size, dtype=np.float64)
    if s.shape != (3,) or not np.all(s > 0) or not np.all(np.isfinite(s)):
        raise ValueError(f"size must be 3 positive lengths, got {size!r}")
    c = np.asarray(cells)
    nodes, tets = kuhn_grid(c)
    return nodes * (s / c), tets


def voxel_solid(mask: Any, spacing: float | Sequence[float] = 1.0
                ) -> tuple[np.ndarray, np.ndarray]:
    """Union of the cells of a boolean voxel grid, each split into 6 Kuhn tetrahedra.

    ``mask[i, j, k]`` keeps the cube ``[i, i+1] x [j, j+1] x [k, k+1] * spacing``. The union must
    be a 3-manifold (no two kept cubes touching only along an edge or at a corner), else
    :class:`TetMesh` refuses it. Returns vertices (n, 3) and tets (m, 4).
    """
    keep = np.asarray(mask, dtype=bool)
    if keep.ndim != 3:
        raise ValueError(f"mask must be a 3-D boolean array, got shape {keep.shape}")
    h = np.broadcast_to(np.asarray(spacing, dtype=np.float64), (3,))
    if not np.all(h > 0):
        raise ValueError(f"spacing must be positive, got {h.tolist()}")
    nodes, tets = kuhn_grid(np.array(keep.shape), mask=keep)
    return nodes * h, tets


def solid_torus(inner: float = 0.6, outer: float = 1.4, height: float = 0.8,
                cells: Sequence[int] = (4, 24, 4)) -> tuple[np.ndarray, np.ndarray]:
    """Solid torus D^2 x S^1 with rectangular cross-section: the annulus inner <= rho <= outer
    swept over 0 <= z <= height.

    A (rho, theta, z) grid, periodic in theta, Kuhn split, mapped to
    (rho cos theta, rho sin theta, z). b1 = 1; the generator of H_2(M, dM) is a meridian rectangle
    of area (outer - inner) * height. ``cells`` = (radial, around >= 3, height).
    """
    if not 0 < inner < outer or height <= 0:
        raise ValueError(f"need 0 < inner < outer and height > 0, got inner={inner}, "
                         f"outer={outer}, height={height}")
    c = np.asarray(cells)
    nodes, tets = kuhn_grid(c, periodic=(False, True, False))
    rho = inner + (outer - inner) * nodes[:, 0] / c[0]
    th = 2 * np.pi * nodes[:, 1] / c[1]
    z = height * nodes[:, 2] / c[2]
    return np.column_stack([rho * np.cos(th), rho * np.sin(th), z]), tets


def periodic_slab_r4(radius: float = 1.0, a: float = 1.0, b: float = 1.0,
                     cells: Sequence[int] = (24, 4, 4)) -> tuple[np.ndarray, np.ndarray]:
    """Intrinsically flat S^1 x [0, a] x [0, b] in R^4: (R cos(x/R), R sin(x/R), y, z).

    Straight tetrahedra between points of the circle carry the chordal metric, so the discrete
    solid is exactly flat with period ``L = n * 2 R sin(pi / n)`` (n = cells[0] >= 3). b1 = 1.
    Neumann eigenvalues (2 pi (m + beta / 2 pi) / L)^2 + (pi j / a)^2 + (pi l / b)^2 with phase
    beta on the generator, m in Z, j, l >= 0 (>= 1 for Dirichlet).
    """
    if radius <= 0 or a <= 0 or b <= 0:
        raise ValueError(f"radius, a and b must be positive, got {radius}, {a}, {b}")
    c = np.asarray(cells)
    nodes, tets = kuhn_grid(c, periodic=(True, False, False))
    th = 2 * np.pi * nodes[:, 0] / c[0]
    return np.column_stack([radius * np.cos(th), radius * np.sin(th),
                            a * nodes[:, 1] / c[1], b * nodes[:, 2] / c[2]]), tets


def flat_torus3_r6(radii: Sequence[float] = (1.0, 1.0, 1.0), cells: Sequence[int] = (6, 6, 6)
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Flat 3-torus S^1 x S^1 x S^1 in R^6 (each factor a circle of radius r_i), closed.

    Exactly flat with periods ``L_i = n_i * 2 r_i sin(pi / n_i)``; b = (1, 3, 3, 1).
    """
    r = np.asarray(radii, dtype=np.float64)
    if r.shape != (3,) or not np.all(r > 0):
        raise ValueError(f"radii must be 3 positive numbers, got {radii!r}")
    c = np.asarray(cells)
    nodes, tets = kuhn_grid(c, periodic=(True, True, True))
    th = 2 * np.pi * nodes / c
    cols = []
    for i in range(3):
        cols += [r[i] * np.cos(th[:, i]), r[i] * np.sin(th[:, i])]
    return np.column_stack(cols), tets

