"""Time a 17-point phase family on a ~40k-vertex genus-1 mesh (paper Fig. 8 used k pi / 16).

In one run: the certified reduced-basis grid (``solver.phase_grid``) and one LaPy phase-0 solve
(its defaults) on the same mesh, interleaved ``--repeat`` times (medians), then 17 independent
full solves; prints the times, the ratios against LaPy, the largest certified error bound and the largest actual deviation from the independent
solves.

    .venv/bin/python bench/phase_grid.py [--vertices 40000] [-k 50] [--steps 17] [--repeat 3]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--vertices", type=int, default=40_000)
    ap.add_argument("-k", type=int, default=50)
    ap.add_argument("--steps", type=int, default=17)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--skip-independent", action="store_true")
    args = ap.parse_args()

    import solver
    from solver import shapes

    R, r = 1.0, 0.4
    nv = round((args.vertices * r / R) ** 0.5)
    nu = round(args.vertices / nv)
    v, f = shapes.torus(R=R, r=r, nu=nu, nv=nv)
    mesh = solver.SurfaceMesh(v, f)
    cuts = solver.homology_basis(mesh)
    plan = solver.PhasePlan("families", steps=args.steps, generators=1)
    print(f"torus: {mesh.n_vertices} vertices, k = {args.k}, {args.steps} phases in [0, pi]")

    from lapy import Solver, TriaMesh

    # LaPy and the grid interleaved, medians: the ratio is what the goal is stated in, and it
    # moves less with the load of the machine than either time alone
    t_lapy_all, t_grid_all = [], []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        Solver(TriaMesh(v, f)).eigs(k=args.k)
        t_lapy_all.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        grid = solver.phase_grid(mesh, args.k, cuts, plan)
        t_grid_all.append(time.perf_counter() - t0)
    t_lapy, t_grid = statistics.median(t_lapy_all), statistics.median(t_grid_all)
    ratios = sorted(g / lp for g, lp in zip(t_grid_all, t_lapy_all, strict=True))
    print(f"LaPy phase 0 (defaults): {t_lapy:7.2f} s (median of {args.repeat})")
    n_full = int(grid.full_solve.sum())
    print(
        f"phase_grid (reduced):   {t_grid:7.2f} s = {t_grid / t_lapy:5.2f} x LaPy "
        f"(per run {', '.join(f'{r:.2f}' for r in ratios)}; "
        f"{n_full} full solves, {grid.enrichments} enrichments, basis {grid.basis_size}, "
        f"max certified bound {grid.error_bounds.max():.1e})"
    )
    if args.skip_independent:
        return
    op = solver.BundleOperator(mesh, cuts)
    t0 = time.perf_counter()
    ref = np.array([_solve(op, args.k, p).eigenvalues for p in grid.phases])
    t_ind = time.perf_counter() - t0
    dev = np.max(np.abs(grid.eigenvalues - ref) / np.maximum(np.abs(ref), 1e-8 * ref.max()))
    print(f"{grid.n_points} independent solves: {t_ind:7.2f} s = {t_ind / t_lapy:5.2f} x LaPy")
    print(f"max relative deviation reduced vs independent: {dev:.1e}")


def _solve(op, k, phases):
    from solver.spectrum import solve

    return solve(op, k, phases)


if __name__ == "__main__":
    main()
