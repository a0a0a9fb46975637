"""Batch indexing: a folder or CSV manifest of mesh files -> descriptors in the service database.

>>> summary = IndexSummary("shapes", "0123456789abcdef", total=3, indexed=["a.obj"],
...                        skipped=["b.obj"], failed=[Failure("c.off", "c.off", "invalid_mesh", "...")])
>>> summary.ok, summary.lines()[0][:59]
(False, 'indexed 1, skipped 1 (already indexed), failed 1 of 3 files')

:func:`index_collection` is what ``phasedna index`` runs:

1. :func:`discover` lists the files (a folder, recursively, or a CSV manifest ``path,label[,name]``)
   and their class labels (parent folder name, a CSV, or none).
2. Every file is read and hashed (sha256). Files whose bytes are already stored in the collection
   with descriptors of every kind of the current ``DescriptorConfig`` are *skipped*, so a re-run
   after an interruption continues where it stopped; equal files within one run are computed once.
3. The others become :class:`ComputeTask` s, computed by :func:`compute_task` in a backend: a local
   pool of worker processes (:class:`LocalBackend`, :class:`service.jobs.child.ChildProcess` es
   with one BLAS thread each) or the workers of an existing Dask distributed cluster
   (:class:`DaskBackend`). A task parses the bytes as an upload is parsed
   (:func:`service.jobs.compute.prepare`: same caps and checks), optionally decimates the mesh to
   ``max_faces`` (refused when that would change the topology) and computes the descriptor with
   :func:`service.jobs.compute.compute`, so a failure has the code an upload or a search of the
   same mesh gets.
4. This process is the single writer: each result is stored as soon as it arrives, in one
   transaction per mesh (:meth:`service.store.storage.Storage.store_computed`: mesh row, descriptors of
   every kind, spectrum and a ``done`` job), so an interrupted run (Ctrl-C, SIGTERM, even SIGKILL)
   loses nothing that was finished and never leaves half a mesh behind.

A file that fails (unreadable, not a valid mesh, decimation refused, solver error, crashed worker)
is recorded in the :class:`IndexSummary` with a stable code and its reason, and the batch goes on.

Decimated meshes are stored as the decimated surface (binary PLY), so the stored bytes, topology
and descriptors always describe the same mesh; a re-run recognises them by the hash of the
decimated bytes (decimation is deterministic), which the workers compare before computing.
"""

from __future__ import annotations

import hashlib
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from service.batch.backends import DaskBackend, InlineBackend, LocalBackend
from service.batch.discover import MESH_SUFFIXES, IndexingError, IndexItem, discover
from service.batch.progress import Progress
from service.batch.tasks import ComputeResult, ComputeTask, compute_task
from service.jobs.outcome import compute_timeout

__all__ = [
    "ComputeResult",
    "ComputeTask",
    "DaskBackend",
    "Failure",
    "IndexItem",
    "IndexSummary",
    "IndexingError",
    "InlineBackend",
    "LocalBackend",
    "MESH_SUFFIXES",
    "Progress",
    "compute_task",
    "discover",
    "index_collection",
]


# -- the batch -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Failure:
    """A file that could not be indexed: its name, path, a stable code and the reason."""

    name: str
    path: str
    code: str
    message: str


@dataclass
class IndexSummary:
    """Outcome of :func:`index_collection`.

    Attributes
    ----------
    collection, config_hash : str
    total : int
        Files found.
    indexed : list of str
        Names of the meshes computed and stored by this run.
    skipped : list of str
        Names of the files already indexed under the current configuration (or equal to another
        file of this run).
    failed : list of Failure
    decimated : dict str -> (int, int)
        Name -> (faces before, faces after) of the meshes decimated by this run.
    interrupted : bool
        The run was stopped (Ctrl-C / SIGTERM) before the end; what was stored stays stored.
    seconds : float
    backend : str
    """

    collection: str
    config_hash: str
    total: int = 0
    indexed: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: list[Failure] = field(default_factory=list)
    decimated: dict[str, tuple[int, int]] = field(default_factory=dict)
    interrupted: bool = False
    seconds: float = 0.0
    backend: str = ""

    @property
    def ok(self) -> bool:
        """True when every file is indexed (nothing failed, not interrupted)."""
        return not self.failed and not self.interrupted

    def lines(self) -> list[str]:
        """Human-readable summary."""
        head = (
            f"indexed {len(self.indexed)}, skipped {len(self.skipped)} (already indexed), "
            f"failed {len(self.failed)} of {self.total} files into collection "
            f"{self.collection!r} (config {self.config_hash[:12]}) in {self.seconds:.1f} s"
        )
        out = [("interrupted: " if self.interrupted else "") + head]
        if self.interrupted:
            out.append(
                "the run was interrupted; run the same command again to continue "
                "(finished meshes are kept)"
            )
        for name, (before, after) in sorted(self.decimated.items()):
            out.append(f"decimated {name}: {before} -> {after} faces")
        if self.failed:
            out.append("failed:")
            out += [f"  {f.name}: {f.code}: {f.message}" for f in self.failed]
        return out


def _make_backend(workers: int, dask: Any, known: set[str], settings: Any) -> Any:
    timeout = compute_timeout(settings)
    if dask is not None:
        return DaskBackend(dask, known, timeout)
    if workers == 0:
        return InlineBackend(known)
    return LocalBackend(workers, known, timeout)


def _checked_workers(collection: str, workers: int | None, max_faces: int | None) -> int:
    """The number of local workers (default: the CPUs), after checking the arguments."""
    from service.store.storage import StorageError, check_collection

    if max_faces is not None and max_faces < 4:
        raise IndexingError(f"--max-faces {max_faces} is too small; a closed surface needs >= 4")
    if workers is None:
        workers = os.cpu_count() or 1
    if workers < 0:
        raise IndexingError(f"--workers {workers} must be >= 0 (0: compute in this process)")
    try:
        check_collection(collection)
    except StorageError as exc:
        raise IndexingError(exc.message) from exc
    return workers


#: The signals that interrupt a run (Ctrl-C; SIGTERM is turned into the same by the command).
INTERRUPTS = {signal.SIGINT, signal.SIGTERM}


@contextmanager
def signals_deferred() -> Iterator[None]:
    """Hold Ctrl-C / SIGTERM until the block ends, so that a mesh committed to the store is also
    counted in the summary (an interrupt between the two would report one mesh fewer than were
    kept); a signal that arrives meanwhile is raised again right after. The Python handlers are
    swapped, not the thread's signal mask: another thread of the process (a Dask client's) may
    receive the signal, but its handler always runs in the main thread. Outside the main thread
    (where handlers cannot be set) the block runs as it is."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[int] = []

    def hold(signum: int, frame: object) -> None:
        held.append(signum)

    previous = {s: signal.signal(s, hold) for s in INTERRUPTS}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if held:
            signal.raise_signal(held[0])


@dataclass
class _Batch:
    """One run of :func:`index_collection`: its files, summary, progress and the store it
    writes (the single writer)."""

    items: list[IndexItem]
    summary: IndexSummary
    storage: Any
    collection: str
    progress: Progress | None
    on_stored: Callable[[str], None] | None
    #: bytes of the tasks being computed, by item index
    inflight: dict[int, bytes] = field(default_factory=dict)

    def fail(self, i: int, code: str, message: str, *, computed: bool = True) -> None:
        """Record item ``i`` as failed with ``code``."""
        item = self.items[i]
        self.summary.failed.append(Failure(item.name, str(item.path), code, message))
        if self.progress:
            self.progress.update(item.name, f"failed: {code}", computed=computed)

    def skip(self, i: int, why: str, *, computed: bool = True) -> None:
        """Record item ``i`` as skipped (already indexed), ``why`` for the progress line."""
        self.summary.skipped.append(self.items[i].name)
        if self.progress:
            self.progress.update(self.items[i].name, why, computed=computed)

    def hash_files(self, known: set[str]) -> list[int]:
        """Hash every file: those already indexed (or equal to an earlier file of the run) are
        skipped at once, so the ETA covers real work; returns the indices left to compute."""
        todo: list[int] = []
        first_of: dict[str, str] = {}
        for i, item in enumerate(self.items):
            try:
                sha = hashlib.sha256(item.path.read_bytes()).hexdigest()
            except OSError as exc:
                why = f"cannot read the file: {exc.strerror or exc}"
                self.fail(i, "unreadable", why, computed=False)
                continue
            if sha in known or sha in first_of:
                why = "skipped" if sha in known else f"skipped (same bytes as {first_of[sha]})"
                self.skip(i, why, computed=False)
                continue
            first_of[sha] = item.name
            todo.append(i)
        return todo

    def tasks(
        self, todo: list[int], settings: Any, config_json: str, max_faces: int | None
    ) -> Iterator[ComputeTask]:
        """The compute tasks of ``todo``, each file read when a worker is free for it."""
        for i in todo:
            item = self.items[i]
            try:
                data = item.path.read_bytes()
            except OSError as exc:
                self.fail(i, "unreadable", f"cannot read the file: {exc.strerror or exc}")
                continue
            self.inflight[i] = data
            yield ComputeTask(
                i,
                item.name,
                data,
                config_json,
                max_faces,
                int(settings.max_vertices),
                int(settings.max_faces),
                str(settings.repair),
                settings.compute_module,
            )

    def record(self, result: ComputeResult) -> None:
        """Store one result as it arrives (one transaction per mesh), or record its failure."""
        from service.store.storage import StorageError

        item = self.items[result.index]
        original = self.inflight.pop(result.index, b"")
        if result.status == "failed":
            self.fail(result.index, result.code or "failed", result.message or "")
            return
        if result.status == "skipped":
            self.skip(result.index, "skipped (decimated mesh already indexed)")
            return
        with signals_deferred():
            try:
                self.storage.store_computed(
                    result.data if result.data is not None else original,
                    result.format or "",
                    name=item.name,
                    label=item.label,
                    collection=self.collection,
                    topology=result.topology or {},
                    vectors=result.vectors or {},
                    spectrum=result.spectrum or {},
                )
            except StorageError as exc:
                self.fail(result.index, "store_failed", exc.message)
                return
            self.summary.indexed.append(item.name)
        if result.decimated_from is not None and result.topology:
            faces = int(result.topology["n_faces"])
            self.summary.decimated[item.name] = (result.decimated_from, faces)
        if self.on_stored:
            self.on_stored(item.name)
        if self.progress:
            self.progress.update(item.name, f"ok ({result.seconds:.1f}s)")


def index_collection(
    source: str | Path,
    settings: Any,
    *,
    collection: str = "default",
    labels: str | None = None,
    workers: int | None = None,
    dask: Any = None,
    max_faces: int | None = None,
    progress: Progress | None = None,
    on_stored: Callable[[str], None] | None = None,
) -> IndexSummary:
    """Index the mesh files of ``source`` into ``collection`` of the database of ``settings``.

    Parameters
    ----------
    source : str or Path
        Folder or CSV manifest (see :func:`discover`).
    settings : service.settings.Settings
        ``database_url``, ``descriptor_config``, loader caps ``max_vertices`` / ``max_faces``.
    collection : str
        Collection name (letters, digits, ``.``, ``_``, ``-``).
    labels : str, optional
        See :func:`discover`.
    workers : int, optional
        Local worker processes (default: the number of CPUs); 0 computes in this process.
        Ignored with ``dask``.
    dask : str or distributed.Client, optional
        Run the computations on this Dask cluster instead.
    max_faces : int, optional
        Decimate meshes with more faces to at most this many, keeping the topology (a mesh that
        cannot be decimated that far without changing its topology fails with code
        ``decimation_changes_topology``).
    progress : Progress, optional
        Where to report progress (default: none).
    on_stored : callable, optional
        Called with each mesh name right after its result is committed.

    Returns
    -------
    IndexSummary
        ``interrupted`` is True when a ``KeyboardInterrupt`` (Ctrl-C, or SIGTERM turned into one
        by the caller) stopped the run; everything committed before stays.

    Raises
    ------
    IndexingError
        If the source or labels cannot be read, or ``max_faces`` / ``workers`` are invalid.
    """
    from service.store.storage import Storage

    started = time.monotonic()
    workers = _checked_workers(collection, workers, max_faces)
    items = discover(source, labels)
    storage = Storage(settings, migrate=True)
    summary = IndexSummary(collection=collection, config_hash=storage.config_hash, total=len(items))
    batch = _Batch(items, summary, storage, collection, progress, on_stored)
    backend = None
    try:
        known = storage.indexed_sha256s(collection)
        todo = batch.hash_files(known)
        if progress:
            progress.begin_computing(len(todo))
        if todo:
            backend = _make_backend(workers, dask, known, settings)
            summary.backend = backend.description
            tasks = batch.tasks(todo, settings, storage.config.to_json(), max_faces)
            for result in backend.run(tasks):
                batch.record(result)
    except KeyboardInterrupt:
        summary.interrupted = True
    finally:
        if backend is not None:
            backend.close()
        storage.close()
        if progress:
            progress.finish()
        summary.seconds = time.monotonic() - started
    return summary
