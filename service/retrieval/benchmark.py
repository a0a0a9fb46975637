"""Retrieval benchmark of a stored collection: vectors and labels from the database -> PSB metrics.

>>> import numpy as np
>>> pairwise_distances(np.array([[0.0, 0.0], [3.0, 4.0]], dtype=np.float32)).tolist()
[[0.0, 5.0], [5.0, 0.0]]

:func:`load_collection` reads the descriptor vectors of the current configuration (the one the
storage was opened with) and the labels of a collection's meshes; :func:`evaluate` runs the
leave-one-out metrics of :mod:`service.retrieval.metrics` per descriptor kind on Euclidean distances (the
distance the service's nearest-neighbour search uses); :func:`run_benchmark` also writes the report
(:func:`service.retrieval.report.write_report`: report.json, report.md, pr.png). Unlabelled meshes and meshes
lacking a requested kind are left out and counted.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import select

from service.retrieval.metrics import METRIC_NAMES, RetrievalMetrics, retrieval_metrics
from service.retrieval.report import ReportPaths, write_report

__all__ = [
    "BenchmarkError",
    "BenchmarkResult",
    "CollectionVectors",
    "evaluate",
    "format_table",
    "load_collection",
    "pairwise_distances",
    "run_benchmark",
]


class BenchmarkError(ValueError):
    """A collection that cannot be benchmarked (empty, unlabelled, unknown kind)."""


@dataclass(frozen=True)
class CollectionVectors:
    """The labelled meshes of a collection with one descriptor matrix per kind.

    Attributes
    ----------
    collection : str
    config_hash : str
        Configuration that made the vectors.
    ids, names, labels : tuple of str
        One entry per mesh (row), sorted by mesh name then id.
    vectors : dict kind -> (N, dim) float32 array
        As searched: a calibrated kind under the collection's calibration.
    n_unlabelled : int
        Meshes of the collection left out because they have no label.
    n_incomplete : int
        Labelled meshes left out because a requested kind is not stored for them.
    """

    collection: str
    config_hash: str
    ids: tuple[str, ...]
    names: tuple[str, ...]
    labels: tuple[str, ...]
    vectors: dict[str, np.ndarray]
    n_unlabelled: int = 0
    n_incomplete: int = 0
    #: The calibration each calibrated kind's vectors were scaled by (kind -> Calibration).
    calibrations: dict[str, Any] = field(default_factory=dict)

    @property
    def n_meshes(self) -> int:
        return len(self.ids)


@dataclass(frozen=True)
class BenchmarkResult:
    """Metrics per kind of one collection (``results[kind]`` is a RetrievalMetrics)."""

    data: CollectionVectors
    results: dict[str, RetrievalMetrics] = field(default_factory=dict)


def load_collection(
    storage: Any, collection: str, kinds: Sequence[str] | None = None, calibrated: bool = True
) -> CollectionVectors:
    """Descriptor vectors and labels of the labelled meshes of ``collection``.

    Parameters
    ----------
    storage : service.store.storage.Storage
        Its ``config_hash`` selects the descriptors.
    collection : str
    kinds : sequence of str, optional
        Kinds to load (default: every kind of the storage's configuration).
    calibrated : bool
        Scale the calibrated kinds by the collection's stored calibration, as the search does
        (:mod:`service.store.calibrated_metric`); False: the raw stored vectors.

    Returns
    -------
    CollectionVectors
        Only meshes that have a label and every requested kind.

    Raises
    ------
    BenchmarkError
        If a kind is not produced by the configuration, or no mesh is left.
    """
    from service.store.models import DescriptorRow, Mesh
    from service.store.storage import check_collection

    check_collection(collection)
    available = tuple(storage.config.kinds)
    wanted = tuple(kinds) if kinds else available
    unknown = [k for k in wanted if k not in available]
    if unknown:
        raise BenchmarkError(
            f"unknown descriptor kind(s) {unknown}; the configuration produces {list(available)}"
        )
    with storage.engine.connect() as conn:
        meshes = conn.execute(
            select(Mesh.id, Mesh.name, Mesh.label)
            .where(Mesh.collection == collection)
            .order_by(Mesh.name, Mesh.id)
        ).all()
        rows = conn.execute(
            select(
                DescriptorRow.mesh_id, DescriptorRow.kind, DescriptorRow.dim, DescriptorRow.vector
            ).where(
                DescriptorRow.collection == collection,
                DescriptorRow.config_hash == storage.config_hash,
                DescriptorRow.kind.in_(wanted),
            )
        ).all()
    if not meshes:
        raise BenchmarkError(
            f"collection {collection!r} has no meshes; index some with `phasedna index`"
        )
    by_mesh: dict[str, dict[str, np.ndarray]] = {}
    for mesh_id, kind, dim, blob in rows:
        v = np.frombuffer(bytes(blob), dtype="<f4")
        if v.size != int(dim):
            raise RuntimeError(f"descriptor {kind!r} of mesh {mesh_id} is corrupt")
        by_mesh.setdefault(mesh_id, {})[kind] = v
    labelled = [m for m in meshes if m.label is not None and str(m.label).strip()]
    complete = [m for m in labelled if all(k in by_mesh.get(m.id, {}) for k in wanted)]
    if not complete:
        why = (
            "no mesh has a label"
            if not labelled
            else f"no labelled mesh has descriptors of {list(wanted)} under configuration "
            f"{storage.config_hash} (still queued, failed, or indexed with another "
            "configuration)"
        )
        raise BenchmarkError(f"collection {collection!r} cannot be benchmarked: {why}")
    vectors = {}
    for kind in wanted:
        dims = {by_mesh[m.id][kind].size for m in complete}
        if len(dims) != 1:
            raise RuntimeError(f"descriptors {kind!r} of {collection!r} have mixed lengths {dims}")
        vectors[kind] = np.stack([by_mesh[m.id][kind] for m in complete]).astype(np.float32)
    calibrations = {}
    if calibrated:
        for cal in storage.calibrations(collection):
            if cal.kind in vectors:
                vectors[cal.kind] = cal.apply(vectors[cal.kind])
                calibrations[cal.kind] = cal
    return CollectionVectors(
        collection=collection,
        config_hash=storage.config_hash,
        ids=tuple(m.id for m in complete),
        names=tuple(m.name for m in complete),
        labels=tuple(str(m.label) for m in complete),
        vectors=vectors,
        n_unlabelled=len(meshes) - len(labelled),
        n_incomplete=len(labelled) - len(complete),
        calibrations=calibrations,
    )


def pairwise_distances(x: np.ndarray) -> np.ndarray:
    """Euclidean distance matrix of the rows of ``x``.

    Parameters
    ----------
    x : (N, dim) array
        Descriptor vectors (float32 as stored; computed in float64).

    Returns
    -------
    (N, N) float64, symmetric, zero diagonal.
    """
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2:
        raise ValueError(f"expected an (N, dim) matrix of vectors, got shape {a.shape}")
    diff = a[:, None, :] - a[None, :, :] if a.shape[0] * a.shape[0] * a.shape[1] <= 2**24 else None
    if diff is not None:
        return np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
    sq = np.einsum("ij,ij->i", a, a)
    d2 = sq[:, None] + sq[None, :] - 2.0 * (a @ a.T)
    np.fill_diagonal(d2, 0.0)
    return np.sqrt(np.maximum(d2, 0.0))


def evaluate(data: CollectionVectors) -> dict[str, RetrievalMetrics]:
    """Leave-one-out PSB metrics of every kind of ``data`` (Euclidean distances)."""
    return {
        kind: retrieval_metrics(pairwise_distances(x), data.labels)
        for kind, x in data.vectors.items()
    }


def format_table(results: Mapping[str, RetrievalMetrics], title: str | None = None) -> str:
    """Markdown table: one row per kind, columns NN, FT, ST, E, DCG, mAP."""
    head = "| kind | " + " | ".join(n.upper() if n != "map" else "mAP" for n in METRIC_NAMES) + " |"
    sep = "|---|" + "---:|" * len(METRIC_NAMES)
    lines = ([f"**{title}**", ""] if title else []) + [head, sep]
    for kind, r in results.items():
        lines.append(
            f"| {kind} | " + " | ".join(f"{r.overall[n]:.3f}" for n in METRIC_NAMES) + " |"
        )
    return "\n".join(lines)


def run_benchmark(
    storage: Any,
    collection: str,
    kinds: Sequence[str] | None = None,
    out_dir: str | Path | None = None,
) -> tuple[BenchmarkResult, ReportPaths | None]:
    """Benchmark ``collection`` and, with ``out_dir``, write report.json, report.md and pr.png.

    Returns
    -------
    (BenchmarkResult, ReportPaths or None)

    Raises
    ------
    BenchmarkError
        As :func:`load_collection`, or when no class has two members.
    """
    data = load_collection(storage, collection, kinds)
    try:
        results = evaluate(data)
    except ValueError as exc:
        raise BenchmarkError(f"collection {collection!r}: {exc}") from exc
    paths = None
    if out_dir:
        from solver.blocks import kind_blocks

        extras = {
            "blocks": {
                kind: [b.to_json() for b in kind_blocks(storage.config, kind)] for kind in results
            },
            "calibrations": {kind: c.to_json() for kind, c in data.calibrations.items()},
        }
        paths = write_report(out_dir, collection, data.labels, results, extras)
    return BenchmarkResult(data, results), paths
