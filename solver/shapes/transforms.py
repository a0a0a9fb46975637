"""Mesh transformations for invariance and convergence tests: rigid motions, vertex and face
permutations, subdivision (optionally onto an exact surface) and smooth deformations."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..checks import as_faces, as_vertices, check_count, check_positive

Array = np.ndarray


def rigid_motion(vertices: Array, seed: int = 0, scale: float = 1.0) -> Array:
    """Apply a random proper rotation, a random translation and optionally a uniform scale.

    ``x -> scale * Q x + t`` with ``Q`` uniform (Haar) in SO(d), ``t ~ N(0, L^2 I)`` where ``L``
    is the bounding-box diagonal. Works in any dimension d; orientation is preserved.

    Parameters
    ----------
    vertices : (n, d) array
    seed : int
        Seed of ``numpy.random.default_rng``.
    scale : float
        Uniform scale factor (> 0).

    Returns
    -------
    (n, d) float64
    """
    v = as_vertices(vertices)
    scale = check_positive("scale", scale)
    d = v.shape[1]
    rng = np.random.default_rng(seed)
    q, rr = np.linalg.qr(rng.standard_normal((d, d)))
    q = q * np.sign(np.diag(rr))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    size = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0))) if len(v) else 1.0
    t = rng.standard_normal(d) * size
    return scale * (v @ q.T) + t


def permute(vertices: Array, faces: Array, seed: int = 0) -> tuple[Array, Array, Array]:
    """Randomly renumber vertices, reorder faces and rotate each face's corners cyclically.

    The surface and its orientation are unchanged.

    Parameters
    ----------
    vertices : (n, d) array
    faces : (m, 3) int array
    seed : int
        Seed of ``numpy.random.default_rng``.

    Returns
    -------
    vertices : (n, d) float64
        ``new_vertices[i] == vertices[vertex_perm[i]]``.
    faces : (m, 3) int64
        Every new face, mapped back through ``vertex_perm``, is an old face up to a cyclic
        rotation of its corners.
    vertex_perm : (n,) int64
        New vertex ``i`` is old vertex ``vertex_perm[i]``; an old per-vertex array ``x`` becomes
        ``x[vertex_perm]``.
    """
    v = as_vertices(vertices)
    f = as_faces(faces, len(v))
    rng = np.random.default_rng(seed)
    perm = rng.permutation(len(v)).astype(np.int64)
    inverse = np.empty_like(perm)
    inverse[perm] = np.arange(len(perm))
    nf = inverse[f][rng.permutation(len(f))]
    shift = rng.integers(0, 3, size=len(nf))
    nf = np.take_along_axis(nf, (np.arange(3)[None, :] + shift[:, None]) % 3, axis=1)
    return v[perm], nf, perm


def subdivide(
    vertices: Array,
    faces: Array,
    project: Callable[[Array], Array] | None = None,
) -> tuple[Array, Array]:
    """1-to-4 midpoint subdivision.

    Old vertices keep their indices; the midpoint of edge ``k`` of the sorted unique edge list
    (pairs ``i < j``, lexicographic) becomes vertex ``n + k``. Face ``(a, b, c)`` is replaced by
    ``(a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca)`` so orientation is kept.

    Parameters
    ----------
    vertices : (n, d) array
    faces : (m, 3) int array
    project : callable, optional
        Maps the (k, d) array of new midpoints to points on the exact surface, e.g.
        :func:`sphere_projection`; old vertices are not moved.

    Returns
    -------
    vertices : (n + E, d) float64
    faces : (4 m, 3) int64
    """
    v = as_vertices(vertices)
    f = as_faces(faces, len(v))
    half = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    edges, inv = np.unique(np.sort(half, axis=1), axis=0, return_inverse=True)
    inv = inv.reshape(3, -1).T + len(v)  # (m, 3): midpoint of edges (01, 12, 20)
    mid = 0.5 * (v[edges[:, 0]] + v[edges[:, 1]])
    if project is not None:
        mid = np.asarray(project(mid), dtype=np.float64)
        if mid.shape != (len(edges), v.shape[1]):
            raise ValueError(
                f"project must return an array of shape {(len(edges), v.shape[1])}, got {mid.shape}"
            )
    a, b, c = f[:, 0], f[:, 1], f[:, 2]
    ab, bc, ca = inv[:, 0], inv[:, 1], inv[:, 2]
    nf = np.concatenate(
        [
            np.column_stack([a, ab, ca]),
            np.column_stack([ab, b, bc]),
            np.column_stack([ca, bc, c]),
            np.column_stack([ab, bc, ca]),
        ]
    )
    return np.vstack([v, mid]), nf.astype(np.int64)


def deform(vertices: Array, amplitude: float = 0.02, seed: int = 0, modes: int = 3) -> Array:
    """Mild smooth non-rigid deformation by a low-frequency displacement field.

    ``x -> x + amplitude * L * sum_k c_k sin(2 pi w_k . (x - x0) / L + phi_k)`` with ``L`` the
    bounding-box diagonal, ``x0`` the centroid, random unit directions ``w_k``, random phases and
    coefficient vectors ``c_k`` normalised so that ``sum_k |c_k| = 1``. Displacements are at most
    ``amplitude * L`` and the displacement gradient is below ``2 pi amplitude``, so for
    ``amplitude < 0.1`` the map stays a smooth bijection close to the identity.

    Parameters
    ----------
    vertices : (n, d) array
    amplitude : float
        Relative size of the displacement (>= 0; 0 returns a copy).
    seed : int
        Seed of ``numpy.random.default_rng``.
    modes : int
        Number of sinusoidal modes (>= 1).

    Returns
    -------
    (n, d) float64
    """
    v = as_vertices(vertices)
    if not np.isfinite(amplitude) or amplitude < 0:
        raise ValueError(f"amplitude must be a finite number >= 0, got {amplitude!r}")
    modes = check_count("modes", modes, 1)
    d = v.shape[1]
    rng = np.random.default_rng(seed)
    size = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
    w = rng.standard_normal((modes, d))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    phase = rng.uniform(0, 2 * np.pi, modes)
    c = rng.standard_normal((modes, d))
    c /= np.linalg.norm(c, axis=1).sum()
    arg = 2 * np.pi * ((v - v.mean(axis=0)) @ w.T) / size + phase  # (n, modes)
    return v + amplitude * size * (np.sin(arg) @ c)
