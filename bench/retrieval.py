"""Retrieval benchmark: plain Shape-DNA / HKS against their phase-extended versions.

Three collections go through the same pipeline as ``phasedna index`` + ``phasedna bench``
(service.indexing into an SQLite database, then service.benchmark), one collection each:

(a) ``labelled``: the labelled pose collections of the shared data folder (``labeled.csv``: 8
    classes, 68 meshes; near-isometric poses within a class). Files that are not valid 2-manifolds
    are reported as failed and left out, as the indexer does.
(b) ``topology``: every genus >= 1 model of the catalogue is a class; its members are the model
    under a rigid motion, a rigid motion with scaling, a remeshing (1-to-4 subdivision then
    decimation to another face count), vertex noise along the normals, and a mild non-rigid
    deformation (``solver.shapes.deform``).
(c) ``hard``: synthetic implicit surfaces where the classes differ only in the thickness of one
    handle (a tube attached to a random ellipsoid, tube radius 0.12 / 0.16 / 0.20; paper Fig. 8
    thickens the kitten's tail) or only in which of two handles is the thinner one (an elongated
    ellipsoid with a handle at its long end and one at its side, radii 0.12 and 0.20 swapped).
    Within a class the body (ellipsoid axes), the grid resolution, a mild deformation, a rigid
    motion and the scale vary, so the phase-0 spectrum changes within a class about as much as
    between classes.

Meshes above ``--max-faces`` (default 6000) are decimated with topology preserved
(``service.loader.decimate``; the indexer's ``--max-faces``), so the run fits in ~15 minutes on two
cores. Derived meshes and the database live in ``--work`` (default: a temporary folder), never in
the repository. Sets (a) and (b) need the data folder (``--data``, default ``../shared/data`` next
to the repository) and are skipped with a message when it is absent; (c) needs nothing.

    .venv/bin/python bench/retrieval.py [--sets labelled,topology,hard] [--configs]
        [--workers 2] [--max-faces 6000] [--out bench/out/retrieval] [--readme bench/README.md]

``--configs`` also indexes (c), and (b) for some, with alternative descriptor configurations
(k, steps, G; :data:`ALTERNATIVES`) to compare with the default, and times ``describe`` for each. ``--readme`` rewrites the "## Retrieval" section of that file with
the tables of this run.
"""

from __future__ import annotations

import os

# One BLAS thread in this process too (the cost comparison below times describe() here); set
# before numpy is imported.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import csv  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / "shared" / "data"
SETS = ("labelled", "topology", "hard")

#: Genus >= 1 models of the catalogue used as classes of set (b) (path, class name). Left out:
#: MeshesRA/kitten.off (damaged: 131 holes, pinch vertices; the clean main component is used),
#: MeshesRA/24.off (the same mesh as PatchEncoder/eight.off), knot.off and cow.obj (pinch
#: vertices), truck.obj (non-manifold).
TOPOLOGY_MODELS = (
    ("submesh/kitten_main_component.off", "kitten"),
    ("common-3d-test-models/rocker-arm.obj", "rocker-arm"),
    ("LaPy/torus.off", "torus-lapy"),
    ("odedstein-meshes/torus.obj", "torus-odedstein"),
    ("PatchEncoder/eight.off", "eight"),
    ("odedstein-meshes/skull_low_resolution.obj", "skull"),
    ("libigl-tutorial-data/3holes.off", "3holes"),
    ("PatchEncoder/genus3.off", "genus3"),
    ("libigl-tutorial-data/fertility.off", "fertility"),
    ("MeshesRA/670_loop10.off", "670_loop10"),
    ("MeshesRA/Botijo.off", "botijo"),
    ("DiscreteGradientExplorer/9handles.off", "9handles"),
)

#: Alternative configurations compared with the default by ``--configs``, and the sets each one
#: is run on: fewer eigenvalues, coarser or finer phase sampling, one or three phase families.
ALTERNATIVES: dict[str, tuple[dict[str, int], tuple[str, ...]]] = {
    "k20-s3-G2": ({"k": 20, "steps": 3, "generators": 2}, ("topology", "hard")),
    "k10-s5-G2": ({"k": 10, "steps": 5, "generators": 2}, ("topology", "hard")),
    "k30-s5-G1": ({"k": 30, "steps": 5, "generators": 1}, ("hard",)),
    "k30-s9-G3": ({"k": 30, "steps": 9, "generators": 3}, ("hard",)),
}


# -- synthetic handles (set c) ---------------------------------------------------------------------
@dataclass(frozen=True)
class Handle:
    """A torus tube attached to an ellipsoid: it leaves along ``direction``; its ring lies in the
    plane spanned by ``direction`` and ``tangent``."""

    direction: tuple[float, float, float]
    tangent: tuple[float, float, float]
    radius: float
    ring: float = 0.55
    lift: float = 0.25


def _handles_field(axes: np.ndarray, handles: list[Handle], blend: float = 0.04):
    """Smooth union of an ellipsoid (approximate distance) and torus tubes."""
    parts = []
    for h in handles:
        n = np.asarray(h.direction, float)
        n /= np.linalg.norm(n)
        t = np.asarray(h.tangent, float)
        t -= (t @ n) * n
        t /= np.linalg.norm(t)
        surface = n / np.sqrt(((n / axes) ** 2).sum())  # ellipsoid point along n
        parts.append((surface + h.lift * n, n, t, np.cross(n, t), h.ring, h.radius))

    def field(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        p = np.stack([x, y, z], axis=-1)
        d = [(np.sqrt(((p / axes) ** 2).sum(axis=-1)) - 1.0) * axes.min()]
        for c, n, t, w, ring, radius in parts:
            q = p - c
            d.append(np.sqrt((np.hypot(q @ n, q @ t) - ring) ** 2 + (q @ w) ** 2) - radius)
        stack = np.stack(d)
        m = stack.min(axis=0)
        return m - blend * np.log(np.exp(-(stack - m) / blend).sum(axis=0))

    return field


def handle_surface(axes, handles: list[Handle], step: float):
    """Triangulated ellipsoid with handles (marching tetrahedra, grid step ``step``)."""
    from solver import shapes

    axes = np.asarray(axes, float)
    half = axes + max(h.lift + h.ring + h.radius for h in handles) + 2 * step
    cells = tuple(int(c) for c in np.ceil(2 * half / step))
    return shapes.implicit_surface(_handles_field(axes, handles), np.array([-half, half]),
                                   resolution=cells)


def build_hard(folder: Path, max_faces: int, members: int = 6) -> Path:
    """Set (c): write the meshes and their manifest; returns the manifest path."""
    from service.loader import decimate, mesh_to_bytes
    from solver import SurfaceMesh, shapes

    rng = np.random.default_rng(2024)
    steps = np.linspace(0.05, 0.065, members)
    classes: dict[str, tuple[tuple[float, float, float], list[Handle]]] = {}
    for rho in (0.12, 0.16, 0.20):
        classes[f"handle-{rho:.2f}"] = ((1.0, 1.0, 1.0), [Handle((1, 0, 0), (0, 0, 1), rho)])
    long_axes = (1.35, 1.0, 0.85)
    for name, (rx, ry) in {"thin-at-end": (0.12, 0.20), "thin-at-side": (0.20, 0.12)}.items():
        classes[name] = (long_axes, [Handle((1, 0, 0), (0, 0, 1), rx),
                                     Handle((0, 1, 0), (0, 0, 1), ry)])
    rows = []
    folder.mkdir(parents=True, exist_ok=True)
    for label, (axes0, handles) in classes.items():
        for i in range(members):
            axes = np.asarray(axes0) * (1.0 + rng.uniform(-0.12, 0.12, 3))
            v, f = handle_surface(axes, handles, float(steps[i]))
            v = shapes.deform(v, amplitude=0.015, seed=int(rng.integers(1 << 30)))
            mesh = decimate(SurfaceMesh(v, f), max_faces)
            v = shapes.rigid_motion(mesh.vertices, seed=int(rng.integers(1 << 30)),
                                    scale=float(rng.uniform(0.5, 3.0)))
            path = folder / f"{label}-{i}.ply"
            path.write_bytes(mesh_to_bytes(v, mesh.faces, "ply", binary=True))
            rows.append((str(path), label, path.name))
    return _write_manifest(folder / "manifest.csv", rows)


# -- topology-rich set (b) ---------------------------------------------------------------------------
def _vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for j in range(3):
        np.add.at(n, f[:, j], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def build_topology(data: Path, folder: Path, max_faces: int) -> tuple[Path, list[str]]:
    """Set (b): five members per genus >= 1 model; returns the manifest and skipped models."""
    from service.loader import MeshLoadError, decimate, mesh_to_bytes, parse_mesh
    from solver import MeshError, SurfaceMesh, shapes

    rows, skipped = [], []
    folder.mkdir(parents=True, exist_ok=True)
    for k, (rel, label) in enumerate(TOPOLOGY_MODELS):
        src = data / rel
        try:
            base = decimate(parse_mesh(src.read_bytes(), src.name).mesh, max_faces)
        except (OSError, MeshLoadError) as exc:
            skipped.append(f"{rel}: {getattr(exc, 'code', type(exc).__name__)}")
            continue
        v, f = np.asarray(base.vertices), np.asarray(base.faces)
        h = base.mean_edge_length
        members = [
            shapes.rigid_motion(v, seed=100 + k),
            shapes.rigid_motion(v, seed=200 + k, scale=3.7),
        ]
        try:  # remeshing: subdivide 1-to-4, then decimate to another face count
            sv, sf = shapes.subdivide(v, f)
            re = decimate(SurfaceMesh(sv, sf), int(0.8 * max_faces))
            remeshed = (shapes.rigid_motion(re.vertices, seed=300 + k), re.faces)
        except (MeshLoadError, MeshError) as exc:
            skipped.append(f"{rel} remeshing: {getattr(exc, 'code', exc)}")
            remeshed = None
        noise = np.random.default_rng(400 + k).normal(0.0, 0.05 * h, len(v))
        members.append(shapes.rigid_motion(v + noise[:, None] * _vertex_normals(v, f),
                                           seed=500 + k))
        members.append(shapes.rigid_motion(shapes.deform(v, amplitude=0.015, seed=k),
                                           seed=600 + k))
        meshes = [(m, f) for m in members] + ([remeshed] if remeshed is not None else [])
        for i, (mv, mf) in enumerate(meshes):
            path = folder / f"{label}-{i}.ply"
            path.write_bytes(mesh_to_bytes(mv, mf, "ply", binary=True))
            rows.append((str(path), label, path.name))
    return _write_manifest(folder / "manifest.csv", rows), skipped


def build_labelled(data: Path, folder: Path) -> Path:
    """Set (a): a manifest pointing at the labelled files of the data folder (no copies)."""
    rows = []
    with (data / "labeled.csv").open(newline="") as fh:
        for row in csv.DictReader(fh):
            rows.append((str(data / row["path"]), row["label"], row["path"]))
    folder.mkdir(parents=True, exist_ok=True)
    return _write_manifest(folder / "manifest.csv", rows)


def _write_manifest(path: Path, rows: list[tuple[str, str, str]]) -> Path:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["path", "label", "name"])
        w.writerows(rows)
    return path


# -- running -----------------------------------------------------------------------------------------
@dataclass
class SetResult:
    name: str
    config_name: str
    config_json: str
    n_meshes: int
    n_classes: int
    failed: list[str]
    seconds: float
    overall: dict[str, dict[str, float]]
    per_class_map: dict[str, dict[str, float]]


def run_set(name: str, manifest: Path, db: Path, config_name: str, config_json: str | None,
            workers: int, max_faces: int, out: Path) -> SetResult:
    from service.benchmark import run_benchmark
    from service.indexing import Progress, discover, index_collection
    from service.settings import Settings
    from service.storage import Storage

    settings = Settings(database_url=f"sqlite:///{db}", workers=0, descriptor_config=config_json)
    total = len(discover(manifest))
    print(f"\n== {name} [{config_name}]: indexing {total} meshes", flush=True)
    progress = Progress(total, sys.stderr, tty=False)
    summary = index_collection(manifest, settings, collection=name, workers=workers,
                               max_faces=max_faces, progress=progress)
    for line in summary.lines():
        print(line)
    storage = Storage(settings)
    try:
        result, _ = run_benchmark(storage, name, None, out / f"{name}-{config_name}")
        cfg_text = storage.config.to_json()
    finally:
        storage.close()
    overall = {kind: dict(r.overall) for kind, r in result.results.items()}
    per_class = {kind: {label: v["map"] for label, v in r.per_class.items()}
                 for kind, r in result.results.items()}
    return SetResult(name, config_name, cfg_text, result.data.n_meshes,
                     len(set(result.data.labels)),
                     [f"{f.name} ({f.code})" for f in summary.failed], summary.seconds, overall,
                     per_class)


def measure_costs(samples: list[Path], configs: dict[str, str | None],
                  repeats: int = 1) -> dict[str, float]:
    """Mean seconds of one ``describe`` per sample mesh and configuration, measured in this
    process with the configurations interleaved per mesh (so machine load affects all alike)."""
    from service import compute
    from service.loader import parse_mesh

    meshes = [parse_mesh(p.read_bytes(), p.name).mesh for p in samples]
    total = dict.fromkeys(configs, 0.0)
    for mesh in meshes:
        for _ in range(repeats):
            for name, cfg in configs.items():
                t = time.perf_counter()
                compute.describe_mesh(mesh, compute.load_config(cfg))
                total[name] += time.perf_counter() - t
    n = max(1, len(meshes) * repeats)
    return {name: t / n for name, t in total.items()}


def _table(r: SetResult) -> list[str]:
    from service.metrics import METRIC_NAMES

    names = {"nn": "NN", "ft": "FT", "st": "ST", "e": "E", "dcg": "DCG", "map": "mAP"}
    out = ["| kind | " + " | ".join(names[m] for m in METRIC_NAMES) + " |",
           "|---|" + "---:|" * len(METRIC_NAMES)]
    for kind in ("shapedna", "ext_shapedna", "hks", "ext_hks"):
        if kind in r.overall:
            out.append(f"| {kind} | " + " | ".join(f"{r.overall[kind][m]:.3f}"
                                                   for m in METRIC_NAMES) + " |")
    return out


def render(results: list[SetResult], command: str, max_faces: int, skipped: list[str],
           total_seconds: float, costs: dict[str, float] | None = None,
           cost_note: str = "") -> str:
    from solver import DescriptorConfig

    default = [r for r in results if r.config_name == "default"]
    lines = [
        "## Retrieval",
        "",
        "Leave-one-out retrieval (Princeton Shape Benchmark metrics, `service.metrics`; Euclidean "
        "distance as in the search) of plain Shape-DNA / HKS (phase 0 only) against the "
        "phase-extended `ext_shapedna` / `ext_hks`. Produced by `bench/retrieval.py` (its "
        "docstring describes the three collections) with",
        "",
        f"    {command}",
        "",
        f"Descriptor configuration (`DescriptorConfig()`, the default): `{DescriptorConfig().to_json()}`.",
        f"Meshes above {max_faces} faces are decimated with their topology kept (`--max-faces "
        f"{max_faces}` of `phasedna index`); whole run {total_seconds / 60:.1f} min on 2 cores.",
        "",
    ]
    titles = {
        "labelled": "(a) labelled pose collections of the data folder",
        "topology": "(b) topology-rich set: genus >= 1 models, each a class (rigid motion, "
                    "scaling, remeshing, noise, deformation)",
        "hard": "(c) hard synthetic set: handle thickness / which handle is thinner",
    }
    for r in default:
        lines += [f"### {titles.get(r.name, r.name)}", "",
                  f"{r.n_meshes} meshes in {r.n_classes} classes, indexed in {r.seconds:.0f} s."]
        if r.failed:
            lines.append(f"Left out by the indexer ({len(r.failed)}): " + ", ".join(r.failed) + ".")
        lines += [""] + _table(r) + [""]
    if skipped:
        lines += ["Not used for (b): " + "; ".join(skipped) + ".", ""]
    compared = [r for r in results if r.config_name != "default"]
    if compared:
        lines += ["### Configurations (mAP)", "",
                  "| set | config | shapedna | ext_shapedna | hks | ext_hks | s / mesh | "
                  "index wall time |",
                  "|---|---|---:|---:|---:|---:|---:|---:|"]
        for r in sorted(results, key=lambda r: (r.name, r.config_name != "default",
                                                 r.config_name)):
            if r.name not in {c.name for c in compared}:
                continue
            cfg = json.loads(r.config_json)
            desc = f"{r.config_name} (k={cfg['k']}, steps={cfg['steps']}, G={cfg['generators']})"
            cost = f"{costs[r.config_name]:.1f}" if costs and r.config_name in costs else "-"
            lines.append(f"| {r.name} | {desc} | " + " | ".join(
                f"{r.overall[k]['map']:.3f}" for k in ("shapedna", "ext_shapedna", "hks",
                                                         "ext_hks"))
                + f" | {cost} | {r.seconds:.0f} s |")
        lines += ["", "s / mesh: " + cost_note + "; index wall time: the set indexed with 2 "
                  "workers on a shared machine (load varies between rows).", ""]
    lines += findings(results, costs)
    return "\n".join(lines)


#: ext_shapedna mAP differences below this are treated as ties when choosing a configuration
#: (on 30 meshes, one query ranking one mesh differently moves mAP by about this much).
MAP_TIE = 0.02


def findings(results: list[SetResult], costs: dict[str, float] | None) -> list[str]:
    """Data-driven summary lines, and the configuration the benchmark chooses."""
    from solver import DescriptorConfig

    letters = {"labelled": "a", "topology": "b", "hard": "c"}
    out = ["### Findings", ""]
    for r in results:
        if r.config_name != "default":
            continue
        m = {k: v["map"] for k, v in r.overall.items()}
        out.append(
            f"- ({letters.get(r.name, '?')}) {r.name}: ext_shapedna mAP {m['ext_shapedna']:.3f} "
            f"vs shapedna {m['shapedna']:.3f} ({m['ext_shapedna'] - m['shapedna']:+.3f}); "
            f"ext_hks {m['ext_hks']:.3f} vs hks {m['hks']:.3f} ({m['ext_hks'] - m['hks']:+.3f}).")
    out.append("- A closed genus-0 surface has no cut, so its extended vectors repeat the phase-0 "
               "spectrum (the padding of missing generators) and rank like the plain ones; in (a) "
               "only the horse (two boundary loops, one arc) has a phase family. The E-measure "
               "stays low by definition: it looks 32 deep into classes of 2 to 12 meshes.")
    compared = {r.config_name for r in results if r.config_name != "default"}
    if not compared or not costs:
        return out + [""]
    by_set: dict[str, dict[str, float]] = {}
    for r in results:
        by_set.setdefault(r.name, {})[r.config_name] = r.overall["ext_shapedna"]["map"]
    eligible = []
    for name in ["default", *sorted(compared)]:
        scores = [(s, v[name], max(v.values())) for s, v in by_set.items() if name in v]
        if name in costs and all(x >= best - MAP_TIE for _s, x, best in scores):
            eligible.append(name)
    chosen = min(eligible, key=lambda n: costs[n]) if eligible else "default"
    cfg = {k: getattr(DescriptorConfig(), k) for k in ("k", "steps", "generators")}
    out.append(
        f"- Choice of the default: among the configurations whose ext_shapedna mAP is within "
        f"{MAP_TIE} of the best on every set they ran on ({', '.join(eligible) or 'none'}), the "
        f"cheapest per describe() is **{chosen}**"
        + (" -- the documented default." if chosen == "default" else
           f" ({costs[chosen]:.1f} s vs {costs['default']:.1f} s per mesh for the default "
           f"k={cfg['k']}, steps={cfg['steps']}, G={cfg['generators']}). The benchmark does not "
           "favour the current default; changing `DescriptorConfig()` changes every config "
           "hash, so stored descriptors would be recomputed."))
    hard = {r.config_name: r for r in results if r.name == "hard"}
    if "k30-s5-G1" in hard and "default" in hard:
        one, two = (hard[c].per_class_map["ext_shapedna"] for c in ("k30-s5-G1", "default"))
        worse = [f"{c} {one[c]:.3f} vs {two[c]:.3f}" for c in sorted(two)
                 if c in one and one[c] < two[c] - MAP_TIE]
        h = by_set["hard"]
        out.append(f"- One phase family (G=1) on (c): ext_shapedna mAP {h['k30-s5-G1']:.3f} vs "
                   f"{h['default']:.3f} with two; per class it loses on "
                   f"{'; '.join(worse) or 'no class'} (a handle has two loops, around its tube "
                   "and through it, and G=1 sweeps the phase across one of them only).")
    if "k30-s9-G3" in hard and "k30-s9-G3" in costs:
        out.append(f"- Finer phase sampling with a third family (k30-s9-G3): "
                   f"{by_set['hard']['k30-s9-G3']:.3f} on (c) at "
                   f"{costs['k30-s9-G3'] / costs['default']:.1f}x the cost of the default.")
    return out + [""]


def update_readme(path: Path, section: str) -> None:
    """Replace (or append) the "## Retrieval" section of ``path``."""
    text = path.read_text() if path.exists() else "# Benchmarks\n"
    start = text.find("## Retrieval")
    if start < 0:
        new = text.rstrip("\n") + "\n\n" + section.rstrip("\n") + "\n"
    else:
        nxt = text.find("\n## ", start + 1)
        tail = "" if nxt < 0 else text[nxt + 1:]
        new = text[:start] + section.rstrip("\n") + "\n" + ("\n" + tail if tail else "")
    path.write_text(new)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--work", type=Path, default=None,
                    help="folder for derived meshes and the database (default: temporary)")
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "out" / "retrieval")
    ap.add_argument("--sets", default=",".join(SETS))
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--max-faces", type=int, default=6000)
    ap.add_argument("--configs", action="store_true",
                    help=f"also run (c) (and (b)) with {sorted(ALTERNATIVES)}")
    ap.add_argument("--readme", type=Path, default=None)
    args = ap.parse_args(argv)
    wanted = [s for s in args.sets.split(",") if s]
    unknown = set(wanted) - set(SETS)
    if unknown:
        ap.error(f"unknown sets {sorted(unknown)}; choose from {SETS}")
    have_data = (args.data / "CATALOG.tsv").exists()
    if not have_data and any(s in wanted for s in ("labelled", "topology")):
        print(f"data folder {args.data} not found: skipping the real-data sets (a) and (b)")
        wanted = [s for s in wanted if s == "hard"]
    if not wanted:
        return 0
    started = time.monotonic()
    work = args.work or Path(tempfile.mkdtemp(prefix="phasedna-retrieval-"))
    db = work / "retrieval.db"
    manifests: dict[str, Path] = {}
    skipped: list[str] = []
    if "labelled" in wanted:
        manifests["labelled"] = build_labelled(args.data, work / "labelled")
    if "topology" in wanted:
        t = time.monotonic()
        manifests["topology"], skipped = build_topology(args.data, work / "topology",
                                                        args.max_faces)
        print(f"built set (b) in {time.monotonic() - t:.0f} s")
    if "hard" in wanted:
        t = time.monotonic()
        manifests["hard"] = build_hard(work / "hard", args.max_faces)
        print(f"built set (c) in {time.monotonic() - t:.0f} s")
    results = []
    for name, manifest in manifests.items():
        results.append(run_set(name, manifest, db, "default", None, args.workers,
                               args.max_faces, args.out))
    if args.configs:
        for cname, (cfg, on) in ALTERNATIVES.items():
            for name in on:
                if name in manifests:
                    results.append(run_set(name, manifests[name], db, cname, json.dumps(cfg),
                                           args.workers, args.max_faces, args.out))
    costs, cost_note = None, ""
    if args.configs:
        samples = [work / "topology" / f"{m}-0.ply" for m in ("kitten", "botijo", "9handles")]
        samples += [work / "hard" / f"{c}-0.ply" for c in ("handle-0.16", "thin-at-end")]
        samples = [p for p in samples if p.exists()]
        if samples:
            configs = {"default": None,
                       **{k: json.dumps(v) for k, (v, _on) in ALTERNATIVES.items()}}
            costs = measure_costs(samples, configs)
            cost_note = (f"mean time of one describe() over {len(samples)} sample meshes "
                         f"({', '.join(p.stem for p in samples)}), one process, one BLAS thread, "
                         "configurations interleaved")
            print("describe() seconds per mesh:", {k: round(v, 2) for k, v in costs.items()})
    command = "python bench/retrieval.py " + " ".join(argv if argv is not None else sys.argv[1:])
    section = render(results, command.strip(), args.max_faces, skipped,
                     time.monotonic() - started, costs, cost_note)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "retrieval.md").write_text(section + "\n")
    (args.out / "results.json").write_text(json.dumps(
        {"results": [r.__dict__ for r in results], "costs": costs, "cost_note": cost_note,
         "skipped": skipped}, indent=2) + "\n")
    print("\n" + section)
    if args.readme:
        update_readme(args.readme, section)
        print(f"updated the Retrieval section of {args.readme}")
    if args.work is None:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
