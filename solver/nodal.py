"""Zero sets of real sections and characteristic cycles (paper §4.5).

With every phase a multiple of pi the bundle is real: corner phases are ±1 and a real section has,
in each face's trivialisation, the real corner values ``s[f, j] = x[faces[f, j]] * p[f, j]``. Its
piecewise linear zero set is a union of segments, one across each face whose corner values change
sign, with end points on the edges where the section changes sign (linear interpolation).

Sign convention. Whether edge ``{lo, hi}`` is crossed is decided from the node signs, ``+`` for
``x >= 0``, times the edge transport ``q_e = ±1`` (:func:`solver.zeros.edge_transport`), so both
faces of an edge agree; a node value that is exactly 0 counts as an infinitesimal positive value
(then the crossing point is the vertex itself). Every face thus has 0 or 2 crossed edges, every
crossed interior edge lies on two segments and every crossed boundary edge on one: the zero set is
a disjoint union of closed polylines and of polylines from boundary to boundary.

Homology. The zero set of a generic section of the real bundle with phases ``pi eps`` (``eps`` in
{0, 1}^n) represents ``sum_k eps_k [cut_k]`` in H_1(M, dM; Z_2) (it is Poincaré–Lefschetz dual to
the first Stiefel–Whitney class of the bundle). Its intersection parity with cut j,
:func:`crossing_parity`, is the number of cut edges on which the section changes sign, mod 2; on a
closed surface it equals ``sum_k eps_k (cut_k . cut_j) mod 2`` with the Z_2 intersection form.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, depth_first_order

from .cuts import Cut
from .discretize import BundleOperator
from .mesh import SurfaceMesh
from .spectrum import solve
from .tolerances import tol
from .zeros import check_section_values, edge_transport

__all__ = [
    "MAX_CUTS",
    "REAL_TOL",
    "CharacteristicCycle",
    "Curve",
    "ZeroSet",
    "characteristic_cycles",
    "crossing_parity",
    "sign_changes",
    "zero_set",
]

#: A section is accepted as real if ``max|Im x| <= REAL_TOL * max|x|``.
REAL_TOL = tol.real_section
#: :func:`characteristic_cycles` solves ``2^n - 1`` eigenproblems; it refuses more cuts than this.
MAX_CUTS = 12


@dataclass(frozen=True, eq=False)
class Curve:
    """One connected polyline of a zero set.

    Attributes
    ----------
    points : (p, d) float64
        Vertices in order along the curve; for a closed curve the first point is not repeated.
    edges : (p,) int64
        Mesh edge on which each point lies.
    closed : bool
        True for a closed loop, False for a polyline whose ends lie on boundary edges.
    """

    points: np.ndarray
    edges: np.ndarray
    closed: bool

    @property
    def length(self) -> float:
        """Euclidean length (units of the vertex coordinates), closing segment included."""
        p = np.concatenate([self.points, self.points[:1]]) if self.closed else self.points
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


@dataclass(frozen=True, eq=False)
class ZeroSet:
    """Piecewise linear zero set of a real P1 section.

    Attributes
    ----------
    segments : (s, 2, d) float64
        End points of the segment in each crossed face.
    faces : (s,) int64
        Face of each segment, ascending.
    segment_edges : (s, 2) int64
        Mesh edges carrying the two end points.
    edge_points : (n_edges, d) float64
        Crossing point on every edge (NaN on edges that are not crossed).
    """

    segments: np.ndarray
    faces: np.ndarray
    segment_edges: np.ndarray
    edge_points: np.ndarray

    @property
    def n_segments(self) -> int:
        return int(self.faces.size)

    @property
    def length(self) -> float:
        """Total length of the zero set (units of the vertex coordinates)."""
        d = self.segments[:, 1] - self.segments[:, 0]
        return float(np.sqrt((d * d).sum(axis=1)).sum())

    @cached_property
    def curves(self) -> list[Curve]:
        """Connected polylines, longest first.

        Segments are chained through their shared edges: in the graph whose nodes are crossed
        edges and whose links are segments every node has degree <= 2 (1 on the boundary), so a
        depth-first order from an end node, or from any node of a cycle, runs along the curve.
        One depth-first search from a virtual root joined to one start node per component orders
        all curves at once.
        """
        if self.n_segments == 0:
            return []
        nodes, link = np.unique(self.segment_edges, return_inverse=True)
        link = link.reshape(-1, 2)
        n = nodes.size
        graph = sp.coo_matrix((np.ones(link.shape[0]), (link[:, 0], link[:, 1])), shape=(n, n))
        n_comp, label = connected_components(graph, directed=False)
        degree = np.bincount(link.ravel(), minlength=n)
        # start of each component: its first end node if it has one (an open curve), else its
        # first node (a cycle)
        by_comp = np.lexsort((np.arange(n), degree != 1, label))
        first = np.flatnonzero(np.diff(label[by_comp], prepend=-1))
        starts = by_comp[first]
        closed = degree[starts] != 1
        root = n
        rows = np.concatenate([link[:, 0], np.full(n_comp, root)])
        cols = np.concatenate([link[:, 1], starts])
        full = sp.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(n + 1, n + 1))
        order = depth_first_order(full, root, directed=False, return_predecessors=False)[1:]
        cut_at = np.flatnonzero(np.diff(label[order])) + 1
        out = []
        for chain in np.split(order, cut_at):
            e = nodes[chain]
            out.append(
                Curve(points=self.edge_points[e], edges=e, closed=bool(closed[label[chain[0]]]))
            )
        out.sort(key=lambda cv: -cv.length)
        return out


def _real_section(mesh: SurfaceMesh, values: Any) -> np.ndarray:
    x = check_section_values(mesh, values)
    if np.iscomplexobj(x):
        scale = float(np.abs(x).max()) if x.size else 0.0
        imag = float(np.abs(x.imag).max()) if x.size else 0.0
        if imag > REAL_TOL * scale:
            raise ValueError(
                f"the section is not real: max|Im x| = {imag:.3g} exceeds {REAL_TOL:g} * max|x| = "
                f"{REAL_TOL * scale:.3g}; pass a real vector (e.g. the real part of an eigenvector "
                "of a real bundle) or use solver.zeros.isolated_zeros for complex sections"
            )
        x = x.real
    return np.asarray(x, dtype=np.float64)


def _real_transport(mesh: SurfaceMesh, cuts: Sequence[Cut], phases: Any) -> np.ndarray:
    q = edge_transport(mesh, cuts, phases)
    if np.any(q.imag != 0):
        b = np.asarray(phases, dtype=np.float64).ravel()
        raise ValueError(
            f"a real zero set needs phases that are multiples of pi, got {b.tolist()}; use "
            "solver.zeros.isolated_zeros for complex bundles"
        )
    return q.real


def sign_changes(
    mesh: SurfaceMesh,
    values: Any,
    cuts: Sequence[Cut] = (),
    phases: Sequence[float] | np.ndarray = (),
) -> np.ndarray:
    """Edges on which the real section changes sign (strictly, with the convention ``0 -> +``).

    Returns
    -------
    (n_edges,) bool
        For ``mesh.edges[e] = (lo, hi)``: ``sign(x[lo]) != q_e sign(x[hi])``.
    """
    x = _real_section(mesh, values)
    q = _real_transport(mesh, cuts, phases)
    sgn = np.where(x >= 0, 1.0, -1.0)
    return sgn[mesh.edges[:, 0]] != q * sgn[mesh.edges[:, 1]]


def zero_set(
    mesh: SurfaceMesh,
    values: Any,
    cuts: Sequence[Cut] = (),
    phases: Sequence[float] | np.ndarray = (),
) -> ZeroSet:
    """Piecewise linear zero level set of a real P1 section.

    Parameters
    ----------
    mesh : SurfaceMesh
    values : (n,) float
        Node values; complex input is accepted when its imaginary part is negligible
        (``REAL_TOL``).
    cuts : sequence of Cut
    phases : (n_cuts,) float
        Multiples of pi (a real bundle): the section changes sign across cut k iff phases[k] is an
        odd multiple of pi.

    Returns
    -------
    ZeroSet
        On the crossed edge ``(lo, hi)`` the point is ``(1 - t) v_lo + t v_hi`` with
        ``t = x_lo / (x_lo - q x_hi)``, the same from both faces.

    Examples
    --------
    >>> from solver import shapes
    >>> mesh = SurfaceMesh(*shapes.disk(n=8))
    >>> zs = zero_set(mesh, mesh.vertices[:, 0] - 0.25)  # the chord x = 0.25, exactly
    >>> len(zs.curves), zs.curves[0].closed, bool(abs(zs.curves[0].points[:, 0] - 0.25).max() < 1e-12)
    (1, False, True)
    """
    x = _real_section(mesh, values)
    q = _real_transport(mesh, cuts, phases)
    lo, hi = mesh.edges[:, 0], mesh.edges[:, 1]
    sgn = np.where(x >= 0, 1.0, -1.0)
    crossed = sgn[lo] != q * sgn[hi]
    a, b = x[lo], q * x[hi]
    denom = a - b
    t = np.where(denom != 0, a / np.where(denom != 0, denom, 1.0), 0.5)
    t = np.clip(t, 0.0, 1.0)
    V = mesh.vertices
    pts = np.full((mesh.n_edges, V.shape[1]), np.nan)
    c = np.flatnonzero(crossed)
    pts[c] = (1.0 - t[c, None]) * V[lo[c]] + t[c, None] * V[hi[c]]

    fe = np.asarray(mesh.face_edges, dtype=np.int64)
    fc = crossed[fe]  # (m, 3)
    count = fc.sum(axis=1)
    if np.any(count == 1) or np.any(count == 3):  # pragma: no cover - impossible by construction
        raise AssertionError("a face has an odd number of sign changes; edge transport is broken")
    faces = np.flatnonzero(count == 2)
    sel = fc[faces]
    # the two crossed local edges of each face, in local order
    first = np.argmax(sel, axis=1)
    second = 2 - np.argmax(sel[:, ::-1], axis=1)
    seg_e = np.column_stack([fe[faces, first], fe[faces, second]])
    return ZeroSet(
        segments=pts[seg_e],
        faces=faces.astype(np.int64),
        segment_edges=seg_e,
        edge_points=pts,
    )


def crossing_parity(
    mesh: SurfaceMesh,
    values: Any,
    cuts: Sequence[Cut],
    phases: Sequence[float] | np.ndarray,
) -> np.ndarray:
    """Z_2 intersection numbers of the section's zero set with each cut.

    Parameters
    ----------
    mesh : SurfaceMesh
    values : (n,) float
        Real section of the bundle ``(cuts, phases)``.
    cuts : sequence of Cut
    phases : (n_cuts,) float
        Multiples of pi.

    Returns
    -------
    (n_cuts,) uint8
        Parity of the number of edges of cut k (counted with multiplicity along the cut) on which
        the section changes sign. On a closed surface this is ``sum_j eps_j (cut_j . cut_k)`` mod
        2 for any section, ``eps = phases / pi mod 2``.
    """
    change = sign_changes(mesh, values, cuts, phases)
    out = np.zeros(len(cuts), dtype=np.uint8)
    for k, c in enumerate(cuts):
        e = mesh.edge_index(c.edge_array)
        out[k] = int(change[e].sum()) % 2
    return out


@dataclass(frozen=True, eq=False)
class CharacteristicCycle:
    """Zero set of the first eigenfunction of one real bundle (paper §4.5, Fig. 10).

    Attributes
    ----------
    phases : (n_cuts,) float64
        0 or pi per cut.
    homology_class : (n_cuts,) uint8
        ``phases / pi``: the Z_2 class of the zero set in the basis of the cuts.
    parity : (n_cuts,) uint8
        Measured intersection parities with the cuts (:func:`crossing_parity`).
    eigenvalue : float
        Eigenvalue of the eigenfunction (1 / length^2).
    values : (n,) float64
        The real eigenfunction (B-normalised).
    zero_set : ZeroSet
    """

    phases: np.ndarray
    homology_class: np.ndarray
    parity: np.ndarray
    eigenvalue: float
    values: np.ndarray
    zero_set: ZeroSet

    @property
    def length(self) -> float:
        return self.zero_set.length

    @property
    def curves(self) -> list[Curve]:
        return self.zero_set.curves


def _real_eigenvector(x: np.ndarray) -> np.ndarray:
    """A real eigenvector from one of a real pencil: its real or imaginary part, whichever is
    larger (both are eigenvectors of the same eigenvalue when the pencil is real)."""
    if not np.iscomplexobj(x):
        return np.asarray(x, dtype=np.float64)
    re, im = x.real, x.imag
    return np.array(re if np.linalg.norm(re) >= np.linalg.norm(im) else im, dtype=np.float64)


def _reduce(basis: list[int], candidate: int) -> int:
    """Remainder of the bit vector ``candidate`` modulo the Z_2 span of ``basis``.

    ``basis`` holds reduced vectors with distinct leading bits, in decreasing order; the remainder
    is 0 iff ``candidate`` lies in the span, and otherwise can be added to ``basis``.
    """
    r = candidate
    for v in basis:
        r = min(r, r ^ v)
    return r


def characteristic_cycles(
    mesh: SurfaceMesh,
    cuts: Sequence[Cut] | None = None,
    k: int = 1,
    *,
    max_cuts: int = MAX_CUTS,
    seed: int = 0,
) -> list[CharacteristicCycle]:
    """Short cycles, one per homology generator, from zero sets of real eigenfunctions.

    For every phase vector ``pi eps`` with ``eps`` in {0, 1}^n, ``eps != 0`` (n = number of cuts),
    the k-th eigenfunction of the real bundle Laplacian (P1, Neumann) is computed, with its zero
    set and the set's length. The zero sets are sorted by length and picked greedily while their
    classes ``eps`` stay linearly independent over Z_2, until n are chosen (paper §4.5).

    Parameters
    ----------
    mesh : SurfaceMesh
        A connected surface.
    cuts : sequence of Cut, optional
        A basis of H_1(M, dM); default :func:`solver.homology.homology_basis`.
    k : int
        Which eigenfunction to use, 1-based (1 = the first, as in the paper).
    max_cuts : int
        Refuse more cuts than this (the work is ``2^n - 1`` eigensolves).
    seed : int
        Seed of the eigensolver's start vector.

    Returns
    -------
    list of CharacteristicCycle
        n cycles (n = number of cuts), shortest first.
    """
    if mesh.n_components != 1:
        raise ValueError(
            f"characteristic_cycles needs a connected surface, this mesh has {mesh.n_components} "
            "components; call it on each component separately"
        )
    if cuts is None:
        from .homology import homology_basis

        cuts = homology_basis(mesh)
    cuts = list(cuts)
    n = len(cuts)
    if n == 0:
        return []
    if n > max_cuts:
        raise ValueError(
            f"{n} cuts need 2^{n} - 1 = {2**n - 1} eigensolves, more than the limit of "
            f"max_cuts={max_cuts} cuts allows; pass fewer cuts or raise max_cuts"
        )
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
        raise ValueError(f"k must be a positive integer (1 = first eigenfunction), got {k!r}")
    op = BundleOperator(mesh, cuts)
    candidates: list[tuple[float, int, CharacteristicCycle]] = []
    for code in range(1, 2**n):
        eps = ((code >> np.arange(n)) & 1).astype(np.uint8)  # cut j is bit j
        phases = np.pi * eps.astype(np.float64)
        s = solve(op, int(k), phases, vectors=True, seed=seed)
        assert s.eigenvectors is not None
        x = _real_eigenvector(s.eigenvectors[:, int(k) - 1])
        zs = zero_set(mesh, x, cuts, phases)
        cyc = CharacteristicCycle(
            phases=phases,
            homology_class=eps,
            parity=crossing_parity(mesh, x, cuts, phases),
            eigenvalue=float(s.eigenvalues[int(k) - 1]),
            values=x,
            zero_set=zs,
        )
        candidates.append((zs.length, code, cyc))
    candidates.sort(key=lambda c: (c[0], c[1]))
    chosen: list[CharacteristicCycle] = []
    basis: list[int] = []
    for _, code, cyc in candidates:
        r = _reduce(basis, code)
        if r:
            basis.append(r)
            basis.sort(reverse=True)
            chosen.append(cyc)
            if len(chosen) == n:
                break
    return chosen
