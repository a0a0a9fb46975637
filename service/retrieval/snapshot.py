"""Saved exact-search matrices: a collection's cached vectors written to a file so that a new
process answers its first query without reading and decoding every descriptor row.

A snapshot is two files per (collection, kind, config hash) in the index folder:

- ``<key>.matrix``: the arrays of a :class:`service.retrieval.matrix.Matrix` (vectors, row
  seqs, row statistics, principal axes and projections, mesh ids, names and labels as UTF-8
  buffers), each at a 64-byte aligned offset;
- ``<key>.json``: what the arrays are (dtype, shape, offset), the collection's ``seq`` and
  ``generation`` when the matrix was taken and the file's CRC-32.

Both are written to temporary names and renamed, the stamp last; a stamp whose checksum does not
match its data file (a torn pair from two writers, a damaged disk) is refused.

A snapshot is *trusted* only against the database it is loaded for
(``NeighborIndex._load_snapshot``): same configuration and dimension, the same ``generation`` (no mesh deleted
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
import threading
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


def temporary(path: Path) -> Path:
    """A temporary name beside ``path``, distinct for every process and thread that writes."""
    return path.with_name(f"{path.name}.tmp{os.getpid()}.{threading.get_ident()}")


def write_arrays(path: Path, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    """Write ``arrays`` to ``path``, each at a 64-byte aligned offset; the layout to pass to
    :func:`read_arrays`: ``{"size", "crc32", "arrays": {name: dtype, shape, offset}}``."""
    layout: dict[str, Any] = {}
    crc, offset = 0, 0
    with path.open("wb") as f:
        for name, arr in arrays.items():
            arr = np.ascontiguousarray(arr)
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
    return {"size": offset, "crc32": crc, "arrays": layout}


def read_arrays(path: Path, layout: dict[str, Any]) -> dict[str, np.ndarray]:
    """The arrays :func:`write_arrays` wrote to ``path`` (read-only views of one buffer).
    Raises ValueError when the file's size or checksum is not the layout's."""
    size = path.stat().st_size
    if size != layout["size"]:
        raise ValueError(f"{path.name} has {size} bytes, its stamp says {layout['size']}")
    buf = bytearray(size)
    with path.open("rb") as f:
        if f.readinto(buf) != size:
            raise ValueError(f"{path.name} is shorter than it was a moment ago")
    if zlib.crc32(buf) != layout["crc32"]:
        raise ValueError(f"{path.name} does not match its checksum")
    out: dict[str, np.ndarray] = {}
    for name, spec in layout["arrays"].items():
        dtype = np.dtype(spec["dtype"])
        count = int(np.prod(spec["shape"], dtype=np.int64))
        arr = np.frombuffer(buf, dtype=dtype, count=count, offset=int(spec["offset"]))
        out[name] = arr.reshape(spec["shape"])
    return out


def file_checksum(path: Path) -> str:
    """``crc32:<hex>:<bytes>`` of the file at ``path``, read in chunks (a file written by a
    library, such as a saved HNSW graph)."""
    crc, size = 0, 0
    with path.open("rb") as f:
        while chunk := f.read(1 << 23):
            crc = zlib.crc32(chunk, crc)
            size += len(chunk)
    return f"crc32:{crc:08x}:{size}"


def text_array(values: list[str]) -> np.ndarray | None:
    """``values`` as one uint8 array (NUL-separated UTF-8; see :func:`texts_of`), or None if
    one of them holds a NUL."""
    joined = "\0".join(values)
    if joined.count("\0") != max(len(values) - 1, 0):
        return None
    return np.frombuffer(joined.encode("utf-8", "surrogatepass"), dtype=np.uint8)


def texts_of(arr: np.ndarray, n: int) -> list[str]:
    """The ``n`` strings of a :func:`text_array`; ValueError if it holds another number."""
    if n == 0:
        return []
    out = arr.tobytes().decode("utf-8", "surrogatepass").split("\0")
    if len(out) != n:
        raise ValueError(f"{len(out)} texts for {n} rows")
    return out


def save_matrix(folder: Path, key: tuple[str, str], config_hash: str, m: Any) -> bool:
    """Write the snapshot of matrix ``m`` of ``key``; False when it cannot be (a read-only
    folder, a name holding a NUL), which only means the next cold start reads the database."""
    labels = [lab if lab is not None else "" for lab in m.labels]
    has_label = np.fromiter((lab is not None for lab in m.labels), dtype=bool, count=len(m))
    texts = [text_array(list(m.ids)), text_array(list(m.names)), text_array(labels)]
    if any(t is None for t in texts):
        return False
    arrays: dict[str, np.ndarray] = {name: getattr(m, name) for name in MATRIX_ARRAYS}
    arrays["has_label"] = has_label
    for name, arr in zip(("ids", "names", "labels"), texts, strict=True):
        assert arr is not None
        arrays[name] = arr
    data_path, stamp_path = snapshot_paths(folder, key, config_hash)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tmp = temporary(data_path)
        layout = write_arrays(tmp, arrays)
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
            "metric": str(getattr(m, "metric", "")),
            **layout,
        }
        stamp_tmp = temporary(stamp_path)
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
    fields: dict[str, Any] = dict(read_arrays(data_path, stamp))
    n = int(stamp["rows"])
    fields["ids"] = texts_of(fields["ids"], n)
    fields["names"] = texts_of(fields["names"], n)
    labels = texts_of(fields["labels"], n)
    fields["labels"] = [
        lab if has else None for lab, has in zip(labels, fields["has_label"].tolist(), strict=True)
    ]
    if len(fields["data"]) != n or len(fields["row_seq"]) != n:
        raise ValueError("arrays do not have the stamp's number of rows")
    return stamp, fields
