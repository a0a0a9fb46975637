"""Bulk loading of finished descriptors: many meshes with one vector kind in one transaction.

For benchmarks and tests of the neighbour search at scale (10^4 .. 10^6 rows), where storing each
mesh through the upload and job path would take hours: rows go in with Core ``executemany``
batches, as ``done`` meshes whose descriptors carry one new sequence number of the collection.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence

import numpy as np
from sqlalchemy import Engine, insert

from service.store.db import write_session
from service.store.models import DONE, Blob, DescriptorRow, Mesh, utcnow
from service.store.rows import bump_collection, new_id

#: Rows per ``executemany`` batch.
BATCH = 5000


def bulk_add_descriptors(
    engine: Engine,
    config_hash: str,
    collection: str,
    kind: str,
    vectors: np.ndarray,
    names: Sequence[str] | None = None,
    labels: Sequence[str | None] | None = None,
) -> list[str]:
    """Store ``vectors`` (n, dim) as ``n`` finished meshes of ``collection``; returns their ids.

    Each mesh gets a tiny distinct blob (its name), no spectrum and no job; the collection's mesh
    counter grows by ``n`` in the same transaction. ``config_hash`` must already be recorded
    (``Storage`` does that on construction).
    """
    vecs = np.ascontiguousarray(vectors, dtype="<f4")
    n, dim = vecs.shape
    names = list(names) if names is not None else [f"bulk{i}" for i in range(n)]
    labels = list(labels) if labels is not None else [None] * n
    ids = [new_id() for _ in range(n)]
    now = utcnow()
    with write_session(engine) as s:
        seq = bump_collection(s, collection, added_meshes=n)
        for start in range(0, n, BATCH):
            stop = min(start + BATCH, n)
            blobs, meshes, rows = [], [], []
            for i in range(start, stop):
                data = f"{collection}/{names[i]}/{ids[i]}".encode()
                sha = hashlib.sha256(data).hexdigest()
                blobs.append(
                    {"sha256": sha, "size_bytes": len(data), "data": data, "created_at": now}
                )
                meshes.append(
                    {
                        "id": ids[i],
                        "name": names[i],
                        "label": labels[i],
                        "collection": collection,
                        "sha256": sha,
                        "format": "obj",
                        "size_bytes": len(data),
                        "n_vertices": 0,
                        "n_faces": 0,
                        "genus": 0,
                        "n_boundaries": 0,
                        "n_components": 1,
                        "euler_characteristic": 2,
                        "area": 0.0,
                        "status": DONE,
                        "created_at": now,
                        "updated_at": now,
                    }
                )
                rows.append(
                    {
                        "mesh_id": ids[i],
                        "collection": collection,
                        "kind": kind,
                        "config_hash": config_hash,
                        "dim": dim,
                        "vector": vecs[i].tobytes(),
                        "seq": seq,
                        "created_at": now,
                        "updated_at": now,
                    }
                )
            s.execute(insert(Blob), blobs)
            s.execute(insert(Mesh), meshes)
            s.execute(insert(DescriptorRow), rows)
    return ids
