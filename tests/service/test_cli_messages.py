"""What the command line tells a newcomer: a query that finds nothing names the collections that
exist (with their counts) and exits 3 before computing anything; help texts name every format
the loader reads, solids included; ``describe`` reads a solid; no message speaks of uploads."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from service.api.deps import topology_dict
from service.cli import build_parser, main
from service.commands import query as query_command
from service.ingest.loader import parse_mesh
from service.jobs.worker import run_worker
from service.store.storage import Storage
from solver import shapes
from solver.solid import solid_torus
from tests.service.api_support import make_settings, obj_bytes, sphere_obj
from tests.service.test_solids import solid_bytes

TORUS = obj_bytes(*shapes.torus(R=1.0, r=0.4, nu=16, nv=8))


@pytest.fixture(scope="module")
def database(tmp_path_factory) -> tuple[str, dict[str, str]]:
    """Two collections: 'shapes' (a torus and a sphere, described) and 'pending' (one sphere
    whose job has not run)."""
    tmp = tmp_path_factory.mktemp("cli-messages")
    settings = make_settings(tmp)
    ids = {}
    with Storage(settings, migrate=True) as storage:
        for name, data in (("torus", TORUS), ("sphere", sphere_obj(1))):
            loaded = parse_mesh(data)
            record, _, _ = storage.add_mesh(
                data,
                loaded.format,
                name=name,
                collection="shapes",
                topology=topology_dict(loaded.mesh),
            )
            ids[name] = record.id
    assert run_worker(settings, once=True) == 2
    with Storage(settings) as storage:
        data = sphere_obj(2)
        storage.add_mesh(
            data,
            "obj",
            name="later",
            collection="pending",
            topology=topology_dict(parse_mesh(data).mesh),
        )
    return settings.database_url, ids


@pytest.fixture
def no_compute(monkeypatch):
    """Fail the test if the query mesh is computed."""

    def refuse(*args, **kwargs):
        raise AssertionError("the query mesh was computed")

    monkeypatch.setattr(query_command, "describe_in_child", refuse)


def _file(tmp_path: Path, name: str, data: bytes) -> str:
    path = tmp_path / name
    path.write_bytes(data)
    return str(path)


def test_a_missing_collection_lists_the_collections_and_exits_3(
    database, tmp_path, capsys, no_compute
):
    db, _ = database
    query = _file(tmp_path, "q.obj", TORUS)
    status = main(["query", query, "--db", db])  # the collection 'default' does not exist
    err = capsys.readouterr().err
    assert status == query_command.EXIT_NOTHING_FOUND == 3
    assert err.startswith("phasedna query: nothing found: no collection 'default'")
    assert "pending (1 mesh)" in err and "shapes (2 meshes)" in err and "--collection" in err
    assert main(["query", query, "--db", db, "--json"]) == 3
    out = capsys.readouterr()
    assert out.out == "" and "shapes (2 meshes)" in out.err


def test_a_collection_without_descriptors_yet_exits_3(database, tmp_path, capsys, no_compute):
    db, _ = database
    query = _file(tmp_path, "q.obj", TORUS)
    assert main(["query", query, "--db", db, "--collection", "pending"]) == 3
    err = capsys.readouterr().err
    from service.api.schemas import DEFAULT_KIND

    assert f"collection 'pending' has 1 mesh but none with a {DEFAULT_KIND.value} descriptor" in err
    assert "shapes (2 meshes)" in err


def test_an_empty_database_says_how_to_fill_it(tmp_path, capsys, no_compute):
    settings = make_settings(tmp_path)
    Storage(settings, migrate=True).close()
    query = _file(tmp_path, "q.obj", TORUS)
    assert main(["query", query, "--db", settings.database_url]) == 3
    assert "no meshes yet" in capsys.readouterr().err


def test_a_query_that_finds_exits_0(database, tmp_path, capsys):
    db, ids = database
    query = _file(tmp_path, "q.obj", TORUS)
    assert main(["query", query, "--db", db, "--collection", "shapes", "-k", "1", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["id"] for r in rows] == [ids["torus"]]


def test_help_texts_list_every_format(capsys):
    parser = build_parser()
    for command in ("describe", "query", "index"):
        with pytest.raises(SystemExit):
            parser.parse_args([command, "--help"])
        text = " ".join(capsys.readouterr().out.split())
        for fmt in ("OBJ", "PLY", "STL", "OFF", "Medit .mesh", "Gmsh .msh", "VTK .vtk"):
            assert fmt in text, (command, fmt)
        assert "upload" not in text.lower(), command
    with pytest.raises(SystemExit):
        parser.parse_args(["query", "--help"])
    assert "3: nothing found" in " ".join(capsys.readouterr().out.split())


def test_describe_reads_a_solid(tmp_path, capsys):
    vertices, tets = solid_torus(cells=(2, 8, 2))
    path = _file(tmp_path, "ring.mesh", solid_bytes(vertices, tets, "medit"))
    assert main(["describe", path]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"{path}: medit solid, {len(vertices)} vertices")
    assert "genus 1" in out


@pytest.mark.parametrize(
    "data",
    [b"", b"\x89PNG\r\n\x1a\n" + b"\x00" * 64, b"PK\x03\x04" + b"\x00" * 64, b"hello world\n"],
)
def test_refusals_do_not_speak_of_uploads(tmp_path, capsys, data):
    path = _file(tmp_path, "bad.obj", data)
    assert main(["describe", path]) == 1
    err = capsys.readouterr().err
    assert err.startswith("phasedna describe: error:")
    assert "upload" not in err.lower(), err


def test_index_finds_solids_in_a_folder(tmp_path):
    from service.batch.discover import discover

    (tmp_path / "shapes").mkdir()
    (tmp_path / "shapes" / "ring.obj").write_bytes(TORUS)
    vertices, tets = solid_torus(cells=(2, 8, 2))
    for fmt, name in (("medit", "ring.mesh"), ("gmsh", "ring.msh"), ("vtk", "ring.vtk")):
        (tmp_path / "shapes" / name).write_bytes(solid_bytes(vertices, tets, fmt))
    (tmp_path / "shapes" / "notes.txt").write_text("not a mesh")
    found = sorted(Path(item.path).name for item in discover(tmp_path))
    assert found == ["ring.mesh", "ring.msh", "ring.obj", "ring.vtk"]
