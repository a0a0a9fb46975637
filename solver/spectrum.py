"""Spectra of flat complex line bundle Laplacians: :func:`spectrum`.

Solves the generalized Hermitian eigenproblem A(beta) x = lambda B(beta) x of paper §3.2–3.3 for
the smallest ``k`` eigenvalues. Phase 0 on every cut is the Laplace–Beltrami operator
(plain Shape-DNA).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .checks import check_positive_int
from .cuts import Cut
from .discretize import BundleOperator, check_phases
from .eigen import EigenResult, eigenpairs
from .mesh import SurfaceMesh

#: Eigenvectors are rotated to be real and >= 0 at this node when it is not (numerically) a zero
#: of the eigenvector; otherwise at the first node whose modulus reaches REFERENCE_FLOOR * max.
REFERENCE_VERTEX = 0
REFERENCE_FLOOR = 1e-3


@dataclass(frozen=True, eq=False)
class Spectrum:
    """Smallest eigenpairs of one bundle Laplacian.

    Attributes
    ----------
    eigenvalues : (k,) float64, ascending (units: 1 / length^2).
    eigenvectors : (n_nodes, k) complex128 or None
        B-orthonormal; each rotated to be real and >= 0 at its reference node (see
        :func:`rotate_to_reference`). Dirichlet nodes hold 0. Order 1: nodes are the vertices;
        order 2: the vertices, then one node per edge in ``mesh.edges`` order.
    phases : (n_cuts,) float64, radians.
    order : 1 or 2.
    boundary : "neumann" or "dirichlet".
    residuals : (k,) float64
        Relative residuals ||A x - lambda B x|| / (||A x|| + |lambda| ||B x||).
    converged : bool
        Every pair reached the eigensolver's tolerance; False when pairs were kept at their
        achieved ``residuals`` (see :func:`solver.eigen.eigenpairs`).
    solve_path : str
        The eigensolver steps taken, e.g. ``"lanczos"`` or ``"lanczos>cold-start"``.
    """

    eigenvalues: np.ndarray
    eigenvectors: np.ndarray | None
    phases: np.ndarray
    order: int
    boundary: str
    residuals: np.ndarray
    converged: bool = True
    solve_path: str = ""

    @property
    def k(self) -> int:
        return int(self.eigenvalues.size)


def rotate_to_reference(vectors: np.ndarray, reference: int = REFERENCE_VERTEX) -> np.ndarray:
    """Multiply each column by a unit complex number so it is real and >= 0 at its reference node.

    The reference node is ``reference`` unless the column is nearly zero there
    (|x_ref| < REFERENCE_FLOOR * max|x|); then it is the first node where the modulus reaches that
    floor. Returns complex128 (n, k).
    """
    x = np.asarray(vectors, dtype=np.complex128)
    if x.ndim == 1:
        return rotate_to_reference(x[:, None], reference)[:, 0]
    mod = np.abs(x)
    floor = REFERENCE_FLOOR * mod.max(axis=0)
    ok = mod[reference] >= floor
    first = np.argmax(mod >= floor[None, :], axis=0)
    ref = np.where(ok, reference, first)
    z = x[ref, np.arange(x.shape[1])]
    rot = np.where(np.abs(z) > 0, np.conj(z) / np.where(np.abs(z) > 0, np.abs(z), 1.0), 1.0)
    return x * rot[None, :]


class TooFewNodesError(ValueError):
    """More eigenpairs asked of a discretisation than it has free nodes (a mesh too coarse for
    the request); ``code`` is the service's error code for it."""

    code = "too_few_nodes"


def check_k(k: Any, n_free: int) -> int:
    """``k`` as an int; ValueError unless k >= 1, :class:`TooFewNodesError` unless k < n_free."""
    k = check_positive_int("k", k)
    if k >= n_free:
        raise TooFewNodesError(
            f"k={k} eigenpairs requested, but the discretisation has only {n_free} free nodes; "
            f"ask for k < {n_free} or refine the mesh"
        )
    return k


def solve(
    op: BundleOperator,
    k: int,
    phases: Any = (),
    *,
    vectors: bool = False,
    seed: int = 0,
    v0: np.ndarray | None = None,
) -> Spectrum:
    """Spectrum of a prepared :class:`BundleOperator` at one phase vector."""
    k = check_k(k, op.n_free)
    b = check_phases(phases, op.n_cuts)
    A, B = op.matrices(b)
    # the zero modes of several components with a trivial bundle are known: locked from the
    # start, they cost no multiplicity restart (a single one is found at no extra cost)
    null = op.flat_sections(b)
    null_space = null if 2 <= null.shape[1] < k else None
    res = eigenpairs(A, B, k, seed=seed, v0=v0, null_space=null_space)
    return solved_spectrum(res, b, op.order, op.boundary, op.lift if vectors else None)


def solved_spectrum(
    res: EigenResult,
    phases: np.ndarray,
    order: int,
    boundary: str,
    lift: Callable[[np.ndarray], np.ndarray] | None = None,
) -> Spectrum:
    """The :class:`Spectrum` of an eigensolve at ``phases``; ``lift`` maps the free-node
    eigenvectors to all nodes (then rotated to their reference nodes), None: no eigenvectors."""
    return Spectrum(
        eigenvalues=res.values,
        eigenvectors=None if lift is None else rotate_to_reference(lift(res.vectors)),
        phases=phases,
        order=order,
        boundary=boundary,
        residuals=res.residuals,
        converged=res.converged,
        solve_path=res.path,
    )


def spectrum(
    mesh: SurfaceMesh,
    k: int,
    cuts: Sequence[Cut] = (),
    phases: Sequence[float] | np.ndarray = (),
    order: int = 1,
    boundary: str = "neumann",
    vectors: bool = False,
    *,
    seed: int = 0,
) -> Spectrum:
    """Smallest ``k`` eigenpairs of the bundle Laplacian with phase jumps across ``cuts``.

    Parameters
    ----------
    mesh : SurfaceMesh
    k : int
        Number of eigenpairs, 1 <= k < number of free nodes.
    cuts : sequence of Cut
        Homology generators (e.g. :func:`solver.homology_basis`); empty for Laplace–Beltrami.
    phases : sequence of float
        One phase beta_j (radians) per cut: a section is multiplied by e^{i beta_j} across cut j.
    order : {1, 2}
        Linear or quadratic Lagrange elements.
    boundary : {"neumann", "dirichlet"}
    vectors : bool
        Also return the eigenvectors.
    seed : int
        Seed of the Lanczos start vector (results are reproducible).

    Returns
    -------
    Spectrum

    Examples
    --------
    >>> from solver import shapes, SurfaceMesh
    >>> s = spectrum(SurfaceMesh(*shapes.sphere(subdivisions=3)), 4)
    >>> [round(float(x), 1) for x in s.eigenvalues]
    [0.0, 2.0, 2.0, 2.0]
    """
    op = BundleOperator(mesh, cuts, order=order, boundary=boundary)
    return solve(op, k, phases, vectors=vectors, seed=seed)
