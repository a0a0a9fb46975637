"""Saved exact-search matrices: a collection's cached vectors written to a file so that a new
process answers its first query without reading and decoding every descriptor row.

A snapshot is two files per (collection, kind, config hash) in the index folder:

- ``<key>.matrix``: the arrays of a :class:`service.retrieval.neighbors._Matrix` (vectors, row
  seqs, row statistics, principal axes and projections, mesh ids, names and labels as UTF-8
  buffers), each at a 64-byte aligned offset;
- ``<key>.json``: what the arrays are (dtype, shape, offset), the collection's ``seq`` and
  ``generation`` when the matrix was taken and the file's CRC-32.

Both are written to temporary names and renamed, the stamp last; a stamp whose checksum does not
match its data file (a torn pair from two writers, a damaged disk) is refused.

A snapshot is *trusted* only against the database it is loaded for
(:func:`load_matrix`): same configuration and dimension, the same ``generation`` (no mesh deleted
since; a delete means a full read), a ``seq`` not beyond the database's, and a sample of its
vectors equal to the stored descriptors. The caller then fetches only the rows written after
the snapshot's ``seq`` and checks the row count against the database. Any doubt means the
matrix is read from the database as before: a snapshot can make a cold start faster, never a
result different.
"""

from __future__ import annotations

import hashlib
import json
import os
import zlib
from pathlib import Path
from typing import Any

import numpy as np

#: Version of the file layout; a snapshot of another version is ignored.
FORMAT = 1
#: Matrices with fewer rows are not saved (reading them from the database is quick).
SNAPSHOT_MIN_ROWS = 20_000

#: The Matrix arrays a snapshot holds (with the ids, names and labels).
MATRIX_ARRAYS = (
    "data",
    "row_seq",
    "sq_norms",
    "xc",
    "centre",
    "basis",
    "proj",
    "proj_sq",
    "proj_err",
)
_ALIGN = 64


def snapshot_paths(folder: Path, key: tuple[str, str], config_hash: str) -> tuple[Path, Path]:
    """(data file, stamp file) of ``key`` = (collection, kind) under ``folder``."""
    name = hashlib.sha256("\0".join((*key, config_hash, "exact")).encode()).hexdigest()[:24]
    return folder / f"{name}.matrix", folder / f"{name}.json"


def _texts(values: list[str]) -> bytes | None:
    """``values`` joined by NUL as UTF-8, or None if one of them holds a NUL."""
    joined = "\0".join(values)
    if joined.count("\0") != max(len(values) - 1, 0):
        return None
    return joined.encode("utf-8", "surrogatepass")


def _split(buf: bytes, n: int) -> list[str]:
    if n == 0:
        return []
    out = buf.decode("utf-8", "surrogatepass").split("\0")
    if len(out) != n:
        raise ValueError(f"{len(out)} texts for {n} rows")
    return out


def save_matrix(folder: Path, key: tuple[str, str], config_hash: str, m: Any) -> bool:
    """Write the snapshot of matrix ``m`` of ``key``; False when it cannot be (a read-only
    folder, a name holding a NUL), which only means the next cold start reads the database."""
    labels = [lab if lab is not None else "" for lab in m.labels]
    has_label = np.fromiter((lab is not None for lab in m.labels), dtype=bool, count=len(m))
    texts = [_texts(list(m.ids)), _texts(list(m.names)), _texts(labels)]
    if any(t is None for t in texts):
        return False
    arrays: dict[str, np.ndarray] = {
        name: np.ascontiguousarray(getattr(m, name)) for name in MATRIX_ARRAYS
    }
    arrays["has_label"] = has_label
    for name, buf in zip(("ids", "names", "labels"), texts, strict=True):
        arrays[name] = np.frombuffer(buf or b"", dtype=np.uint8)
    data_path, stamp_path = snapshot_paths(folder, key, config_hash)
    layout: dict[str, Any] = {}
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tmp = data_path.with_name(f"{data_path.name}.tmp{os.getpid()}")
        crc, offset = 0, 0
        with tmp.open("wb") as f:
            for name, arr in arrays.items():
                pad = (-offset) % _ALIGN
                if pad:
                    f.write(b"\0" * pad)
                    crc = zlib.crc32(b"\0" * pad, crc)
                    offset += pad
                raw = arr.reshape(-1).view(np.uint8).data
                f.write(raw)
                crc = zlib.crc32(raw, crc)
                layout[name] = {"dtype": arr.dtype.str, "shape": list(arr.shape), "offset": offset}
                offset += arr.nbytes
        stamp = {
            "format": FORMAT,
            "collection": key[0],
            "kind": key[1],
            "config_hash": config_hash,
            "dim": m.dim,
            "rows": len(m),
            "seq": int(m.seq),
            "generation": int(m.generation),
            "centred_at": int(m.centred_at),
            "basis_gain": float(m.basis_gain),
            "proj_norm_max": float(m.proj_norm_max),
            "proj_err_max": float(m.proj_err_max),
            "size": offset,
            "crc32": crc,
            "arrays": layout,
        }
        stamp_tmp = stamp_path.with_name(f"{stamp_path.name}.tmp{os.getpid()}")
        stamp_tmp.write_text(json.dumps(stamp))
        os.replace(tmp, data_path)
        os.replace(stamp_tmp, stamp_path)
    except OSError:
        return False
    return True


def read_snapshot(
    folder: Path, key: tuple[str, str], config_hash: str
) -> tuple[dict[str, Any], dict[str, Any]] | None:
    """(stamp, fields) of the saved matrix of ``key``: the arrays (read-only views of one
    buffer) and the ids, names and labels; None when there is none. Raises ValueError when the
    files are there but damaged or of another configuration."""
    data_path, stamp_path = snapshot_paths(folder, key, config_hash)
    if not stamp_path.exists() or not data_path.exists():
        return None
    stamp = json.loads(stamp_path.read_text())
    want = {"format": FORMAT, "collection": key[0], "kind": key[1], "config_hash": config_hash}
    if {k: stamp.get(k) for k in want} != want:
        raise ValueError("saved by another version or for another configuration")
    size = data_path.stat().st_size
    if size != stamp["size"]:
        raise ValueError(f"data file has {size} bytes, its stamp says {stamp['size']}")
    buf = bytearray(size)
    with data_path.open("rb") as f:
        if f.readinto(buf) != size:
            raise ValueError("data file is shorter than it was a moment ago")
    if zlib.crc32(buf) != stamp["crc32"]:
        raise ValueError("data file does not match its checksum")
    fields: dict[str, Any] = {}
    for name, spec in stamp["arrays"].items():
        dtype = np.dtype(spec["dtype"])
        count = int(np.prod(spec["shape"], dtype=np.int64))
        arr = np.frombuffer(buf, dtype=dtype, count=count, offset=int(spec["offset"]))
        fields[name] = arr.reshape(spec["shape"])
    n = int(stamp["rows"])
    fields["ids"] = _split(fields["ids"].tobytes(), n)
    fields["names"] = _split(fields["names"].tobytes(), n)
    labels = _split(fields["labels"].tobytes(), n)
    fields["labels"] = [
        lab if has else None for lab, has in zip(labels, fields["has_label"].tolist(), strict=True)
    ]
    if len(fields["data"]) != n or len(fields["row_seq"]) != n:
        raise ValueError("arrays do not have the stamp's number of rows")
    return stamp, fields
