"""P1 and P2 triangle element matrices from edge vectors (any ambient dimension), element nodes
and Dirichlet node selection."""

from __future__ import annotations

from math import factorial
from typing import Any

import numpy as np

from ..checks import degenerate_faces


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
        bad = np.flatnonzero(degenerate_faces(x, f, area))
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
