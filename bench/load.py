"""The service under load: a real ``phasedna serve`` (uvicorn on 127.0.0.1) over a 100k collection.

The collection is bulk-loaded (``service.store.bulk``) from the descriptors ``bench/nn_scale.py`` makes
out of the shared data meshes, then a server with no workers answers, per scenario and for 8 and
32 concurrent clients (threads with their own keep-alive connections), a bounded number of
requests within a bounded time:

- ``neighbors``: ``GET /v1/meshes/{random id}/neighbors?k=10``;
- ``list``: ``GET /v1/meshes?limit=50`` (whole database) and with ``collection=`` at a random
  offset;
- ``search``: ``POST /v1/search`` with a small mesh (the descriptor is computed per request in an
  isolated child, so this measures the compute slots, not the index);
- ``upload``: a burst of distinct small meshes (``POST /v1/meshes``; jobs stay queued).

Printed per scenario: requests, errors (must be 0), throughput, p50 / p95 / p99 latency.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/load.py --size 100000
    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/load.py --db postgresql+psycopg://...
    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/load.py --pgserver

``--pgserver`` starts a throwaway PostgreSQL server (the ``pgserver`` wheel of the dev extras, in
a temporary folder, deleted at the end) and runs on a new database of it.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import random
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def throwaway_postgres() -> Iterator[str]:
    """A new database on a PostgreSQL server started for this run; yields its SQLAlchemy URL."""
    import pgserver
    import psycopg
    from sqlalchemy.engine import make_url

    folder = Path(tempfile.mkdtemp(prefix="phasedna-load-pg-"))
    server = pgserver.get_server(folder / "data", cleanup_mode="delete")
    try:
        admin = make_url(server.get_uri("postgres"))
        with psycopg.connect(
            admin.set(drivername="postgresql").render_as_string(hide_password=False),
            autocommit=True,
        ) as conn:
            conn.execute("CREATE DATABASE phasedna_load")
        yield admin.set(drivername="postgresql+psycopg", database="phasedna_load").render_as_string(
            hide_password=False
        )
    finally:
        server.cleanup()
        shutil.rmtree(folder, ignore_errors=True)


def prepare(url: str, size: int) -> list[str]:
    """Bulk-load ``size`` descriptors into collection ``nn`` of ``url``; returns the mesh ids."""
    import nn_scale

    from service.settings import Settings
    from service.store.bulk import bulk_add_descriptors
    from service.store.storage import Storage

    real = nn_scale.real_descriptors(16, 3, 2)
    data, _ = nn_scale.synthesize(real, size, 1)
    ids: list[str] = []
    with Storage(Settings(database_url=url, workers=0), migrate=True) as st:
        for start in range(0, size, 100_000):
            ids += bulk_add_descriptors(
                st.engine, st.config_hash, "nn", nn_scale.KIND, data[start : start + 100_000]
            )
    return ids


def run_clients(
    base: str,
    clients: int,
    requests: int,
    seconds: float,
    make: Callable[[httpx.Client, int], httpx.Response],
) -> dict[str, float]:
    """``requests`` calls of ``make`` spread over ``clients`` threads, stopped after ``seconds``."""
    lat: list[float] = []
    errors = [0]
    counter = iter(range(requests))
    lock = threading.Lock()
    deadline = time.monotonic() + seconds

    def client() -> None:
        with httpx.Client(base_url=base, timeout=120) as c:
            while time.monotonic() < deadline:
                with lock:
                    i = next(counter, None)
                if i is None:
                    return
                t = time.perf_counter()
                try:
                    ok = make(c, i).status_code < 400
                except httpx.HTTPError:
                    ok = False
                dt = time.perf_counter() - t
                with lock:
                    lat.append(dt)
                    errors[0] += 0 if ok else 1

    t0 = time.perf_counter()
    threads = [threading.Thread(target=client) for _ in range(clients)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    wall = time.perf_counter() - t0
    ms = np.array(lat) * 1000 if lat else np.zeros(1)
    return {
        "n": len(lat),
        "errors": errors[0],
        "rps": len(lat) / wall,
        "p50": float(np.percentile(ms, 50)),
        "p95": float(np.percentile(ms, 95)),
        "p99": float(np.percentile(ms, 99)),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=100_000)
    ap.add_argument("--db", default=None, help="database URL (default: SQLite under var/)")
    ap.add_argument(
        "--pgserver", action="store_true", help="start a throwaway PostgreSQL server and run on it"
    )
    ap.add_argument("--clients", type=int, nargs="+", default=[8, 32])
    ap.add_argument("--requests", type=int, default=2000, help="per scenario and client count")
    ap.add_argument("--seconds", type=float, default=60.0, help="per scenario and client count")
    ap.add_argument("--search-requests", type=int, default=64)
    ap.add_argument(
        "--processes",
        type=int,
        default=1,
        help="HTTP processes of the server (phasedna serve --processes)",
    )
    ap.add_argument(
        "--scenarios",
        nargs="+",
        default=None,
        help="run only the scenarios whose names start with these words",
    )
    args = ap.parse_args(argv)
    if args.pgserver:
        with throwaway_postgres() as url:
            args.db = url
            return run(args)
    return run(args)


def run(args: argparse.Namespace) -> int:
    """Load the collection into ``args.db`` (or SQLite), start the server, run the scenarios."""
    import nn_scale

    from service.ingest.loader import mesh_to_bytes
    from solver import shapes

    url = args.db or f"sqlite:///{REPO / 'var' / f'load_{args.size}.db'}"
    t = time.perf_counter()
    made = REPO / "var" / f"nn_scale_{args.size}.db"  # the same collection, if nn_scale made it
    if args.db is None and made.exists():
        from sqlalchemy import create_engine, text

        shutil.copyfile(made, url.removeprefix("sqlite:///"))
        with create_engine(url).connect() as conn:
            ids = [r[0] for r in conn.execute(text("SELECT id FROM meshes"))]
    else:
        if args.db is None:
            Path(url.removeprefix("sqlite:///")).unlink(missing_ok=True)
        ids = prepare(url, args.size)
    print(f"<!-- bulk load of {len(ids):,} descriptors: {time.perf_counter() - t:.1f} s -->")
    port = _free_port()
    base = f"http://127.0.0.1:{port}"
    env = dict(os.environ)
    server = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "service.cli",
            "serve",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--db",
            url,
            "--workers",
            "0",
            "--processes",
            str(args.processes),
            "--log-level",
            "warning",
        ],
        cwd=REPO,
        env=env,
    )
    try:
        for _ in range(600):
            try:
                if httpx.get(base + "/healthz", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        t = time.perf_counter()
        kind = nn_scale.KIND  # the kind the collection was loaded with (not the default kind)
        for _ in range(8 * args.processes):  # new connections: each process loads its index
            r = httpx.get(
                f"{base}/v1/meshes/{ids[0]}/neighbors",
                params={"k": 10, "kind": kind},
                timeout=300,
                headers={"connection": "close"},
            )
            assert r.status_code == 200, r.text
        print(
            f"<!-- first neighbours queries (load the index in {args.processes} process(es)): "
            f"{time.perf_counter() - t:.2f} s -->"
        )
        rng = random.Random(0)
        query_mesh = mesh_to_bytes(*shapes.sphere(1), "obj")
        scenarios: dict[str, Callable[[httpx.Client, int], httpx.Response]] = {
            "neighbors": lambda c, i: c.get(
                f"/v1/meshes/{rng.choice(ids)}/neighbors", params={"k": 10, "kind": kind}
            ),
            "list (all)": lambda c, i: c.get("/v1/meshes", params={"limit": 50}),
            "list (collection, offset)": lambda c, i: c.get(
                "/v1/meshes",
                params={"limit": 50, "collection": "nn", "offset": rng.randrange(0, len(ids) - 50)},
            ),
            "search": lambda c, i: c.post(
                "/v1/search",
                files={"file": ("q.obj", query_mesh)},
                data={"k": "10", "collection": "nn", "kind": kind},
            ),
            "upload": lambda c, i: c.post(
                "/v1/meshes",
                files={
                    "file": (
                        "u.obj",
                        mesh_to_bytes(*shapes.torus(R=1.0 + 1e-4 * i, r=0.4, nu=12, nv=8), "obj"),
                    )
                },
                data={"collection": f"burst{port}"},
            ),
        }
        print("| scenario | clients | requests | errors | req/s | p50 ms | p95 ms | p99 ms |")
        print("|---|---:|---:|---:|---:|---:|---:|---:|")
        for name, make in scenarios.items():
            if args.scenarios and not any(name.startswith(w) for w in args.scenarios):
                continue
            for clients in args.clients:
                n = args.search_requests if name == "search" else args.requests
                row = run_clients(base, clients, n, args.seconds, make)
                print(
                    f"| {name} | {clients} | {row['n']} | {row['errors']} | {row['rps']:.0f} | "
                    f"{row['p50']:.1f} | {row['p95']:.1f} | {row['p99']:.1f} |",
                    flush=True,
                )
    finally:
        server.terminate()
        server.wait(60)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
