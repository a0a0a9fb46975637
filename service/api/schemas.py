"""Pydantic models of every HTTP response body (the ``components.schemas`` of openapi.yaml).

Models are plain data: routes build them from :mod:`service.store.storage` records. Field names follow the
solver's vocabulary (``n_vertices``, ``genus``, ``n_boundaries`` ...) so that the HTTP answer, the
CLI's ``--json`` output and ``Descriptor.topology`` read the same.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from service import limits

#: A collection name (:data:`service.limits.COLLECTION_RULE`), as the store checks it.
COLLECTION_PATTERN = limits.COLLECTION_PATTERN
DEFAULT_COLLECTION = "default"

JobStatus = Literal["queued", "running", "done", "failed"]


class DescriptorKind(StrEnum):
    """Descriptor vectors stored per mesh.

    ``shapedna``: first eigenvalues of the ordinary Laplace-Beltrami operator (phase 0), scale
    normalised; ``ext_shapedna``: the same over the whole phase grid; ``hks`` / ``ext_hks``: global
    heat-kernel-signature features at phase 0 / over the grid; ``canon_shapedna`` /
    ``canon_hks``: plain Shape-DNA / HKS with the handle conductances and the
    spectra twisted across the cheapest handles at fixed weights, functions of the shape alone
    (no choice of homology generators enters); ``blocks`` (the default): plain Shape-DNA, HKS,
    conductances, twisted spectra and the handle count, searched under the collection's
    calibration (each block divided by its mean pairwise distance over the collection;
    bench/README.md, "Retrieval").
    """

    shapedna = "shapedna"
    ext_shapedna = "ext_shapedna"
    hks = "hks"
    ext_hks = "ext_hks"
    canon_shapedna = "canon_shapedna"
    canon_hks = "canon_hks"
    blocks = "blocks"


#: The calibrated kind (bench/README.md, "Retrieval"): every block of plain Shape-DNA, HKS and the
#: handles at equal weight in units measured on the collection itself.
DEFAULT_KIND = DescriptorKind.blocks


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ValidationIssue(_Model):
    """One invalid field of a request."""

    loc: list[str | int] = Field(description="Where: e.g. ['query', 'k'] or ['body', 'file'].")
    msg: str = Field(description="What is wrong with it.")
    type: str = Field(description="Machine-readable kind of the problem, e.g. 'greater_than'.")


class Problem(_Model):
    """An error (RFC 9457 problem details) with a stable machine-readable ``code``."""

    type: str = Field("about:blank", description="Problem type URI; 'about:blank' for all.")
    title: str = Field(description="HTTP status phrase.")
    status: int = Field(description="HTTP status code, repeated.")
    code: str = Field(
        description="Stable code clients branch on: unsupported_format, too_large, invalid_mesh, "
        "non_manifold, degenerate_faces, empty_mesh, not_found, not_ready, unauthorized, "
        "invalid_request, unsupported_media_type, method_not_allowed, bad_request, "
        "compute_failed, unknown_kind, dimension_mismatch, compute_timeout, busy, unavailable, "
        "too_many_uploads, too_many_renders, shutting_down, request_timeout, "
        "too_many_connections, internal_error (mesh loading may add more specific invalid-mesh "
        "codes)."
    )
    detail: str = Field(description="Human-readable explanation with the offending value.")
    instance: str | None = Field(None, description="Request path that produced the error.")
    errors: list[ValidationIssue] = Field(
        default_factory=list, description="Invalid fields (invalid_request only)."
    )


class Topology(_Model):
    """Topology and size of a validated surface mesh."""

    n_vertices: int = Field(ge=0)
    n_faces: int = Field(ge=0)
    genus: int = Field(ge=0, description="Sum of the genera of the connected components.")
    n_boundaries: int = Field(ge=0, description="Number of boundary loops.")
    n_components: int = Field(ge=0)
    euler_characteristic: int
    area: float = Field(ge=0, description="Surface area in squared mesh units.")


class MeshOut(_Model):
    """A stored mesh and the state of its descriptor computation."""

    id: str = Field(description="Mesh id (32 hex digits).")
    name: str
    label: str | None
    collection: str
    sha256: str = Field(description="SHA-256 of the uploaded bytes (hex).")
    format: str = Field(
        description="Sniffed file format: obj, ply, stl or off; medit, gmsh or "
        "vtk for a tetrahedral solid."
    )
    size_bytes: int = Field(ge=0)
    created_at: str = Field(description="ISO 8601 timestamp (UTC).")
    status: JobStatus = Field(description="State of the descriptor computation.")
    topology: Topology
    job_id: str | None = Field(description="Id of the job computing the descriptors.")
    repairs: dict[str, int] = Field(
        default_factory=dict,
        description="What the loader repaired in the file's mesh, name -> count "
        "(merged_vertices, unreferenced_vertices, repeated_vertex_faces, duplicate_faces, "
        "opposite_face_pairs, split_vertices, flipped_faces, zero_area_faces, small_components); "
        "empty when the mesh is used as stored.",
    )


class UploadOut(_Model):
    """Answer to an upload: the mesh record and the job computing its descriptors."""

    mesh: MeshOut
    job_id: str | None
    created: bool = Field(
        description="False when the same bytes were already stored in this collection."
    )


class MeshListOut(_Model):
    """One page of meshes, newest first."""

    items: list[MeshOut]
    total: int = Field(ge=0, description="Number of meshes matching the filters.")
    offset: int = Field(ge=0)
    limit: int = Field(ge=1)


class CollectionOut(_Model):
    """A collection that holds meshes."""

    name: str
    n_meshes: int = Field(ge=1, description="Number of meshes in it.")


class CollectionListOut(_Model):
    """Every collection that holds meshes, by name."""

    collections: list[CollectionOut]
    total: int = Field(ge=0, description="Number of meshes over all collections.")


class JobOut(_Model):
    """A descriptor-computation job."""

    id: str
    mesh_id: str
    status: JobStatus
    attempts: int = Field(ge=0)
    error_code: str | None = Field(description="Set when status is 'failed'.")
    error_message: str | None = Field(description="Set when status is 'failed'.")
    created_at: str
    updated_at: str


class DescriptorBlock(_Model):
    """One named slice of a descriptor vector (``solver.blocks``)."""

    name: str = Field(description="Block name; the same name is the same quantity in every kind.")
    start: int = Field(ge=0, description="First index of the block in the vector.")
    stop: int = Field(ge=0, description="One past its last index.")
    meaning: str = Field(description="What the entries are.")
    calibrated: bool = Field(description="Whether the collection's calibration scales it.")


class DescriptorOut(_Model):
    """A stored descriptor vector, as computed (the raw vector: a calibrated kind is searched
    after the collection's calibration scales each block, ``GET
    /v1/collections/{name}/calibration``)."""

    mesh_id: str
    kind: DescriptorKind
    config_hash: str = Field(description="Hash of the DescriptorConfig that produced it.")
    length: int = Field(ge=0)
    vector: list[float]
    blocks: list[DescriptorBlock] = Field(
        default_factory=list, description="The named blocks the vector is made of, in order."
    )


class BlockScaleOut(_Model):
    """The scale of one block in a calibration."""

    name: str
    start: int = Field(ge=0)
    stop: int = Field(ge=0)
    scale: float = Field(description="Multiplier of the block's entries in the searched metric.")
    mean_distance: float = Field(
        description="Mean pairwise distance of the block over the collection (raw units)."
    )
    floor: float = Field(description="Smallest unit the block is measured in (raw units).")


class CalibrationOut(_Model):
    """The calibrated metric of one descriptor kind in a collection."""

    collection: str
    kind: DescriptorKind
    config_hash: str
    version: int = Field(ge=0, description="Grows with every recomputation; 0: the default.")
    n_meshes: int = Field(ge=0, description="Meshes it was measured on.")
    frozen: bool = Field(description="Frozen: recomputed only by `phasedna calibrate`.")
    method: str
    blocks: list[BlockScaleOut]


class CalibrationsOut(_Model):
    """The calibration of every calibrated kind of a collection."""

    collection: str
    min_meshes: int = Field(description="Below this many meshes the default (scale 1) is used.")
    freeze_meshes: int = Field(description="From this many meshes on a calibration is frozen.")
    calibrations: list[CalibrationOut]


class SpectrumFamily(BaseModel):
    """The rows of the phase grid where generator ``generator`` is swept, the others at 0."""

    model_config = ConfigDict(extra="allow")

    generator: int = Field(ge=0)
    rows: list[int] = Field(description="Row indices into 'phases' and 'eigenvalues'.")
    betas: list[float] = Field(description="Phase of the swept generator at each row, radians.")


class SpectrumOut(_Model):
    """Eigenvalues over the phase grid of a stored mesh."""

    mesh_id: str
    phases: list[list[float]] = Field(description="(S, G) phases per grid row, radians.")
    eigenvalues: list[list[float]] = Field(description="(S, k) eigenvalues per grid row.")
    families: list[SpectrumFamily]
    error_bounds: list[list[float]] = Field(
        default_factory=list,
        description="(S, k) certified relative error bound of each eigenvalue.",
    )
    max_error_bound: float | None = Field(
        default=None, description="The largest of error_bounds (None for old records)."
    )
    solve_paths: list[str] = Field(
        default_factory=list,
        description="Per grid row, how it was solved: 'reduced' (certified in the reduced "
        "basis) or the eigensolver steps of its full solve, e.g. 'lanczos' or "
        "'lanczos>cold-start' ('>kept': pairs kept at their achieved residuals).",
    )


class NeighborOut(_Model):
    """A mesh found near a query."""

    id: str
    name: str | None
    label: str | None
    distance: float = Field(ge=0, description="Euclidean distance of the descriptor vectors.")


class NeighborsOut(_Model):
    """Nearest meshes of a stored mesh in its collection, ascending distance, itself excluded."""

    mesh_id: str
    kind: DescriptorKind
    k: int
    collection: str
    neighbors: list[NeighborOut]


class SearchOut(_Model):
    """Nearest stored meshes of an uploaded query mesh (the query is not stored)."""

    kind: DescriptorKind
    k: int
    collection: str
    config_hash: str
    topology: Topology
    neighbors: list[NeighborOut]


class ConfigOut(_Model):
    """The descriptor configuration the service computes with."""

    version: str = Field(description="Descriptor config version.")
    config_hash: str
    config: dict[str, Any] = Field(description="The DescriptorConfig as JSON.")
    kinds: list[DescriptorKind]
    default_kind: DescriptorKind = Field(
        description="The kind the routes use when none is given (listed first by the page)."
    )


class HealthOut(_Model):
    """Liveness: the database reads and writes; the workers and the queue."""

    status: Literal["ok", "degraded"] = Field(
        description="'ok', or 'degraded' when fewer workers than configured are alive (uploads "
        "are still accepted and queued)."
    )
    version: str = Field(description="phasedna package version.")
    database_writable: bool = Field(
        default=True, description="The database took a (rolled back) write just now."
    )
    workers_expected: int = Field(
        default=0, ge=0, description="Worker processes this server runs (0: workers run apart)."
    )
    workers_alive: int | None = Field(
        default=None, ge=0, description="Worker processes alive now (null: none run here)."
    )
    queued: int = Field(default=0, ge=0, description="Jobs waiting for a worker.")
    running: int = Field(default=0, ge=0, description="Jobs being computed.")
    process: int | None = Field(
        default=None,
        description="Process id of the HTTP process that answered (one of several with "
        "`phasedna serve --processes N`).",
    )
