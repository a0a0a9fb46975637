"""Integer cohomology of tetrahedral solids and the surfaces that carry their phases (paper §4.6).

On a solid M the phase of a flat bundle jumps across a generator of H_2(M, dM): a surface whose
boundary lies in dM. By Lefschetz duality H_2(M, dM) = H^1(M), so discretely a generator is an
integer 1-cocycle ``w`` on the edges (signed sum 0 around every triangle); its surface is the dual
2-chain, made of the pieces of the dual cells of the edges with ``w != 0``.

* :func:`cocycle_basis`: an integer basis of H^1(M; Z) in the gauge of a shortest-path spanning
  forest (every cocycle vanishes on the forest, which makes the representatives unique).
* :func:`generator_surface`: the dual surface of a cocycle, as triangles of the barycentric
  subdivision.

Edge values refer to ``mesh.edges[e] = (i, j)``, i < j, directed i -> j.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from .complex import TetComplex

__all__ = [
    "check_cocycles",
    "coboundary",
    "cocycle_basis",
    "generator_surface",
    "integer_kernel",
]

#: Signs of ``face_edges = [ab, bc, ac]`` in the boundary of the triangle a -> b -> c -> a.
_FACE_SIGNS = np.array([1, 1, -1], dtype=np.int64)
#: Largest entry magnitude produced while eliminating before the computation is refused.
_INT_LIMIT = 2**40


def _check_mesh(mesh: Any) -> None:
    if not isinstance(mesh, TetComplex):
        raise ValueError(f"mesh must be a solver.solid.TetMesh, got {type(mesh).__name__}")


def _face_sums(mesh: TetComplex, w: np.ndarray) -> np.ndarray:
    """Signed sums of cochains (c, E) around every face -> (c, F)."""
    fe = mesh.face_edges
    return w[:, fe[:, 0]] + w[:, fe[:, 1]] - w[:, fe[:, 2]]


def coboundary(mesh: TetComplex, f: Any) -> np.ndarray:
    """delta f: (E,) differences ``f[j] - f[i]`` of a vertex function over ``edges[e] = (i, j)``.

    Adding an integer coboundary to a cocycle is a gauge change: the spectrum does not change.
    Accepts (n,) or (c, n) and returns (E,) or (c, E), dtype of ``f``.
    """
    _check_mesh(mesh)
    a = np.asarray(f)
    if a.shape[-1] != mesh.n_vertices:
        raise ValueError(
            f"vertex function has {a.shape[-1]} values; the solid has {mesh.n_vertices} vertices"
        )
    e = mesh.edges
    return a[..., e[:, 1]] - a[..., e[:, 0]]


def check_cocycles(mesh: TetComplex, cocycles: Any) -> np.ndarray:
    """Validate integer cocycles: shape (c, E) (or (E,)), integer values, closed on every triangle.

    Returns an int64 (c, E) copy; raises ``ValueError`` naming the offending cocycle and triangle.
    """
    _check_mesh(mesh)
    w = np.asarray(cocycles)
    if w.ndim == 1:
        w = w[None, :]
    if w.ndim != 2 or w.shape[1] != mesh.n_edges:
        raise ValueError(
            f"cocycles must have shape (c, {mesh.n_edges}) (one value per edge), "
            f"got shape {np.shape(cocycles)}"
        )
    if w.size and not np.issubdtype(w.dtype, np.integer):
        if not (
            np.issubdtype(w.dtype, np.floating)
            and np.all(np.isfinite(w))
            and np.all(w == np.round(w))
        ):
            raise ValueError(f"cocycles must be integer valued, got dtype {w.dtype}")
    w = w.astype(np.int64)
    r = _face_sums(mesh, w)
    bad = np.argwhere(r != 0)
    if bad.size:
        k, f = (int(x) for x in bad[0])
        raise ValueError(
            f"cocycle {k} is not closed: its signed sum around triangle {mesh.faces[f].tolist()} "
            f"is {int(r[k, f])} ({int((r[k] != 0).sum())} such triangles); a cocycle must sum to 0 "
            "around every triangle (see cocycle_basis)"
        )
    return w


def integer_kernel(R: Any) -> np.ndarray:
    """A Z-basis of ``{x in Z^p : R x = 0}`` for an integer (r, p) matrix with small p.

    Unimodular column operations (Euclid on one row at a time) bring R to column echelon form;
    the transformed unit vectors of the zero columns span the integer kernel. Returns (p, q)
    int64 with q = p - rank(R).

    >>> integer_kernel([[2, 4, 6]]).T.tolist()
    [[-2, 1, 0], [-3, 0, 1]]
    """
    R = np.array(R, dtype=np.int64, copy=True)
    if R.ndim != 2:
        raise ValueError(f"R must be a 2-D integer matrix, got shape {R.shape}")
    p = R.shape[1]
    U = np.eye(p, dtype=np.int64)
    piv = 0
    while piv < p:
        rows = np.flatnonzero(R[:, piv:].any(axis=1))
        if rows.size == 0:
            break
        i = int(rows[0])
        while True:
            row = R[i, piv:]
            nz = np.flatnonzero(row)
            if nz.size == 1:
                break
            jm = int(nz[np.argmin(np.abs(row[nz]))])
            others = nz[nz != jm]
            q = row[others] // row[jm]
            R[:, piv + others] -= np.outer(R[:, piv + jm], q)
            U[:, piv + others] -= np.outer(U[:, piv + jm], q)
            if np.abs(R).max() > _INT_LIMIT or np.abs(U).max() > _INT_LIMIT:  # pragma: no cover
                raise OverflowError(
                    "integer elimination grew beyond 2^40; the relations are "
                    "too ill-conditioned for this method"
                )
        j = piv + int(nz[0])
        R[:, [piv, j]] = R[:, [j, piv]]
        U[:, [piv, j]] = U[:, [j, piv]]
        piv += 1
    return U[:, piv:]


def _spanning_forest(mesh: TetComplex) -> np.ndarray:
    """Edge ids of a shortest-path spanning forest, rooted at the smallest vertex of each
    component."""
    n, e = mesh.n_vertices, mesh.edges
    g = sp.coo_matrix((mesh.edge_lengths, (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    comp = mesh.vertex_component
    roots = np.full(mesh.n_components, n, dtype=np.int64)
    np.minimum.at(roots, comp, np.arange(n))
    _, pred, _ = dijkstra(g, directed=False, indices=roots, return_predecessors=True, min_only=True)
    child = np.flatnonzero(pred >= 0)
    return mesh.edge_index(np.column_stack([child, pred[child]]))


def _gather(indptr: np.ndarray, data: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """Concatenation of ``data[indptr[i]:indptr[i+1]]`` over ``ids``."""
    start, stop = indptr[ids], indptr[ids + 1]
    cnt = stop - start
    if cnt.sum() == 0:
        return np.zeros(0, dtype=data.dtype)
    offs = np.repeat(start - np.concatenate([[0], np.cumsum(cnt)[:-1]]), cnt)
    return data[np.arange(cnt.sum()) + offs]


def cocycle_basis(mesh: TetComplex) -> np.ndarray:
    """Integer basis of H^1(M; Z) as cocycles vanishing on a spanning forest.

    Parameters
    ----------
    mesh : TetMesh

    Returns
    -------
    (b1, E) int8
        Row k is a closed integer 1-cochain (value on ``mesh.edges[e]`` directed low -> high
        vertex). The rows are a Z-basis of the integer cocycles that vanish on the shortest-path
        spanning forest of the edge graph; every integer cohomology class has exactly one such
        representative, so the rows are a basis of H^1(M; Z) = Hom(H_1(M), Z) and b1 = rank H_1.

    Notes
    -----
    With the forest values fixed to 0, the value of every other edge is forced by the triangles:
    a triangle with one unknown edge determines it. Triangles are peeled in vectorised rounds
    (only those next to newly fixed edges are revisited); when no triangle has a single unknown,
    one unknown edge becomes a free integer parameter. Every edge value is then an integer linear
    function of p parameters, and the triangles give integer relations R x = 0 among them; an
    integer kernel basis of R gives the cocycles. Closure is verified exactly at the end.

    Examples
    --------
    >>> from solver.solid import TetMesh, solid_torus
    >>> m = TetMesh(*solid_torus(cells=(2, 6, 2)))
    >>> w = cocycle_basis(m)
    >>> w.shape[0], int(np.abs(w).max())
    (1, 1)
    """
    _check_mesh(mesh)
    E = mesh.n_edges
    fe = mesh.face_edges
    F = fe.shape[0]
    known = np.zeros(E, dtype=bool)
    known[_spanning_forest(mesh)] = True
    # faces around each edge
    inc = fe.ravel()
    order = np.argsort(inc, kind="stable")
    indptr = np.concatenate([[0], np.cumsum(np.bincount(inc, minlength=E))])
    faces_by_edge = order // 3

    cap, p = 4, 0
    vals = np.zeros((E, cap), dtype=np.int64)
    frontier = np.arange(F)
    while True:
        unk = ~known[fe[frontier]]
        ready = unk.sum(axis=1) == 1
        if ready.any():
            rf = frontier[ready]
            j = np.argmax(unk[ready], axis=1)
            e = fe[rf, j]
            e, first = np.unique(e, return_index=True)
            rf, j = rf[first], j[first]
            # sum_k s_k v_k = 0 determines the unknown (whose current value is 0)
            total = np.einsum("k,rkp->rp", _FACE_SIGNS, vals[fe[rf], :p])
            vals[e, :p] = -_FACE_SIGNS[j][:, None] * total
            known[e] = True
            frontier = np.unique(_gather(indptr, faces_by_edge, e))
            continue
        if known.all():
            break
        unk_all = ~known[fe]
        cnt = unk_all.sum(axis=1)
        cand = np.flatnonzero(cnt > 0)
        f = int(cand[np.argmin(cnt[cand])])
        e0 = int(fe[f, np.argmax(unk_all[f])])
        if p == cap:
            cap *= 2
            vals = np.concatenate([vals, np.zeros((E, cap - p), dtype=np.int64)], axis=1)
        vals[e0, p] = 1
        p += 1
        known[e0] = True
        frontier = np.unique(_gather(indptr, faces_by_edge, np.array([e0])))
    vals = vals[:, :p]
    if p and np.abs(vals).max() > _INT_LIMIT:  # pragma: no cover
        raise OverflowError("edge values grew beyond 2^40 during peeling")
    rel = np.einsum("k,fkp->fp", _FACE_SIGNS, vals[fe]) if p else np.zeros((F, 0), np.int64)
    rel = rel[rel.any(axis=1)]
    if rel.size:
        rel = np.unique(rel, axis=0)
    kernel = integer_kernel(rel)
    w = (vals @ kernel).T
    if np.any(_face_sums(mesh, w)):  # pragma: no cover - guaranteed by the construction
        raise RuntimeError("internal error: computed cocycles are not closed")
    if w.size and np.abs(w).max() > np.iinfo(np.int8).max:  # pragma: no cover
        raise OverflowError(
            f"a basis cocycle has an edge value {int(np.abs(w).max())} beyond "
            "int8; the spanning forest winds too often around a generator"
        )
    return w.astype(np.int8)


#: For each local edge (i, j) of an oriented tet, (i, j, k, l) is an even permutation, so the
#: dual triangles (m_ij, c_ijk, c_T), (m_ij, c_T, c_ijl) are oriented along i -> j.
_EDGE_FRAMES = np.array(
    [[0, 1, 2, 3], [0, 2, 3, 1], [0, 3, 1, 2], [1, 2, 0, 3], [1, 3, 2, 0], [2, 3, 0, 1]],
    dtype=np.int64,
)


def _oriented_tet_faces(mesh: TetComplex) -> np.ndarray:
    """(m, 4) face opposite oriented local vertex k."""
    flipped = mesh.oriented_tets[:, 0] != mesh.tets[:, 0]
    tf = np.array(mesh.tet_faces, copy=True)
    tf[flipped] = tf[flipped][:, [1, 0, 2, 3]]
    return tf


def generator_surface(mesh: TetComplex, cocycle: Any) -> tuple[np.ndarray, np.ndarray]:
    """The surface dual to a cocycle: a representative of its class in H_2(M, dM).

    For every tetrahedron T and every edge ij of T with ``w_ij != 0`` the dual cell of the edge
    contributes the quad (midpoint of ij, centroid of face ijk, centroid of T, centroid of face
    ijl), split into two triangles. Together they form a piecewise flat surface (in the
    barycentric subdivision) whose boundary lies on dM, oriented so that its normal points along
    the directed edges with w > 0 (in R^3; consistently in the tets' orientation otherwise). An
    edge with |w| > 1 contributes its pieces once; such a surface has multiplicity, which this
    picture does not show.

    Parameters
    ----------
    mesh : TetMesh
    cocycle : (E,) int
        A closed integer cochain (a row of :func:`cocycle_basis`).

    Returns
    -------
    vertices : (k, d) float64
        Edge midpoints, face centroids and tet centroids used by the surface.
    triangles : (f, 3) int64
    """
    w = check_cocycles(mesh, cocycle)[0]
    x = mesh.vertices
    ot = mesh.oriented_tets
    tf = _oriented_tet_faces(mesh)
    E, F = mesh.n_edges, mesh.n_faces
    gi = ot[:, _EDGE_FRAMES[:, 0]]
    gj = ot[:, _EDGE_FRAMES[:, 1]]
    e = mesh.edge_index(np.column_stack([gi.ravel(), gj.ravel()])).reshape(gi.shape)
    s = w[e] * np.where(gi < gj, 1, -1)
    t_id, j_id = np.nonzero(s)
    if t_id.size == 0:
        return np.zeros((0, mesh.dim)), np.zeros((0, 3), dtype=np.int64)
    em = e[t_id, j_id]
    f1 = E + tf[t_id, _EDGE_FRAMES[j_id, 3]]  # face ijk: opposite l
    f2 = E + tf[t_id, _EDGE_FRAMES[j_id, 2]]  # face ijl: opposite k
    c = E + F + t_id
    tri = np.concatenate([np.column_stack([em, f1, c]), np.column_stack([em, c, f2])])
    neg = np.tile(s[t_id, j_id] < 0, 2)
    tri[neg] = tri[neg][:, [0, 2, 1]]
    used, local = np.unique(tri, return_inverse=True)
    pts = np.empty((used.size, mesh.dim))
    is_e = used < E
    is_f = (used >= E) & (used < E + F)
    is_t = used >= E + F
    pts[is_e] = x[mesh.edges[used[is_e]]].mean(axis=1)
    pts[is_f] = x[mesh.faces[used[is_f] - E]].mean(axis=1)
    pts[is_t] = x[mesh.tets[used[is_t] - E - F]].mean(axis=1)
    return pts, local.reshape(-1, 3).astype(np.int64)
