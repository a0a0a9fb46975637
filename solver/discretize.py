"""The discrete bundle Laplacian of a mesh with cuts: A(beta) x = lambda B(beta) x.

:class:`BundleOperator` does everything that does not depend on the phases once (element
matrices, sparsity pattern, cut sides, the Fourier split of the matrices into a constant part and
a few cut terms), so that the matrices for a new phase vector cost O(nnz) copying plus
O(#cut entries) arithmetic. It is shared by :func:`solver.spectrum` and the phase-grid solver.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cached_property
from typing import Any

import numpy as np
import scipy.sparse as sp

from . import connection, fem
from .cuts import Cut, validate_cuts
from .mesh import SurfaceMesh
from .tolerances import tol

BOUNDARY_CONDITIONS = ("neumann", "dirichlet")


def check_order(order: Any) -> int:
    if order not in (1, 2):
        raise ValueError(f"element order must be 1 (linear) or 2 (quadratic), got {order!r}")
    return int(order)


def check_boundary(boundary: Any) -> str:
    if boundary not in BOUNDARY_CONDITIONS:
        raise ValueError(f"boundary must be 'neumann' or 'dirichlet', got {boundary!r}")
    return str(boundary)


def check_phases(phases: Any, n_cuts: int) -> np.ndarray:
    b = np.asarray(phases, dtype=np.float64).ravel()
    if b.size != n_cuts:
        raise ValueError(
            f"got {b.size} phase(s) for {n_cuts} cut(s); pass exactly one phase (radians) per cut"
        )
    if not np.all(np.isfinite(b)):
        raise ValueError(f"phases must be finite numbers (radians), got {b.tolist()}")
    return b


class BundleOperator:
    """Stiffness and mass matrices of the flat line bundle defined by ``cuts``.

    Parameters
    ----------
    mesh : SurfaceMesh
    cuts : sequence of Cut
        Generators carrying the phase jumps (see :func:`solver.homology_basis`).
    order : {1, 2}
        Linear (nodes = vertices) or quadratic Lagrange elements (nodes = vertices, then one node
        per edge in ``mesh.edges`` order).
    boundary : {"neumann", "dirichlet"}
        Neumann is natural; Dirichlet removes the boundary nodes.

    Notes
    -----
    ``matrices(phases)`` returns A, B on the *free* nodes (all nodes for Neumann). Both are real
    (float64) when every phase is a multiple of pi, complex Hermitian otherwise.
    """

    def __init__(
        self,
        mesh: SurfaceMesh,
        cuts: Sequence[Cut] = (),
        order: int = 1,
        boundary: str = "neumann",
    ) -> None:
        self.mesh = mesh
        self.order = check_order(order)
        self.boundary = check_boundary(boundary)
        self.cuts = validate_cuts(mesh, cuts)
        if self.order == 1:
            K, M = fem.p1_element_matrices(mesh.vertices, mesh.faces)
            self.n_nodes = mesh.n_vertices
        else:
            K, M = fem.p2_element_matrices(mesh.vertices, mesh.faces)
            self.n_nodes = mesh.n_vertices + mesh.n_edges
        elements = fem.element_nodes(mesh.faces, mesh.face_edges, mesh.n_vertices, self.order)
        asm = fem.Assembler(elements, self.n_nodes)
        self.pattern = asm.pattern
        n_cuts = len(self.cuts)
        if n_cuts:
            sides = connection.cut_sides(mesh, self.cuts, order=self.order)
            windings = connection.corner_windings(sides)
            touched = connection.cut_faces(sides)
        else:
            touched = np.zeros(mesh.n_faces, dtype=bool)
            windings = np.zeros((0, elements.shape[1], 0), dtype=np.int64)
        self.cut_elements = np.flatnonzero(touched)
        self.stiffness = asm.split(K, touched).fourier(windings)
        self.mass = asm.split(M, touched).fourier(windings)
        if self.boundary == "dirichlet":
            fixed = fem.boundary_nodes(mesh, self.order)
            if fixed.size == 0:
                raise ValueError(
                    "boundary='dirichlet' needs a surface with boundary; this mesh is closed "
                    "(use boundary='neumann')"
                )
            self.free = fem.dirichlet_keep(self.n_nodes, fixed)
        else:
            self.free = np.arange(self.n_nodes)
        self._elements = elements
        self._element_mass = M

    @cached_property
    def mass_lower_bound(self) -> np.ndarray:
        """Per-node lower bound d of B on the free nodes (B >= diag(d), for every phase): the sum of
        the smallest eigenvalue of each element mass matrix over the node's elements. Gives
        rigorous ||r||_{B^-1} bounds without a factorisation of B."""
        el = self._elements
        lam_min = _element_min_eigenvalues(self._element_mass)
        d = np.bincount(el.ravel(), weights=np.repeat(lam_min, el.shape[1]), minlength=self.n_nodes)
        return d[self.free]

    @property
    def n_cuts(self) -> int:
        return len(self.cuts)

    @property
    def n_free(self) -> int:
        return int(self.free.size)

    def _restrict(self, m: sp.csr_matrix) -> sp.csr_matrix:
        if self.free.size == self.n_nodes:
            return m
        return m[self.free][:, self.free].tocsr()

    def matrices(self, phases: Any = ()) -> tuple[sp.csr_matrix, sp.csr_matrix]:
        """A(beta), B(beta) on the free nodes for phases (n_cuts,) in radians."""
        b = check_phases(phases, self.n_cuts)
        return self._restrict(self.stiffness.matrix(b)), self._restrict(self.mass.matrix(b))

    def flat_sections(self, phases: Any = ()) -> np.ndarray:
        """The kernel of A(phases): (n_free, q) float64, column c the indicator of one connected
        component on which the bundle is trivial (every cut of the component at a multiple of
        2 pi, so the constant is a section) and no node is fixed (Dirichlet). Components with a
        non-trivial phase or a fixed node have no zero eigenvalue. q may be 0."""
        b = check_phases(phases, self.n_cuts)
        mesh = self.mesh
        comp = mesh.vertex_component
        if self.order == 2:
            comp = np.concatenate([comp, comp[mesh.edges[:, 0]]])
        flat = np.ones(mesh.n_components, dtype=bool)
        twisted = ~np.isclose(np.cos(b), 1.0, atol=tol.trivial_phase)
        for cut, tw in zip(self.cuts, twisted, strict=True):  # loops over the few cuts
            if tw:
                flat[comp[cut.vertices[0]]] = False
        if self.free.size < self.n_nodes:
            fixed = np.ones(self.n_nodes, dtype=bool)
            fixed[self.free] = False
            flat[np.unique(comp[fixed])] = False
        ids = np.flatnonzero(flat)
        return (comp[self.free][:, None] == ids[None, :]).astype(np.float64)

    def lift(self, x: np.ndarray) -> np.ndarray:
        """Values on free nodes (n_free, ...) -> all nodes (n_nodes, ...), zero on fixed ones."""
        return lift_free(x, self.free, self.n_nodes)


def _element_min_eigenvalues(M: np.ndarray) -> np.ndarray:
    """Smallest eigenvalue of each element mass matrix (m, q, q), clipped at 0.

    Lagrange mass matrices of flat triangles are the element's size times one reference matrix
    (P1: area / 12 (1 + delta_ab)): when every element is proportional to the first (checked),
    the reference matrix's smallest eigenvalue times that factor, without m small eigensolves;
    else one eigensolve per element. Lowered by a relative ``tol.uniform_mass`` so that rounding in the
    factor cannot raise it above the exact value."""
    size = M.sum(axis=(1, 2))
    if M.shape[0] and np.all(size > 0):
        ref = M[0] / size[0]
        if np.allclose(M, size[:, None, None] * ref[None], rtol=tol.uniform_mass, atol=0.0):
            lam = float(np.linalg.eigvalsh(ref).min())
            return np.clip(size * lam * (1.0 - tol.uniform_mass), 0.0, None)
    return np.linalg.eigvalsh(M).min(axis=1).clip(min=0.0)


def lift_free(x: np.ndarray, free: np.ndarray, n_nodes: int) -> np.ndarray:
    """Values on the ``free`` nodes (n_free, ...) -> all ``n_nodes`` nodes, zero elsewhere
    (``x`` itself when every node is free)."""
    if free.size == n_nodes:
        return x
    out = np.zeros((n_nodes,) + x.shape[1:], dtype=x.dtype)
    out[free] = x
    return out
