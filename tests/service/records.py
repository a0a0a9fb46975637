"""Record data and helpers shared by the storage-level test files."""

from __future__ import annotations

import threading
from collections.abc import Callable

# topology of a tetrahedron surface, as ``Storage.add_mesh`` takes it (the mesh bytes in these
# tests are placeholders, so only the numbers matter)
TOPO = {
    "n_vertices": 4,
    "n_faces": 4,
    "genus": 0,
    "n_boundaries": 0,
    "n_components": 1,
    "euler_characteristic": 2,
    "area": 1.0,
}


def race(fn: Callable[[int], object], n: int) -> list[object]:
    """Run ``fn(i)`` for ``i < n`` in ``n`` threads released together; returns the results in
    order, an exception in place of the result of a call that raised (for the caller to assert)."""
    barrier = threading.Barrier(n)
    out: list[object] = [None] * n

    def run(i: int) -> None:
        barrier.wait()
        try:
            out[i] = fn(i)
        except BaseException as exc:  # reported by the caller's assertions
            out[i] = exc

    threads = [threading.Thread(target=run, args=(i,)) for i in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    return out
