"""One failure, one code: the outcome of a computation (:class:`Computed` or
:class:`ComputeError`), the one exception -> code mapping, the one timeout policy and the one
seam that selects the computing functions.

Every path that computes (the job workers, batch indexing on a local pool or a Dask cluster,
``POST /v1/search``, the pictures, ``phasedna describe``) turns what went wrong into a
:class:`ComputeError` with :func:`classify`, whether it is an exception of the computation
itself (a ``MeshLoadError``, ``solver.MeshError``, ``MemoryError``, a solver failure) or of the
child process that ran it (:mod:`service.jobs.child`: crash, timeout, an exception sent back):

==================================  ====================  ======
failure                             code                  status
==================================  ====================  ======
the child crashed or was killed     ``worker_crashed``    500
no answer within the time limit     ``compute_timeout``   504
``MemoryError`` in the computation  ``out_of_memory``     507
an exception with a table code      that code             its own
any other exception (the solver)    ``compute_failed``    422
==================================  ====================  ======

The status is the table's (:data:`service.error_codes.ERRORS`), so one failure has one code and
one HTTP status on every path.

>>> classify(MemoryError("no room")).code, classify(RuntimeError("no convergence")).code
('out_of_memory', 'compute_failed')
>>> from service.jobs.child import ChildCrashed, ChildTimeout
>>> e = classify(ChildCrashed(-11)); (e.code, e.status, e.message)
('worker_crashed', 500, 'the computing process was killed by SIGSEGV')
>>> classify(ChildTimeout(2.0)).status
504
"""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass
from functools import lru_cache
from types import ModuleType
from typing import TYPE_CHECKING, Any, Protocol

from service.error_codes import ERRORS
from service.jobs.child import (
    ChildCrashed,
    ChildFailed,
    ChildStartError,
    ChildTimeout,
    describe_exit,
)

if TYPE_CHECKING:
    from service.ingest import Mesh, ParsedMesh
    from solver import Descriptor, DescriptorConfig

__all__ = [
    "CHILD_FAILURES",
    "COMPUTE_MODULE",
    "SYNCHRONOUS_TIMEOUT_SECONDS",
    "ComputeError",
    "Computed",
    "TimeoutSettings",
    "classify",
    "compute_timeout",
    "compute_with",
    "render_with",
    "computing_module",
]

#: The exceptions of :mod:`service.jobs.child` that mean the call failed (not "busy").
CHILD_FAILURES = (ChildCrashed, ChildStartError, ChildTimeout, ChildFailed)

#: Longest a computation may run while a client waits for it (search, pictures), seconds.
SYNCHRONOUS_TIMEOUT_SECONDS = 120.0

#: The module whose ``compute`` (and ``render``) every path runs, unless
#: ``Settings.compute_module`` names another (the test suite's failing doubles).
COMPUTE_MODULE = "service.jobs.compute"


@dataclass(frozen=True)
class ComputeError:
    """A computation that failed: a code of :data:`service.error_codes.ERRORS` and the reason."""

    code: str
    message: str

    @property
    def status(self) -> int:
        """The HTTP status of :attr:`code` (the same on every path)."""
        return ERRORS[self.code].status


@dataclass(frozen=True)
class Computed:
    """A described mesh: its ``descriptor``, the stored ``topology``, and what the
    :class:`~service.ingest.ParsedMesh` says about the bytes (``format``, ``data``,
    ``decimated_from``); ``seconds`` of wall-clock time."""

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


def classify(exc: BaseException) -> ComputeError:
    """The :class:`ComputeError` of an exception raised while loading or describing a mesh, or
    by the child process that ran it (see the module's table)."""
    if isinstance(exc, ChildTimeout):
        return ComputeError(
            "compute_timeout",
            f"the computation took longer than {exc.seconds:g} s and was stopped "
            "(PHASEDNA_JOB_TIMEOUT_SECONDS)",
        )
    if isinstance(exc, ChildCrashed | ChildStartError):
        return ComputeError("worker_crashed", f"the computing process {_ended(exc)}")
    if isinstance(exc, ChildFailed):
        return _coded(exc.kind, exc.code, exc.message)
    code = getattr(exc, "code", None)
    if not isinstance(exc, ValueError):
        code = None
    return _coded(type(exc).__name__, code, str(getattr(exc, "message", exc)))


def _ended(exc: ChildCrashed | ChildStartError) -> str:
    return describe_exit(exc.exitcode)


def _coded(kind: str, code: object, message: str) -> ComputeError:
    if isinstance(code, str) and code in ERRORS:
        return ComputeError(code, message)
    if kind == "MemoryError":
        return ComputeError("out_of_memory", f"the computation ran out of memory ({message})")
    return ComputeError("compute_failed", f"{kind}: {message}")


class TimeoutSettings(Protocol):
    """What :func:`compute_timeout` reads of :class:`service.settings.Settings`."""

    @property
    def job_timeout_seconds(self) -> float | None: ...


def compute_timeout(settings: TimeoutSettings, *, synchronous: bool = False) -> float | None:
    """The wall-clock limit of one computation, seconds (None: no limit): the one timeout policy.

    ``PHASEDNA_JOB_TIMEOUT_SECONDS`` bounds every computation (a job, a batch task, ``phasedna
    describe``); one that an HTTP client waits for (``synchronous``: search, pictures) is also
    bounded by :data:`SYNCHRONOUS_TIMEOUT_SECONDS`.
    """
    limit = settings.job_timeout_seconds
    if not synchronous:
        return limit
    return min(SYNCHRONOUS_TIMEOUT_SECONDS, math.inf if limit is None else limit)


@lru_cache(maxsize=8)
def computing_module(name: str | None) -> ModuleType:
    """The module whose ``compute(mesh, config, *, name=, max_vertices=, max_faces=)`` (and, if
    it has one, ``render``) a computing process runs: :data:`COMPUTE_MODULE`, or ``name``
    (``Settings.compute_module``; only the test suite sets it). Imported once per process."""
    return importlib.import_module(name or COMPUTE_MODULE)


def compute_with(
    module: str | None,
    mesh: bytes | ParsedMesh[Mesh] | Mesh,
    config: DescriptorConfig | str | None,
    name: str | None = None,
    max_vertices: int | None = None,
    max_faces: int | None = None,
) -> Computed | ComputeError:
    """What a computing process runs: ``compute`` of :func:`computing_module` ``(module)`` on
    ``mesh`` (bytes or a parsed mesh) under ``config``; a ``Computed``, or a
    :class:`ComputeError` (an exception it raised, classified); never raises."""
    compute = computing_module(module).compute
    try:
        out: Computed | ComputeError = compute(
            mesh, config, name=name, max_vertices=max_vertices, max_faces=max_faces
        )
    except Exception as exc:  # noqa: BLE001 - every failure is a coded answer
        return classify(exc)
    return out


def render_with(module: str | None, *args: Any) -> bytes:
    """What a render process runs: ``render(*args)`` of :func:`computing_module` ``(module)``
    when it has one, else :func:`service.render.tasks.render` (the picture endpoints' bytes).
    Raises what the render raises (the caller classifies it)."""
    render: Any = getattr(computing_module(module), "render", None)
    if render is None:
        from service.render import tasks

        render = tasks.render
    return bytes(render(*args))
