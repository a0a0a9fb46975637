"""Nearest-neighbour search at 10^4 .. 10^6 descriptors: exact against HNSW (hnswlib, faiss, pgvector).

Data, not uniform noise: real meshes of the shared data folder (closed, one component, 500 to
6000 vertices) are described with the default configuration, each also as ``--variants``
perturbed copies (vertex noise along random directions, 0.2-1 % of the bounding box, and a rigid
motion). A collection of N vectors is made of those real descriptors' classes: member = the
class's base descriptor plus a random combination of its observed perturbation deltas, plus
small isotropic noise, so the clusters have the shape real perturbations give them. Queries are
descriptors of held-back perturbed meshes (one more variant of each mesh, never in the
collection), each also perturbed the same way to give ``--queries`` distinct queries.

Per backend and size: build (exact: the matrix from the database; hnswlib / faiss: matrix + graph,
saved beside the database; pgvector: only the first query, since the bulk load into PostgreSQL
writes the embeddings and builds the HNSW index, timed with that load),
memory (resident growth of the process while a new index answers its first query), cold start
(a new ``Storage`` answering its first query from the database: exact reads the matrix, the
graph backends also load the saved graph, pgvector has nothing to load), p50 / p99 latency of
one k=10 query, and recall@10 against exact (by mesh name, so databases can differ).

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/nn_scale.py --sizes 10000 100000 1000000

The collection is bulk-loaded into an SQLite file under ``var/`` (or ``--db URL``); the pgvector
backend needs PostgreSQL: ``--pg URL``, or a server started with ``pgserver`` in ``var/``.
"""

from __future__ import annotations

import argparse
import csv
import gc
import os
import resource
import shutil
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

DATA = REPO.parent / "shared" / "data"
CACHE = REPO / "var" / "nn_scale_descriptors.npz"
KIND = "ext_shapedna"


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _describe_one(args: tuple[str, int, int, str]) -> tuple[str, int, np.ndarray | None]:
    path, variant, seed, kind = args  # the kind travels with the task: a spawned worker
    # imports this module afresh, with the default KIND
    from service.ingest.loader import parse_mesh
    from service.jobs.compute import describe_mesh
    from service.settings import load_config
    from solver import shapes
    from solver.mesh import SurfaceMesh

    try:
        mesh = parse_mesh((DATA / path).read_bytes(), filename=path).mesh
        v = mesh.vertices.copy()
        if variant > 0:
            rng = np.random.default_rng(seed)
            extent = float(np.ptp(v, axis=0).max())
            v = v + rng.normal(size=v.shape) * extent * rng.uniform(0.002, 0.01)
            v = shapes.rigid_motion(v, seed=seed)
        d = describe_mesh(SurfaceMesh(v, mesh.faces), load_config(None))
        return path, variant, np.asarray(d.vector(kind), np.float32)
    except Exception as exc:  # a mesh the solver refuses is left out, and said so
        print(f"  skipped {path} (variant {variant}): {exc}", flush=True)
        return path, variant, None


def real_descriptors(n_meshes: int, variants: int, jobs: int) -> dict[str, np.ndarray]:
    """Per mesh path: (variants + 2, dim) descriptors (base, variants, one held-back variant)."""
    if CACHE.exists():
        z = np.load(CACHE, allow_pickle=False)
        got = {k: z[k] for k in z.files}
        if len(got) >= n_meshes and all(a.shape[0] == variants + 2 for a in got.values()):
            return dict(list(got.items())[:n_meshes])
    rows = list(csv.DictReader((DATA / "CATALOG.tsv").open(), delimiter="\t"))
    chosen = [
        r["path"]
        for r in rows
        if r["is_watertight"] == "1"
        and r["components"] == "1"
        and 500 <= int(r["vertices"]) <= 6000
    ][: n_meshes + 8]
    tasks = [(p, j, 1000 * i + j, KIND) for i, p in enumerate(chosen) for j in range(variants + 2)]
    print(f"describing {len(chosen)} meshes x {variants + 2} ...", flush=True)
    import multiprocessing as mp

    with mp.get_context("spawn").Pool(jobs) as pool:
        results = pool.map(_describe_one, tasks)
    by_path: dict[str, list[np.ndarray | None]] = {}
    for path, _j, vec in sorted(results, key=lambda t: (t[0], t[1])):
        by_path.setdefault(path, []).append(vec)
    out = {
        p.replace("/", "__"): np.stack(v)
        for p, v in by_path.items()
        if all(x is not None for x in v)
    }  # type: ignore[misc]
    out = dict(list(out.items())[:n_meshes])
    CACHE.parent.mkdir(exist_ok=True)
    np.savez(CACHE, **out)
    return out


def synthesize(
    real: dict[str, np.ndarray], n: int, n_queries: int, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """(n, dim) collection and (n_queries, dim) queries around the real descriptors."""
    rng = np.random.default_rng(seed)
    classes = list(real.values())
    base = np.stack([c[0] for c in classes]).astype(np.float64)
    deltas = [c[1:-1].astype(np.float64) - c[0] for c in classes]
    held = np.stack([c[-1] for c in classes]).astype(np.float64)
    scale = np.array([np.linalg.norm(d, axis=1).mean() for d in deltas])

    def members(centres: np.ndarray, cls: np.ndarray) -> np.ndarray:
        w = rng.normal(size=(len(cls), deltas[0].shape[0])) * 1.5
        out = centres[cls] + np.einsum("nv,nvd->nd", w, np.stack([deltas[c] for c in cls]))
        noise = rng.normal(size=out.shape) * (0.3 * scale[cls] / np.sqrt(out.shape[1]))[:, None]
        return (out + noise).astype(np.float32)

    cls = rng.integers(0, len(classes), size=n)
    data = np.concatenate([members(base, cls[i : i + 200_000]) for i in range(0, n, 200_000)])
    qcls = rng.integers(0, len(classes), size=n_queries)
    return data, members(held, qcls)


def load_collection(
    url: str, data: np.ndarray, batch: int = 100_000, backend: str = "exact"
) -> list[str]:
    """Bulk-load ``data`` as collection "nn" (names ``v<row>``) in batches of ``batch`` rows,
    by a process with neighbour ``backend``.

    Into PostgreSQL for pgvector (``backend="pgvector"``: only such a process writes
    embeddings) the whole collection is one batch: the first batch of a new space builds its
    HNSW index after the rows, later batches would insert into that index row by row."""
    from service.settings import Settings
    from service.store.bulk import bulk_add_descriptors
    from service.store.storage import Storage

    names = [f"v{i}" for i in range(len(data))]
    settings = Settings(database_url=url, workers=0, neighbor_backend=backend)  # type: ignore[arg-type]
    with Storage(settings, migrate=True) as st:
        for start in range(0, len(data), batch):
            bulk_add_descriptors(
                st.engine,
                st.config_hash,
                "nn",
                KIND,
                data[start : start + batch],
                names[start : start + batch],
            )
        from solver.blocks import CALIBRATED_KINDS

        if KIND in CALIBRATED_KINDS:  # measure and freeze the collection's metric
            st.calibrate("nn")
    return names


def _holds(url: str, n: int) -> bool:
    """Whether the database at ``url`` already holds the ``n`` descriptors of collection "nn"."""
    from sqlalchemy import create_engine, text

    if url.startswith("sqlite:///") and not Path(url[len("sqlite:///") :]).exists():
        return False
    engine = create_engine(url)
    try:
        with engine.connect() as c:
            got = c.execute(
                text("SELECT COUNT(*) FROM descriptors WHERE collection = 'nn' AND kind = :k"),
                {"k": KIND},
            ).scalar()
        return int(got or 0) == n
    except Exception:
        return False
    finally:
        engine.dispose()


def _storage(url: str, backend: str):  # type: ignore[no-untyped-def]
    from service.retrieval.backends import storage_with_index
    from service.settings import Settings

    return storage_with_index(
        Settings(database_url=url, workers=0, neighbor_backend=backend),  # type: ignore[arg-type]
        migrate=True,
    )


def _search(index, queries: np.ndarray, k: int) -> tuple[list[float], list[list[str]]]:  # type: ignore[no-untyped-def]
    lat, answers = [], []
    # raw descriptors in the collection's calibrated metric (the identity for a plain kind),
    # as Storage.search does; outside the timed part
    queries = np.stack([index.calibrated("nn", KIND, q) for q in queries])
    for q in queries:
        t = time.perf_counter()
        got = index.query("nn", KIND, q, k)
        lat.append(time.perf_counter() - t)
        answers.append([g.name for g in got])
    return lat, answers


def _row(
    lat: list[float], answers: list[list[str]], truth: list[list[str]] | None, k: int
) -> dict[str, float]:
    recall = (
        1.0
        if truth is None
        else float(np.mean([len(set(a) & set(b)) / k for a, b in zip(answers, truth, strict=True)]))
    )
    ms = np.array(lat) * 1000
    return {
        "p50_ms": float(np.percentile(ms, 50)),
        "p99_ms": float(np.percentile(ms, 99)),
        "recall": recall,
    }


def _set_ef(index, ef: int) -> None:  # type: ignore[no-untyped-def]
    """Search beam ``ef`` for the graph backends (no rebuild: a search-time parameter)."""
    if hasattr(index, "params"):  # the HnswParams the index's graphs search with
        index.params.ef_search = ef
    else:  # pgvector: a session setting, made when the index's connection opens
        index.ef_search = ef
        index._drop_connection()


def measure(
    url: str,
    backend: str,
    queries: np.ndarray,
    truth: list[list[str]] | None,
    k: int = 10,
    sweep: list[int] | None = None,
) -> tuple[dict[str, float], list[list[str]], list[tuple[int, dict[str, float]]]]:
    """Build, cold start, memory, latency and recall of ``backend`` on the collection at ``url``;
    then latency and recall at each search beam of ``sweep`` on the same (warm) index."""
    if url.startswith("sqlite:///"):  # build from scratch: no graph or snapshot of earlier runs
        db = url[len("sqlite:///") :]
        for folder in (Path(db + ".graphs"), Path(db + ".matrices")):
            shutil.rmtree(folder, ignore_errors=True)
    st = _storage(url, backend)
    q0 = st.index.calibrated("nn", KIND, queries[0])
    t0 = time.perf_counter()
    assert len(st.index.query("nn", KIND, q0, k)) == k  # builds (and saves) the index
    build = time.perf_counter() - t0
    st.close()
    del st
    gc.collect()
    rss0 = _rss_mb()
    t0 = time.perf_counter()
    st = _storage(url, backend)
    first = st.index.query("nn", KIND, q0, k)  # cold: from the database (+ saved graph)
    cold = time.perf_counter() - t0
    mem = _rss_mb() - rss0
    assert len(first) == k
    loaded = getattr(st.index, "graph_loads", None)
    lat, answers = _search(st.index, queries, k)
    swept = []
    if backend != "exact":
        for ef in sweep or []:
            _set_ef(st.index, ef)
            swept.append((ef, _row(*_search(st.index, queries, k), truth, k)))
    st.close()
    return (
        {
            "build_s": build,
            "cold_s": cold,
            "mem_mb": mem,
            "loaded": loaded,
            **_row(lat, answers, truth, k),
        },
        answers,
        swept,
    )


def _postgres(url: str | None, keep: bool, shared_buffers: str):  # type: ignore[no-untyped-def]
    """(admin URL, server handle or None): ``url`` itself, or a pgserver started under var/
    (``var/nn_scale_pg``, stopped but kept at the end, with ``keep``) with ``shared_buffers``
    set (restarted once if it differs): a deployment sizes it to hold the HNSW index."""
    if url:
        return url, None
    import pgserver
    import psycopg

    # without ``keep`` a folder of this run's own (a server shared with another run would be
    # stopped by it), deleted by main() at the end
    folder = REPO / "var" / ("nn_scale_pg" if keep else f"nn_scale_pg_{os.getpid()}")
    server = pgserver.get_server(folder, cleanup_mode="stop")
    with psycopg.connect(server.get_uri("postgres"), autocommit=True) as conn:
        now = conn.execute("SHOW shared_buffers").fetchone()[0]  # type: ignore[index]
        if now != shared_buffers:
            conn.execute(f"ALTER SYSTEM SET shared_buffers = '{shared_buffers}'")  # type: ignore[arg-type]
    if now != shared_buffers:
        server.cleanup()  # stopped, started again with the setting
        server = pgserver.get_server(folder, cleanup_mode="stop")
    return server.get_uri("postgres").replace("postgresql://", "postgresql+psycopg://"), server


def _pg_database(admin: str, name: str) -> str:
    from sqlalchemy.engine import make_url

    return make_url(admin).set(database=name).render_as_string(hide_password=False)


def _fresh_pg_database(admin: str, name: str) -> str:
    import psycopg
    from sqlalchemy.engine import make_url

    u = make_url(admin)
    conninfo = u.set(drivername="postgresql").render_as_string(hide_password=False)
    with psycopg.connect(conninfo, autocommit=True) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')  # type: ignore[arg-type]
        conn.execute(f'CREATE DATABASE "{name}"')  # type: ignore[arg-type]
    return u.set(database=name).render_as_string(hide_password=False)


def main(argv: list[str] | None = None) -> int:
    global KIND, CACHE
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000])
    ap.add_argument("--backends", nargs="+", default=["exact", "hnswlib", "faiss", "pgvector"])
    ap.add_argument("--meshes", type=int, default=16)
    ap.add_argument("--variants", type=int, default=3)
    ap.add_argument("--queries", type=int, default=300)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--db", default=None, help="database URL (default: SQLite under var/)")
    ap.add_argument(
        "--keep",
        action="store_true",
        help="reuse var/nn_scale_N.db (and the PostgreSQL database nn_scale_N of "
        "a server kept in var/nn_scale_pg) when it holds N descriptors",
    )
    ap.add_argument(
        "--shared-buffers",
        default="2GB",
        help="shared_buffers of the pgserver started for pgvector (default 2GB)",
    )
    ap.add_argument(
        "--ef-search",
        type=int,
        nargs="*",
        default=[],
        help="search beams to measure again on each graph backend's warm index",
    )
    ap.add_argument(
        "--pg",
        default=None,
        help="PostgreSQL admin URL for pgvector (default: a pgserver under var/)",
    )
    ap.add_argument(
        "--kind",
        default=KIND,
        help=f"descriptor kind searched (default {KIND}); a calibrated kind "
        "(blocks) is searched under the collection's calibration",
    )
    args = ap.parse_args(argv)
    if args.kind != KIND:
        KIND = args.kind
        CACHE = CACHE.with_name(f"nn_scale_descriptors_{KIND}.npz")

    args.backends = ["exact"] + [b for b in args.backends if b != "exact"]  # exact gives truth
    real = real_descriptors(args.meshes, args.variants, args.jobs)
    dim = next(iter(real.values())).shape[1]
    from service.retrieval.approximate import HnswParams

    print(f"<!-- graph parameters {HnswParams()} -->")
    print(
        f"{len(real)} real meshes, {KIND} dim {dim}; load average "
        f"{' '.join(f'{x:.1f}' for x in os.getloadavg())}",
        flush=True,
    )
    print("| N | backend | build s | cold start s | memory MB | p50 ms | p99 ms | recall@10 |")
    print("|---:|---|---:|---:|---:|---:|---:|---:|")
    pg = _postgres(args.pg, args.keep, args.shared_buffers) if "pgvector" in args.backends else None
    try:
        for n in args.sizes:
            data, queries = synthesize(real, n, args.queries)
            url = args.db or f"sqlite:///{REPO / 'var' / f'nn_scale_{n}.db'}"
            if args.db is None and not (args.keep and _holds(url, n)):
                for p in (REPO / "var").glob(f"nn_scale_{n}.db*"):
                    shutil.rmtree(p) if p.is_dir() else p.unlink()
            if not (args.keep and _holds(url, n)):
                t = time.perf_counter()
                load_collection(url, data)
                print(f"<!-- N={n}: bulk load {time.perf_counter() - t:.1f} s -->", flush=True)
            truth = None
            for backend in args.backends:
                at = url
                if backend == "pgvector":
                    assert pg is not None
                    at = _pg_database(pg[0], f"nn_scale_{n}")
                    if not (args.keep and _holds(at, n)):
                        at = _fresh_pg_database(pg[0], f"nn_scale_{n}")
                        t = time.perf_counter()
                        load_collection(at, data, batch=len(data), backend="pgvector")
                        print(
                            f"<!-- N={n}: bulk load into PostgreSQL "
                            f"{time.perf_counter() - t:.1f} s -->",
                            flush=True,
                        )
                row, answers, swept = measure(at, backend, queries, truth, sweep=args.ef_search)
                if backend == "exact":
                    truth = answers
                print(
                    f"| {n:,} | {backend} | {row['build_s']:.2f} | {row['cold_s']:.2f} | "
                    f"{row['mem_mb']:.0f} | {row['p50_ms']:.2f} | {row['p99_ms']:.2f} | "
                    f"{row['recall']:.3f} |",
                    flush=True,
                )
                for ef, r in swept:
                    print(
                        f"| {n:,} | {backend}, ef_search {ef} | | | | {r['p50_ms']:.2f} | "
                        f"{r['p99_ms']:.2f} | {r['recall']:.3f} |",
                        flush=True,
                    )
                if row["loaded"] is not None:
                    print(
                        f"<!-- {backend}: saved graphs loaded at cold start: {row['loaded']};"
                        f" load average {os.getloadavg()[0]:.1f} -->",
                        flush=True,
                    )
    finally:
        if pg is not None and pg[1] is not None:
            pg[1].cleanup()
            if not args.keep:
                shutil.rmtree(pg[1].pgdata, ignore_errors=True)
    ru = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(
        f"<!-- peak RSS {ru:.0f} MB; load average "
        f"{' '.join(f'{x:.1f}' for x in os.getloadavg())} -->"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
