"""Progress of a batch: a tqdm bar on a terminal, one plain line per finished item otherwise."""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from typing import IO

from tqdm import tqdm

__all__ = ["Progress"]

#: The terminal bar: tqdm's percentage and bar, the count, then rate, ETA and the latest item.
BAR_FORMAT = "{percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt}{postfix}"


def _duration(seconds: float) -> str:
    """``42s``, ``3m05s`` or ``2h07m``; ``?`` for an unknown (infinite) time."""
    if not math.isfinite(seconds):
        return "?"
    s = int(round(seconds))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{(s % 3600) // 60:02d}m"


class Progress:
    """Progress of a batch on a stream: a tqdm bar with rate and ETA on a terminal, one plain
    line per finished item otherwise (logs, CI).

    The rate and ETA count computed meshes only: items skipped because they are already indexed
    finish at once and would make the estimate meaningless.

    Parameters
    ----------
    total : int
        Items in the batch.
    stream : text stream, optional
        Default ``sys.stderr``.
    tty : bool, optional
        Force the terminal (True) or line (False) style; default ``stream.isatty()``.
    clock : callable, optional
        Seconds, monotonic (default :func:`time.monotonic`).
    """

    def __init__(
        self,
        total: int,
        stream: IO[str] | None = None,
        tty: bool | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.total = int(total)
        self.stream = stream if stream is not None else sys.stderr
        if tty is None:
            isatty = getattr(self.stream, "isatty", None)
            tty = bool(isatty()) if callable(isatty) else False
        self.tty = tty
        self.done = 0
        self.computed = 0
        self.to_compute: int | None = None
        self.clock = clock
        self.start = clock()
        self._first_compute: float | None = None
        self._bar: tqdm[None] | None = None
        if tty:
            self._bar = tqdm(
                total=self.total,
                file=self.stream,
                bar_format=BAR_FORMAT,
                dynamic_ncols=True,
                mininterval=0.0,
                leave=True,
            )

    def begin_computing(self, to_compute: int) -> None:
        """Say how many of the items need computing (the rest are skipped quickly)."""
        self.to_compute = int(to_compute)
        self._first_compute = self.clock()

    def rate(self) -> float:
        """Computed meshes per second so far (skipped items excluded)."""
        t0 = self._first_compute if self._first_compute is not None else self.start
        elapsed = self.clock() - t0
        return self.computed / elapsed if elapsed > 0 and self.computed else 0.0

    def eta(self) -> float:
        """Seconds until the batch is done at the current rate (inf before the first result)."""
        remaining = (self.to_compute if self.to_compute is not None else self.total) - self.computed
        r = self.rate()
        return remaining / r if r > 0 else (0.0 if remaining <= 0 else math.inf)

    def update(self, name: str, status: str, computed: bool = True) -> None:
        """One item finished with ``status`` (``ok``, ``skipped``, ``failed: code``...)."""
        self.done += 1
        if computed:
            self.computed += 1
        stats = f"{self.rate():.2f} meshes/s, ETA {_duration(self.eta())}" if self.computed else ""
        if self._bar is not None:
            self._bar.set_postfix_str(
                f"{stats + '  ' if stats else ''}{status}: {name}", refresh=False
            )
            self._bar.update(1)
            return
        pct = 100.0 * self.done / self.total if self.total else 100.0
        tail = f" ({stats})" if stats else ""
        self.stream.write(f"[{self.done}/{self.total} {pct:3.0f}%] {status}: {name}{tail}\n")
        self.stream.flush()

    def finish(self) -> None:
        """End the bar (terminal style): its last state stays on screen, then a newline."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
