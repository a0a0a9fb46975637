"""What ``solver.describe`` costs against LaPy's plain Shape-DNA, stage by stage, on real meshes.

For each mesh: LaPy's 20 Laplace-Beltrami eigenvalues (``Solver(TriaMesh(v, f)).eigs(k=20)``,
its defaults), the phase-0 spectrum of phasedna (``solver.spectrum(mesh, k)``, k = 20 plus one per
component for the zero modes) and ``solver.describe`` with the default config (and, with
``--ext``, with ``ext_kinds=True`` as well), in one process, interleaved, ``--repeat`` times;
medians and their ratio to LaPy. Then the stages of one profiled describe
(:mod:`solver.profiling`): every figure of the table is explained by its rows.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/describe_cost.py [--data ../shared/data]
        [--meshes libigl-tutorial-data/fertility.off ...] [--repeat 3] [--ext] [--no-stages]

The default meshes are the issue's table: kitten (5 components, genus 1), fertility (genus 4),
3holes (genus 3), 9handles (genus 9), bunny, camelhead and lion (genus 0).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

MESHES = (
    "submesh/kitten.obj",
    "libigl-tutorial-data/fertility.off",
    "libigl-tutorial-data/3holes.off",
    "DiscreteGradientExplorer/9handles.off",
    "libigl-tutorial-data/bunny.off",
    "libigl-tutorial-data/camelhead.off",
    "libigl-tutorial-data/lion.off",
)


def _load(path: Path):
    from service.ingest.loader import parse_mesh

    return parse_mesh(path.read_bytes(), path.name).mesh


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    default_data = Path(__file__).resolve().parents[2] / "shared" / "data"
    ap.add_argument("--data", type=Path, default=default_data)
    ap.add_argument("--meshes", nargs="+", default=list(MESHES))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("-k", type=int, default=20)
    ap.add_argument("--ext", action="store_true", help="also time ext_kinds=True")
    ap.add_argument("--no-stages", action="store_true", help="skip the per-stage tables")
    args = ap.parse_args()

    import numpy as np
    from lapy import Solver, TriaMesh

    import solver
    from solver.profiling import profiling

    configs = {"describe": solver.DescriptorConfig(k=args.k)}
    if args.ext:
        configs["describe ext"] = solver.DescriptorConfig(k=args.k, ext_kinds=True)

    def lapy(mesh) -> None:
        Solver(TriaMesh(np.asarray(mesh.vertices), np.asarray(mesh.faces))).eigs(k=args.k)

    def phase0(mesh) -> None:
        solver.spectrum(mesh, args.k + mesh.n_components)

    methods = {"LaPy": lapy, "phase 0": phase0}
    for name, cfg in configs.items():
        methods[name] = lambda mesh, cfg=cfg: solver.describe(mesh, cfg)

    rows, stages = [], []
    for rel in args.meshes:
        mesh = _load(args.data / rel)
        for fn in methods.values():  # warm-up: imports, caches
            fn(mesh)
        times: dict[str, list[float]] = {m: [] for m in methods}
        for _ in range(args.repeat):
            for m, fn in methods.items():
                t0 = time.perf_counter()
                fn(mesh)
                times[m].append(time.perf_counter() - t0)
        med = {m: statistics.median(v) for m, v in times.items()}
        rows.append((rel, mesh, med))
        line = ", ".join(f"{m} {med[m]:.3f} s ({med[m] / med['LaPy']:.2f}x)" for m in methods)
        print(f"{rel}: {line}", flush=True)
        if not args.no_stages:
            with profiling() as prof:
                solver.describe(mesh, configs["describe"])
            stages.append((rel, prof))

    print()
    names = [m for m in methods if m != "LaPy"]
    print("| mesh | vertices | genus | components | LaPy s | " + " | ".join(names) + " |")
    print("|---|---:|---:|---:|---:|" + "---:|" * len(names))
    for rel, mesh, med in rows:
        cells = " | ".join(f"{med[m] / med['LaPy']:.2f}×" for m in names)
        print(
            f"| {Path(rel).name} | {mesh.n_vertices:,} | {mesh.genus} | {mesh.n_components} | "
            f"{med['LaPy']:.2f} | {cells} |"
        )
    for rel, prof in stages:
        print(f"\n{rel}: stages of one describe()\n")
        print(prof.table())


if __name__ == "__main__":
    main()
