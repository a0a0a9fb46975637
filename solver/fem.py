"""Finite-element assembly of (bundle) Laplacians on triangle meshes.

Element matrices are computed from edge vectors only (through dot products), so a surface in any
ambient dimension d >= 2 is handled and a rigid motion or an isometric embedding into a higher
dimension leaves them unchanged.

Bundle matrices follow the paper (§3.2): on element T the basis function of local node a is
multiplied by a unit corner phase p_a^T, so

    A_ij = sum_T sum_{a,b: n_T(a)=i, n_T(b)=j} p_a^T conj(p_b^T) K_T[a, b],

and likewise B with the mass matrices M_T. Both are Hermitian and B is positive definite. The
sparsity pattern depends only on the elements, never on the phases, so an :class:`Assembler`
computes it once and every matrix it makes shares ``indptr`` / ``indices`` (sorted). Only elements
touching a cut see a phase; :meth:`Assembler.split` and :class:`FourierExpansion` exploit that so that
A(beta) for many phase vectors costs O(#cut elements) each.

Local node order: P1 ``[v0, v1, v2]``; P2 ``[v0, v1, v2, e01, e12, e20]`` where edge node ``3 + j``
sits on the edge joining local vertices ``j`` and ``(j + 1) % 3``.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import factorial
from typing import Any

import numpy as np
import scipy.sparse as sp

__all__ = [
    "Assembler",
    "FourierExpansion",
    "Restriction",
    "SparsityPattern",
    "SplitMatrix",
    "boundary_nodes",
    "dirichlet_keep",
    "element_nodes",
    "p1_element_matrices",
    "p2_element_matrices",
    "project_fourier",
]


# --------------------------------------------------------------------------------------------------
# element matrices


def _check_arrays(vertices: Any, faces: Any) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if x.ndim != 2 or x.shape[1] < 2:
        raise ValueError(f"vertices must have shape (n, d) with d >= 2, got shape {x.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"faces must have shape (m, 3), got shape {f.shape}")
    if f.size and not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"faces must be an integer array, got dtype {f.dtype}")
    f = f.astype(np.int64, copy=False)
    if f.size and (f.min() < 0 or f.max() >= x.shape[0]):
        bad = int(np.flatnonzero(((f < 0) | (f >= x.shape[0])).any(axis=1))[0])
        raise ValueError(
            f"face {bad} references vertex {f[bad].tolist()}, but there are {x.shape[0]} vertices"
        )
    return x, f


def _opposite_edges_and_area(x: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Edge vectors opposite each local vertex, (m, 3, d), and face areas (m,)."""
    p0, p1, p2 = x[f[:, 0]], x[f[:, 1]], x[f[:, 2]]
    eo = np.stack([p2 - p1, p0 - p2, p1 - p0], axis=1)
    a, b = eo[:, 2], -eo[:, 1]  # x1 - x0, x2 - x0
    d = x.shape[1]
    if d <= 6:
        # |a ^ b|^2 as a sum of 2x2 minors (Lagrange identity) avoids the cancellation of
        # |a|^2 |b|^2 - (a.b)^2 on thin triangles.
        i, j = np.triu_indices(d, 1)
        wedge = a[:, i] * b[:, j] - a[:, j] * b[:, i]
        det = np.einsum("mk,mk->m", wedge, wedge)
    else:
        aa, bb, ab = (np.einsum("mk,mk->m", u, v) for u, v in ((a, a), (b, b), (a, b)))
        det = np.maximum(aa * bb - ab * ab, 0.0)
    area = 0.5 * np.sqrt(det)
    if area.size:
        scale = np.einsum("mjk,mjk->mj", eo, eo).max(axis=1)
        bad = np.flatnonzero(~(area > 1e-14 * scale))
        if bad.size:
            k = int(bad[0])
            raise ValueError(
                f"face {k} (vertices {f[k].tolist()}) is degenerate: area {area[k]:.3e}; "
                "remove or repair zero-area faces before assembly"
            )
    return eo, area


def p1_element_matrices(vertices: Any, faces: Any) -> tuple[np.ndarray, np.ndarray]:
    """Linear (P1) element stiffness and consistent mass matrices.

    Parameters
    ----------
    vertices : (n, d) float
        Vertex coordinates, any ambient dimension d >= 2.
    faces : (m, 3) int
        Triangles (vertex indices).

    Returns
    -------
    K : (m, 3, 3) float64
        Cotangent stiffness ``K_T[a, b] = int_T grad l_a . grad l_b``, i.e. ``-cot(theta_c) / 2``
        off the diagonal (theta_c the angle opposite edge ab). Rows sum to zero.
    M : (m, 3, 3) float64
        Consistent mass ``M_T = area_T / 12 * (1 + delta_ab)``; entries sum to ``area_T``.

    Examples
    --------
    >>> K, M = p1_element_matrices([[0, 0], [1, 0], [0, 1]], [[0, 1, 2]])
    >>> K[0].round(3).tolist()
    [[1.0, -0.5, -0.5], [-0.5, 0.5, 0.0], [-0.5, 0.0, 0.5]]
    >>> round(float(M.sum()), 12)
    0.5
    """
    x, f = _check_arrays(vertices, faces)
    eo, area = _opposite_edges_and_area(x, f)
    # grad l_a = R e_a / (2 area) with R the rotation by 90 degrees in the face plane, hence
    # grad l_a . grad l_b = e_a . e_b / (4 area^2): six dot products per face, symmetric by
    # construction.
    w = 1.0 / (4.0 * area)
    K = np.empty((f.shape[0], 3, 3))
    for a in range(3):
        for b in range(a, 3):
            K[:, a, b] = np.einsum("mk,mk->m", eo[:, a], eo[:, b]) * w
            K[:, b, a] = K[:, a, b]
    M = area[:, None, None] * ((np.ones((3, 3)) + np.eye(3)) / 12.0)
    return K, M


def _monomial_integrals(order: int) -> np.ndarray:
    """``I[r, s, ...] = int_T l_r l_s ... / (2 area)`` for ``order`` barycentric factors."""
    out = np.empty((3,) * order)
    for idx in np.ndindex(*out.shape):
        counts = np.bincount(np.asarray(idx, dtype=np.int64), minlength=3)
        out[idx] = np.prod([factorial(int(c)) for c in counts]) / factorial(order + 2)
    return out


def _p2_reference_tensors() -> tuple[np.ndarray, np.ndarray]:
    """Constant tensors for P2: stiffness ``T[a, b, p, q]`` (to contract with grad l_p . grad l_q,
    times area) and mass ``Mref[a, b]`` (times area)."""
    # gradients: grad phi_a = sum_{p, r} C[a, p, r] l_r grad l_p (homogeneous, using sum l = 1)
    C = np.zeros((6, 3, 3))
    Q = np.zeros((6, 3, 3))  # phi_a = l^T Q_a l
    one = np.ones(3)
    for i in range(3):
        e = np.eye(3)[i]
        C[i, i] = 4.0 * e - one  # (4 l_i - 1) grad l_i
        Q[i] = 2.0 * np.outer(e, e) - 0.5 * (np.outer(e, one) + np.outer(one, e))
        j, k = i, (i + 1) % 3
        C[3 + i, j, k] = 4.0  # 4 l_k grad l_j
        C[3 + i, k, j] = 4.0  # 4 l_j grad l_k
        Q[3 + i, j, k] = Q[3 + i, k, j] = 2.0
    I2 = 2.0 * _monomial_integrals(2)  # int l_r l_s / area
    I4 = 2.0 * _monomial_integrals(4)
    T = np.einsum("apr,bqs,rs->abpq", C, C, I2)
    T = 0.5 * (T + T.transpose(1, 0, 3, 2))
    Mref = np.einsum("ars,btu,rstu->ab", Q, Q, I4)
    return T, 0.5 * (Mref + Mref.T)


_P2_STIFF, _P2_MASS = _p2_reference_tensors()


def p2_element_matrices(vertices: Any, faces: Any) -> tuple[np.ndarray, np.ndarray]:
    """Quadratic (P2) Lagrange element matrices on flat (straight-sided) triangles.

    Local nodes are ``[v0, v1, v2, e01, e12, e20]``; basis functions ``l_i (2 l_i - 1)`` at the
    vertices and ``4 l_j l_k`` at the edge midpoints (l = barycentric coordinates). Integration is
    exact (closed-form monomial integrals).

    Parameters
    ----------
    vertices : (n, d) float
        Vertex coordinates, d >= 2.
    faces : (m, 3) int
        Triangles.

    Returns
    -------
    K : (m, 6, 6) float64
        Stiffness ``int_T grad phi_a . grad phi_b``; rows sum to zero.
    M : (m, 6, 6) float64
        Consistent mass ``int_T phi_a phi_b``; entries sum to ``area_T``.

    Examples
    --------
    >>> K, M = p2_element_matrices([[0, 0], [1, 0], [0, 1]], [[0, 1, 2]])
    >>> ((M[0] * 360).round(6) + 0.0)[0].tolist()
    [6.0, -1.0, -1.0, 0.0, -4.0, 0.0]
    """
    x, f = _check_arrays(vertices, faces)
    eo, area = _opposite_edges_and_area(x, f)
    G = np.einsum("mpk,mqk->mpq", eo, eo)  # = 4 area^2 grad l_p . grad l_q
    K = np.einsum("abpq,mpq->mab", _P2_STIFF, G) / (4.0 * area)[:, None, None]
    K = 0.5 * (K + K.transpose(0, 2, 1))
    M = area[:, None, None] * _P2_MASS
    return K, M


def element_nodes(faces: Any, face_edges: Any, n_vertices: int, order: int) -> np.ndarray:
    """Global node ids of every element.

    Parameters
    ----------
    faces : (m, 3) int
    face_edges : (m, 3) int
        ``face_edges[f, j]`` = index of edge ``{faces[f, j], faces[f, (j + 1) % 3]}``.
    n_vertices : int
    order : {1, 2}

    Returns
    -------
    (m, 3) int64 for order 1 (the vertices); (m, 6) int64 for order 2: vertices, then
    ``n_vertices + face_edges[:, j]`` for the three edge nodes. Node count is ``n_vertices`` resp.
    ``n_vertices + n_edges``.
    """
    f = np.asarray(faces, dtype=np.int64)
    if order == 1:
        return f.copy()
    if order == 2:
        fe = np.asarray(face_edges, dtype=np.int64)
        if fe.shape != f.shape:
            raise ValueError(f"face_edges has shape {fe.shape}, faces {f.shape}; they must match")
        return np.concatenate([f, n_vertices + fe], axis=1)
    raise ValueError(f"element order must be 1 or 2, got {order!r}")


def boundary_nodes(mesh: Any, order: int) -> np.ndarray:
    """Sorted node ids on the boundary of ``mesh`` (a :class:`solver.mesh.SurfaceMesh`).

    Order 1: boundary vertices. Order 2: boundary vertices and ``n_vertices + e`` for every
    boundary edge ``e`` (an edge with one adjacent face). Empty for a closed surface.
    """
    if order not in (1, 2):
        raise ValueError(f"element order must be 1 or 2, got {order!r}")
    verts = np.flatnonzero(np.asarray(mesh.boundary_loop_of_vertex) >= 0).astype(np.int64)
    if order == 1:
        return verts
    edges = np.flatnonzero(np.asarray(mesh.edge_faces)[:, 1] < 0).astype(np.int64)
    return np.concatenate([verts, mesh.n_vertices + edges])


def dirichlet_keep(n_nodes: int, fixed: Any) -> np.ndarray:
    """Sorted ids of the nodes kept by a homogeneous Dirichlet condition on ``fixed`` nodes."""
    fixed = np.asarray(fixed, dtype=np.int64).ravel()
    if fixed.size and (fixed.min() < 0 or fixed.max() >= n_nodes):
        bad = int(fixed[(fixed < 0) | (fixed >= n_nodes)][0])
        raise ValueError(f"fixed node {bad} is out of range: there are {n_nodes} nodes")
    mask = np.ones(n_nodes, dtype=bool)
    mask[fixed] = False
    return np.flatnonzero(mask)


# --------------------------------------------------------------------------------------------------
# sparsity pattern and assembly


def _index_dtype(n: int) -> np.dtype[Any]:
    # scipy keeps int32 index arrays as given when they fit, so the pattern can be shared
    return np.dtype(np.int32) if n < np.iinfo(np.int32).max else np.dtype(np.int64)


@dataclass(frozen=True, eq=False)
class SparsityPattern:
    """A fixed CSR pattern with sorted column indices (arrays are shared, never modified)."""

    indptr: np.ndarray
    indices: np.ndarray
    shape: tuple[int, int]

    @property
    def nnz(self) -> int:
        return int(self.indices.size)

    @property
    def rows(self) -> np.ndarray:
        """Row of every stored entry, (nnz,) int64."""
        return np.repeat(np.arange(self.shape[0], dtype=np.int64), np.diff(self.indptr))

    def csr(self, data: np.ndarray) -> sp.csr_matrix:
        """A ``csr_matrix`` with this pattern and ``data`` (nnz,), sharing indptr / indices."""
        if data.shape != (self.nnz,):
            raise ValueError(f"data has shape {data.shape}; the pattern has {self.nnz} entries")
        A = sp.csr_matrix((data, self.indices, self.indptr), shape=self.shape, copy=False)
        # scipy stores views; put the very arrays back so that sharing is checkable with `is`
        A.indices, A.indptr = self.indices, self.indptr
        A.has_sorted_indices = True
        A.has_canonical_format = True
        return A

    def __post_init__(self) -> None:
        # shared by many matrices: an in-place change to one would silently corrupt all
        self.indptr.setflags(write=False)
        self.indices.setflags(write=False)


def _csr_from_triplets(rows: np.ndarray, cols: np.ndarray, n: int) -> tuple[np.ndarray, ...]:
    """Unique (row, col) pairs in CSR order: (indptr, indices, inverse) with data of pair k at
    position ``inverse[k]``."""
    keys = rows.astype(np.int64) * n + cols.astype(np.int64)
    uniq, inverse = np.unique(keys, return_inverse=True)
    dt = _index_dtype(max(uniq.size, n))
    indptr: np.ndarray = np.zeros(n + 1, dtype=dt)
    np.cumsum(np.bincount(uniq // n, minlength=n), out=indptr[1:])
    indices: np.ndarray = (uniq % n).astype(dt)
    return indptr, indices, inverse.ravel().astype(np.int64)


def _check_values(values: Any, m: int, q: int) -> np.ndarray:
    v = np.asarray(values, dtype=np.float64)
    if v.shape != (m, q, q):
        raise ValueError(f"element values have shape {v.shape}; expected {(m, q, q)}")
    return v


def _pair_phases(phases: Any, m: int, q: int) -> tuple[np.ndarray, np.ndarray | None]:
    """(real, imag) parts of ``p_a conj(p_b)``, each (m, q, q); imag is None if all real."""
    p = np.asarray(phases)
    if p.shape != (m, q):
        raise ValueError(f"corner phases have shape {p.shape}; expected {(m, q)}")
    if np.iscomplexobj(p) and np.any(p.imag != 0):
        pr, pi = p.real, p.imag
        re = pr[:, :, None] * pr[:, None, :] + pi[:, :, None] * pi[:, None, :]
        im = pi[:, :, None] * pr[:, None, :] - pr[:, :, None] * pi[:, None, :]
        return re, im
    pr = np.asarray(p.real, dtype=np.float64)
    return pr[:, :, None] * pr[:, None, :], None


class Assembler:
    """Assemble global matrices from element matrices in one fixed sparsity pattern.

    Parameters
    ----------
    elements : (m, q) int
        Global node ids per element (see :func:`element_nodes`).
    n_nodes : int
        Number of global nodes (matrix size).

    Notes
    -----
    The COO -> CSR map is computed once (``np.unique`` over ``row * n + col``); each matrix is then
    one ``np.bincount`` per real / imaginary part. All matrices share ``pattern.indptr`` and
    ``pattern.indices``, whose column indices are sorted.

    Examples
    --------
    >>> K, M = p1_element_matrices([[0, 0], [1, 0], [1, 1], [0, 1]], [[0, 1, 2], [0, 2, 3]])
    >>> asm = Assembler([[0, 1, 2], [0, 2, 3]], 4)
    >>> B = asm.matrix(M)
    >>> round(float(B.sum()), 12), B.dtype.name, asm.pattern.nnz
    (1.0, 'float64', 14)
    """

    def __init__(self, elements: Any, n_nodes: int) -> None:
        el = np.asarray(elements)
        if el.ndim != 2 or el.shape[1] < 1:
            raise ValueError(f"elements must have shape (m, q), got shape {el.shape}")
        if el.size and not np.issubdtype(el.dtype, np.integer):
            raise ValueError(f"elements must be an integer array, got dtype {el.dtype}")
        el = el.astype(np.int64)
        n = int(n_nodes)
        if el.size and (el.min() < 0 or el.max() >= n):
            bad = int(np.flatnonzero(((el < 0) | (el >= n)).any(axis=1))[0])
            raise ValueError(
                f"element {bad} references node {el[bad].tolist()}, but n_nodes is {n}"
            )
        m, q = el.shape
        self.elements = el
        self.elements.setflags(write=False)
        self.n_nodes = n
        rows = np.broadcast_to(el[:, :, None], (m, q, q)).ravel()
        cols = np.broadcast_to(el[:, None, :], (m, q, q)).ravel()
        indptr, indices, self._map = _csr_from_triplets(rows, cols, n)
        self.pattern = SparsityPattern(indptr, indices, (n, n))

    @property
    def n_elements(self) -> int:
        return int(self.elements.shape[0])

    @property
    def nodes_per_element(self) -> int:
        return int(self.elements.shape[1])

    def data(self, values: Any, corner_phases: Any = None) -> np.ndarray:
        """Entries (nnz,) of the assembled matrix in pattern order (float64 or complex128)."""
        m, q = self.elements.shape
        v = _check_values(values, m, q)
        nnz = self.pattern.nnz
        if corner_phases is None:
            return np.bincount(self._map, weights=v.ravel(), minlength=nnz)
        re, im = _pair_phases(corner_phases, m, q)
        out = np.bincount(self._map, weights=(v * re).ravel(), minlength=nnz)
        if im is None:
            return out
        return out + 1j * np.bincount(self._map, weights=(v * im).ravel(), minlength=nnz)

    def matrix(self, values: Any, corner_phases: Any = None) -> sp.csr_matrix:
        """Assemble ``A_ij = sum_T p_a conj(p_b) values_T[a, b]`` as a ``csr_matrix``.

        Parameters
        ----------
        values : (m, q, q) float
            Element matrices (e.g. ``K`` or ``M``).
        corner_phases : (m, q) complex, optional
            Unit phase of each element's local basis functions; None means all 1. The result is
            float64 when every phase is real (e.g. ±1), complex128 otherwise.
        """
        return self.pattern.csr(self.data(values, corner_phases))

    def split(self, values: Any, cut_elements: Any) -> SplitMatrix:
        """Split into a phase-independent part and the part of the ``cut_elements``.

        Parameters
        ----------
        values : (m, q, q) float
        cut_elements : (m,) bool mask or (c,) int ids
            Elements whose corner phases may differ from 1 (e.g. ``connection.cut_faces``).
        """
        m, q = self.elements.shape
        v = _check_values(values, m, q)
        sel = np.asarray(cut_elements)
        if sel.dtype == bool:
            if sel.shape != (m,):
                raise ValueError(f"cut element mask has shape {sel.shape}; expected {(m,)}")
            ids = np.flatnonzero(sel)
        else:
            ids = np.unique(sel.astype(np.int64))
            if ids.size and (ids[0] < 0 or ids[-1] >= m):
                bad = int(ids[0] if ids[0] < 0 else ids[-1])
                raise ValueError(f"cut element {bad} is out of range: there are {m} elements")
        weight = np.ones(m)
        weight[ids] = 0.0
        const = np.bincount(self._map, weights=(v * weight[:, None, None]).ravel(),
                            minlength=self.pattern.nnz)
        pos_all = self._map.reshape(m, q * q)[ids].ravel()
        positions, inverse = np.unique(pos_all, return_inverse=True)
        return SplitMatrix(self.pattern, const, ids, v[ids].copy(), positions, inverse.ravel())


@dataclass(frozen=True, eq=False)
class SplitMatrix:
    """``A(p) = A_const + A_cut(p)``: the constant part and the few elements that carry phases.

    Attributes
    ----------
    pattern : SparsityPattern
        The assembler's pattern (shared with every full matrix made here).
    constant_data : (nnz,) float64
        Data of the elements outside the cut set.
    cut_elements : (c,) int64
        Ids of the cut elements.
    cut_values : (c, q, q) float64
        Their element matrices.
    positions : (u,) int64
        Sorted data positions (into the pattern) touched by cut elements.
    inverse : (c * q * q,) int64
        Position (into ``positions``) of each cut element entry.
    """

    pattern: SparsityPattern
    constant_data: np.ndarray
    cut_elements: np.ndarray
    cut_values: np.ndarray
    positions: np.ndarray
    inverse: np.ndarray

    @property
    def constant(self) -> sp.csr_matrix:
        """The phase-independent part (float64) in the full pattern."""
        return self.pattern.csr(self.constant_data.copy())

    def _cut_phases(self, corner_phases: Any) -> np.ndarray:
        p = np.asarray(corner_phases)
        c, q = self.cut_values.shape[:2]
        if p.ndim == 2 and p.shape[0] != c and p.shape[1] == q:
            p = p[self.cut_elements]  # full (m, q) array given
        return p

    def cut_data(self, corner_phases: Any) -> np.ndarray:
        """Entries (u,) at ``positions`` contributed by the cut elements; O(c) work.

        ``corner_phases`` is either the full (m, q) array or only the rows of the cut elements
        (c, q).
        """
        c, q = self.cut_values.shape[:2]
        re, im = _pair_phases(self._cut_phases(corner_phases), c, q)
        u = self.positions.size
        out = np.bincount(self.inverse, weights=(self.cut_values * re).ravel(), minlength=u)
        if im is None:
            return out
        return out + 1j * np.bincount(
            self.inverse, weights=(self.cut_values * im).ravel(), minlength=u
        )

    def cut_triplets(self, corner_phases: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(rows, cols, data)`` of the cut part, each (u,), sorted by row then column."""
        rows = np.searchsorted(self.pattern.indptr, self.positions, side="right") - 1
        cols = self.pattern.indices[self.positions].astype(np.int64)
        return rows.astype(np.int64), cols, self.cut_data(corner_phases)

    def cut_matrix(self, corner_phases: Any) -> sp.csr_matrix:
        """The cut part alone, a ``csr_matrix`` with u stored entries."""
        r, c, d = self.cut_triplets(corner_phases)
        return sp.csr_matrix((d, (r, c)), shape=self.pattern.shape)

    def matrix(self, corner_phases: Any) -> sp.csr_matrix:
        """The full matrix ``A_const + A_cut(p)`` in the shared pattern."""
        d = self.cut_data(corner_phases)
        data = self.constant_data.astype(d.dtype, copy=True)
        data[self.positions] += d
        return self.pattern.csr(data)

    def fourier(self, windings: Any) -> FourierExpansion:
        """Expansion ``A(beta) = sum_d exp(i beta . d) A_d`` for phases ``p = exp(i beta . w)``.

        Parameters
        ----------
        windings : (c, q, n_cuts) int
            Integer winding of each cut element's local node about each cut, so that the corner
            phase is ``exp(i sum_k beta_k windings[..., k])`` (``connection.corner_windings``).
            A full (m, q, n_cuts) array is accepted too.
        """
        w = np.asarray(windings)
        c, q = self.cut_values.shape[:2]
        if w.ndim != 3 or w.shape[1] != q:
            raise ValueError(f"windings have shape {w.shape}; expected {(c, q, 'n_cuts')}")
        if not np.issubdtype(w.dtype, np.integer):
            raise ValueError(f"windings must be integers, got dtype {w.dtype}")
        if w.shape[0] != c:
            outside = np.ones(w.shape[0], dtype=bool)
            outside[self.cut_elements] = False
            if np.any(w[outside]):
                bad = int(np.flatnonzero(w[outside].any(axis=(1, 2)))[0])
                bad = int(np.flatnonzero(outside)[bad])
                raise ValueError(
                    f"element {bad} has a nonzero winding but is not a cut element of this split; "
                    "split with connection.cut_faces(sides)"
                )
            w = w[self.cut_elements]
        k = w.shape[2]
        if k == 0 or c == 0:  # nothing can carry a phase
            const = self.constant_data.copy()
            const[self.positions] += np.bincount(
                self.inverse, weights=self.cut_values.ravel(), minlength=self.positions.size
            )
            return FourierExpansion(self.pattern, const, np.zeros((0, k), dtype=np.int64), (), ())
        diff = (w[:, :, None, :] - w[:, None, :, :]).reshape(-1, k).astype(np.int64)
        expo, group = np.unique(diff, axis=0, return_inverse=True)
        group = group.ravel()
        vals = self.cut_values.ravel()
        zero = np.flatnonzero(~expo.any(axis=1))
        const = self.constant_data.copy()
        positions: list[np.ndarray] = []
        data: list[np.ndarray] = []
        exps: list[np.ndarray] = []
        u = self.positions.size
        for t in range(expo.shape[0]):  # a handful of exponent vectors
            sel = group == t
            acc = np.bincount(self.inverse[sel], weights=vals[sel], minlength=u)
            if zero.size and t == zero[0]:
                const[self.positions] += acc
                continue
            nzp = np.flatnonzero(acc != 0)
            if nzp.size == 0:
                continue
            exps.append(expo[t])
            positions.append(self.positions[nzp])
            data.append(acc[nzp])
        exponents = np.array(exps, dtype=np.int64).reshape(-1, k)
        return FourierExpansion(self.pattern, const, exponents, tuple(positions), tuple(data))


@dataclass(frozen=True, eq=False)
class FourierExpansion:
    """``A(beta) = A_0 + sum_t exp(i beta . d_t) A_t`` with real A_0, A_t in one pattern.

    Attributes
    ----------
    pattern : SparsityPattern
    constant_data : (nnz,) float64
        ``A_0`` in the full pattern (all entries whose phase factor is 1 for every beta).
    exponents : (t, n_cuts) int64
        Distinct nonzero exponent vectors ``d_t``; ``-d_t`` appears too, with ``A_t^T``.
    term_positions : tuple of (u_t,) int64
        Data positions (into the pattern) of the entries of ``A_t``; few, only cut elements.
    term_data : tuple of (u_t,) float64
        Their values.
    """

    pattern: SparsityPattern
    constant_data: np.ndarray
    exponents: np.ndarray
    term_positions: tuple[np.ndarray, ...]
    term_data: tuple[np.ndarray, ...]

    @property
    def n_terms(self) -> int:
        return int(self.exponents.shape[0])

    @property
    def constant(self) -> sp.csr_matrix:
        """``A_0`` as a float64 ``csr_matrix`` in the full pattern."""
        return self.pattern.csr(self.constant_data.copy())

    @property
    def terms(self) -> tuple[sp.csr_matrix, ...]:
        """The real sparse ``A_t`` (only their own few entries stored)."""
        rows, cols = self.pattern.rows, self.pattern.indices
        return tuple(
            sp.csr_matrix((d, (rows[p], cols[p])), shape=self.pattern.shape)
            for p, d in zip(self.term_positions, self.term_data, strict=True)
        )

    def coefficients(self, phases: Any) -> np.ndarray:
        """``exp(i beta . d_t)`` for phase vector ``beta`` (n_cuts,) -> (t,) complex128."""
        b = np.asarray(phases, dtype=np.float64).ravel()
        if b.shape != (self.exponents.shape[1],):
            raise ValueError(
                f"got {b.size} phases for {self.exponents.shape[1]} cuts; pass one phase per cut"
            )
        return _unit_phase(self.exponents @ b)

    def data(self, phases: Any) -> np.ndarray:
        """Entries (nnz,) of ``A(beta)`` in pattern order; float64 if every factor is real."""
        coef = self.coefficients(phases)
        real = bool(np.all(coef.imag == 0))
        out = self.constant_data.astype(np.float64 if real else np.complex128, copy=True)
        for a, p, d in zip(coef, self.term_positions, self.term_data, strict=True):
            out[p] += (a.real if real else a) * d
        return out

    def matrix(self, phases: Any) -> sp.csr_matrix:
        """``A(beta)`` in the shared pattern: O(nnz) copy plus O(#cut entries) arithmetic."""
        return self.pattern.csr(self.data(phases))


def _unit_phase(theta: np.ndarray) -> np.ndarray:
    """``exp(i theta)`` with the imaginary part snapped to exactly 0 where it is below rounding,
    so that phases that are multiples of pi give exactly real ±1."""
    theta = np.asarray(theta, dtype=np.float64)
    z = np.exp(1j * theta)
    tiny = np.abs(z.imag) <= 4.0 * np.finfo(np.float64).eps * np.maximum(1.0, np.abs(theta))
    z[tiny] = np.sign(z[tiny].real)
    return z


def project_fourier(expansion: FourierExpansion, V: Any) -> tuple[np.ndarray, np.ndarray]:
    """Project a Fourier expansion onto a basis: ``V^H A(beta) V = C_0 + sum_t c_t(beta) C_t``.

    Parameters
    ----------
    expansion : FourierExpansion
    V : (n, r) float or complex
        Basis vectors as columns.

    Returns
    -------
    C0 : (r, r) complex128
    Ct : (t, r, r) complex128
        Then ``V^H A(beta) V = C0 + einsum('t,tij->ij', expansion.coefficients(beta), Ct)``, which
        costs O(t r^2) per beta independently of the mesh.
    """
    V = np.asarray(V)
    if V.ndim != 2 or V.shape[0] != expansion.pattern.shape[0]:
        raise ValueError(
            f"basis has shape {V.shape}; expected ({expansion.pattern.shape[0]}, r)"
        )
    Vh = V.conj().T
    r = V.shape[1]
    C0 = np.asarray(Vh @ (expansion.constant @ V), dtype=np.complex128)
    Ct = np.zeros((expansion.n_terms, r, r), dtype=np.complex128)
    for t, T in enumerate(expansion.terms):
        Ct[t] = Vh @ (T @ V)
    return C0, Ct


class Restriction:
    """Restrict matrices of one pattern to kept nodes (homogeneous Dirichlet), sharing the result's
    pattern across calls.

    Parameters
    ----------
    pattern : SparsityPattern
        Pattern of the matrices to restrict (e.g. ``Assembler.pattern``).
    keep : (k,) int
        Sorted node ids to keep (:func:`dirichlet_keep`).

    Examples
    --------
    >>> asm = Assembler([[0, 1, 2]], 3)
    >>> R = Restriction(asm.pattern, [0, 2])
    >>> R(asm.matrix(np.arange(9.0).reshape(1, 3, 3))).toarray().tolist()
    [[0.0, 2.0], [6.0, 8.0]]
    """

    def __init__(self, pattern: SparsityPattern, keep: Any) -> None:
        keep = np.asarray(keep, dtype=np.int64).ravel()
        n = pattern.shape[0]
        if keep.size and (np.any(np.diff(keep) <= 0) or keep[0] < 0 or keep[-1] >= n):
            raise ValueError(
                f"keep must be strictly increasing node ids in [0, {n}); use dirichlet_keep"
            )
        new_id = np.full(n, -1, dtype=np.int64)
        new_id[keep] = np.arange(keep.size)
        r = new_id[pattern.rows]
        c = new_id[pattern.indices]
        ok = (r >= 0) & (c >= 0)
        self.source = pattern
        self.keep = keep
        self.positions = np.flatnonzero(ok)
        k = keep.size
        dt = _index_dtype(max(self.positions.size, k))
        indptr = np.zeros(k + 1, dtype=dt)
        np.cumsum(np.bincount(r[ok], minlength=k), out=indptr[1:])
        self.pattern = SparsityPattern(indptr, c[ok].astype(dt), (k, k))

    def __call__(self, A: sp.spmatrix) -> sp.csr_matrix:
        """``A[keep][:, keep]`` for a matrix in the source pattern."""
        A = A if sp.issparse(A) and A.format == "csr" else sp.csr_matrix(A)
        same = (
            A.indices is self.source.indices
            or (A.nnz == self.source.nnz and np.array_equal(A.indices, self.source.indices)
                and np.array_equal(A.indptr, self.source.indptr))
        )
        if not same:
            raise ValueError(
                "matrix is not in the restriction's source pattern; assemble it with the same "
                "Assembler"
            )
        return self.pattern.csr(A.data[self.positions].copy())
