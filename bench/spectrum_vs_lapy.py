"""Time ``solver.spectrum(k=50)`` against LaPy on tori of revolution of ~10k, ~40k and ~160k vertices.

Every measurement runs in a fresh child process (so peak memory is that call's own), the methods are
interleaved, and the median of ``--repeat`` runs is reported with the ratio against LaPy's phase-0
solve measured in the same run.

    .venv/bin/python bench/spectrum_vs_lapy.py [--sizes 10000 40000 160000] [--repeat 3] [-k 50]

Columns: LaPy (its defaults: ``Solver(TriaMesh(v, f)).eigs(k)``), phasedna at phase 0, phasedna with
a complex phase (pi/2 across the shortest generator). "peak MB" is the growth of the child's maximum
resident set during the solve.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import resource
import statistics
import time


def _torus(n_target: int):
    from solver import shapes

    # nu : nv = R : r keeps the triangles near-isotropic.
    R, r = 1.0, 0.4
    nv = max(8, round((n_target * r / R) ** 0.5))
    nu = max(8, round(n_target / nv))
    return shapes.torus(R=R, r=r, nu=nu, nv=nv)


def _child(method: str, n_target: int, k: int, out) -> None:
    import numpy as np

    v, f = _torus(n_target)
    if method == "lapy":
        from lapy import Solver, TriaMesh

        mesh = TriaMesh(v, f)
        base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        t0 = time.perf_counter()
        vals, _ = Solver(mesh).eigs(k=k)
        dt = time.perf_counter() - t0
    else:
        import solver

        mesh = solver.SurfaceMesh(v, f)
        cuts = solver.homology_basis(mesh) if method == "complex" else []
        phases = [np.pi / 2] + [0.0] * (len(cuts) - 1) if cuts else []
        base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        t0 = time.perf_counter()
        spec = solver.spectrum(mesh, k, cuts=cuts, phases=phases)
        dt = time.perf_counter() - t0
        vals = spec.eigenvalues
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base
    out.send((dt, peak / 1024.0, len(v), float(vals[-1])))


def measure(method: str, n_target: int, k: int) -> tuple[float, float, int, float]:
    ctx = mp.get_context("spawn")
    a, b = ctx.Pipe(duplex=False)
    p = ctx.Process(target=_child, args=(method, n_target, k, b))
    p.start()
    res = a.recv()
    p.join()
    return res


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--sizes", type=int, nargs="+", default=[10_000, 40_000, 160_000])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("-k", type=int, default=50)
    args = ap.parse_args()
    methods = ["lapy", "phase0", "complex"]
    print(f"k = {args.k}, median of {args.repeat} runs, each in a fresh process")
    header = (
        f"{'vertices':>9} | {'LaPy s':>7} {'phase0 s':>8} {'complex s':>9} | "
        f"{'p0/LaPy':>7} {'cx/LaPy':>7} | {'LaPy MB':>7} {'p0 MB':>6} {'cx MB':>6} | lam_k rel.diff"
    )
    print(header)
    print("-" * len(header))
    for n in args.sizes:
        times: dict[str, list[float]] = {m: [] for m in methods}
        mem: dict[str, list[float]] = {m: [] for m in methods}
        lam: dict[str, float] = {}
        nv = 0
        for _ in range(args.repeat):
            for m in methods:
                dt, peak, nv, lk = measure(m, n, args.k)
                times[m].append(dt)
                mem[m].append(peak)
                lam[m] = lk
        med = {m: statistics.median(times[m]) for m in methods}
        pk = {m: max(mem[m]) for m in methods}
        rel = abs(lam["phase0"] - lam["lapy"]) / lam["lapy"]
        print(
            f"{nv:>9} | {med['lapy']:7.2f} {med['phase0']:8.2f} {med['complex']:9.2f} | "
            f"{med['phase0'] / med['lapy']:7.2f} {med['complex'] / med['lapy']:7.2f} | "
            f"{pk['lapy']:7.0f} {pk['phase0']:6.0f} {pk['complex']:6.0f} | {rel:.1e}",
            flush=True,
        )


if __name__ == "__main__":
    main()
