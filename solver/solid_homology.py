"""Integer cohomology of tetrahedral solids and the surfaces that carry their phases (paper §4.6).

On a solid M the phase of a flat bundle jumps across a generator of H_2(M, dM): a surface whose
boundary lies in dM. By Lefschetz duality H_2(M, dM) = H^1(M), so discretely a generator is an
integer 1-cocycle ``w`` on the edges (signed sum 0 around every triangle); its surface is the dual
2-chain, made of the pieces of the dual cells of the edges with ``w != 0``.

* :func:`cocycle_basis`: an integer basis of H^1(M; Z) in the gauge of a shortest-path spanning
  forest (every cocycle vanishes on the forest, which makes the representatives unique).
* :func:`generator_surface`: the dual surface of a cocycle, as triangles of the barycentric
  subdivision.
* :func:`zero_surface`: the zero level set of a real section (phases multiples of pi), e.g. the
  first eigenfunction, a smooth representative of the generator class.

Edge values refer to ``mesh.edges[e] = (i, j)``, i < j, directed i -> j.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra

from .discretize import check_phases

if TYPE_CHECKING:  # pragma: no cover
    from .solid import TetMesh

__all__ = [
    "check_cocycles",
    "coboundary",
    "cocycle_basis",
    "generator_surface",
    "integer_kernel",
    "zero_surface",
]

#: Signs of ``face_edges = [ab, bc, ac]`` in the boundary of the triangle a -> b -> c -> a.
_FACE_SIGNS = np.array([1, 1, -1], dtype=np.int64)
#: Largest entry magnitude produced while eliminating before the computation is refused.
_INT_LIMIT = 2**40


def _check_mesh(mesh: Any) -> None:
    from .solid import TetMesh

    if not isinstance(mesh, TetMesh):
        raise ValueError(f"mesh must be a solver.solid.TetMesh, got {type(mesh).__name__}")


def _face_sums(mesh: TetMesh, w: np.ndarray) -> np.ndarray:
    """Signed sums of cochains (c, E) around every face -> (c, F)."""
    fe = mesh.face_edges
    return w[:, fe[:, 0]] + w[:, fe[:, 1]] - w[:, fe[:, 2]]


def coboundary(mesh: TetMesh, f: Any) -> np.ndarray:
    """delta f: (E,) differences ``f[j] - f[i]`` of a vertex function over ``edges[e] = (i, j)``.

    Adding an integer coboundary to a cocycle is a gauge change: the spectrum does not change.
    Accepts (n,) or (c, n) and returns (E,) or (c, E), dtype of ``f``.
    """
    _check_mesh(mesh)
    a = np.asarray(f)
    if a.shape[-1] != mesh.n_vertices:
        raise ValueError(f"vertex function has {a.shape[-1]} values; the solid has "
                         f"{mesh.n_vertices} vertices")
    e = mesh.edges
    return a[..., e[:, 1]] - a[..., e[:, 0]]


def check_cocycles(mesh: TetMesh, cocycles: Any) -> np.ndarray:
    """Validate integer cocycles: shape (c, E) (or (E,)), integer values, closed on every triangle.

    Returns an int64 (c, E) copy; raises ``ValueError`` naming the offending cocycle and triangle.
    """
    _check_mesh(mesh)
    w = np.asarray(cocycles)
    if w.ndim == 1:
        w = w[None, :]
    if w.ndim != 2 or w.shape[1] != mesh.n_edges:
        raise ValueError(f"cocycles must have shape (c, {mesh.n_edges}) (one value per edge), "
                         f"got shape {np.shape(cocycles)}")
    if w.size and not np.issubdtype(w.dtype, np.integer):
        if not (np.issubdtype(w.dtype, np.floating) and np.all(np.isfinite(w))
                and np.all(w == np.round(w))):
            raise ValueError(f"cocycles must be integer valued, got dtype {w.dtype}")
    w = w.astype(np.int64)
    r = _face_sums(mesh, w)
    bad = np.argwhere(r != 0)
    if bad.size:
        k, f = (int(x) for x in bad[0])
        raise ValueError(
            f"cocycle {k} is not closed: its signed sum around triangle {mesh.faces[f].tolist()} "
            f"is {int(r[k, f])} ({int((r[k] != 0).sum())} such triangles); a cocycle must sum to 0 "
            "around every triangle (see cocycle_basis)")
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
                raise OverflowError("integer elimination grew beyond 2^40; the relations are "
                                    "too ill-conditioned for this method")
        j = piv + int(nz[0])
        R[:, [piv, j]] = R[:, [j, piv]]
        U[:, [piv, j]] = U[:, [j, piv]]
        piv += 1
    return U[:, piv:]


def _spanning_forest(mesh: TetMesh) -> np.ndarray:
    """Edge ids of a shortest-path spanning forest, rooted at the smallest vertex of each
    component."""
    n, e = mesh.n_vertices, mesh.edges
    g = sp.coo_matrix((mesh.edge_lengths, (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    comp = mesh.vertex_component
    roots = np.full(mesh.n_components, n, dtype=np.int64)
    np.minimum.at(roots, comp, np.arange(n))
    _, pred, _ = dijkstra(g, directed=False, indices=roots, return_predecessors=True,
                          min_only=True)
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


def cocycle_basis(mesh: TetMesh) -> np.ndarray:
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
        raise OverflowError(f"a basis cocycle has an edge value {int(np.abs(w).max())} beyond "
                            "int8; the spanning forest winds too often around a generator")
    return w.astype(np.int8)


#: For each local edge (i, j) of an oriented tet, (i, j, k, l) is an even permutation, so the
#: dual triangles (m_ij, c_ijk, c_T), (m_ij, c_T, c_ijl) are oriented along i -> j.
_EDGE_FRAMES = np.array([[0, 1, 2, 3], [0, 2, 3, 1], [0, 3, 1, 2],
                         [1, 2, 0, 3], [1, 3, 2, 0], [2, 3, 0, 1]], dtype=np.int64)


def _oriented_tet_faces(mesh: TetMesh) -> np.ndarray:
    """(m, 4) face opposite oriented local vertex k."""
    flipped = mesh.oriented_tets[:, 0] != mesh.tets[:, 0]
    tf = np.array(mesh.tet_faces, copy=True)
    tf[flipped] = tf[flipped][:, [1, 0, 2, 3]]
    return tf


def generator_surface(mesh: TetMesh, cocycle: Any) -> tuple[np.ndarray, np.ndarray]:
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


# --------------------------------------------------------------------------------------------------
# zero surfaces of real sections

_LOCAL_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]], dtype=np.int64)


def _marching_cases() -> tuple[np.ndarray, np.ndarray]:
    """For each sign pattern (bit k set: local vertex k negative) of a positively oriented tet,
    the cycle of crossed local edges, padded with -1, with its normal pointing from the negative
    to the positive side, and the cycle length (0, 3 or 4)."""
    ref = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)
    cycles = -np.ones((16, 4), dtype=np.int64)
    sizes = np.zeros(16, dtype=np.int64)
    for code in range(16):
        neg = np.array([(code >> k) & 1 for k in range(4)], dtype=bool)
        crossed = [j for j in range(6) if neg[_LOCAL_EDGES[j, 0]] != neg[_LOCAL_EDGES[j, 1]]]
        if not crossed:
            continue
        cyc = [crossed.pop(0)]
        while crossed:
            last = set(_LOCAL_EDGES[cyc[-1]].tolist())
            nxt = next(j for j in crossed if len(last & set(_LOCAL_EDGES[j].tolist())) == 1)
            crossed.remove(nxt)
            cyc.append(nxt)
        mid = ref[_LOCAL_EDGES[cyc]].mean(axis=1)
        normal = sum(np.cross(mid[i], mid[(i + 1) % len(cyc)]) for i in range(len(cyc)))
        if normal @ (ref[~neg].mean(axis=0) - ref[neg].mean(axis=0)) < 0:
            cyc = cyc[::-1]
        cycles[code, :len(cyc)] = cyc
        sizes[code] = len(cyc)
    return cycles, sizes


_CASES, _CASE_SIZES = _marching_cases()


def _orient_triangles(tri: np.ndarray) -> np.ndarray:
    """Flip triangles so that every edge shared by two of them is traversed in opposite
    directions, where the surface allows it (per component, keeping the majority's orientation);
    returns the input unchanged if it is non-orientable."""
    m = tri.shape[0]
    if m == 0:
        return tri
    n = int(tri.max()) + 1
    a, b = tri.ravel(), tri[:, [1, 2, 0]].ravel()
    key = np.minimum(a, b) * n + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    k = key[order]
    pair = np.flatnonzero((k[1:] == k[:-1])
                          & np.r_[True, k[1:-1] != k[:-2]] & np.r_[k[2:] != k[1:-1], True])
    h0, h1 = order[pair], order[pair + 1]
    same = a[h0] == a[h1]
    f0, f1 = h0 // 3, h1 // 3
    src = np.concatenate([f0[~same], f0[~same] + m, f0[same], f0[same] + m])
    dst = np.concatenate([f1[~same], f1[~same] + m, f1[same] + m, f1[same]])
    g = sp.coo_matrix((np.ones(src.size, dtype=np.int8), (src, dst)), shape=(2 * m, 2 * m))
    _, lab = connected_components(g, directed=False)
    if np.any(lab[:m] == lab[m:]):
        return tri
    key_c = np.minimum(lab[:m], lab[m:])
    flip = lab[:m] != key_c
    n_flip = np.bincount(key_c, weights=flip, minlength=2 * m)
    n_all = np.bincount(key_c, minlength=2 * m)
    flip = np.where(n_flip[key_c] * 2 > n_all[key_c], ~flip, flip)
    out = tri.copy()
    out[flip] = out[flip][:, [0, 2, 1]]
    return out


def zero_surface(
    mesh: TetMesh,
    values: Any,
    cocycles: Any = None,
    phases: Any = (),
) -> tuple[np.ndarray, np.ndarray]:
    """Zero level set of a real section of the bundle, by marching tetrahedra.

    With every phase a multiple of pi the bundle is real: a section jumps by
    ``(-1)^(sum_k (beta_k / pi) w_k)`` along each edge. Inside each tetrahedron the values are
    brought to one local gauge (relative to its first oriented vertex), the P1 function's zero set
    there is a triangle or a quad (split along its shorter diagonal), and crossings on shared
    edges are welded; a common sign flip does not move a crossing, so the pieces fit. For the first
    eigenfunction with phase pi on a generator this is a smooth representative of the generator
    class in H_2(M, dM) (paper §4.6). Triangles are oriented consistently where the surface is
    orientable (normal from negative to positive values for the trivial bundle).

    Parameters
    ----------
    mesh : TetMesh
    values : (n,) float or complex
        Vertex values (a complex array must be real up to 1e-8 of its largest modulus, as the
        eigenvectors of a real pencil rotated by :func:`solver.spectrum.rotate_to_reference`).
        Exact zeros count as positive. With Dirichlet eigenfunctions the boundary itself is zero
        and is not part of the result.
    cocycles : (c, E) int, optional
        Default ``mesh.cocycles`` when phases are given.
    phases : (c,) float
        Multiples of pi.

    Returns
    -------
    vertices : (k, d) float64
        One point on every crossed edge.
    triangles : (f, 3) int64
    """
    _check_mesh(mesh)
    x = np.asarray(values)
    if x.shape != (mesh.n_vertices,):
        raise ValueError(f"values must have shape ({mesh.n_vertices},) (one per vertex), got "
                         f"{x.shape}")
    if np.iscomplexobj(x):
        scale = np.abs(x).max()
        if np.abs(x.imag).max() > 1e-8 * scale:
            raise ValueError("values are complex; a zero surface needs a real section (phases "
                             "multiples of pi, eigenvectors rotated to be real)")
        x = x.real
    x = np.asarray(x, dtype=np.float64)
    if not np.all(np.isfinite(x)):
        raise ValueError(f"values contain {int((~np.isfinite(x)).sum())} NaN or inf entries")
    b = np.asarray(phases, dtype=np.float64).ravel()
    if cocycles is None:
        w = np.asarray(mesh.cocycles, dtype=np.int64) if b.size else \
            np.zeros((0, mesh.n_edges), dtype=np.int64)
    else:
        w = check_cocycles(mesh, cocycles)
    b = check_phases(b, w.shape[0])
    q = b / np.pi
    if np.any(np.abs(q - np.round(q)) > 1e-9):
        raise ValueError(f"zero_surface needs phases that are multiples of pi (a real bundle), "
                         f"got {b.tolist()}")
    parity = (np.round(q).astype(np.int64) @ w) % 2 if w.shape[0] else \
        np.zeros(mesh.n_edges, dtype=np.int64)
    ot = mesh.oriented_tets
    m = ot.shape[0]
    te = mesh.edge_index(np.column_stack([ot[:, _LOCAL_EDGES[:, 0]].ravel(),
                                          ot[:, _LOCAL_EDGES[:, 1]].ravel()])).reshape(m, 6)
    sign = np.ones((m, 4))
    sign[:, 1:] = 1.0 - 2.0 * parity[te[:, :3]]  # edges 01, 02, 03 from the local root
    y = x[ot] * sign
    code = (y < 0) @ np.array([1, 2, 4, 8])
    size = _CASE_SIZES[code]
    act = np.flatnonzero(size > 0)
    if act.size == 0:
        return np.zeros((0, mesh.dim)), np.zeros((0, 3), dtype=np.int64)
    cyc = _CASES[code[act]]
    valid = cyc >= 0
    ge = np.where(valid, np.take_along_axis(te[act], np.maximum(cyc, 0), axis=1), -1)
    uniq, first, vid = np.unique(ge[valid], return_index=True, return_inverse=True)
    corner = -np.ones(ge.shape, dtype=np.int64)
    corner[valid] = vid.ravel()
    # crossing point of each welded edge, from the first tet that crosses it
    rows = np.nonzero(valid)[0][first]
    locj = cyc[valid][first]
    tt = act[rows]
    pa, pb = _LOCAL_EDGES[locj, 0], _LOCAL_EDGES[locj, 1]
    ya, yb = y[tt, pa], y[tt, pb]
    t = ya / (ya - yb)
    xa, xb = mesh.vertices[ot[tt, pa]], mesh.vertices[ot[tt, pb]]
    pts = xa + t[:, None] * (xb - xa)
    sz = size[act]
    tri = corner[sz == 3, :3]
    quad = corner[sz == 4]
    d02 = np.linalg.norm(pts[quad[:, 0]] - pts[quad[:, 2]], axis=1)
    d13 = np.linalg.norm(pts[quad[:, 1]] - pts[quad[:, 3]], axis=1)
    use02 = (d02 <= d13)[:, None]
    q1 = np.where(use02, quad[:, [0, 1, 2]], quad[:, [0, 1, 3]])
    q2 = np.where(use02, quad[:, [0, 2, 3]], quad[:, [1, 2, 3]])
    tris = np.concatenate([tri, q1, q2]).astype(np.int64)
    return pts, _orient_triangles(tris)
