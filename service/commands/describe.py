"""``phasedna describe MESH [--json]``: topology and descriptor summary of one file, no database."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from service.commands import CliError, load_mesh_file, topology_line

_PREVIEW = 6


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "describe",
        help="topology and descriptors of one mesh file (no database)",
        description="Parse a mesh file, print its topology and compute its descriptors with the "
        "configured DescriptorConfig (PHASEDNA_DESCRIPTOR_CONFIG or the default).",
    )
    parser.add_argument(
        "mesh",
        metavar="MESH",
        help="mesh file: an OBJ, PLY, STL or OFF surface, or a Medit, Gmsh or legacy VTK solid",
    )
    parser.add_argument(
        "--json", action="store_true", help="print one JSON object with the full descriptor vectors"
    )
    parser.set_defaults(run=run)


def describe_file(path: str) -> dict[str, Any]:
    """Topology, config and descriptor vectors of the mesh file at ``path`` (JSON types)."""
    from service.ingest import upload_topology
    from service.jobs.compute import ComputeError, compute, load_config
    from service.settings import Settings

    settings = Settings(workers=0)
    loaded = load_mesh_file(path, max_vertices=settings.max_vertices, max_faces=settings.max_faces)
    config = load_config(settings.descriptor_config)
    result = compute(loaded.mesh, config)
    if isinstance(result, ComputeError):
        raise CliError(f"{path}: {result.code}: {result.message}")
    descriptor = result.descriptor
    return {
        "file": path,
        "format": loaded.format,
        "topology": upload_topology(loaded),
        "config": {"version": str(config.version), "config_hash": str(config.config_hash)},
        "descriptors": {
            kind: [float(x) for x in descriptor.vector(kind)] for kind in descriptor.kinds
        },
    }


def run(args: argparse.Namespace) -> int:
    result = describe_file(args.mesh)
    if args.json:
        json.dump(result, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    print(f"{result['file']}: {result['format']}, {topology_line(result['topology'])}")
    cfg = result["config"]
    print(f"descriptor config {cfg['config_hash'][:12]} (version {cfg['version']})")
    for kind, values in result["descriptors"].items():
        head = ", ".join(f"{v:.5g}" for v in values[:_PREVIEW])
        more = ", ..." if len(values) > _PREVIEW else ""
        print(f"  {kind:<14} {len(values):4d} values  [{head}{more}]")
    return 0
