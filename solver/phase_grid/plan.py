"""Phase plans (which characters to solve) and the spectra a phase grid returns."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

PLAN_KINDS = ("families", "lattice", "explicit")
#: Most characters a "lattice" plan may hold (m ** n_cuts).
LATTICE_CAP = 256


@dataclass(frozen=True)
class PhasePlan:
    """Which phase vectors to solve.

    Parameters
    ----------
    kind : {"families", "lattice", "explicit"}
        ``families`` (default): all phases 0, then for each of the first ``generators`` cuts
        (canonical shortest-first order) the phases ``s * pi / (steps - 1)``, s = 1 .. steps - 1,
        on that cut with the others 0. ``lattice``: every character with values in the ``roots``-th
        roots of unity, i.e. all phase vectors with entries in ``2 pi a / roots``; refused when
        ``roots ** n_cuts > cap``. ``explicit``: the rows of ``phases``.
    steps : int
        Phases per family including 0 (>= 2).
    generators : int
        G, number of families.
    roots : int
        m of the lattice plan (2 gives the real {0, pi}^n bundles).
    cap : int
        Largest lattice allowed.
    phases : tuple of tuples, optional
        The explicit (S, n_cuts) grid in radians.
    """

    kind: str = "families"
    steps: int = 9
    generators: int = 2
    roots: int = 2
    cap: int = LATTICE_CAP
    phases: tuple[tuple[float, ...], ...] | None = None

    def __post_init__(self) -> None:
        if self.kind not in PLAN_KINDS:
            raise ValueError(f"plan kind must be one of {PLAN_KINDS}, got {self.kind!r}")
        if self.kind == "families" and self.steps < 2:
            raise ValueError(f"a families plan needs steps >= 2 (0 and pi), got {self.steps}")
        if self.generators < 0:
            raise ValueError(f"generators must be >= 0, got {self.generators}")
        if self.kind == "lattice" and self.roots < 1:
            raise ValueError(f"lattice roots must be >= 1, got {self.roots}")
        if self.kind == "explicit":
            if self.phases is None:
                raise ValueError("an explicit plan needs phases: an (S, n_cuts) array in radians")
            object.__setattr__(
                self, "phases", tuple(tuple(float(x) for x in row) for row in self.phases)
            )

    def grid(self, n_cuts: int) -> tuple[np.ndarray, list[Family]]:
        """Phase vectors (S, n_cuts) and the families (rows of each one-parameter sweep)."""
        if self.kind == "families":
            g = min(self.generators, n_cuts)
            betas = np.arange(1, self.steps) * np.pi / (self.steps - 1)
            rows = [np.zeros(n_cuts)]
            fams = []
            for j in range(g):
                block = np.zeros((betas.size, n_cuts))
                block[:, j] = betas
                start = len(rows)
                rows.extend(block)
                fams.append(
                    Family(j, [0, *range(start, start + betas.size)], [0.0, *betas.tolist()])
                )
            return np.array(rows).reshape(len(rows), n_cuts), fams
        if self.kind == "lattice":
            size = self.roots**n_cuts
            if size > self.cap:
                raise ValueError(
                    f"a lattice plan with {self.roots} roots over {n_cuts} generators has "
                    f"{size} characters, more than the cap of {self.cap}; use the 'families' plan, "
                    "fewer roots, or raise the cap"
                )
            axes = np.arange(self.roots) * 2 * np.pi / self.roots
            mesh = np.meshgrid(*([axes] * n_cuts), indexing="ij")
            grid = np.stack([m.ravel() for m in mesh], axis=1) if n_cuts else np.zeros((1, 0))
            return grid.reshape(-1, n_cuts), []
        arr = np.asarray(self.phases, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] != n_cuts:
            raise ValueError(
                f"explicit phases have shape {arr.shape}; expected (S, {n_cuts}), one column per cut"
            )
        return arr, []


@dataclass(frozen=True)
class Family:
    """One phase sweep of a families plan: generator index, grid rows and their phases."""

    generator: int
    rows: list[int]
    betas: list[float]


@dataclass(frozen=True, eq=False)
class PhaseGrid:
    """Spectra of a phase grid.

    Attributes
    ----------
    phases : (S, n_cuts) float64, radians.
    eigenvalues : (S, k) float64, ascending per row.
    eigenvectors : (S, n_nodes, k) complex128 or None (rotated, see :func:`solver.spectrum`).
    error_bounds : (S, k) float64
        Certified relative error bound of every eigenvalue (see module docs); relative to
        max(|lambda|, ZERO_SCALE * max |lambda| of the row), so zero eigenvalues are measured
        against the row's scale.
    residuals : (S, k) float64
        Relative residuals ||A x - lambda B x|| / (||A x|| + |lambda| ||B x||).
    full_solve : (S,) bool
        True where the point was solved in the full space (an anchor or ``method="full"``).
    families : list of Family
    order, boundary : as in :class:`solver.Spectrum`.
    enrichments : int
        Block shift-invert enrichments of the reduced basis (reduced method).
    basis_size : int
        Columns of the final reduced basis (0 for the full method).
    solve_paths : tuple of str, one per grid point
        ``"reduced"`` for a point certified in the reduced basis, else the eigensolver's path
        of its full solve (:attr:`solver.EigenResult.path`, e.g. ``"lanczos"`` or
        ``"lanczos>cold-start"``; ``">kept"`` at the end where pairs were kept at their achieved
        residuals, ``">tighter"`` where a second solve at a tenth of the tolerance was kept).
    """

    phases: np.ndarray
    eigenvalues: np.ndarray
    eigenvectors: np.ndarray | None
    error_bounds: np.ndarray
    residuals: np.ndarray
    full_solve: np.ndarray
    families: list[Family] = field(default_factory=list)
    order: int = 1
    boundary: str = "neumann"
    enrichments: int = 0
    basis_size: int = 0
    solve_paths: tuple[str, ...] = ()

    @property
    def n_points(self) -> int:
        return int(self.phases.shape[0])
