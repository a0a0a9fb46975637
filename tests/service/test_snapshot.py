"""Snapshots of the exact search's matrix: a cold start from a snapshot answers exactly what a
read of the database answers, follows the writes made since, and refuses any snapshot it cannot
trust (deleted meshes, a damaged file, another database, a torn pair of files)."""

from __future__ import annotations

import json
import re
import shutil
import threading
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import text

from service.retrieval.backends import storage_with_index
from service.retrieval.neighbors import PRUNE_MIN_ROWS, NeighborIndex
from service.retrieval.snapshot import read_snapshot, snapshot_paths
from service.settings import Settings
from service.store.bulk import bulk_add_descriptors
from service.store.storage import Storage

N, DIM = PRUNE_MIN_ROWS + 904, 24
KEY = ("c", "v")


def _data(seed: int) -> tuple[np.ndarray, list[str], list[str | None]]:
    rng = np.random.default_rng(seed)
    mix = rng.normal(size=(5, DIM))
    x = 7.0 + rng.normal(size=(N, 5)) @ mix + rng.normal(size=(N, DIM)) * 0.02
    names = [f"m{i:05d}" if i % 7 else f"forme-{i}-é✓" for i in range(N)]  # non-ASCII too
    labels = [None if i % 3 == 0 else f"class {i % 11}" for i in range(N)]
    return x.astype(np.float32), names, labels


def _storage(db: Path) -> Storage:
    return storage_with_index(Settings(database_url=f"sqlite:///{db}", workers=0), migrate=True)


def _index(s: Storage, folder: Path | None) -> NeighborIndex:
    return NeighborIndex(s.engine, s.config_hash, snapshot_dir=folder, snapshot_min_rows=1000)


def _saved_by_first_query(tmp_path: Path) -> tuple[Path, Path, np.ndarray]:
    db, folder = tmp_path / "s.db", tmp_path / "matrices"
    x, names, labels = _data(5)
    with _storage(db) as s:
        bulk_add_descriptors(s.engine, s.config_hash, *KEY, x, names, labels)
        idx = _index(s, folder)
        assert len(idx.query(*KEY, x[0], 10)) == 10
        idx.flush_snapshots()
        assert (idx.rebuilds, idx.snapshot_saves) == (1, 1)
        idx.close()  # nothing changed since the full read: not written again
        assert idx.snapshot_saves == 1
    return db, folder, x


@pytest.fixture
def saved(tmp_path: Path) -> tuple[Path, Path, np.ndarray]:
    """A database of N vectors and the snapshot its first query saved."""
    return _saved_by_first_query(tmp_path)


def test_the_snapshot_of_a_full_read_is_written_off_the_query_thread(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import service.retrieval.neighbors as neighbors

    writers: list[str] = []
    real = neighbors.save_matrix

    def recording(*args: object) -> bool:
        writers.append(threading.current_thread().name)
        return real(*args)  # type: ignore[arg-type]

    monkeypatch.setattr(neighbors, "save_matrix", recording)
    _, folder, _ = _saved_by_first_query(tmp_path)
    assert writers == ["phasedna-snapshot"]
    with _storage(tmp_path / "s.db") as s:
        assert read_snapshot(folder, KEY, s.config_hash)[0]["rows"] == N  # type: ignore[index]


def _same_matrix(a: object, b: object, centred_alike: bool = True) -> None:
    """Same rows; with ``centred_alike`` also the same centre, axes and projections (a matrix
    grown from a snapshot keeps the snapshot's centre until it is re-centred)."""
    for name in ("ids", "names", "labels", "dim"):
        assert getattr(a, name) == getattr(b, name), name
    stats = ("xc", "centre", "basis", "proj", "proj_sq", "proj_err") if centred_alike else ()
    for name in ("data", "row_seq", "sq_norms", *stats):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_cold_start_from_a_snapshot_equals_a_read_of_the_database(saved) -> None:
    db, folder, x = saved
    rng = np.random.default_rng(9)
    with _storage(db) as s:
        new = (x[:40] + rng.normal(size=(40, DIM)).astype(np.float32) * 1e-3).astype(np.float32)
        bulk_add_descriptors(s.engine, s.config_hash, *KEY, new, [f"new{i}" for i in range(40)])
        cold, plain = _index(s, folder), _index(s, None)
        queries = np.concatenate([x[::500], new[:5]]) + np.float32(1e-4)
        for q in queries:
            got, want = cold.query(*KEY, q, 12), plain.query(*KEY, q, 12)
            assert got == want  # ids, names, labels and distances, in order
            assert cold.last_pruned
        assert (cold.snapshot_loads, cold.rebuilds, cold.snapshot_rejected) == (1, 0, None)
        assert any(h.name.startswith("new") for q in new[:5] for h in cold.query(*KEY, q, 3))
        _same_matrix(cold.matrix(*KEY), plain.matrix(*KEY), centred_alike=False)
        # the rows added since are in the next snapshot, written on close
        cold.close()
        stamp, fields = read_snapshot(folder, KEY, s.config_hash)
        assert stamp["rows"] == N + 40 and fields["names"][-1] == "new39"
        assert cold.snapshot_saves == 1


def _delete_one(db: Path) -> None:
    with _storage(db) as s:
        mesh_id = s.index.query(*KEY, np.zeros(DIM, np.float32), 1)[0].id
        assert s.delete_mesh(mesh_id)


def _damage_data(folder: Path) -> None:
    path = next(folder.glob("*.matrix"))
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0x40
    path.write_bytes(bytes(raw))


def _truncate(folder: Path) -> None:
    path = next(folder.glob("*.matrix"))
    path.write_bytes(path.read_bytes()[:-100])


def _tear_stamp(folder: Path) -> None:
    path = next(folder.glob("*.json"))
    stamp = json.loads(path.read_text())
    stamp["crc32"] ^= 1  # a stamp of another writer's data file
    path.write_text(json.dumps(stamp))


def _row_gone_behind_the_counters(db: Path) -> None:
    with _storage(db) as s, s.engine.begin() as c:
        c.execute(
            text("DELETE FROM descriptors WHERE rowid = (SELECT MAX(rowid) FROM descriptors)")
        )


@pytest.mark.parametrize(
    ("spoil", "reason"),
    [
        (lambda db, folder: _delete_one(db), "deleted"),
        (lambda db, folder: _damage_data(folder), "checksum"),
        (lambda db, folder: _truncate(folder), "bytes"),
        (lambda db, folder: _tear_stamp(folder), "checksum"),
        # the row's mesh may also be in the sampled rows: then it is missing from the database
        (lambda db, folder: _row_gone_behind_the_counters(db), "rows|does not have"),
    ],
    ids=["mesh-deleted", "damaged", "truncated", "torn-pair", "count-differs"],
)
def test_a_snapshot_that_cannot_be_trusted_is_refused(saved, spoil, reason: str) -> None:
    db, folder, x = saved
    spoil(db, folder)
    with _storage(db) as s:
        cold, plain = _index(s, folder), _index(s, None)
        q = x[17] + np.float32(1e-3)
        assert cold.query(*KEY, q, 10) == plain.query(*KEY, q, 10)
        assert cold.snapshot_loads == 0 and cold.rebuilds == 1
        assert re.search(reason, cold.snapshot_rejected or ""), cold.snapshot_rejected
        _same_matrix(cold.matrix(*KEY), plain.matrix(*KEY))


@pytest.mark.parametrize("how", ["another-database", "vectors-rewritten-in-place"])
def test_a_snapshot_of_other_data_with_the_same_counters_is_refused(
    saved, tmp_path: Path, how: str
) -> None:
    db, folder, _ = saved
    other = tmp_path / "other.db"
    y, names, labels = _data(6)  # other vectors, same names and counters
    if how == "another-database":
        with _storage(other) as s:
            bulk_add_descriptors(s.engine, s.config_hash, *KEY, y, names, labels)
        reason = "does not have"
    else:  # a restored copy whose vectors were changed without the counters moving
        shutil.copy(db, other)
        with _storage(other) as s, s.engine.begin() as c:
            rows = c.execute(text("SELECT id FROM descriptors ORDER BY seq, id")).all()
            c.execute(
                text("UPDATE descriptors SET vector = :v WHERE id = :i"),
                [{"v": y[j].tobytes(), "i": r[0]} for j, r in enumerate(rows)],
            )
        reason = "differs"
    moved = tmp_path / "moved"
    shutil.copytree(folder, moved)
    with _storage(other) as s:
        cold, plain = _index(s, moved), _index(s, None)
        stamp, _ = read_snapshot(moved, KEY, s.config_hash)
        assert cold.state("c") == (stamp["seq"], stamp["generation"])  # counters alone agree
        assert cold.query(*KEY, y[3], 10) == plain.query(*KEY, y[3], 10)
        assert cold.snapshot_loads == 0 and reason in (cold.snapshot_rejected or "")


def test_small_matrices_and_unwritable_folders_are_not_saved(tmp_path: Path) -> None:
    db = tmp_path / "small.db"
    x, names, labels = _data(7)
    with _storage(db) as s:
        bulk_add_descriptors(s.engine, s.config_hash, *KEY, x[:500], names[:500], labels[:500])
        idx = _index(s, tmp_path / "m")
        idx.query(*KEY, x[0], 5)
        idx.flush_snapshots()
        assert idx.snapshot_saves == 0 and not (tmp_path / "m").exists()
        blocker = tmp_path / "file"
        blocker.write_text("a file where the folder would be")
        bulk_add_descriptors(s.engine, s.config_hash, *KEY, x[500:], names[500:], labels[500:])
        idx = _index(s, blocker / "m")
        assert len(idx.query(*KEY, x[0], 5)) == 5  # saving failed, the query did not
        idx.flush_snapshots()
        assert idx.snapshot_saves == 0


def test_storage_keeps_snapshots_beside_the_database_or_in_index_dir(tmp_path: Path) -> None:
    db = tmp_path / "d.db"
    with _storage(db) as s:
        assert s.index.snapshot_dir == Path(f"{db}.matrices")
    custom = Settings(database_url=f"sqlite:///{db}", workers=0, index_dir=str(tmp_path / "ix"))
    with storage_with_index(custom) as s:
        assert s.index.snapshot_dir == tmp_path / "ix" / "matrices"
    with storage_with_index(Settings(database_url="sqlite://", workers=0), migrate=True) as s:
        assert s.index.snapshot_dir is None
    assert snapshot_paths(tmp_path, KEY, "h")[0].parent == tmp_path
