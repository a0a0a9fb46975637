"""What the store hands out and what it refuses: its records, its error and its argument checks.

A :class:`MeshRecord` and a :class:`JobRecord` are plain frozen copies of rows (no session
behind them); a :class:`Neighbor` is one search hit. Every argument a caller can get wrong is
checked here and refused as a :class:`StorageError` with a stable ``code`` and an HTTP
``status``: ``not_found`` (404), ``not_ready`` (409: descriptors not computed yet or the job
failed), ``unknown_kind`` (422), ``dimension_mismatch`` (422), ``invalid_request`` (422).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from service.limits import (
    COLLECTION_RULE,
    MAX_NEIGHBORS,
    MAX_PAGE,
    NAME_MAX_LEN,
    is_valid_collection,
)
from service.store.models import Job, Mesh

__all__ = [
    "FORMATS",
    "JobRecord",
    "MeshRecord",
    "Neighbor",
    "StorageError",
    "TOPOLOGY_KEYS",
    "check_collection",
    "check_k",
    "check_mesh_input",
    "check_page",
    "job_record",
    "mesh_record",
]

#: Formats a stored mesh can have (the surface formats the loader sniffs, and the solid ones).
FORMATS = ("obj", "ply", "stl", "off", "medit", "gmsh", "vtk")
#: The topology columns of a mesh row, in the order records list them (``area`` a float in the
#: mesh's squared length unit, the others integers).
TOPOLOGY_KEYS = (
    "n_vertices", "n_faces", "genus", "n_boundaries", "n_components", "euler_characteristic", "area"
)  # fmt: skip
#: Columns a mesh record copies from its row as they are.
_COPIED = ("id", "name", "label", "collection", "sha256", "format", "status")


class StorageError(Exception):
    """A request the storage cannot serve.

    Attributes
    ----------
    code : str
        Stable machine-readable code (see the module docstring).
    message : str
        What went wrong and what to do.
    status : int
        Suggested HTTP status.
    """

    def __init__(self, code: str, message: str, status: int) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
        self.status = status

    def __repr__(self) -> str:
        return f"StorageError({self.code!r}, {self.message!r}, {self.status})"


@dataclass(frozen=True)
class MeshRecord:
    """A stored mesh (metadata only; the bytes are in :meth:`Storage.get_mesh_bytes`)."""

    id: str
    name: str
    label: str | None
    collection: str
    sha256: str
    format: str
    size_bytes: int
    created_at: str
    status: str
    topology: dict[str, Any]
    job_id: str | None
    #: What the loader repaired (name -> count, :data:`service.ingest.topology_repair.REPAIR_NAMES`).
    repairs: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True)
class JobRecord:
    """A computation job."""

    id: str
    mesh_id: str
    status: str
    attempts: int
    error_code: str | None
    error_message: str | None
    created_at: str
    updated_at: str


@dataclass(frozen=True)
class Neighbor:
    """One search hit: mesh id, name, label and Euclidean distance to the query."""

    id: str
    name: str
    label: str | None
    distance: float


def mesh_record(m: Mesh, job_id: str | None) -> MeshRecord:
    """The record of a mesh row whose latest job is ``job_id``."""
    topology: dict[str, Any] = {k: int(getattr(m, k)) for k in TOPOLOGY_KEYS if k != "area"}
    topology["area"] = float(m.area)
    return MeshRecord(
        **{name: getattr(m, name) for name in _COPIED},
        size_bytes=int(m.size_bytes),
        created_at=m.created_at.isoformat(),
        topology=topology,
        job_id=job_id,
        repairs=json.loads(m.repairs) if m.repairs else {},
    )


def job_record(j: Job) -> JobRecord:
    """The record of a job row."""
    return JobRecord(
        id=j.id,
        mesh_id=j.mesh_id,
        status=j.status,
        attempts=int(j.attempts),
        error_code=j.error_code,
        error_message=j.error_message,
        created_at=j.created_at.isoformat(),
        updated_at=j.updated_at.isoformat(),
    )


def invalid(message: str) -> StorageError:
    """The ``invalid_request`` (422) error saying ``message``."""
    return StorageError("invalid_request", message, 422)


def check_text(what: str, value: Any, limit: int) -> str:
    """``value`` if it is a non-empty printable string of at most ``limit`` characters."""
    if not isinstance(value, str) or not value.strip():
        raise invalid(f"{what} must be a non-empty string")
    if len(value) > limit:
        raise invalid(f"{what} must be at most {limit} characters (got {len(value)})")
    bad = next((i for i, c in enumerate(value) if not c.isprintable()), None)
    if bad is not None:
        raise invalid(
            f"{what} contains the control or non-printable character U+{ord(value[bad]):04X} "
            f"at position {bad}; use printable characters only"
        )
    return value


def check_collection(collection: Any) -> str:
    """Validate a collection name (:data:`service.limits.COLLECTION_RULE`)."""
    if not is_valid_collection(collection):
        raise invalid(f"collection {collection!r} is not valid: use {COLLECTION_RULE}")
    return str(collection)


def check_topology(topology: Any) -> dict[str, Any]:
    """The mesh row's topology columns (and ``repairs`` as JSON text) from a
    ``SurfaceMesh.topology()`` dict, checked."""
    if not isinstance(topology, dict):
        raise invalid("topology must be a dict")
    missing = [k for k in TOPOLOGY_KEYS if k not in topology]
    if missing:
        raise invalid(f"topology lacks {missing}; give SurfaceMesh.topology()")
    out: dict[str, Any] = {k: int(topology[k]) for k in TOPOLOGY_KEYS if k != "area"}
    area = float(topology["area"])
    if not np.isfinite(area) or area <= 0:
        raise invalid(f"topology area {area} must be positive")
    out["area"] = area
    repairs = topology.get("repairs") or {}
    if not isinstance(repairs, dict) or not all(
        isinstance(k, str) and isinstance(n, int) and n >= 0 for k, n in repairs.items()
    ):
        raise invalid(f"topology repairs must map names to counts, got {repairs!r}")
    if "repairs" in topology:
        out["repairs"] = json.dumps(repairs)
    return out


@dataclass(frozen=True)
class NewMesh:
    """The checked arguments describing a new mesh (as :meth:`Storage.add_mesh` takes them)."""

    data: bytes
    format: str
    name: str
    label: str | None
    collection: str
    #: Topology columns of the row (:func:`check_topology`).
    topology: dict[str, Any]


def check_mesh_input(
    data: Any, fmt: Any, name: Any, label: Any, collection: Any, topology: Any
) -> NewMesh:
    """The arguments describing a new mesh, normalised; :class:`StorageError`
    ``invalid_request`` (422) naming the bad argument."""
    if not isinstance(data, (bytes, bytearray, memoryview)) or len(data) == 0:
        raise invalid("mesh data must be non-empty bytes")
    if fmt not in FORMATS:
        raise invalid(f"format {fmt!r} is not one of {FORMATS}")
    return NewMesh(
        data=bytes(data),
        format=str(fmt),
        name=check_text("name", name, NAME_MAX_LEN),
        label=None if label is None else check_text("label", label, NAME_MAX_LEN),
        collection=check_collection(collection),
        topology=check_topology(topology),
    )


def check_page(offset: Any, limit: Any) -> None:
    """Refuse a listing page outside ``offset >= 0``, ``1 <= limit <= MAX_PAGE``."""
    if not isinstance(offset, int) or offset < 0:
        raise invalid(f"offset {offset!r} must be >= 0")
    if not isinstance(limit, int) or not 1 <= limit <= MAX_PAGE:
        raise invalid(f"limit {limit!r} must be between 1 and {MAX_PAGE}")


def check_k(k: Any) -> int:
    """A number of neighbours between 1 and :data:`service.limits.MAX_NEIGHBORS`."""
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k <= MAX_NEIGHBORS:
        raise invalid(f"k={k!r} must be between 1 and {MAX_NEIGHBORS}")
    return int(k)
