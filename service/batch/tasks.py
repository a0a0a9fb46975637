"""One mesh of a batch: the task a backend computes (:func:`compute_task`, parse, optional
decimation and the one computation :func:`service.jobs.compute.compute`) and its result."""

import hashlib
import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any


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
    repair : {"on", "strict"}
        ``Settings.repair``.
    compute_module : str or None
        ``Settings.compute_module`` (:func:`service.jobs.outcome.compute_with`).
    """

    index: int
    name: str
    data: bytes
    config_json: str
    max_faces: int | None
    load_max_vertices: int
    load_max_faces: int
    repair: str = "on"
    compute_module: str | None = None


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
    from service.jobs.compute import Computed, ComputeError, prepare
    from service.jobs.outcome import compute_with

    start = time.perf_counter()
    prepared = prepare(
        task.data,
        task.name,
        max_vertices=task.load_max_vertices,
        max_faces=task.load_max_faces,
        decimate_to=task.max_faces,
        repair=task.repair,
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
        result = compute_with(task.compute_module, prepared, task.config_json, task.name)
    seconds = time.perf_counter() - start
    if isinstance(result, ComputeError):
        return failed_result(task.index, result, seconds)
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


def failed_result(index: int, error: Any, seconds: float = 0.0) -> ComputeResult:
    """The ``"failed"`` result of task ``index`` from its
    :class:`service.jobs.outcome.ComputeError`."""
    return ComputeResult(index, "failed", code=error.code, message=error.message, seconds=seconds)
