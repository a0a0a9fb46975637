"""Time the options for the k smallest eigenpairs of a bundle Laplacian on a ~40k-vertex torus.

The pencil is the P1 stiffness/mass pair of ``shapes.torus`` (R = 1, r = 0.4) with a phase jump
across one meridian cut: phase 0 (real symmetric) and beta = pi/2 (complex Hermitian). Every
measurement runs in a fresh child process (peak memory is that option's own); the options are
interleaved and the median of ``--repeat`` runs is printed. Timed: factorisation + eigensolve
(assembly excluded). "dev" is the largest relative eigenvalue deviation from the reference option
of the same phase (ARPACK: ``arpack+cholmod`` / ``arpack+superlu``), showing every option is exact
(the zero eigenvalue of phase 0 is left out of "dev").

    .venv/bin/python bench/eigen_options.py [--n 40000] [-k 50] [--repeat 3] [--only NAME ...]

Options (own Lanczos = solver.eigen's thick-restart block Lanczos with block size p):

phase 0  lapy                 LaPy ``Solver(TriaMesh).eigs(k)`` (SuperLU + ARPACK), its own matrices
         arpack+cholmod       scipy eigsh mode 3 with a CHOLMOD OPinv
         lanczos-pP+cholmod   own Lanczos, CHOLMOD factor of A - sigma B
complex  arpack+superlu       scipy eigsh (complex Arnoldi, znaupd) with a complex SuperLU OPinv
         arpack2n+cholmod     scipy eigsh on the real 2n embedding (k' = 2k), CHOLMOD
         lanczos-pP+superlu   own Lanczos, complex SuperLU (MMD on A^T + A)
         lanczos-pP+embedded  own Lanczos, CHOLMOD on the real 2n embedding of A - sigma B
         lanczos-pP+lowrank   own Lanczos, CHOLMOD on Re(A - sigma B) + exact Woodbury update
         sweep-pP             one step of a phase sweep: own Lanczos with the phase-0 CHOLMOD
                              factor as Woodbury base (its inverse block already cached), started
                              from the eigenvectors of a phase 0.05 lower
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import resource
import statistics
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

REAL = [
    "lapy",
    "arpack+cholmod",
    "lanczos-p1+cholmod",
    "lanczos-p2+cholmod",
    "lanczos-p3+cholmod",
    "lanczos-p4+cholmod",
    "lanczos-p4-ncv104+cholmod",
    "lanczos-p4-ncv152+cholmod",
    "lanczos-p8+cholmod",
]
COMPLEX = [
    "arpack+superlu",
    "arpack2n+cholmod",
    "lanczos-p2+superlu",
    "lanczos-p2+embedded",
    "lanczos-p1+lowrank",
    "lanczos-p2+lowrank",
    "lanczos-p2-ncv102+lowrank",
    "lanczos-p3+lowrank",
    "lanczos-p4+lowrank",
    "sweep-p2",
]
REFERENCE = {"real": "arpack+cholmod", "complex": "arpack+superlu"}
BETA = 1.5707963267948966


def _torus(n_target: int):
    from solver import shapes
    from solver.cuts import Cut
    from solver.discretize import BundleOperator
    from solver.mesh import SurfaceMesh

    R, r = 1.0, 0.4
    nv = max(8, round((n_target * r / R) ** 0.5))
    nu = max(8, round(n_target / nv))
    v, f = shapes.torus(R=R, r=r, nu=nu, nv=nv)
    mesh = SurfaceMesh(v, f)
    op = BundleOperator(mesh, [Cut(tuple(range(nv)), closed=True)])
    return v, f, op


def _parse(name: str) -> tuple[int, int | None]:
    p = int(name.split("-p")[1].split("+")[0].split("-")[0]) if "-p" in name else 1
    ncv = int(name.split("ncv")[1].split("+")[0]) if "ncv" in name else None
    return p, ncv


def _child(name: str, n_target: int, k: int, out) -> None:
    import numpy as np
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    from solver import eigen
    from solver.eigen.factor import _EmbeddedFactor

    v, f, op = _torus(n_target)
    complex_ = name in COMPLEX
    A, B = op.matrices([BETA if complex_ else 0.0])
    sigma = eigen.default_shift(A, B)
    M = (A - sigma * B).tocsr()
    extra = {}
    if name == "lapy":
        from lapy import Solver, TriaMesh

        solver = Solver(TriaMesh(v, f))
    if name.startswith("sweep"):
        A0, B0 = op.matrices([0.0])
        base = eigen.factorize((A0 - sigma * B0).tocsr())
        Ap, Bp = op.matrices([BETA - 0.05])
        eigen.factorize((Ap - sigma * Bp).tocsr(), base=base)  # fills the inverse-block cache
        prev = eigen.shift_invert_eigsh(Ap, Bp, k, sigma=sigma)
    base_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0, c0 = time.perf_counter(), time.process_time()
    if name == "lapy":
        vals, _ = solver.eigs(k=k)
    elif name.startswith("arpack"):
        if name == "arpack+cholmod":
            F = eigen.factorize(M, backend="cholmod")
            Aop, Bop, kk, dt = A, B, k, float
        elif name == "arpack+superlu":
            F = eigen.factorize(M, backend="superlu")
            Aop, Bop, kk, dt = A, B, k, complex
        else:  # real 2n embedding of the whole pencil

            def embed(X):
                R, K = sp.csr_matrix(X.real), sp.csr_matrix(X.imag)
                return sp.bmat([[R, -K], [K, R]], format="csr")

            Aop, Bop, kk, dt = embed(A), embed(B), 2 * k, float
            F = eigen.factorize(embed(M), backend="cholmod")
        nsol = [0]

        def opinv(x):
            nsol[0] += 1
            return F.solve(x)

        n = Aop.shape[0]
        OP = spla.LinearOperator((n, n), matvec=opinv, dtype=dt)
        v0 = np.random.default_rng(0).uniform(-1, 1, n).astype(dt)
        w = spla.eigsh(Aop, kk, Bop, sigma=sigma, OPinv=OP, v0=v0, tol=1e-10)[0]
        vals = np.sort(w)[::2] if kk == 2 * k else np.sort(w)
        extra["solves"] = nsol[0]
    else:
        p, ncv = _parse(name)
        if name.startswith("sweep"):
            F = eigen.factorize(M, base=base)
            res = eigen.shift_invert_eigsh(
                A, B, k, sigma=sigma, factor=F, block_size=p, ncv=ncv, v0=prev.vectors
            )
        else:
            backend = {
                "cholmod": "cholmod",
                "superlu": "superlu",
                "lowrank": "cholmod",
                "embedded": "cholmod",
            }[name.split("+")[1]]
            if name.endswith("embedded"):
                F = _EmbeddedFactor(M)
            else:
                F = eigen.factorize(M, backend=backend)
            res = eigen.shift_invert_eigsh(A, B, k, sigma=sigma, factor=F, block_size=p, ncv=ncv)
        vals = res.values
        extra["solves"] = res.n_solves
        extra["backend"] = F.backend
        extra["maxres"] = float(res.residuals.max())
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    peak = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base_rss) / 1024.0
    out.send((wall, cpu, peak, op.n_free, [float(x) for x in vals], extra))


def measure(name: str, n_target: int, k: int):
    ctx = mp.get_context("spawn")
    a, b = ctx.Pipe(duplex=False)
    p = ctx.Process(target=_child, args=(name, n_target, k, b))
    p.start()
    res = a.recv()
    p.join()
    return res


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--n", type=int, default=40_000)
    ap.add_argument("-k", type=int, default=50)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--only", nargs="+", default=None)
    args = ap.parse_args()
    names = args.only or (REAL + COMPLEX)
    walls: dict[str, list[float]] = {m: [] for m in names}
    cpus: dict[str, list[float]] = {m: [] for m in names}
    peaks: dict[str, list[float]] = {m: [] for m in names}
    vals: dict[str, list[float]] = {}
    extras: dict[str, dict] = {}
    nv = 0
    for _ in range(args.repeat):
        for m in names:
            wall, cpu, peak, nv, lam, extra = measure(m, args.n, args.k)
            walls[m].append(wall)
            cpus[m].append(cpu)
            peaks[m].append(peak)
            vals[m] = lam
            extras[m] = extra
            print(f"  {m:28s} wall {wall:6.2f}  cpu {cpu:6.2f}", file=sys.stderr, flush=True)
    threads = os.environ.get("OPENBLAS_NUM_THREADS", "default")
    print(
        f"n = {nv} vertices, k = {args.k}, median of {args.repeat} runs, fresh process each, "
        f"OPENBLAS_NUM_THREADS={threads}, load average {os.getloadavg()[0]:.1f}"
    )
    head = (
        f"{'option':28s} {'wall s':>7s} {'cpu s':>7s} {'peak MB':>8s} {'solves':>7s} "
        f"{'max res':>8s} {'dev':>8s}  backend"
    )
    print(head)
    print("-" * len(head))
    for m in names:
        kind = "complex" if m in COMPLEX else "real"
        ref = vals.get(REFERENCE[kind])
        dev = float("nan")
        if ref is not None:
            dev = max(
                abs(a - b) / max(abs(b), 1e-300) for a, b in zip(vals[m][1:], ref[1:], strict=True)
            )
        e = extras[m]
        print(
            f"{m:28s} {statistics.median(walls[m]):7.2f} {statistics.median(cpus[m]):7.2f} "
            f"{max(peaks[m]):8.0f} {e.get('solves', ''):>7} "
            f"{e.get('maxres', float('nan')):8.1e} {dev:8.1e}  {e.get('backend', '')}"
        )


if __name__ == "__main__":
    main()
