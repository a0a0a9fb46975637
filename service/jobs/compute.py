"""The one place where the service calls the solver: mesh -> descriptors, or a coded error.

Every path that computes a descriptor (the job workers, batch indexing, ``POST /v1/search``,
``phasedna query``) calls :func:`compute`, usually inside a :class:`service.jobs.child.ChildProcess`:
mesh bytes (parsed and checked as an upload is) or an already parsed mesh in, a
:class:`Computed` or a :class:`ComputeError` out, never an exception. The error's code comes from
the one table of :mod:`service.error_codes` by :func:`service.jobs.outcome.classify`, so the same
bad mesh has the same code everywhere.

:func:`prepare` is the parsing half alone (with optional decimation, for batch indexing);
configuration JSON from the settings or the database is turned back into a ``DescriptorConfig``
by :func:`service.settings.load_config`.

>>> cfg = DescriptorConfig()
>>> compute(b"not a mesh", cfg).code
'unsupported_format'
"""

from __future__ import annotations

import time

from service.ingest import Mesh, ParsedMesh, check_computable, mesh_kind, upload_topology
from service.jobs.outcome import Computed, ComputeError, classify
from service.settings import load_config
from solver import Descriptor, DescriptorConfig, describe
from solver.mesh import SurfaceMesh
from solver.profiling import stage

__all__ = [
    "ComputeError",
    "Computed",
    "Descriptor",
    "DescriptorConfig",
    "compute",
    "describe_mesh",
    "prepare",
]


def describe_mesh(mesh: Mesh, config: DescriptorConfig) -> Descriptor:
    """Compute the descriptor of ``mesh`` under ``config`` (raises on failure; :func:`compute`
    is the coded, never-raising form).

    Parameters
    ----------
    mesh : solver.mesh.SurfaceMesh or solver.solid.TetMesh
        A validated surface, or a tetrahedral solid (phases across the generators of
        H_2(M, dM), :func:`solver.solid_descriptors.describe_solid`).
    config : DescriptorConfig

    Returns
    -------
    Descriptor
        ``.kinds``, ``.vector(kind)`` (float32, fixed length per config and kind),
        ``.spectrum_json()``, ``.to_bytes()``.
    """
    from solver.solid import TetMesh

    if isinstance(mesh, TetMesh):
        from solver.solid_descriptors import describe_solid

        return describe_solid(mesh, config)
    return describe(mesh, config)


def prepare(
    data: bytes,
    name: str | None = None,
    *,
    max_vertices: int | None = None,
    max_faces: int | None = None,
    decimate_to: int | None = None,
    repair: str = "on",
) -> ParsedMesh[Mesh] | ComputeError:
    """Parse upload bytes as an upload is parsed (surface or solid, same caps and checks, the
    ``repair`` mode of ``Settings.repair``) and decimate a surface with more than
    ``decimate_to`` faces (refused when that would change the topology:
    ``decimation_changes_topology``)."""
    try:
        from service.ingest import parse_upload

        loaded = parse_upload(
            data, name, max_vertices=max_vertices, max_faces=max_faces, repair=repair
        )
        surface = loaded.mesh
        if not isinstance(surface, SurfaceMesh) or decimate_to is None:
            return loaded
        if surface.n_faces <= decimate_to:
            return loaded
        from service.batch.decimate import decimate
        from service.ingest.loader import mesh_to_bytes

        mesh = decimate(surface, decimate_to)
        out = mesh_to_bytes(mesh.vertices, mesh.faces, "ply", binary=True)
        return ParsedMesh(
            mesh, "surface", "ply", loaded.repairs, data=out, decimated_from=int(surface.n_faces)
        )
    except Exception as exc:  # every failure is a coded answer
        return classify(exc)


def compute(
    mesh: bytes | ParsedMesh[Mesh] | Mesh,
    config: DescriptorConfig | str | None = None,
    *,
    name: str | None = None,
    max_vertices: int | None = None,
    max_faces: int | None = None,
) -> Computed | ComputeError:
    """Describe one mesh; never raises.

    Parameters
    ----------
    mesh : bytes, ParsedMesh, SurfaceMesh or TetMesh
        Upload bytes (parsed by :func:`prepare` with ``name`` and the caps ``max_vertices``,
        ``max_faces``) or a parsed mesh.
    config : DescriptorConfig, its JSON, or None (the default config)

    Returns
    -------
    Computed or ComputeError
        The checks of an upload first (:func:`service.ingest.check_computable`), then a solver failure is
        ``compute_failed``, ``MemoryError`` ``out_of_memory``.
    """
    start = time.perf_counter()
    try:
        if isinstance(mesh, bytes | bytearray | memoryview):
            prepared = prepare(bytes(mesh), name, max_vertices=max_vertices, max_faces=max_faces)
            if isinstance(prepared, ComputeError):
                return prepared
        elif isinstance(mesh, ParsedMesh):
            prepared = mesh
        else:
            prepared = ParsedMesh(mesh, mesh_kind(mesh), "")
        cfg = config if isinstance(config, DescriptorConfig) else load_config(config)
        with stage("checks"):
            check_computable(prepared.mesh, cfg)
        import numpy as np

        d = describe_mesh(prepared.mesh, cfg)
        bad = [str(k) for k in d.kinds if not np.all(np.isfinite(d.vector(k)))]
        if bad:
            return ComputeError(
                "compute_failed", f"the descriptor has non-finite values (kinds {', '.join(bad)})"
            )
        return Computed(
            descriptor=d,
            topology=upload_topology(prepared),
            format=prepared.format or None,
            data=prepared.data,
            decimated_from=prepared.decimated_from,
            seconds=time.perf_counter() - start,
        )
    except Exception as exc:  # every failure is a coded answer, never a dead caller
        return classify(exc)
