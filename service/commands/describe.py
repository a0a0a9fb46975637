"""``phasedna describe MESH [--json] [--profile]``: topology and descriptor summary of one file, no
database; ``--profile`` adds the wall time of every stage (:mod:`solver.profiling`)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from service.commands import (
    CliError,
    accepted_formats,
    add_command,
    load_mesh_file,
    repairs_line,
    topology_line,
)

#: Values of each descriptor vector printed without ``--json``.
PREVIEW_VALUES = 6


def register(subparsers: Any) -> None:
    parser = add_command(
        subparsers,
        "describe",
        run,
        "topology and descriptors of one mesh file (no database)",
        "Parse a mesh file, print its topology and compute its descriptors with the "
        "configured DescriptorConfig (PHASEDNA_DESCRIPTOR_CONFIG or the default).",
    )
    parser.add_argument("mesh", metavar="MESH", help=f"mesh file: {accepted_formats()}")
    parser.add_argument(
        "--json", action="store_true", help="print one JSON object with the full descriptor vectors"
    )
    parser.add_argument(
        "--profile",
        action="store_true",
        help="also print the wall time of each stage (parse, checks, homology, cuts, operator "
        "assembly, factorisations, eigensolves, grid, harmonic Gram, twists, HKS, packing)",
    )


def describe_file(path: str, profile: Any = None) -> dict[str, Any]:
    """Topology, config and descriptor vectors of the mesh file at ``path`` (JSON types).

    ``profile``: a :class:`solver.profiling.Profile` being collected (stages "parse", "checks"
    and those of :func:`solver.describe` are recorded into it)."""
    from service.ingest import mesh_topology
    from service.settings import Settings, load_config
    from solver.profiling import stage

    settings = Settings(workers=0)
    with stage("parse"):
        loaded = load_mesh_file(
            path,
            max_vertices=settings.max_vertices,
            max_faces=settings.max_faces,
            repair=settings.repair,
        )
    config = load_config(settings)
    result = _computed(settings, loaded, config, path, in_process=profile is not None)
    descriptor = result.descriptor
    return {
        "file": path,
        "format": loaded.format,
        "kind": loaded.kind,
        "topology": mesh_topology(loaded),
        "repairs": dict(loaded.repairs or {}),
        "config": {"version": str(config.version), "config_hash": str(config.config_hash)},
        "descriptors": {
            kind: [float(x) for x in descriptor.vector(kind)] for kind in descriptor.kinds
        },
    }


def _computed(settings: Any, loaded: Any, config: Any, path: str, *, in_process: bool) -> Any:
    """The ``Computed`` descriptor of the parsed mesh, as every path computes it: in a computing
    child process under the one timeout policy, its failure a :class:`CliError` with the code
    every path gives it (:func:`service.commands.query.describe_in_child`); ``in_process``
    (``--profile``, whose stages are timed here) computes in this process."""
    from service.commands.query import describe_in_child
    from service.jobs.outcome import ComputeError, compute_with

    if not in_process:
        return describe_in_child(path, loaded.mesh, config, settings)
    result = compute_with(settings.compute_module, loaded.mesh, config.to_json(), path)
    if isinstance(result, ComputeError):
        raise CliError(f"{path}: {result.code}: {result.message}")
    return result


def _profiled(path: str) -> tuple[dict[str, Any], Any]:
    from solver.profiling import profiling

    with profiling() as prof:
        result = describe_file(path, prof)
    return result, prof


def run(args: argparse.Namespace) -> int:
    prof = None
    if args.profile:
        result, prof = _profiled(args.mesh)
        result["profile"] = {
            "total_seconds": prof.total,
            "stages": [
                {
                    "stage": "/".join(r.path),
                    "calls": r.calls,
                    "seconds": r.seconds,
                    "self_seconds": r.self_seconds,
                }
                for r in prof.rows()
            ],
        }
    else:
        result = describe_file(args.mesh)
    if args.json:
        json.dump(result, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    solid = " solid" if result["kind"] == "solid" else ""
    print(f"{result['file']}: {result['format']}{solid}, {topology_line(result['topology'])}")
    print(f"repairs: {repairs_line(result['repairs'])}")
    cfg = result["config"]
    print(f"descriptor config {cfg['config_hash'][:12]} (version {cfg['version']})")
    for kind, values in result["descriptors"].items():
        head = ", ".join(f"{v:.5g}" for v in values[:PREVIEW_VALUES])
        more = ", ..." if len(values) > PREVIEW_VALUES else ""
        print(f"  {kind:<14} {len(values):4d} values  [{head}{more}]")
    if prof is not None:
        print("stages (wall clock):")
        print(prof.table())
    return 0
