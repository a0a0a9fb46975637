"""Flat-bundle operators and spectra of tetrahedral solids (paper §4.6)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import scipy.sparse as sp

from .. import fem
from ..discretize import check_boundary, check_phases, lift_free
from ..eigen import eigenpairs
from ..spectrum import Spectrum, check_k, solved_spectrum
from .cohomology import check_cocycles
from .elements import p1_tet_element_matrices
from .mesh import TetMesh

#: Default Lanczos block size of :func:`solid_spectrum` (see there).
DEFAULT_BLOCK_SIZE = 3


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
        w = (
            np.zeros((0, mesh.n_edges), dtype=np.int64)
            if cocycles is None
            else check_cocycles(mesh, cocycles)
        )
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
                raise ValueError(
                    "boundary='dirichlet' needs a solid with boundary; this one is "
                    "closed (use boundary='neumann')"
                )
            self.free = fem.dirichlet_keep(n, fixed)
            self._restriction: fem.Restriction | None = fem.Restriction(self.pattern, self.free)
        else:
            self.free = np.arange(n)
            self._restriction = None
        # B >= diag(d): the smallest eigenvalue of the P1 tet mass matrix is vol / 20
        d = np.bincount(
            mesh.tets.ravel(), weights=np.repeat(mesh.tet_volumes / 20.0, 4), minlength=n
        )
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


def _fourier(
    pattern: fem.SparsityPattern, data: np.ndarray, expo: np.ndarray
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
    positions = tuple(nz[order[bounds[i] : bounds[i + 1]]] for i in range(u.shape[0]))
    return fem.FourierExpansion(
        pattern, const, u.astype(np.int64), positions, tuple(data[p] for p in positions)
    )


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
    phases_b = check_phases(b, op.n_cuts)
    return solved_spectrum(res, phases_b, 1, op.boundary, op.lift if vectors else None)
