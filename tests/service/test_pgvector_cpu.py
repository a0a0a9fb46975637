"""A PostgreSQL server whose pgvector dies with an illegal instruction (a library built for a
newer CPU) or has none: the exact backend works beside it without a statement on the vector
type, the server is never taken into crash recovery, and every entry point refuses the pgvector
backend in one line naming the CPU and the fix.

The servers are real PostgreSQL servers run from private copies of pgserver's installation
(:mod:`tests.pg_scratch`); the crashing library is the installed one with ``ud2`` (the
instruction that raises ``SIGILL`` on every CPU) at the entry of the functions the store calls.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from service.retrieval.backends import storage_with_index
from service.settings import Settings
from service.store import pgvector_probe as probe
from service.store.bulk import bulk_add_descriptors
from service.store.db import make_engine
from service.store.pgvector_probe import PgvectorUnavailable, check_pgvector
from tests.conftest import PostgresAdmin
from tests.pg_scratch import ScratchServer, cpu_has_avx512, wheel_library

from .api_support import sphere_obj
from .records import TOPO


@pytest.fixture(scope="module")
def ud2() -> Iterator[tuple[ScratchServer, PostgresAdmin]]:
    server = ScratchServer("ud2")
    try:
        yield server, PostgresAdmin(server.url(), server)
    finally:
        server.stop()


@pytest.fixture(scope="module")
def absent() -> Iterator[tuple[ScratchServer, PostgresAdmin]]:
    server = ScratchServer("absent")
    try:
        yield server, PostgresAdmin(server.url(), server)
    finally:
        server.stop()


def _scalar(url: str, sql: str) -> Any:
    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            return conn.exec_driver_sql(sql).scalar()
    finally:
        engine.dispose()


def _started(url: str) -> Any:
    return _scalar(url, "SELECT pg_postmaster_start_time()")


def _exact_round_trip(url: str) -> None:
    """Uploads, job completions, a recomputation, batch and bulk writes, searches and a delete
    through the exact backend, as serve, worker and index do them."""
    from service.jobs import queue as jobs
    from service.store.db import write_session

    rng = np.random.default_rng(1)
    with storage_with_index(Settings(database_url=url), migrate=True) as st:
        ids = [
            st.add_mesh(f"mesh {i}".encode(), "obj", name=f"n{i}", collection="c", topology=TOPO)[
                0
            ].id
            for i in range(3)
        ]
        vecs: dict[str, np.ndarray] = {}
        for _ in ids:
            job = jobs.claim_next(st.engine, "w", 60.0, 3)
            assert job is not None
            vecs[job.mesh_id] = rng.standard_normal(6).astype(np.float32)
            assert jobs.complete_job(st.engine, job, {"v": vecs[job.mesh_id]}, {})
        with write_session(st.engine) as s:  # a recomputation of the first mesh
            jobs.enqueue(s, ids[0], st.config_hash)
        job = jobs.claim_next(st.engine, "w", 60.0, 3)
        vecs[ids[0]] = (vecs[ids[0]] + 5).astype(np.float32)
        assert job is not None and jobs.complete_job(st.engine, job, {"v": vecs[ids[0]]}, {})
        st.store_computed(
            b"computed",
            "obj",
            name="b",
            collection="c",
            topology=TOPO,
            vectors={k: np.ones(6) for k in st.config.kinds},
            spectrum={"eigenvalues": []},
        )
        bulk_add_descriptors(
            st.engine, st.config_hash, "c", "v", rng.standard_normal((50, 6)).astype(np.float32)
        )
        for mesh_id, v in vecs.items():
            hit = st.search(v, 1, "v", "c")[0]
            assert (hit.id, hit.distance) == (mesh_id, 0.0)
        assert len(st.neighbors(ids[1], 5, "v")) == 5
        assert st.delete_mesh(ids[2])
        assert ids[2] not in {n.id for n in st.search(vecs[ids[2]], 5, "v", "c")}


def test_the_exact_backend_never_touches_a_pgvector_that_crashes(ud2) -> None:  # type: ignore[no-untyped-def]
    from service.cli import main

    server, admin = ud2
    url = admin.create_database()
    started = _started(url)
    _exact_round_trip(url)
    assert main(["migrate", "--db", url]) == 0  # PHASEDNA_NEIGHBOR_BACKEND unset: exact
    # no statement used the vector type: neither the extension nor the schema was created
    assert _scalar(url, "SELECT count(*) FROM pg_extension WHERE extname = 'vector'") == 0
    assert _scalar(url, "SELECT to_regclass('vectors.embeddings')") is None
    assert server.crashes() == 0 and _started(url) == started


def test_an_existing_vectors_schema_is_left_alone_by_the_exact_backend(ud2) -> None:  # type: ignore[no-untyped-def]
    from service.store.db import upgrade_database
    from service.store.embeddings import create_schema

    server, admin = ud2
    url = admin.create_database()
    engine = make_engine(url)
    try:  # as an earlier version left it wherever the extension was available
        upgrade_database(engine)
        assert create_schema(engine)
    finally:
        engine.dispose()
    started = _started(url)
    _exact_round_trip(url)  # writes, a recomputation and deletes beside the schema
    assert _scalar(url, "SELECT count(*) FROM vectors.embeddings") == 0
    assert server.crashes() == 0 and _started(url) == started


def _cli(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PHASEDNA_NEIGHBOR_BACKEND="pgvector", PHASEDNA_WORKERS="0")
    return subprocess.run(
        [sys.executable, "-m", "service.cli", *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
        cwd=cwd,
    )


def test_every_entry_point_refuses_a_crashing_pgvector_in_one_line(ud2, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    server, admin = ud2
    url = admin.create_database()
    started = _started(url)
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "ball.obj").write_bytes(sphere_obj())
    commands = {
        "migrate": ["migrate", "--db", url],
        "serve": ["serve", "--db", url, "--port", "9", "--workers", "0"],
        "worker": ["worker", "--db", url, "--once"],
        "index": ["index", str(tmp_path / "meshes"), "--db", url, "--workers", "0"],
        "query": ["query", str(tmp_path / "meshes" / "ball.obj"), "--db", url],
    }
    for name, args in commands.items():
        out = _cli(args, tmp_path)
        assert out.returncode == 1, (name, out.stderr)
        lines = out.stderr.strip().splitlines()
        assert len(lines) == 1 and out.stdout == "", (name, out.stderr, out.stdout)
        line = lines[0]
        assert line.startswith(
            f"phasedna {name}: error: neighbour backend 'pgvector' cannot "
            f"run: pgvector's library {server.library} stops with an "
            "illegal instruction on this CPU"
        ), line
        assert f"({probe.cpu_summary()})" in line
        assert 'make OPTFLAGS=""' in line and line.endswith("PHASEDNA_NEIGHBOR_BACKEND=exact")
    # the probes ran beside the server: it never crashed, and nothing was created in it
    assert server.crashes() == 0 and _started(url) == started
    assert _scalar(url, "SELECT count(*) FROM pg_extension WHERE extname = 'vector'") == 0


def test_the_api_answers_503_with_the_refusal(ud2) -> None:  # type: ignore[no-untyped-def]
    from fastapi.testclient import TestClient

    from service.app import create_app

    _, admin = ud2
    url = admin.create_database()
    settings = Settings(database_url=url, neighbor_backend="pgvector", workers=0)
    with TestClient(create_app(settings)) as client:
        r = client.get("/v1/meshes")
    assert r.status_code == 503 and r.json()["code"] == "unavailable"
    assert "stops with an illegal instruction on this CPU" in r.text


def test_a_server_without_pgvector_serves_exact_and_refuses_pgvector(absent) -> None:  # type: ignore[no-untyped-def]
    from service.cli import main

    server, admin = absent
    url = admin.create_database()
    _exact_round_trip(url)
    engine = make_engine(url)
    try:
        with pytest.raises(
            PgvectorUnavailable,
            match="needs the vector extension, which the "
            "PostgreSQL server does not have.*PHASEDNA_NEIGHBOR_BACKEND=exact",
        ):
            check_pgvector(engine)
    finally:
        engine.dispose()
    with pytest.raises(PgvectorUnavailable):
        storage_with_index(Settings(database_url=url, neighbor_backend="pgvector"), migrate=True)
    os.environ["PHASEDNA_NEIGHBOR_BACKEND"] = "pgvector"
    try:
        assert main(["migrate", "--db", url]) == 1
    finally:
        del os.environ["PHASEDNA_NEIGHBOR_BACKEND"]
    assert server.crashes() == 0


def test_the_probe_finds_the_server_binaries_and_names_this_cpu(ud2) -> None:  # type: ignore[no-untyped-def]
    server, admin = ud2
    url = admin.create_database()
    engine = make_engine(url)
    try:
        with engine.connect() as conn:
            found = probe.local_server(conn.connection.dbapi_connection)
    finally:
        engine.dispose()
    assert found is not None
    assert found.bindir == server.root / "bin" and found.library == server.library
    if os.geteuid() == 0:  # the scratch cluster runs as the server's own user
        import pwd

        assert found.uid == pwd.getpwnam("pgserver").pw_uid
    failure = probe.probe(found)
    assert (
        failure is not None and "illegal instruction" in failure and probe.cpu_summary() in failure
    )


@pytest.mark.skipif(
    wheel_library() is None or cpu_has_avx512(),
    reason="needs the wheel's AVX-512 library and a CPU without AVX-512",
)
def test_the_wheels_avx512_library_is_refused_on_this_cpu(tmp_path: Path) -> None:
    server = ScratchServer("wheel")
    try:
        url = PostgresAdmin(server.url(), server).create_database()
        engine = make_engine(url)
        try:
            with pytest.raises(
                PgvectorUnavailable,
                match="illegal instruction on this CPU "
                r"\(.*AVX2, no AVX-512\)",
            ):
                check_pgvector(engine, use_cache=False)
        finally:
            engine.dispose()
        _exact_round_trip(url)
        assert server.crashes() == 0
    finally:
        server.stop()


def test_local_and_remote_servers(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture, postgres
) -> None:  # type: ignore[no-untyped-def]
    for host in ("/tmp/socket-dir", "localhost", "127.0.0.1", "::1", None):
        assert probe._is_local_host(host)
    for host in ("db.example.org", "192.0.2.10", "2001:db8::1"):
        assert not probe._is_local_host(host)

    class Remote:  # a connection to another machine: local_server asks it nothing
        class info:  # noqa: N801 - psycopg's attribute
            host, hostaddr = "db.example.org", "192.0.2.10"

        def cursor(self) -> Any:
            raise AssertionError("a remote server was asked")

    assert probe.local_server(Remote()) is None
    # a server that cannot be probed from here: the catalogue is read, nothing is run, a warning
    monkeypatch.setattr(probe, "local_server", lambda _conn: None)
    url = postgres.create_database()
    engine = make_engine(url)
    try:
        with caplog.at_level(logging.WARNING, logger=probe.__name__):
            check_pgvector(engine)
        assert "was not probed (the server is not on this machine)" in caplog.text
    finally:
        engine.dispose()
        postgres.drop_database(url)


def test_a_success_is_remembered_per_library_and_cpu(
    ud2, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:  # type: ignore[no-untyped-def]
    server, _ = ud2
    local = probe.LocalServer(server.root / "bin", server.library, 0, 0)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setattr(probe, "_checked", {})
    runs: list[int] = []
    monkeypatch.setattr(probe, "probe", lambda s: runs.append(1))  # a library that works
    assert probe.probe_server(local) is None and len(runs) == 1
    cache = probe._cache_file(local)
    assert cache is not None and cache.exists()
    monkeypatch.setattr(probe, "_checked", {})  # another process: the file answers
    assert probe.probe_server(local) is None and len(runs) == 1
    monkeypatch.setattr(probe, "cpu_flags", lambda: {"sse2"})  # another CPU: probed again
    monkeypatch.setattr(probe, "_checked", {})
    assert probe._cache_file(local) != cache
    assert probe.probe_server(local) is None and len(runs) == 2
    monkeypatch.setattr(probe, "probe", lambda s: "it fails")  # failures are not remembered
    monkeypatch.setattr(probe, "cpu_flags", lambda: {"sse3"})
    monkeypatch.setattr(probe, "_checked", {})
    assert probe.probe_server(local) == "it fails"
    assert probe._cache_file(local) is not None and not probe._cache_file(local).exists()  # type: ignore[union-attr]
