"""The ``phasedna`` command line: describe, query, serve (real processes for serve)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import httpx
import numpy as np
import pytest

from service.api.deps import topology_dict
from service.cli import SUBCOMMANDS, build_parser, main
from service.ingest.loader import mesh_to_bytes, parse_mesh
from service.jobs.child import CHILD_ENV
from service.jobs.worker import run_worker
from service.settings import load_config
from service.store.storage import Storage
from solver import shapes
from tests.service.api_support import (
    REPO,
    Server,
    make_settings,
    moved,
    obj_bytes,
    reference_descriptor,
    sphere_obj,
    torus_obj,
    wait_for,
)


def _write(tmp_path: Path, name: str, data: bytes) -> str:
    path = tmp_path / name
    path.write_bytes(data)
    return str(path)


def _first_kind() -> str:
    from service.api.deps import config_kinds

    kinds = [k.value for k in config_kinds(load_config(None))]
    return "ext_shapedna" if "ext_shapedna" in kinds else kinds[0]


def test_every_subcommand_is_registered():
    parser = build_parser()
    help_text = parser.format_help()
    for name in ("serve", "describe", "query"):
        assert name in help_text
    assert {f"service.commands.{n}" for n in ("serve", "describe", "query")} <= set(SUBCOMMANDS)
    with pytest.raises(SystemExit) as missing:
        parser.parse_args([])
    assert missing.value.code == 2


def _cli(*args: str) -> subprocess.CompletedProcess:
    """Run the console command in a fresh process (one BLAS thread, as the workers do: this
    machine is shared, and small dense eigenproblems are slowest with many threads)."""
    env = {**os.environ, **CHILD_ENV}
    return subprocess.run(
        [sys.executable, "-m", "service.cli", *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=REPO,
        timeout=600,
    )


def test_describe_json_gives_topology_and_the_descriptor(tmp_path):
    data = torus_obj(nu=12, nv=6)
    path = _write(tmp_path, "ring.obj", data)
    run = _cli("describe", path, "--json")
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout)
    t = out["topology"]
    assert (
        out["format"],
        t["n_vertices"],
        t["n_faces"],
        t["genus"],
        t["euler_characteristic"],
    ) == ("obj", 72, 144, 1, 0)
    config = load_config(None)
    assert out["config"]["config_hash"] == config.config_hash
    expected = reference_descriptor(data)
    assert sorted(out["descriptors"]) == sorted(expected.kinds)
    for kind in expected.kinds:
        np.testing.assert_allclose(out["descriptors"][kind], expected.vector(kind), rtol=1e-6)


def test_describe_text(tmp_path, capsys):
    path = _write(tmp_path, "ball.off", mesh_to_bytes(*shapes.sphere(2), "off"))
    assert main(["describe", path]) == 0
    out = capsys.readouterr().out
    assert "off, 162 vertices, 320 faces, genus 0, 0 boundaries, 1 components" in out
    assert load_config(None).config_hash[:12] in out


def test_describe_profile_times_every_stage(tmp_path, capsys):
    data = torus_obj(nu=24, nv=10)
    path = _write(tmp_path, "ring.obj", data)
    assert main(["describe", path, "--json", "--profile"]) == 0
    out = json.loads(capsys.readouterr().out)
    prof = out["profile"]
    stages = {s["stage"]: s for s in prof["stages"]}
    for name in (
        "parse",
        "checks",
        "homology",
        "operator assembly",
        "phase-0 spectrum",
        "phase-0 spectrum/factorize",
        "phase-0 spectrum/eigensolve",
        "hks",
        "harmonic gram",
        "twists",
        "packing",
    ):
        assert name in stages, (name, sorted(stages))
    top = [s for s in prof["stages"] if "/" not in s["stage"]]
    assert 0 < sum(s["seconds"] for s in top) <= prof["total_seconds"]
    for s in prof["stages"]:
        assert s["calls"] >= 1 and 0 <= s["self_seconds"] <= s["seconds"] + 1e-12
    # the profile does not change the descriptor
    expected = reference_descriptor(data)
    for kind in expected.kinds:
        np.testing.assert_allclose(out["descriptors"][kind], expected.vector(kind), rtol=1e-6)
    assert main(["describe", path, "--profile"]) == 0
    text = capsys.readouterr().out
    assert "stages (wall clock):" in text and "phase-0 spectrum" in text


def test_version_does_not_import_the_web_stack():
    code = (
        "import sys; from service.cli import main\n"
        "try:\n    main(['--version'])\nexcept SystemExit:\n    pass\n"
        "print(sorted(m for m in ('fastapi', 'sqlalchemy', 'pydantic', 'solver', 'scipy') "
        "if m in sys.modules))"
    )
    run = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
        env={**os.environ, **CHILD_ENV},
    )
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip().splitlines()[-1] == "[]"


@pytest.mark.parametrize(
    ("data", "code"), [(b"\x00\x01garbage" * 10, "unsupported_format"), (b"", "empty_mesh")]
)
def test_describe_refuses_bad_files_with_the_loader_code(tmp_path, capsys, data, code):
    path = _write(tmp_path, "bad.obj", data)
    assert main(["describe", path]) == 1
    err = capsys.readouterr().err
    assert err.startswith("phasedna describe: error:") and code in err


def test_describe_missing_file(tmp_path, capsys):
    assert main(["describe", str(tmp_path / "nope.obj")]) == 1
    assert "cannot read" in capsys.readouterr().err


def test_query_reads_neighbours_from_the_database(tmp_path):
    settings = make_settings(tmp_path)
    tv, tf = shapes.torus(R=1.0, r=0.4, nu=16, nv=8)  # small: the CLI computes in-process
    storage = Storage(settings, migrate=True)
    ids = {}
    for name, data in {"torus": obj_bytes(tv, tf), "sphere": sphere_obj(1)}.items():
        loaded = parse_mesh(data)
        record, _, _ = storage.add_mesh(
            data, loaded.format, name=name, label=name, topology=topology_dict(loaded.mesh)
        )
        ids[name] = record.id
    storage.close()
    assert run_worker(settings, once=True) == 2
    query = _write(tmp_path, "query.obj", moved(tv, tf, seed=3, scale=1.7))
    kind = _first_kind()
    run = _cli("query", query, "--db", settings.database_url, "-k", "2", "--kind", kind, "--json")
    assert run.returncode == 0, run.stderr
    rows = json.loads(run.stdout)
    assert [r["id"] for r in rows] == [ids["torus"], ids["sphere"]]
    assert [r["rank"] for r in rows] == [1, 2] and rows[0]["distance"] < rows[1]["distance"]
    assert [r["label"] for r in rows] == ["torus", "sphere"]
    run = _cli("query", query, "--db", settings.database_url, "-k", "1", "--kind", kind)
    assert run.returncode == 0, run.stderr
    assert ids["torus"] in run.stdout and ids["sphere"] not in run.stdout


def test_query_errors(tmp_path, capsys):
    query = _write(tmp_path, "q.obj", sphere_obj(1))
    missing = f"sqlite:///{tmp_path / 'absent.db'}"
    assert main(["query", query, "--db", missing]) == 1
    assert "no database at" in capsys.readouterr().err
    assert not (tmp_path / "absent.db").exists()  # a query never creates a database
    assert main(["query", query, "--db", missing, "-k", "0"]) == 2
    assert "-k 0" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["query", query, "--db", missing, "--kind", "nonsense"])


# -- serve -----------------------------------------------------------------------------------
def _children(pid: int) -> set[int]:
    found: set[int] = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        found.update(int(x) for x in text)
    return found


def _gone(pid: int) -> bool:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return True
    return "State:\tZ" in status


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_serve_starts_workers_and_shuts_down_cleanly(tmp_path, sig):
    """Server and worker processes come up, and one signal stops all of them with status 0
    (job processing through a served app is the end-to-end test's business)."""
    db = f"sqlite:///{tmp_path / 'serve.db'}"
    server = Server(db, workers=2, log_path=tmp_path / "serve.log", env={})
    try:
        server.wait_ready()
        workers = wait_for(
            lambda: (
                _children(server.process.pid) if len(_children(server.process.pid)) >= 2 else None
            ),
            60,
            what="two worker processes",
        )
        assert httpx.get(server.base_url + "/v1/meshes").json()["total"] == 0
    finally:
        status = server.stop(sig)
    assert status == 0, server.log()
    wait_for(lambda: all(_gone(p) for p in workers), 30, what="the workers to exit")
    assert "Traceback" not in server.log()


def test_serve_refuses_bad_options(tmp_path, capsys):
    assert main(["serve", "--port", "0", "--db", f"sqlite:///{tmp_path / 'x.db'}"]) == 2
    assert "PHASEDNA_PORT=0" in capsys.readouterr().err
    assert main(["serve", "--workers", "-1", "--db", f"sqlite:///{tmp_path / 'x.db'}"]) == 2


def test_serve_environment_and_options(tmp_path, monkeypatch):
    from service.commands.serve import settings_from_args

    monkeypatch.setenv("PHASEDNA_PORT", "9123")
    monkeypatch.setenv("PHASEDNA_WORKERS", "3")
    args = build_parser().parse_args(["serve", "--workers", "1", "--db", "sqlite:///x.db"])
    s = settings_from_args(args)
    assert (s.port, s.workers, s.database_url) == (9123, 1, "sqlite:///x.db")


def _queue_two(tmp_path: Path) -> tuple[str, list[str]]:
    settings = make_settings(tmp_path)
    with Storage(settings, migrate=True) as st:
        ids = []
        for i, data in enumerate((torus_obj(), sphere_obj(1))):
            loaded = parse_mesh(data)
            rec, job, _ = st.add_mesh(data, "obj", name=f"m{i}", topology=loaded.mesh.topology())
            ids.append(rec.id)
    return settings.database_url, ids


def _statuses(db: str, ids: list[str]) -> list[str]:
    with Storage(make_settings(Path("."), database_url=db), migrate=True) as st:
        return [st.get_mesh(i).status for i in ids]  # type: ignore[union-attr]


def test_worker_once_drains_the_queue(tmp_path: Path) -> None:
    db, ids = _queue_two(tmp_path)
    out = _cli("worker", "--db", db, "--once")
    assert out.returncode == 0, out.stderr
    assert "processed 2 job attempts" in out.stdout
    assert _statuses(db, ids) == ["done", "done"]


def test_worker_pool_computes_until_sigterm(tmp_path: Path) -> None:
    db, ids = _queue_two(tmp_path)
    proc = subprocess.Popen(
        [sys.executable, "-m", "service.cli", "worker", "--db", db, "--workers", "1"],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_for(lambda: _statuses(db, ids) == ["done", "done"], 120, what="both jobs done")
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "descriptor worker(s) running" in out


def test_worker_without_processes_is_refused(tmp_path: Path) -> None:
    out = _cli("worker", "--db", f"sqlite:///{tmp_path / 'w.db'}", "--workers", "0")
    assert out.returncode == 2 and "--workers N with N >= 1" in out.stderr
