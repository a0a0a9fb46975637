"""The one place where the service calls the solver: mesh -> descriptors, or a coded error.

Every path that computes a descriptor (the job workers, batch indexing, ``POST /v1/search``,
``phasedna query``) calls :func:`compute`, usually inside a :class:`service.jobs.child.ChildProcess`:
mesh bytes (parsed and checked as an upload is) or an already parsed mesh in, a
:class:`Computed` or a :class:`ComputeError` out, never an exception. The error's code comes from
the one table of :mod:`service.error_codes` by :func:`service.jobs.outcome.classify`, so the same
bad mesh has the same code everywhere.

:func:`prepare` is the parsing half alone (with optional decimation, for batch indexing);
configuration JSON from the settings or the database is turned back into a ``DescriptorConfig``
by :func:`load_config`.

>>> cfg = load_config(None)
>>> load_config(cfg.to_json()).config_hash == cfg.config_hash
True
>>> compute(b"not a mesh", cfg).code
'unsupported_format'
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from service.jobs.outcome import ComputeError, classify
from solver import Descriptor, DescriptorConfig, describe
from solver.profiling import stage

__all__ = [
    "ComputeError",
    "Computed",
    "Descriptor",
    "DescriptorConfig",
    "Prepared",
    "check_computable",
    "compute",
    "describe_mesh",
    "load_config",
    "prepare",
]


def load_config(config_json: str | None = None) -> DescriptorConfig:
    """The descriptor configuration from its JSON, or the documented default when None."""
    if config_json is None:
        return DescriptorConfig()
    return DescriptorConfig.from_json(config_json)


def describe_mesh(mesh: Any, config: DescriptorConfig) -> Descriptor:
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


@dataclass(frozen=True)
class Prepared:
    """A parsed (and possibly decimated) mesh, ready to describe.

    ``kind`` is ``"surface"`` or ``"solid"``; ``data`` is the bytes to store when they differ
    from the input (a decimated surface, binary PLY), else None; ``decimated_from`` the face
    count before decimation; ``repairs`` the loader's record (None: a mesh not parsed here).
    """

    mesh: Any
    kind: str
    format: str
    data: bytes | None = None
    decimated_from: int | None = None
    repairs: dict[str, int] | None = None

    def topology(self) -> dict[str, Any]:
        """The topology stored with the mesh (surface: ``SurfaceMesh.topology()``), with the
        loader's ``repairs`` when it is known."""
        if self.kind == "solid":
            from service.ingest.solid import solid_topology

            out = dict(solid_topology(self.mesh))
        else:
            out = dict(self.mesh.topology())
        if self.repairs is not None:
            out["repairs"] = dict(self.repairs)
        return out


@dataclass(frozen=True)
class Computed:
    """A described mesh: its ``descriptor``, the stored ``topology``, and what
    :class:`Prepared` says about the bytes (``format``, ``data``, ``decimated_from``);
    ``seconds`` of wall-clock time."""

    descriptor: Descriptor
    topology: dict[str, Any]
    format: str | None = None
    data: bytes | None = None
    decimated_from: int | None = None
    seconds: float = 0.0

    @property
    def vectors(self) -> dict[str, Any]:
        """Kind -> float32 vector (fixed length per config and kind)."""
        import numpy as np

        d = self.descriptor
        return {str(k): np.asarray(d.vector(k), dtype=np.float32) for k in d.kinds}

    @property
    def spectrum(self) -> dict[str, Any]:
        """The grid spectra as stored (``Descriptor.spectrum_json()``)."""
        return dict(self.descriptor.spectrum_json())


def check_computable(mesh: Any, config: DescriptorConfig) -> None:
    """Raise the loader's coded error unless :func:`compute` can describe the parsed ``mesh``:
    a surface whose area overflows (coordinates too large) is ``invalid_mesh``, one with too
    few free nodes for ``config`` ``too_few_nodes``. The upload, the search and :func:`compute`
    itself all check through here."""
    import numpy as np

    from service.ingest.feasibility import check_describable
    from service.ingest.loader import MeshLoadError
    from solver.solid import TetMesh

    if isinstance(mesh, TetMesh):
        check_describable(mesh, config)
        return

    area = float(mesh.area)
    if not np.isfinite(area):
        largest = float(np.max(np.abs(mesh.vertices)))
        raise MeshLoadError(
            "invalid_mesh",
            f"the surface area overflows ({area}): coordinates up to {largest:.3g} are too "
            "large to compute with; rescale the mesh",
        )
    check_describable(mesh, config)


def prepare(
    data: bytes,
    name: str | None = None,
    *,
    max_vertices: int | None = None,
    max_faces: int | None = None,
    decimate_to: int | None = None,
    repair: str = "on",
) -> Prepared | ComputeError:
    """Parse upload bytes as an upload is parsed (surface or solid, same caps and checks, the
    ``repair`` mode of ``Settings.repair``) and decimate a surface with more than
    ``decimate_to`` faces (refused when that would change the topology:
    ``decimation_changes_topology``)."""
    try:
        from service.ingest import parse_upload

        loaded = parse_upload(
            data, name, max_vertices=max_vertices, max_faces=max_faces, repair=repair
        )
        repairs = dict(loaded.repairs)
        if loaded.kind != "surface" or decimate_to is None or loaded.mesh.n_faces <= decimate_to:
            return Prepared(loaded.mesh, loaded.kind, loaded.format, repairs=repairs)
        from service.batch.decimate import decimate
        from service.ingest.loader import mesh_to_bytes

        before = int(loaded.mesh.n_faces)
        mesh = decimate(loaded.mesh, decimate_to)
        out = mesh_to_bytes(mesh.vertices, mesh.faces, "ply", binary=True)
        return Prepared(mesh, "surface", "ply", data=out, decimated_from=before, repairs=repairs)
    except Exception as exc:  # every failure is a coded answer
        return classify(exc)


def compute(
    mesh: bytes | Prepared | Any,
    config: DescriptorConfig | str | None = None,
    *,
    name: str | None = None,
    max_vertices: int | None = None,
    max_faces: int | None = None,
) -> Computed | ComputeError:
    """Describe one mesh; never raises.

    Parameters
    ----------
    mesh : bytes, Prepared, SurfaceMesh or TetMesh
        Upload bytes (parsed by :func:`prepare` with ``name`` and the caps ``max_vertices``,
        ``max_faces``) or a parsed mesh.
    config : DescriptorConfig, its JSON, or None (the default config)

    Returns
    -------
    Computed or ComputeError
        The checks of an upload first (:func:`check_computable`), then a solver failure is
        ``compute_failed``, ``MemoryError`` ``out_of_memory``.
    """
    start = time.perf_counter()
    try:
        if isinstance(mesh, bytes | bytearray | memoryview):
            prepared = prepare(bytes(mesh), name, max_vertices=max_vertices, max_faces=max_faces)
            if isinstance(prepared, ComputeError):
                return prepared
        elif isinstance(mesh, Prepared):
            prepared = mesh
        else:
            from solver.solid import TetMesh

            kind = "solid" if isinstance(mesh, TetMesh) else "surface"
            prepared = Prepared(mesh, kind, "")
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
            topology=prepared.topology(),
            format=prepared.format or None,
            data=prepared.data,
            decimated_from=prepared.decimated_from,
            seconds=time.perf_counter() - start,
        )
    except Exception as exc:  # every failure is a coded answer, never a dead caller
        return classify(exc)
