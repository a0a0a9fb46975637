"""Isolated zeros of a complex P1 section of a flat line bundle, and their indices (paper §4.4).

A P1 section is given by its node values ``x`` (n,) complex and the bundle (mesh, cuts, phases),
with ``x`` in the convention of the assembled matrices (:mod:`solver.fem`): an eigenvector of
``A(beta) x = lambda B(beta) x`` with ``A_ij = sum_T p_a conj(p_b) K_T[a, b]`` (corner phases ``p``
of :func:`solver.connection.corner_phases`). Its energy is
``x^H A x = sum_T z_T^H K_T z_T`` with the face-local values

    ``z[f, j] = x[faces[f, j]] * conj(p[f, j])``,

so these are the corner values of the section in the trivialisation of face f, and the section is
their linear interpolant over the face. In the paper's terms z jumps by ``exp(-i beta_k)`` across
cut k; its complex conjugate, whose coefficients in the paper's basis ``p_a phi_a`` are ``conj(x)``,
is the matching section with jump ``exp(+i beta_k)``: same zeros, opposite indices.

Edge transport. Along an edge ``{lo, hi}`` (``lo < hi``) the *ratio* of the corner phases of its
two end vertices, ``q = conj(p[f, hi]) p[f, lo]``, is the same in both adjacent faces (a phase jump
across a cut is constant along the cut). So the increment of the argument of the section along the edge,
``d = arg(x[hi] q / x[lo])`` (principal value in (-pi, pi]), is a property of the edge; it is
computed once per edge and used with sign +1 by the face that traverses the edge ``lo -> hi`` and
-1 by the face that traverses it ``hi -> lo``.

Winding and index. The winding of face f is ``w_f = (1 / 2 pi) sum_j d_j`` over its three edges
in counter-clockwise order; it lies in {-1, 0, 1}. A face with ``w_f != 0`` contains the one zero of
its linear interpolant, an isolated zero of index ``w_f`` (+1: the phase turns counter-clockwise
around the zero, seen from the side the face normal points to). Because every interior edge enters
two faces with opposite signs, ``sum_f w_f`` telescopes to the boundary: it is exactly 0 on a
closed surface (a flat bundle has Chern number 0) and equals the sum of
:func:`boundary_winding` over the boundary loops otherwise.

Degenerate input, handled by a fixed symbolic perturbation so that the index sum stays exact:

* a node value with ``|x_v| <= zero_tol * max|x|`` (an exact zero at a vertex) is treated as an
  infinitesimal value in the fixed direction ``ZERO_DIRECTION``; the zero at the vertex is then
  counted once, in exactly one of the faces around the vertex, at the vertex itself;
* an edge on which the section's two values point in exactly opposite directions (the interpolant
  vanishes on the edge) gets the increment +pi from ``lo`` to ``hi``; the zero on the edge is
  counted in at most one of its faces. A *real* section hits this on every sign change, so its
  "zeros" are artefacts of the convention: use :mod:`solver.nodal` for real sections.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .connection import corner_phases, cut_sides
from .cuts import Cut
from .mesh import SurfaceMesh
from .tolerances import tol

__all__ = [
    "ZERO_DIRECTION",
    "ZERO_TOL",
    "Zeros",
    "boundary_winding",
    "edge_increments",
    "edge_transport",
    "face_windings",
    "isolated_zeros",
]

#: Node values with modulus at most ``ZERO_TOL * max|x|`` count as exact zeros.
ZERO_TOL = tol.zero_value
#: Direction of the infinitesimal value that replaces an exact zero (a generic unit number, so
#: that ties between a perturbed value and a genuine one are not expected).
ZERO_DIRECTION = complex(np.exp(1j * 0.5772156649015329))


@dataclass(frozen=True, eq=False)
class Zeros:
    """Isolated zeros of a P1 section, one per face with nonzero winding.

    Attributes
    ----------
    faces : (z,) int64
        Face containing each zero, ascending.
    points : (z, d) float64
        Location: the point of the face where the linear interpolant of the face-local values
        vanishes (coordinates of ``mesh.vertices``).
    barycentric : (z, 3) float64
        The same point in barycentric coordinates of the face's corners (non-negative, sum 1).
    indices : (z,) int64
        Index (+1 or -1) of each zero, counter-clockwise positive with respect to the face
        orientation.
    """

    faces: np.ndarray
    points: np.ndarray
    barycentric: np.ndarray
    indices: np.ndarray

    @property
    def n_zeros(self) -> int:
        return int(self.faces.size)

    @property
    def index_sum(self) -> int:
        """Sum of the indices: 0 on a closed surface, the boundary winding otherwise."""
        return int(self.indices.sum())


def check_section_values(mesh: SurfaceMesh, values: Any, name: str = "values") -> np.ndarray:
    """``values`` as the (n_vertices,) node values of a P1 section; ValueError names a wrong
    shape (with a hint for a P2 vector), a non-numeric dtype or the first non-finite value."""
    x = np.asarray(values)
    if x.ndim == 2 and x.shape[1] == 1:
        x = x[:, 0]
    if x.ndim != 1 or x.shape[0] != mesh.n_vertices:
        shape = tuple(x.shape)
        hint = ""
        if x.ndim == 1 and x.shape[0] == mesh.n_vertices + mesh.n_edges:
            hint = (
                "; this looks like a P2 vector: pass values[:n_vertices] to use the P1 "
                "interpolant of its vertex nodes"
            )
        raise ValueError(
            f"{name} must have shape ({mesh.n_vertices},), one value per vertex, got {shape}{hint}"
        )
    if not np.issubdtype(x.dtype, np.number) or np.issubdtype(x.dtype, np.bool_):
        raise ValueError(f"{name} must be numeric, got dtype {x.dtype}")
    if not np.all(np.isfinite(x)):
        bad = int(np.flatnonzero(~np.isfinite(x))[0])
        raise ValueError(f"{name}[{bad}] is {x[bad]!r}; a section must have finite values")
    return x


def _corner_phases(mesh: SurfaceMesh, cuts: Sequence[Cut], phases: Any) -> np.ndarray | None:
    """(m, 3) unit corner phases, or None for the trivial bundle (no cuts)."""
    cuts = list(cuts)
    b = np.asarray(phases, dtype=np.float64).reshape(-1)
    if not cuts:
        if b.size:
            raise ValueError(f"got {b.size} phase(s) but no cuts; pass one phase per cut")
        return None
    return corner_phases(cut_sides(mesh, cuts), b)


def _edge_corners(mesh: SurfaceMesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each edge: a face containing it and the local corners of its ``lo`` and ``hi`` ends."""
    E = mesh.n_edges
    f0 = np.asarray(mesh.edge_faces[:, 0], dtype=np.int64)
    fe = np.asarray(mesh.face_edges, dtype=np.int64)[f0]  # (E, 3)
    j = np.argmax(fe == np.arange(E)[:, None], axis=1)
    j1 = (j + 1) % 3
    starts_lo = np.asarray(mesh.faces, dtype=np.int64)[f0, j] == mesh.edges[:, 0]
    c_lo = np.where(starts_lo, j, j1)
    c_hi = np.where(starts_lo, j1, j)
    return f0, c_lo, c_hi


def edge_transport(
    mesh: SurfaceMesh, cuts: Sequence[Cut] = (), phases: Sequence[float] | np.ndarray = ()
) -> np.ndarray:
    """Transport of face-local values along each edge, ``q_e = conj(p[f, hi]) p[f, lo]``.

    Parameters
    ----------
    mesh : SurfaceMesh
    cuts : sequence of Cut
    phases : (n_cuts,) float
        Phase jump (radians) across each cut.

    Returns
    -------
    (n_edges,) complex128
        Unit numbers, for ``mesh.edges[e] = (lo, hi)``: a section's face-local values at the two
        ends of edge e are proportional to ``(x[lo], q_e x[hi])`` in either adjacent face. All 1
        without cuts; exactly ±1 when every phase is a multiple of pi.
    """
    p = _corner_phases(mesh, cuts, phases)
    if p is None:
        return np.ones(mesh.n_edges, dtype=np.complex128)
    f0, c_lo, c_hi = _edge_corners(mesh)
    return np.conj(p[f0, c_hi]) * p[f0, c_lo]


def _directions(x: np.ndarray, zero_tol: float) -> np.ndarray:
    """Unit directions of the node values, ``ZERO_DIRECTION`` at (numerical) zeros."""
    x = x.astype(np.complex128, copy=False)
    mod = np.abs(x)
    scale = float(mod.max()) if mod.size else 0.0
    zero = mod <= zero_tol * scale
    out = np.full(x.shape, ZERO_DIRECTION, dtype=np.complex128)
    out[~zero] = x[~zero] / mod[~zero]
    return out


def edge_increments(
    mesh: SurfaceMesh,
    values: Any,
    cuts: Sequence[Cut] = (),
    phases: Sequence[float] | np.ndarray = (),
    *,
    zero_tol: float = ZERO_TOL,
) -> np.ndarray:
    """Increment of the section's argument along each edge from ``lo`` to ``hi``.

    Returns
    -------
    (n_edges,) float64
        Radians in (-pi, pi] (exactly pi where the two face-local values are opposite), with the
        zero convention of the module docstring.
    """
    x = check_section_values(mesh, values)
    u = _directions(x, zero_tol)
    q = edge_transport(mesh, cuts, phases)
    lo, hi = mesh.edges[:, 0], mesh.edges[:, 1]
    d = np.angle(u[hi] * q * np.conj(u[lo]))
    d[d == -np.pi] = np.pi
    return d


def _face_signs(mesh: SurfaceMesh) -> np.ndarray:
    """(m, 3) +1 where face f traverses its local edge j from lo to hi, else -1."""
    f = np.asarray(mesh.faces, dtype=np.int64)
    return np.where(f < np.roll(f, -1, axis=1), 1.0, -1.0)


def face_windings(
    mesh: SurfaceMesh,
    values: Any,
    cuts: Sequence[Cut] = (),
    phases: Sequence[float] | np.ndarray = (),
    *,
    zero_tol: float = ZERO_TOL,
) -> np.ndarray:
    """Winding number of the section around every face.

    Parameters
    ----------
    mesh : SurfaceMesh
    values : (n,) complex
        Node values of the section.
    cuts, phases
        The bundle: phase ``phases[k]`` (radians) across ``cuts[k]``.
    zero_tol : float
        Node values with ``|x| <= zero_tol * max|x|`` are exact zeros (module docstring).

    Returns
    -------
    (m,) int64
        ``w_f = (1 / 2 pi) sum_j d_j`` in {-1, 0, 1}; nonzero exactly on the faces that contain an
        isolated zero of the piecewise linear section.
    """
    d = edge_increments(mesh, values, cuts, phases, zero_tol=zero_tol)
    total = (d[mesh.face_edges] * _face_signs(mesh)).sum(axis=1)
    return np.rint(total / (2 * np.pi)).astype(np.int64)


def boundary_winding(
    mesh: SurfaceMesh,
    values: Any,
    cuts: Sequence[Cut] = (),
    phases: Sequence[float] | np.ndarray = (),
    *,
    zero_tol: float = ZERO_TOL,
) -> np.ndarray:
    """Winding of the section along each boundary loop, in turns.

    Each loop is traversed in the direction of ``mesh.boundary_loops`` (that of its faces), and
    each edge's increment is measured in its face's trivialisation. When an arc cut ends on a loop
    the bundle has holonomy around the loop and its winding is not an integer (one arc with phase
    beta: ``±beta / 2 pi`` modulo 1, opposite signs at the arc's two ends). The sum over all
    loops equals the index sum of the section's isolated zeros, an integer.

    Returns
    -------
    (n_boundaries,) float64
    """
    d = edge_increments(mesh, values, cuts, phases, zero_tol=zero_tol)
    bnd = np.flatnonzero(mesh.edge_faces[:, 1] < 0)
    out = np.zeros(mesh.n_boundaries, dtype=np.float64)
    if bnd.size == 0:
        return out
    f0, c_lo, _ = _edge_corners(mesh)
    # the face traverses its boundary edge lo -> hi iff the corner of lo is followed by hi
    nxt = np.asarray(mesh.faces, dtype=np.int64)[f0[bnd], (c_lo[bnd] + 1) % 3]
    forward = nxt == mesh.edges[bnd, 1]
    sign = np.where(forward, 1.0, -1.0)
    loop = mesh.boundary_loop_of_vertex[mesh.edges[bnd, 0]]
    out += np.bincount(loop, weights=sign * d[bnd], minlength=mesh.n_boundaries)
    return out / (2 * np.pi)


def _face_local_values(
    mesh: SurfaceMesh, x: np.ndarray, cuts: Sequence[Cut], phases: Any
) -> np.ndarray:
    z = x.astype(np.complex128, copy=False)[mesh.faces]
    p = _corner_phases(mesh, cuts, phases)
    return z if p is None else z * np.conj(p)


def _barycentric_zero(z: np.ndarray) -> np.ndarray:
    """Barycentric point (k, 3) where ``sum_j lam_j z_j = 0``, clipped to the triangle.

    Solves ``s (z1 - z0) + t (z2 - z0) = -z0`` as a real 2 x 2 system by Cramer's rule; a
    singular face (only possible with zero corners) falls back to its smallest corner.
    """
    a, b, c = z[:, 1] - z[:, 0], z[:, 2] - z[:, 0], -z[:, 0]
    det = (a * np.conj(b)).imag
    scale = np.abs(a) * np.abs(b)
    ok = np.abs(det) > tol.collinear * np.where(scale > 0, scale, 1.0)
    safe = np.where(ok, det, 1.0)
    s = (c * np.conj(b)).imag / safe
    t = (a * np.conj(c)).imag / safe
    lam = np.column_stack([1.0 - s - t, s, t])
    corner = np.argmin(np.abs(z), axis=1)
    fallback = np.zeros_like(lam)
    fallback[np.arange(z.shape[0]), corner] = 1.0
    lam = np.where(ok[:, None], lam, fallback)
    lam = np.clip(lam, 0.0, None)
    return lam / lam.sum(axis=1, keepdims=True)


def isolated_zeros(
    mesh: SurfaceMesh,
    values: Any,
    cuts: Sequence[Cut] = (),
    phases: Sequence[float] | np.ndarray = (),
    *,
    zero_tol: float = ZERO_TOL,
) -> Zeros:
    """Isolated zeros of the P1 section with node values ``values`` and their indices.

    Parameters
    ----------
    mesh : SurfaceMesh
    values : (n,) complex
        Node values (e.g. an eigenvector from :func:`solver.spectrum.spectrum`).
    cuts : sequence of Cut
        Cuts carrying the phase jumps; empty for the trivial bundle.
    phases : (n_cuts,) float
        Phase jump (radians) across each cut.
    zero_tol : float
        Relative modulus below which a node value is an exact zero (module docstring).

    Returns
    -------
    Zeros
        One zero per face of nonzero :func:`face_windings`; ``index_sum`` is exactly 0 on a closed
        surface and ``round(boundary_winding(...).sum())`` otherwise.

    Examples
    --------
    >>> from solver import shapes
    >>> mesh = SurfaceMesh(*shapes.disk(n=8))
    >>> xy = mesh.vertices[:, 0] + 1j * mesh.vertices[:, 1]
    >>> z = isolated_zeros(mesh, xy - (0.3 + 0.2j))  # P1 reproduces the affine section exactly
    >>> z.indices.tolist(), [round(float(c), 12) for c in z.points[0, :2]]
    ([1], [0.3, 0.2])
    """
    x = check_section_values(mesh, values)
    w = face_windings(mesh, x, cuts, phases, zero_tol=zero_tol)
    f = np.flatnonzero(w)
    z = _face_local_values(mesh, x, cuts, phases)[f]
    if z.size:
        mod = np.abs(x)
        z = np.where(np.abs(z) <= zero_tol * float(mod.max()), 0.0, z)
    lam = _barycentric_zero(z)
    corners = mesh.vertices[mesh.faces[f]]  # (z, 3, d)
    points = np.einsum("zj,zjd->zd", lam, corners)
    return Zeros(faces=f.astype(np.int64), points=points, barycentric=lam, indices=w[f])
