"""A collection made by ``phasedna index`` is the same collection over HTTP and to
``phasedna query``: one set of limits (:mod:`service.limits`), and a query that reads a database
it may not write (read-only file and folder) without changing a byte of it."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.cli import main
from service.jobs.child import CHILD_ENV
from service.limits import COLLECTION_MAX_LEN
from service.settings import Settings
from service.store.db import current_revision, head_revision, make_engine, upgrade_database
from solver import shapes
from tests.service.api_support import REPO, moved, obj_bytes, sphere_obj

LONGEST = ("c0123456789" * COLLECTION_MAX_LEN)[:COLLECTION_MAX_LEN]
TOO_LONG = LONGEST + "y"
TORUS = shapes.torus(R=1.0, r=0.4, nu=16, nv=8)  # small: the CLI computes in-process


def _cli(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, **CHILD_ENV}
    return subprocess.run(
        [sys.executable, "-m", "service.cli", *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=REPO,
        timeout=600,
    )


@pytest.fixture(scope="module")
def indexed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, Path]]:
    """A database made by ``phasedna index`` with two meshes in the longest collection name,
    and the folder of mesh files it came from."""
    root = tmp_path_factory.mktemp("indexed")
    meshes = root / "meshes"
    meshes.mkdir()
    (meshes / "torus.obj").write_bytes(obj_bytes(*TORUS))
    (meshes / "sphere.obj").write_bytes(sphere_obj(1))
    db = root / "index.db"
    run = _cli(
        "index",
        str(meshes),
        "--db",
        f"sqlite:///{db}",
        "--collection",
        LONGEST,
        "--workers",
        "0",
        "--labels",
        "none",
    )
    assert run.returncode == 0, run.stderr
    yield db, meshes


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_the_longest_collection_name_made_by_index_is_reachable_over_http(indexed, tmp_path):
    assert len(LONGEST) == COLLECTION_MAX_LEN
    db = tmp_path / "copy.db"
    shutil.copy(indexed[0], db)
    settings = Settings(database_url=f"sqlite:///{db}", workers=0)
    with TestClient(create_app(settings)) as client:
        listing = client.get("/v1/meshes", params={"collection": LONGEST})
        assert listing.status_code == 200, listing.text
        body = listing.json()
        assert body["total"] == 2
        assert sorted(m["name"] for m in body["items"]) == ["sphere.obj", "torus.obj"]
        assert {m["collection"] for m in body["items"]} == {LONGEST}
        torus = next(m for m in body["items"] if m["name"] == "torus.obj")
        near = client.get(f"/v1/meshes/{torus['id']}/neighbors", params={"k": 5})
        assert near.status_code == 200, near.text
        assert [n["name"] for n in near.json()["neighbors"]] == ["sphere.obj"]
        # one character more is refused over HTTP, on reads and on uploads
        too_long = client.get("/v1/meshes", params={"collection": TOO_LONG})
        assert too_long.status_code == 422 and too_long.json()["code"] == "invalid_request"
        upload = client.post(
            "/v1/meshes",
            files={"file": ("t.obj", obj_bytes(*TORUS))},
            data={"collection": TOO_LONG},
        )
        assert upload.status_code == 422 and upload.json()["code"] == "invalid_request"


def test_one_character_more_is_refused_by_the_command_line(indexed, tmp_path, capsys):
    db = tmp_path / "refused.db"
    assert (
        main(
            [
                "index",
                str(indexed[1]),
                "--db",
                f"sqlite:///{db}",
                "--collection",
                TOO_LONG,
                "--workers",
                "0",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert f"1-{COLLECTION_MAX_LEN} letters" in err, err
    query = tmp_path / "q.obj"
    query.write_bytes(sphere_obj(1))
    assert (
        main(["query", str(query), "--db", f"sqlite:///{indexed[0]}", "--collection", TOO_LONG])
        == 2
    )
    assert f"1-{COLLECTION_MAX_LEN} letters" in capsys.readouterr().err


@pytest.mark.parametrize("lock", ["file", "file_and_folder"])
def test_query_reads_a_read_only_database_without_changing_it(indexed, tmp_path, lock):
    folder = tmp_path / "ro"
    folder.mkdir()
    db = folder / "index.db"
    shutil.copy(indexed[0], db)
    url = f"sqlite:///{db}"
    engine = make_engine(url)
    revision = current_revision(engine)
    engine.dispose()
    assert revision == head_revision()
    before = (_sha(db), sorted(p.name for p in folder.iterdir()))
    query = tmp_path / "query.obj"
    query.write_bytes(moved(*TORUS, seed=3, scale=1.7))
    db.chmod(0o444)
    locked = False
    if lock == "file_and_folder":
        if shutil.which("chattr") is None:
            pytest.skip("chattr is not available")
        if subprocess.run(["chattr", "+i", str(folder)], capture_output=True).returncode != 0:
            pytest.skip("the file system does not support immutable folders")
        locked = True
    try:
        run = _cli("query", str(query), "--db", url, "--collection", LONGEST, "-k", "2", "--json")
    finally:
        if locked:
            subprocess.run(["chattr", "-i", str(folder)], check=True)
    assert run.returncode == 0, run.stderr
    rows = json.loads(run.stdout)
    assert [r["name"] for r in rows] == ["torus.obj", "sphere.obj"]
    assert _sha(db) == before[0]
    # a WAL reader may open the (empty) side files of the journal where the folder allows it
    added = {p.name: p.stat().st_size for p in folder.iterdir() if p.name not in before[1]}
    assert set(added) <= {"index.db-wal", "index.db-shm"} and added.get("index.db-wal", 0) == 0
    if lock == "file_and_folder":
        assert not added
    db.chmod(0o644)
    engine = make_engine(url)
    try:
        assert current_revision(engine) == revision
    finally:
        engine.dispose()


def test_query_on_an_old_schema_says_to_migrate_and_changes_nothing(tmp_path, capsys):
    db = tmp_path / "old.db"
    url = f"sqlite:///{db}"
    engine = make_engine(url)
    upgrade_database(engine, "0002")
    engine.dispose()
    before = _sha(db)
    query = tmp_path / "q.obj"
    query.write_bytes(sphere_obj(1))
    assert main(["query", str(query), "--db", url]) == 1
    err = capsys.readouterr().err
    assert "phasedna migrate" in err and "0002" in err, err
    assert _sha(db) == before
    engine = make_engine(url)
    try:
        assert current_revision(engine) == "0002"
    finally:
        engine.dispose()
    # the explicit migration, then the query reads the (empty) collection
    assert main(["migrate", "--db", url]) == 0
    assert f"from schema revision 0002 to {head_revision()}" in capsys.readouterr().out
    assert main(["migrate", "--db", url]) == 0
    assert "up to date" in capsys.readouterr().out
    assert main(["query", str(query), "--db", url]) == 3  # nothing found, said so
    assert "holds no meshes yet" in capsys.readouterr().err
