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

import contextlib
import csv
import hashlib
import itertools
import os
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from multiprocessing.connection import wait as wait_connections
from pathlib import Path
from typing import Any, Protocol

from service.batch.progress import Progress

# Environment of local worker processes (the job worker's computing process uses the same): one
# thread per BLAS / OpenMP runtime, since the parallelism comes from the processes.
from service.jobs.child import CHILD_ENV as BLAS_ENV
from service.jobs.child import (
    COMPUTE_MODULES,
    ChildCrashed,
    ChildFailed,
    ChildProcess,
    ChildStartError,
)

__all__ = [
    "BLAS_ENV",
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

#: File name endings picked up when indexing a folder (case-insensitive).
MESH_SUFFIXES = [".obj", ".ply", ".stl", ".off"]


#: Longest mesh name stored (``meshes.name``); longer relative paths keep their tail.
_NAME_LEN = 255
_POLL_SECONDS = 0.2
_DASK_RESUBMITS = 3  # times a task the Dask cluster lost is submitted again
_DASK_WINDOW_SECONDS = 2.0  # how often the in-flight window follows the cluster's size


class IndexingError(ValueError):
    """A batch that cannot start: missing path, malformed manifest or label file."""


# -- discovery ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class IndexItem:
    """One file to index.

    Attributes
    ----------
    path : Path
        The file.
    name : str
        Display name stored with the mesh: the path relative to the indexed folder (or as written
        in the manifest), ``/``-separated.
    label : str or None
        Class label.
    """

    path: Path
    name: str
    label: str | None


def _short_name(name: str) -> str:
    return name if len(name) <= _NAME_LEN else "..." + name[-(_NAME_LEN - 3) :]


def _clean_label(value: str | None) -> str | None:
    if value is None:
        return None
    value = value.strip()
    return value or None


def _read_csv_rows(path: Path, what: str) -> list[list[str]]:
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise IndexingError(f"cannot read the {what} {path}: {exc}") from exc
    rows = [
        [cell.strip() for cell in row]
        for row in csv.reader(text.splitlines())
        if row and any(cell.strip() for cell in row) and not row[0].lstrip().startswith("#")
    ]
    if rows and rows[0] and rows[0][0].lower() == "path":
        rows = rows[1:]  # header
    return rows


def _manifest(path: Path) -> list[IndexItem]:
    base = path.parent
    items = []
    for n, row in enumerate(_read_csv_rows(path, "manifest"), start=1):
        if len(row) < 2 or len(row) > 3 or not row[0]:
            raise IndexingError(
                f"{path}: row {n} {row!r} is not 'path,label[,name]'; fix the manifest "
                "(leave the label empty for an unlabelled mesh)"
            )
        file = Path(row[0])
        name = row[2] if len(row) == 3 and row[2] else file.as_posix()
        items.append(
            IndexItem(
                file if file.is_absolute() else base / file, _short_name(name), _clean_label(row[1])
            )
        )
    return items


def _label_file(path: Path) -> dict[Path, str | None]:
    base = path.parent
    labels: dict[Path, str | None] = {}
    for n, row in enumerate(_read_csv_rows(path, "label file"), start=1):
        if len(row) < 2 or not row[0]:
            raise IndexingError(f"{path}: row {n} {row!r} is not 'path,label'; fix the label file")
        file = Path(row[0])
        labels[(file if file.is_absolute() else base / file).resolve()] = _clean_label(row[1])
    return labels


def discover(source: str | Path, labels: str | None = None) -> list[IndexItem]:
    """The mesh files of a folder (recursive) or of a CSV manifest, with their labels.

    Parameters
    ----------
    source : str or Path
        A folder: every file ending in one of :data:`MESH_SUFFIXES` below it, sorted by relative
        path (hidden files and folders are ignored). Or a ``.csv`` manifest with rows
        ``path,label[,name]`` (optional header row ``path,label,...``; relative paths are relative
        to the manifest's folder; an empty label means unlabelled).
    labels : {"dirname", "none"} or path of a CSV, optional
        For a folder: ``"dirname"`` (default) labels each file with the name of the folder that
        contains it (files directly in ``source`` stay unlabelled); ``"none"`` leaves files unlabelled; a CSV file of ``path,label`` rows (paths
        relative to the CSV's folder) labels the files it lists, the others stay unlabelled.
        For a manifest the labels come from the manifest and only ``None`` is accepted.

    Returns
    -------
    list of IndexItem

    Raises
    ------
    IndexingError
        If ``source`` does not exist, is neither a folder nor a CSV file, or a CSV is malformed.
    """
    src = Path(source)
    if not src.exists():
        raise IndexingError(f"{src} does not exist; give a folder of meshes or a CSV manifest")
    if src.is_file():
        if src.suffix.lower() != ".csv":
            raise IndexingError(
                f"{src} is a file but not a .csv manifest; give a folder of meshes or a CSV "
                "with rows path,label[,name]"
            )
        if labels not in (None, "csv"):
            raise IndexingError(
                f"--labels {labels} cannot be combined with a manifest: its labels come from "
                "the manifest's second column"
            )
        return _manifest(src)
    mode = "dirname" if labels is None else labels
    table: dict[Path, str | None] | None = None
    if mode not in ("dirname", "none"):
        table = _label_file(Path(mode))
    files = sorted(
        (
            p
            for p in src.rglob("*")
            if p.suffix.lower() in MESH_SUFFIXES
            and p.is_file()
            and not any(part.startswith(".") for part in p.relative_to(src).parts)
        ),
        key=lambda p: p.relative_to(src).as_posix(),
    )
    items = []
    for p in files:
        if table is not None:
            label = table.get(p.resolve())
        elif mode == "dirname":
            label = _clean_label(p.parent.name) if p.parent != src else None
        else:
            label = None
        items.append(IndexItem(p, _short_name(p.relative_to(src).as_posix()), label))
    return items


# -- the computation (runs in a worker) ----------------------------------------------------------
@dataclass(frozen=True)
class ComputeTask:
    """Everything a worker needs to compute one mesh (picklable; no database, no paths).

    Attributes
    ----------
    index : int
        Position of the item in the batch.
    name : str
        Display name (for messages).
    data : bytes
        The file's bytes.
    config_json : str
        ``DescriptorConfig.to_json()`` of the configuration to compute.
    max_faces : int or None
        Decimate meshes with more faces to this many (None: never decimate).
    load_max_vertices, load_max_faces : int
        Loader caps (``Settings.max_vertices``, ``Settings.max_faces``).
    """

    index: int
    name: str
    data: bytes
    config_json: str
    max_faces: int | None
    load_max_vertices: int
    load_max_faces: int


@dataclass(frozen=True)
class ComputeResult:
    """Outcome of one :class:`ComputeTask`.

    ``status`` is ``"ok"`` (``data``/``format`` to store, ``topology``, ``vectors``,
    ``spectrum``), ``"skipped"`` (its decimated bytes are already indexed) or ``"failed"``
    (``code``, ``message``). ``decimated_from`` is the face count before decimation, if any.
    """

    index: int
    status: str
    data: bytes | None = None
    format: str | None = None
    topology: dict[str, Any] | None = None
    vectors: dict[str, Any] | None = None
    spectrum: dict[str, Any] | None = None
    code: str | None = None
    message: str | None = None
    decimated_from: int | None = None
    seconds: float = 0.0


def compute_task(task: ComputeTask, known: Iterable[str] = ()) -> ComputeResult:
    """Parse, optionally decimate, and describe one mesh (:func:`service.jobs.compute.prepare`
    and :func:`service.jobs.compute.compute`, the computation of every path); never raises.

    Parameters
    ----------
    task : ComputeTask
    known : iterable of str
        sha256 of meshes already indexed; a decimated mesh whose bytes hash to one of them is
        ``"skipped"`` without computing its descriptor.

    Returns
    -------
    ComputeResult
    """
    from service.jobs.compute import Computed, ComputeError, compute, prepare

    start = time.perf_counter()
    prepared = prepare(
        task.data,
        task.name,
        max_vertices=task.load_max_vertices,
        max_faces=task.load_max_faces,
        decimate_to=task.max_faces,
    )
    if isinstance(prepared, ComputeError):
        result: Computed | ComputeError = prepared
    else:
        if prepared.data is not None and hashlib.sha256(prepared.data).hexdigest() in set(known):
            return ComputeResult(
                task.index,
                "skipped",
                decimated_from=prepared.decimated_from,
                seconds=time.perf_counter() - start,
            )
        result = compute(prepared, task.config_json)
    seconds = time.perf_counter() - start
    if isinstance(result, ComputeError):
        return ComputeResult(
            task.index, "failed", code=result.code, message=result.message, seconds=seconds
        )
    return ComputeResult(
        task.index,
        "ok",
        data=result.data,
        format=result.format,
        topology=result.topology,
        vectors=result.vectors,
        spectrum=result.spectrum,
        decimated_from=result.decimated_from,
        seconds=seconds,
    )


# -- backends ----------------------------------------------------------------------------------
class Backend(Protocol):
    """Computes tasks somewhere and yields their results as they complete."""

    description: str

    def run(self, tasks: Iterator[ComputeTask]) -> Iterator[ComputeResult]: ...

    def close(self) -> None: ...


class InlineBackend:
    """Computes the tasks one by one in this process (``--workers 0``; for debugging)."""

    def __init__(self, known: Iterable[str] = ()) -> None:
        self.known = frozenset(known)
        self.description = "in this process"

    def run(self, tasks: Iterator[ComputeTask]) -> Iterator[ComputeResult]:
        for task in tasks:
            yield compute_task(task, self.known)

    def close(self) -> None:
        pass


@dataclass
class _Slot:
    child: ChildProcess
    task: ComputeTask | None = None

    @property
    def proc(self) -> Any:
        """The slot's current worker process."""
        return self.child.process


class LocalBackend:
    """A pool of ``n`` worker processes on this machine, one task in flight per process.

    Each is a :class:`service.jobs.child.ChildProcess`, spawned (not forked) with one BLAS
    thread. A worker that dies while computing (segfault, out-of-memory killer) fails exactly its
    own task with code ``worker_crashed`` and is replaced; the other tasks are not affected.
    """

    def __init__(self, n: int, known: Iterable[str] = ()) -> None:
        if n < 1:
            raise ValueError(f"a local pool needs at least 1 worker, got {n}")
        self.n = int(n)
        self.known = frozenset(known)
        self.description = f"{self.n} local worker process{'es' if self.n != 1 else ''}"
        self._slots: list[_Slot] = []

    def _spawn(self, count: int = 1) -> list[_Slot]:
        """Start ``count`` workers and wait until each has imported the solver."""
        children = [
            ChildProcess(start_method="spawn", name="phasedna-index", preload=COMPUTE_MODULES)
            for _ in range(count)
        ]
        for child in children:
            child.launch()
        try:
            for child in children:
                child.wait_ready()
        except ChildStartError as exc:
            for child in children:
                child.kill()
            raise IndexingError(
                f"a local worker process could not start: {exc}; it failed before "
                "importing the solver (see its error output above); when calling "
                "index_collection from a script, guard the call with "
                "`if __name__ == '__main__':`"
            ) from exc
        return [_Slot(child) for child in children]

    def _submit(self, i: int, task: ComputeTask) -> None:
        try:
            self._slots[i].child.submit(compute_task, task, self.known)
        except ChildCrashed:  # died while idle: replace, retry
            self._replace(i)
            self._slots[i].child.submit(compute_task, task, self.known)
        self._slots[i].task = task

    def run(self, tasks: Iterator[ComputeTask]) -> Iterator[ComputeResult]:
        first = next(tasks, None)
        if first is None:
            return
        tasks = itertools.chain([first], tasks)
        if not self._slots:
            self._slots = self._spawn(self.n)
        exhausted = False
        while True:
            for i, slot in enumerate(self._slots):
                if slot.task is None and not exhausted:
                    task = next(tasks, None)
                    if task is None:
                        exhausted = True
                        break
                    self._submit(i, task)
            busy = [s for s in self._slots if s.task is not None]
            if not busy:
                return
            waitables = [s.child.connection for s in busy] + [s.child.sentinel for s in busy]
            ready = set(wait_connections(waitables, timeout=_POLL_SECONDS))
            for slot in busy:
                task = slot.task
                assert task is not None
                if slot.child.connection not in ready and slot.child.sentinel not in ready:
                    continue
                if slot.child.connection not in ready and slot.child.answered():
                    continue  # its result arrived before the exit: read it next round
                try:
                    result = slot.child.receive()
                except ChildCrashed as exc:
                    result = ComputeResult(
                        task.index,
                        "failed",
                        code="worker_crashed",
                        message=f"the worker process {exc.description} while computing this mesh",
                    )
                    self._replace(self._slots.index(slot))
                except ChildFailed as exc:  # the answer could not be sent back
                    result = ComputeResult(
                        task.index, "failed", code="compute_failed", message=str(exc)
                    )
                slot.task = None
                yield result

    def _replace(self, i: int) -> None:
        self._slots[i].child.kill()
        self._slots[i] = self._spawn()[0]

    def close(self) -> None:
        """Stop the workers: idle ones are asked to exit, busy ones are killed at once."""
        slots, self._slots = self._slots, []
        for s in slots:
            s.child.close(timeout=5.0)


class DaskBackend:
    """The workers of an existing Dask distributed cluster.

    Tasks are submitted with :meth:`distributed.Client.submit` (file bytes travel with the task,
    so the workers need no access to this machine's files); at most two tasks per worker thread
    are in flight, and the results come back to this process, the single database writer. A task
    whose worker dies is computed again by the cluster (its retries); one whose worker died more
    often than the cluster allows (``KilledWorker``) fails with code ``worker_crashed``. A task
    the cluster lost (its future cancelled: every worker holding the indexed sha256 set died,
    the scheduler restarted) is submitted again, up to three times. Results are yielded as
    they finish, in any order, each once. The workers need phasedna installed (the same version
    as here). Dask's nanny starts worker processes with one BLAS thread (``OMP_NUM_THREADS=1``
    etc.) by default; use one thread per worker process (``dask worker --nthreads 1``) for the
    same reason as the local pool.

    Parameters
    ----------
    address : str or distributed.Client
        Scheduler address (``tcp://host:8786``) or an existing client (not closed by
        :meth:`close`).
    """

    def __init__(self, address: Any, known: Iterable[str] = ()) -> None:
        try:
            from distributed import Client
        except ImportError as exc:  # pragma: no cover - optional extra
            raise IndexingError(
                "--dask needs the 'distributed' package: pip install 'phasedna[dask]'"
            ) from exc
        if isinstance(address, Client):
            self.client, self._own = address, False
        else:
            try:
                self.client, self._own = Client(address, timeout=30), True
            except (OSError, TimeoutError) as exc:
                raise IndexingError(
                    f"cannot reach the Dask scheduler at {address}: {exc}; start it "
                    "(dask scheduler / dask worker) or fix the address"
                ) from exc
        threads = sum(self.client.nthreads().values())
        self.window = max(2, 2 * threads)
        self.description = f"Dask cluster {self.client.scheduler.address} ({threads} threads)"
        self._shas = frozenset(known)
        self._known: Any = None  # the scattered sha256 set, once a task needs it
        self._pending: dict[Any, ComputeTask] = {}
        self._lost: dict[int, int] = {}  # task index -> times its future was lost
        self._window_at = time.monotonic()

    def _known_future(self) -> Any:
        """The sha256 set on the cluster, scattered again if the workers holding it died."""
        if self._known is None or self._known.status != "finished":
            self._known = self.client.scatter(_Known(self._shas), broadcast=True, hash=False)
        return self._known

    def _submit(self, task: ComputeTask) -> None:
        # Only a decimated mesh is compared with the indexed ones; other tasks depend on nothing
        # that a dying worker could take with it.
        known = self._known_future() if task.max_faces is not None and self._shas else None
        fut = self.client.submit(_compute_remote, task, known, pure=False)
        self._pending[fut] = task

    def _refresh_window(self) -> None:
        """Follow the cluster's size (workers joining or leaving during the batch)."""
        now = time.monotonic()
        if now - self._window_at >= _DASK_WINDOW_SECONDS:
            self._window_at = now
            with contextlib.suppress(Exception):
                self.window = max(2, 2 * sum(self.client.nthreads().values()))

    def _outcome(self, fut: Any, task: ComputeTask) -> ComputeResult | None:
        """The result of a finished future, or None when the task was resubmitted."""
        try:
            return fut.result()  # type: ignore[no-any-return]
        except Exception as exc:
            name = type(exc).__name__
            if fut.cancelled() or "Cancelled" in name:
                # Lost, not failed: the scheduler forgot it (every worker holding the known
                # set died, or the scheduler restarted). Compute it again, a few times.
                lost = self._lost[task.index] = self._lost.get(task.index, 0) + 1
                if lost <= _DASK_RESUBMITS:
                    self._submit(task)
                    return None
                return ComputeResult(
                    task.index,
                    "failed",
                    code="worker_crashed",
                    message=f"the cluster lost this task {lost} times ({name}: {exc})",
                )
            code = "worker_crashed" if name == "KilledWorker" else "compute_failed"
            return ComputeResult(task.index, "failed", code=code, message=f"{name}: {exc}")

    def run(self, tasks: Iterator[ComputeTask]) -> Iterator[ComputeResult]:
        """Submit the tasks, at most ``window`` in flight, and yield results as they finish
        (in any order; each task's result exactly once)."""
        exhausted = False
        while True:
            self._refresh_window()
            while not exhausted and len(self._pending) < self.window:
                task = next(tasks, None)
                if task is None:
                    exhausted = True
                    break
                self._submit(task)
            if not self._pending:
                return
            done = [f for f in self._pending if f.done()]
            if not done:
                time.sleep(0.05)
                continue
            for fut in done:
                task = self._pending.pop(fut)
                result = self._outcome(fut, task)
                fut.release()
                if result is not None:
                    self._lost.pop(task.index, None)
                    yield result

    def close(self) -> None:
        """Cancel what is still in flight; close the client if this backend opened it."""
        pending, self._pending = list(self._pending), {}
        with contextlib.suppress(Exception):
            if pending:
                self.client.cancel(pending)
        if self._own:
            with contextlib.suppress(Exception):
                self.client.close()


@dataclass(frozen=True)
class _Known:
    """sha256 set shipped once to every Dask worker."""

    shas: frozenset[str]


def _compute_remote(task: ComputeTask, known: _Known | None) -> ComputeResult:
    return compute_task(task, known.shas if known is not None else ())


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


def _make_backend(workers: int, dask: Any, known: set[str]) -> Any:
    if dask is not None:
        return DaskBackend(dask, known)
    if workers == 0:
        return InlineBackend(known)
    return LocalBackend(workers, known)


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
    from service.store.storage import Storage, StorageError, check_collection

    started = time.monotonic()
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
    items = discover(source, labels)
    storage = Storage(settings, migrate=True)
    summary = IndexSummary(collection=collection, config_hash=storage.config_hash, total=len(items))
    backend = None
    try:
        known = storage.indexed_sha256s(collection)
        config_json = storage.config.to_json()

        # Hash every file first: skipped files are counted at once and the ETA covers real work.
        todo: list[tuple[int, str]] = []
        first_of: dict[str, str] = {}
        for i, item in enumerate(items):
            try:
                sha = hashlib.sha256(item.path.read_bytes()).hexdigest()
            except OSError as exc:
                summary.failed.append(
                    Failure(
                        item.name,
                        str(item.path),
                        "unreadable",
                        f"cannot read the file: {exc.strerror or exc}",
                    )
                )
                if progress:
                    progress.update(item.name, "failed: unreadable", computed=False)
                continue
            if sha in known or sha in first_of:
                summary.skipped.append(item.name)
                if progress:
                    why = "skipped" if sha in known else f"skipped (same bytes as {first_of[sha]})"
                    progress.update(item.name, why, computed=False)
                continue
            first_of[sha] = item.name
            todo.append((i, sha))
        if progress:
            progress.begin_computing(len(todo))

        inflight: dict[int, bytes] = {}  # bytes of the tasks being computed

        def tasks() -> Iterator[ComputeTask]:
            for i, _sha in todo:
                item = items[i]
                try:
                    data = item.path.read_bytes()
                except OSError as exc:
                    fail(i, "unreadable", f"cannot read the file: {exc.strerror or exc}")
                    continue
                inflight[i] = data
                yield ComputeTask(
                    i,
                    item.name,
                    data,
                    config_json,
                    max_faces,
                    int(settings.max_vertices),
                    int(settings.max_faces),
                )

        def fail(i: int, code: str, message: str) -> None:
            item = items[i]
            summary.failed.append(Failure(item.name, str(item.path), code, message))
            if progress:
                progress.update(item.name, f"failed: {code}")

        if todo:
            backend = _make_backend(workers, dask, known)
            summary.backend = backend.description
            for result in backend.run(tasks()):
                item = items[result.index]
                original = inflight.pop(result.index, b"")
                if result.status == "failed":
                    fail(result.index, result.code or "failed", result.message or "")
                    continue
                if result.status == "skipped":
                    summary.skipped.append(item.name)
                    if progress:
                        progress.update(item.name, "skipped (decimated mesh already indexed)")
                    continue
                data = result.data if result.data is not None else original
                try:
                    storage.store_computed(
                        data,
                        result.format or "",
                        name=item.name,
                        label=item.label,
                        collection=collection,
                        topology=result.topology or {},
                        vectors=result.vectors or {},
                        spectrum=result.spectrum or {},
                    )
                except StorageError as exc:
                    fail(result.index, "store_failed", exc.message)
                    continue
                summary.indexed.append(item.name)
                if result.decimated_from is not None and result.topology:
                    summary.decimated[item.name] = (
                        result.decimated_from,
                        int(result.topology["n_faces"]),
                    )
                if on_stored:
                    on_stored(item.name)
                if progress:
                    progress.update(item.name, f"ok ({result.seconds:.1f}s)")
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
