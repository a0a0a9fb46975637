"""Indexing throughput: meshes per minute per core, local pool against a Dask cluster.

The same real meshes of the shared data folder (closed, one component, ``--min-vertices`` to
``--max-vertices`` vertices, the first ``--meshes`` of the catalogue) are indexed with the default
descriptor configuration into a fresh SQLite file per run, through :func:`index_collection`
(what ``phasedna index`` runs), by

- the local pool, ``--workers N`` for every N of ``--cores``;
- a ``distributed.LocalCluster`` of N worker processes with one thread each (``--dask``), or
  an existing cluster (``--dask-address``; N is then its thread count).

Two rates per run: over the whole run (start of the workers, hashing, storing included) and in
the steady state (between the first and the last stored mesh, so without the start-up). Per core
is divided by N. On a machine shared with other work a core is not the run's own, so the third
rate divides by the CPU time the worker processes really used (sampled with ``psutil``): what one
dedicated core gives. Runs are interleaved and repeated (``--repeat``), medians printed. From that
rate at the largest N follows the time of a million-mesh archive on ``--archive-cores`` dedicated
cores (compute-bound while the single writer keeps up: it stores one mesh per transaction).

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/index_throughput.py --meshes 40 --cores 1 2
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

DATA = REPO.parent / "shared" / "data"


def choose_meshes(n: int, lo: int, hi: int) -> list[dict[str, str]]:
    """The first ``n`` catalogue rows of closed one-component meshes with lo..hi vertices that
    the service loader accepts (so every run indexes the same meshes and none fails)."""
    from service.ingest.loader import parse_mesh

    rows = list(csv.DictReader((DATA / "CATALOG.tsv").open(), delimiter="\t"))
    chosen = []
    for r in rows:
        if r["is_watertight"] != "1" or r["components"] != "1":
            continue
        if not lo <= int(r["vertices"]) <= hi:
            continue
        try:
            parse_mesh((DATA / r["path"]).read_bytes(), r["path"])
        except Exception as exc:  # refused by the loader: not part of the set, and said so
            print(f"<!-- left out {r['path']}: {str(exc)[:80]} -->")
            continue
        chosen.append(r)
        if len(chosen) == n:
            return chosen
    raise SystemExit(f"only {len(chosen)} accepted catalogue meshes with {lo}..{hi} vertices")


def write_manifest(rows: list[dict[str, str]], folder: Path) -> Path:
    """A CSV manifest naming the meshes where they are (nothing is copied)."""
    manifest = folder / "manifest.csv"
    with manifest.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["path", "label", "name"])
        for r in rows:
            w.writerow([str((DATA / r["path"]).resolve()), r["class_label"], r["path"]])
    return manifest


class ChildCPU:
    """CPU seconds (user + system) of every process below this one, sampled while they run
    (worker processes of the pool, nannies and workers of a local Dask cluster)."""

    def __init__(self, every: float = 0.25) -> None:
        import psutil

        self._me = psutil.Process()
        self._seen: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, args=(every,), daemon=True)

    def sample(self) -> None:
        """Record the CPU time of every live descendant."""
        import psutil

        for p in self._me.children(recursive=True):
            with contextlib.suppress(psutil.Error):
                t = p.cpu_times()
                self._seen[p.pid] = max(self._seen.get(p.pid, 0.0), t.user + t.system)

    def _loop(self, every: float) -> None:
        while not self._stop.wait(every):
            self.sample()

    def __enter__(self) -> ChildCPU:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    @property
    def seconds(self) -> float:
        """Total CPU seconds seen (up to the last sample before each process ended)."""
        return sum(self._seen.values())


def run_once(manifest: Path, db: Path, cores: int, dask: Any) -> dict[str, Any]:
    """Index the manifest into a new database; rates in meshes per minute per core."""
    from service.batch.indexing import index_collection
    from service.settings import Settings

    stored: list[float] = []
    t0 = time.monotonic()
    with ChildCPU() as cpu:

        def on_stored(_name: str) -> None:
            stored.append(time.monotonic())
            cpu.sample()

        summary = index_collection(
            manifest,
            Settings(database_url=f"sqlite:///{db}", workers=0),
            collection="bench",
            workers=None if dask is not None else cores,
            dask=dask,
            on_stored=on_stored,
        )
    wall = time.monotonic() - t0
    if summary.failed or summary.interrupted:
        raise SystemExit("\n".join(summary.lines()))
    n = len(summary.indexed)
    steady = (n - 1) / (stored[-1] - stored[0]) * 60 if n > 1 and stored[-1] > stored[0] else 0.0
    return {
        "n": n,
        "wall": wall,
        "overall": n / wall * 60 / cores,
        "steady": steady / cores,
        "cpu": n / cpu.seconds * 60 if cpu.seconds > 0 else 0.0,
        "backend": summary.backend,
    }


def _run_kind(
    kind: str, manifest: Path, db: Path, cores: int, address: str | None
) -> dict[str, Any]:
    if kind == "local pool":
        return run_once(manifest, db, cores, None)
    if address:
        from distributed import Client

        with Client(address) as client:
            return run_once(manifest, db, sum(client.nthreads().values()), client)
    from distributed import LocalCluster

    with LocalCluster(
        n_workers=cores, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        return run_once(manifest, db, cores, cluster.scheduler_address)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", type=int, default=40)
    ap.add_argument("--min-vertices", type=int, default=500)
    ap.add_argument("--max-vertices", type=int, default=8000)
    ap.add_argument("--cores", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--no-dask", action="store_true", help="only the local pool")
    ap.add_argument("--dask-address", default=None, help="an existing scheduler instead")
    ap.add_argument("--repeat", type=int, default=2, help="runs per backend (medians)")
    ap.add_argument("--archive-cores", type=int, nargs="+", default=[2, 64, 1024])
    args = ap.parse_args(argv)

    rows = choose_meshes(args.meshes, args.min_vertices, args.max_vertices)
    verts = sorted(int(r["vertices"]) for r in rows)
    print(
        f"<!-- {len(rows)} meshes of {DATA.name}/, {verts[0]}..{verts[-1]} vertices, "
        f"median {verts[len(verts) // 2]} -->",
        flush=True,
    )
    print(
        "| backend | cores | meshes | wall s | meshes/min/core (whole run) | "
        "meshes/min/core (steady) | meshes per CPU-minute of the workers |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|")
    results: dict[tuple[str, int], list[dict[str, Any]]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        manifest = write_manifest(rows, folder)
        kinds = ["local pool"] + ([] if args.no_dask else ["dask"])
        for rep in range(args.repeat):  # interleaved, so a change of the machine's load is shared
            for cores in args.cores:
                for kind in kinds:
                    db = folder / f"{kind.replace(' ', '_')}_{cores}_{rep}.db"
                    r = _run_kind(kind, manifest, db, cores, args.dask_address)
                    results.setdefault((kind, cores), []).append(r)
                    print(
                        f"<!-- run {rep + 1}: {kind}, {cores} cores ({r['backend']}): "
                        f"{r['wall']:.1f} s, {r['overall']:.1f} / {r['steady']:.1f} / "
                        f"{r['cpu']:.1f} -->",
                        flush=True,
                    )
    best: dict[str, float] = {}
    for (kind, cores), runs in results.items():
        med = {
            k: statistics.median(r[k] for r in runs) for k in ("wall", "overall", "steady", "cpu")
        }
        if cores == max(args.cores):  # the per-core rate with the most workers measured
            best[kind] = med["cpu"]
        print(
            f"| {kind} | {cores} | {runs[0]['n']} | {med['wall']:.1f} | {med['overall']:.1f} | "
            f"{med['steady']:.1f} | {med['cpu']:.1f} |",
            flush=True,
        )
    print()
    print("| backend | cores | a million meshes |")
    print("|---|---:|---:|")
    for kind, rate in best.items():
        for n in args.archive_cores:
            hours = 1e6 / (rate * n) / 60 if rate > 0 else float("inf")
            when = f"{hours:.1f} h" if hours < 48 else f"{hours / 24:.1f} days"
            print(f"| {kind} | {n} | {when} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
