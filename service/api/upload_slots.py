"""A bounded number of uploads parsed at the same time.

Parsing holds the upload and the tokenizer's arrays in memory; without a bound, a burst of large
uploads multiplies the server's resident memory. An upload waits up to ``queue_seconds`` for a
slot and is then refused with 429 ``too_many_uploads`` and a ``Retry-After`` header.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Iterator
from contextlib import contextmanager

from service.api.errors import ApiError

__all__ = ["UploadSlots"]


class UploadSlots:
    """Slots for parsing uploads.

    Parameters
    ----------
    slots : int
        Uploads parsed at once (at least 1).
    queue_seconds : float
        How long an upload waits for a free slot.

    Examples
    --------
    >>> gate = UploadSlots(1, 0.0)
    >>> with gate.hold():
    ...     gate.in_use
    1
    """

    def __init__(self, slots: int, queue_seconds: float) -> None:
        if slots < 1:
            raise ValueError(f"slots={slots} must be at least 1")
        self.slots = slots
        self.queue_seconds = float(queue_seconds)
        self._semaphore = threading.BoundedSemaphore(slots)
        self._lock = threading.Lock()
        self._in_use = 0

    @property
    def in_use(self) -> int:
        """Slots taken now."""
        with self._lock:
            return self._in_use

    @contextmanager
    def hold(self) -> Iterator[None]:
        """Hold one slot for the block; 429 ``too_many_uploads`` when none frees within ``queue_seconds``."""
        if not self._semaphore.acquire(timeout=self.queue_seconds):
            retry = max(1, math.ceil(self.queue_seconds))
            raise ApiError(
                429,
                "too_many_uploads",
                f"all {self.slots} upload parsing slots stayed busy for {self.queue_seconds:g} s "
                f"(setting PHASEDNA_UPLOAD_SLOTS); retry in {retry} s",
                headers={"Retry-After": str(retry)},
            )
        with self._lock:
            self._in_use += 1
        try:
            yield
        finally:
            with self._lock:
                self._in_use -= 1
            self._semaphore.release()
