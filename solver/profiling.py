"""Wall time per stage of a computation (``phasedna describe --profile``, bench/describe_cost.py).

The solver marks its stages with :func:`stage`; nothing is recorded (and a stage costs one
context-variable lookup) unless a caller collects them inside :func:`profiling`. Stages nest: a
factorisation inside the phase-0 eigensolve is recorded under ``("phase-0 spectrum", "eigensolve",
"factorize")``, so each figure is explained by its children and its own ("self") time.

>>> import time
>>> with profiling() as prof:
...     with stage("outer"):
...         with stage("inner"):
...             time.sleep(0.001)
>>> [r.path for r in prof.rows()]
[('outer',), ('outer', 'inner')]
>>> prof.rows()[0].seconds >= prof.rows()[1].seconds > 0
True
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, field
from functools import wraps
from typing import ParamSpec, TypeVar

_P = ParamSpec("_P")
_R = TypeVar("_R")

__all__ = ["Profile", "StageTime", "profiling", "stage", "staged"]


@dataclass(frozen=True)
class StageTime:
    """One stage: its ``path`` (names from the outermost stage), total ``seconds`` over its
    ``calls``, and ``self_seconds``, the part not spent in recorded child stages."""

    path: tuple[str, ...]
    seconds: float
    calls: int
    self_seconds: float

    @property
    def name(self) -> str:
        return self.path[-1]


@dataclass
class Profile:
    """Stage times collected by :func:`profiling` (wall clock, ``time.perf_counter``)."""

    _seconds: dict[tuple[str, ...], float] = field(default_factory=dict)
    _calls: dict[tuple[str, ...], int] = field(default_factory=dict)
    _stack: list[str] = field(default_factory=list)
    total: float = 0.0

    def add(self, path: tuple[str, ...], seconds: float) -> None:
        self._seconds[path] = self._seconds.get(path, 0.0) + seconds
        self._calls[path] = self._calls.get(path, 0) + 1

    def rows(self) -> list[StageTime]:
        """Stages in first-entered order, parents before their children."""
        out = []
        for path, sec in self._seconds.items():
            kids = sum(
                s for p, s in self._seconds.items() if len(p) == len(path) + 1 and p[:-1] == path
            )
            out.append(StageTime(path, sec, self._calls[path], max(sec - kids, 0.0)))
        order = {p: i for i, p in enumerate(self._seconds)}
        # a parent is recorded when it ends, after its children: sort by the first-entered
        # ancestor chain instead
        return sorted(
            out, key=lambda r: [order.get(r.path[: i + 1], 0) for i in range(len(r.path))]
        )

    def seconds(self, name: str) -> float:
        """Total time of every stage called ``name`` at any depth, not counting a stage of that
        name nested inside another of the same name twice."""
        total = 0.0
        for path, sec in self._seconds.items():
            if path[-1] == name and name not in path[:-1]:
                total += sec
        return total

    def table(self) -> str:
        """A text table: stage (indented by depth), calls, seconds, self seconds, share of the
        total."""
        total = self.total or sum(s for p, s in self._seconds.items() if len(p) == 1) or 1.0
        lines = [f"{'stage':<44} {'calls':>5} {'s':>8} {'self s':>8} {'share':>6}"]
        for r in self.rows():
            label = "  " * (len(r.path) - 1) + r.name
            lines.append(
                f"{label:<44} {r.calls:>5d} {r.seconds:>8.3f} {r.self_seconds:>8.3f} "
                f"{100.0 * r.seconds / total:>5.1f}%"
            )
        lines.append(f"{'total':<44} {'':>5} {total:>8.3f}")
        return "\n".join(lines)


_current: ContextVar[Profile | None] = ContextVar("phasedna_profile", default=None)


@contextmanager
def stage(name: str) -> Iterator[None]:
    """Record the wall time of the block as stage ``name`` of the active profile, if any."""
    prof = _current.get()
    if prof is None:
        yield
        return
    prof._stack.append(name)
    path = tuple(prof._stack)
    t0 = time.perf_counter()
    try:
        yield
    finally:
        prof.add(path, time.perf_counter() - t0)
        prof._stack.pop()


def staged(name: str) -> Callable[[Callable[_P, _R]], Callable[_P, _R]]:
    """Decorator: every call of the function is stage ``name``."""

    def deco(fn: Callable[_P, _R]) -> Callable[_P, _R]:
        @wraps(fn)
        def wrapper(*args: _P.args, **kwargs: _P.kwargs) -> _R:
            if _current.get() is None:
                return fn(*args, **kwargs)
            with stage(name):
                return fn(*args, **kwargs)

        return wrapper

    return deco


@contextmanager
def profiling() -> Iterator[Profile]:
    """Collect the stages run inside the block into the yielded :class:`Profile`
    (``total``: the block's wall time)."""
    prof = Profile()
    token = _current.set(prof)
    t0 = time.perf_counter()
    try:
        yield prof
    finally:
        prof.total = time.perf_counter() - t0
        _current.reset(token)
