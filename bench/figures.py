"""Pictures for the README from a real mesh: the spectrum against phase per generator
(paper Fig. 7 style) and a complex eigenfunction (phase as a cyclic colour, modulus as iso-lines,
isolated zeros marked; paper Figs. 5 and 9).

    .venv/bin/python bench/figures.py [--mesh ../shared/data/submesh/kitten_main_component.off]

Writes bench/figures/spectrum.png and bench/figures/eigenfunction.png. Skips (exit 0) when the
mesh is not there.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent
DEFAULT = ROOT.parent.parent / "shared" / "data" / "submesh" / "kitten_main_component.off"


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--mesh", type=pathlib.Path, default=DEFAULT)
    ap.add_argument("--out", type=pathlib.Path, default=ROOT / "figures")
    ap.add_argument("-k", type=int, default=8)
    ap.add_argument("--view", type=float, nargs=2, default=(10.0, 100.0), metavar=("ELEV", "AZIM"))
    args = ap.parse_args()
    if not args.mesh.exists():
        print(f"{args.mesh} not found; nothing to draw")
        return 0

    import solver
    from service.ingest.loader import parse_mesh
    from service.retrieval import plots

    mesh = parse_mesh(args.mesh.read_bytes(), args.mesh.name).mesh
    cuts = solver.homology_basis(mesh)
    plan = solver.PhasePlan("families", steps=17, generators=len(cuts))
    grid = solver.phase_grid(mesh, args.k, cuts, plan)
    d_json = {
        "phases": grid.phases.tolist(),
        "eigenvalues": grid.eigenvalues.tolist(),
        "families": [
            {"generator": f.generator, "rows": f.rows, "betas": f.betas} for f in grid.families
        ],
        "topology": mesh.topology(),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "spectrum.png").write_bytes(plots.spectrum_png(d_json))

    phases = np.zeros(len(cuts))
    phases[0] = np.pi / 4
    s = solver.spectrum(mesh, 3, cuts=cuts, phases=phases, vectors=True)
    f = s.eigenvectors[:, 2]
    z = solver.isolated_zeros(mesh, f, cuts=cuts, phases=phases)
    fig_png = plots.eigenfunction_png(
        mesh.vertices,
        mesh.faces,
        f,
        zeros=z.points,
        view=tuple(args.view),
        title=f"eigenfunction 3, phase π/4: "
        f"{z.n_zeros} zeros, indices {sorted(z.indices.tolist())}",
    )
    (args.out / "eigenfunction.png").write_bytes(fig_png)
    print(f"wrote {args.out / 'spectrum.png'} and {args.out / 'eigenfunction.png'}")
    print(f"{mesh}; generators: {[round(c.length(mesh), 3) for c in cuts]}")
    print(
        f"grid: {grid.n_points} points, {int(grid.full_solve.sum())} full solves, "
        f"max certified bound {grid.error_bounds.max():.1e}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
