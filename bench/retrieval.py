"""Retrieval benchmark: plain Shape-DNA / HKS against their phase-extended versions.

Six collections go through the same pipeline as ``phasedna index`` + ``phasedna bench``
(service.batch.indexing into an SQLite database, then service.retrieval.benchmark), one collection each:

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
(d) ``thickness``: the same question on REAL models (:data:`THICKNESS_MODELS`: the kitten, whose
    tail paper Fig. 8 thickens, the eight, 3holes, fertility, the botijo, 9handles). The model is
    refined (1-to-4 subdivision while below 2x ``--max-faces``, then decimation to 4x) and its
    shortest homology loop A (``homology_basis(mesh, "shortest")``: around the thinnest tube, or
    the wall of the narrowest hole) is thickened or thinned by ``solver.shapes.thicken_loop``:
    vertices move along their normals by :data:`THICKNESS` (25 %) of the tube radius (loop
    length / 2 pi) within one radius of the loop (distance along edges), decaying smoothly to 0
    at three radii. Classes per model: A thinned, the original, A thickened. On the models where
    the shortest loop B whose band is disjoint from A's lies on a different, non-congruent
    feature (fertility and the botijo, checked by eye) also "A thin, B thick" and "A thick, B
    thin"; on the eight, 3holes and 9handles that B is A's mirror or rotated copy, and swapping
    the thickness between congruent features changes no intrinsic quantity. Within a class
    every member is a different nuisance draw, as repeated scans of one object would be: a mild
    non-rigid deformation (``shapes.deform``, amplitude 0.5-1.5 %), an anisotropic stretch (up
    to 3 % per axis along random axes), a remeshing (decimation of the refined mesh to 60-100 %
    of ``--max-faces``), noise along the normals (2-8 % of the mean edge length), a rigid motion
    and a scale (0.5-3). The ranking compares all classes of all models; the hard part is
    telling a model's classes apart. Reported per model besides mAP: the class spread of the
    plain vectors (:func:`class_spread`) and how often the loops the extended kinds probe are
    tied in length (:func:`generator_ties`).

(e) ``straps``: real genus-0 models (:data:`STRAP_MODELS`), each a class of nuisance draws as in
    (d) plus one draw with a thin strap glued on (``solver.shapes.add_strap``: a tube between two
    nearby vertices, conductance about 0.03-0.05, genus 1). A shape and the same shape with one
    small extra handle must rank together; reported besides mAP: how often a strapped mesh's
    nearest neighbour is in its class (:func:`strap_neighbours`).

(f) ``parts``: the labelled CAD parts of ``--parts`` (default ``../shared/data-parts``:
    tessellated B-reps of real mechanical parts, one class per kind of part, ``MANIFEST.tsv``
    with licences and attribution), indexed as they are. The default kind ``blocks`` is ranked
    under the calibration the indexer stored for each set (:mod:`service.store.calibrated_metric`);
    per set the benchmark also reports what each of its blocks buys
    (:func:`service.retrieval.ablation.ablation`) and the held-out mAP of block weights chosen
    by cross-validation with whole classes held out (:func:`service.retrieval.ablation.fit_weights`).

Meshes above ``--max-faces`` (default 6000) are decimated with topology preserved
(``service.batch.decimate.decimate``; the indexer's ``--max-faces``), so the run with ``--configs``
fits in about 20 minutes on two cores. Derived meshes and the database live in ``--work``
(default: a temporary folder), never in the repository. Sets (a), (b) and (d) need the data
folder (``--data``, default ``../shared/data`` next to the repository) and are skipped with a
message when it is absent; (c) needs nothing.

    .venv/bin/python bench/retrieval.py [--sets labelled,topology,hard,thickness,straps,parts]
        [--parts ../shared/data-parts] [--configs]
        [--costs]
        [--workers 2] [--max-faces 6000] [--out bench/out/retrieval] [--readme bench/README.md]

``--configs`` also indexes (c), and (b) and (d) for some, with alternative descriptor
configurations (k, steps, G; :data:`ALTERNATIVES`) to compare with the default, and times
``describe`` for each. ``--readme`` rewrites the "## Retrieval" section of that file with the
tables of this run.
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
from dataclasses import dataclass, field, replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / "shared" / "data"
DEFAULT_PARTS = REPO.parent / "shared" / "data-parts"
SETS = ("labelled", "topology", "hard", "thickness", "straps", "parts")
#: Sets built from the data folder (skipped when it is absent).
DATA_SETS = ("labelled", "topology", "thickness", "straps")

#: Real genus-0 models of set (e) (path, class): closed, one component, manifold.
STRAP_MODELS = (
    ("libigl-tutorial-data/bunny.off", "bunny"),
    ("common-3d-test-models/spot.obj", "spot"),
    ("common-3d-test-models/cheburashka.obj", "cheburashka"),
    ("common-3d-test-models/homer.obj", "homer"),
    ("common-3d-test-models/fandisk.obj", "fandisk"),
    ("odedstein-meshes/penguin.obj", "penguin"),
    ("odedstein-meshes/koala_low_resolution.obj", "koala"),
    ("odedstein-meshes/goathead.obj", "goathead"),
    ("libigl-tutorial-data/screwdriver.off", "screwdriver"),
    ("pyFM-examples/lion-00.off", "lion"),
)
#: Strap radius over the mean one-ring radius at its foot, and the distance between its feet
#: over the bounding-box diagonal (solver.shapes.add_strap): conductance about 0.03-0.05.
STRAP_THINNESS, STRAP_SPAN = 0.05, 0.1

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

#: Real genus >= 1 models of set (d) (path, class prefix, swap classes): ones with a clear thin
#: handle or narrow hole; "swap" where loop B is not congruent to loop A. Left out: rocker-arm
#: (its shortest loop goes around a thick block, not a tube, and thinning it folds faces), genus3
#: (thinning its shortest loop folds faces at a saddle), 670_loop10 and the skull (the tubes of
#: their shortest loops are under 1.5 edge lengths in radius even at 4x --max-faces), the two tori
#: (synthetic).
THICKNESS_MODELS = (
    ("submesh/kitten_main_component.off", "kitten", False),
    ("PatchEncoder/eight.off", "eight", False),
    ("libigl-tutorial-data/3holes.off", "3holes", False),
    ("libigl-tutorial-data/fertility.off", "fertility", True),
    ("MeshesRA/Botijo.off", "botijo", True),
    ("DiscreteGradientExplorer/9handles.off", "9handles", False),
)
#: Relative change of the tube radius of a thickened (+) or thinned (-) loop in set (d).
THICKNESS = 0.25
#: Band of ``shapes.thicken_loop`` in set (d), in tube radii: full displacement up to PLATEAU
#: from the loop, smooth decay over FALLOFF more.
PLATEAU, FALLOFF = 1.0, 2.0


def ext_default() -> str:
    """The default configuration with the ext_* kinds (opt-in) that the tables compare."""
    from solver import DescriptorConfig

    return DescriptorConfig(ext_kinds=True).to_json()


#: Alternative configurations compared with the default (``DescriptorConfig()``: k=20, steps=3,
#: G=2) by ``--configs``, and the sets each one is run on: the former default (k=30, 5 phases),
#: fewer eigenvalues, one or three phase families, finer sampling with three families.
ALTERNATIVES: dict[str, tuple[dict[str, int], tuple[str, ...]]] = {
    "k30-s5-G2": ({"k": 30, "steps": 5, "generators": 2}, ("topology", "hard", "thickness")),
    "k10-s5-G2": ({"k": 10, "steps": 5, "generators": 2}, ("topology", "hard", "thickness")),
    "k20-s3-G1": ({"k": 20, "steps": 3, "generators": 1}, ("hard", "thickness")),
    "k20-s3-G3": ({"k": 20, "steps": 3, "generators": 3}, ("hard", "thickness")),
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
    return shapes.implicit_surface(
        _handles_field(axes, handles), np.array([-half, half]), resolution=cells
    )


def build_hard(folder: Path, max_faces: int, members: int = 6) -> Path:
    """Set (c): write the meshes and their manifest; returns the manifest path."""
    from service.batch.decimate import decimate
    from service.ingest.loader import mesh_to_bytes
    from solver import SurfaceMesh, shapes

    rng = np.random.default_rng(2024)
    steps = np.linspace(0.05, 0.065, members)
    classes: dict[str, tuple[tuple[float, float, float], list[Handle]]] = {}
    for rho in (0.12, 0.16, 0.20):
        classes[f"handle-{rho:.2f}"] = ((1.0, 1.0, 1.0), [Handle((1, 0, 0), (0, 0, 1), rho)])
    long_axes = (1.35, 1.0, 0.85)
    for name, (rx, ry) in {"thin-at-end": (0.12, 0.20), "thin-at-side": (0.20, 0.12)}.items():
        classes[name] = (
            long_axes,
            [Handle((1, 0, 0), (0, 0, 1), rx), Handle((0, 1, 0), (0, 0, 1), ry)],
        )
    rows = []
    folder.mkdir(parents=True, exist_ok=True)
    for label, (axes0, handles) in classes.items():
        for i in range(members):
            axes = np.asarray(axes0) * (1.0 + rng.uniform(-0.12, 0.12, 3))
            v, f = handle_surface(axes, handles, float(steps[i]))
            v = shapes.deform(v, amplitude=0.015, seed=int(rng.integers(1 << 30)))
            mesh = decimate(SurfaceMesh(v, f), max_faces)
            v = shapes.rigid_motion(
                mesh.vertices, seed=int(rng.integers(1 << 30)), scale=float(rng.uniform(0.5, 3.0))
            )
            path = folder / f"{label}-{i}.ply"
            path.write_bytes(mesh_to_bytes(v, mesh.faces, "ply", binary=True))
            rows.append((str(path), label, path.name))
    return _write_manifest(folder / "manifest.csv", rows)


# -- topology-rich set (b) ---------------------------------------------------------------------------
def build_topology(data: Path, folder: Path, max_faces: int) -> tuple[Path, list[str]]:
    """Set (b): five members per genus >= 1 model; returns the manifest and skipped models."""
    from service.batch.decimate import decimate
    from service.ingest.loader import MeshLoadError, mesh_to_bytes, parse_mesh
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
        members.append(
            shapes.rigid_motion(v + noise[:, None] * shapes.vertex_normals(v, f), seed=500 + k)
        )
        members.append(shapes.rigid_motion(shapes.deform(v, amplitude=0.015, seed=k), seed=600 + k))
        meshes = [(m, f) for m in members] + ([remeshed] if remeshed is not None else [])
        for i, (mv, mf) in enumerate(meshes):
            path = folder / f"{label}-{i}.ply"
            path.write_bytes(mesh_to_bytes(mv, mf, "ply", binary=True))
            rows.append((str(path), label, path.name))
    return _write_manifest(folder / "manifest.csv", rows), skipped


# -- real-model thickness set (d) --------------------------------------------------------------------
@dataclass(frozen=True)
class ThicknessModel:
    """What set (d) did with one model (for the README): base mesh, loops, classes."""

    name: str
    genus: int
    faces: int
    radius_a: float  # tube radius of loop A over the mean edge length of the refined base
    band_a: float  # area fraction of the surface that loop A's thickening moves
    radius_b: float | None = None
    band_b: float | None = None
    classes: tuple[str, ...] = ()


def _refined(mesh, max_faces: int):
    """The model at 2-4x ``max_faces``: subdivide a coarse one, decimate a fine one."""
    from service.batch.decimate import decimate
    from solver import SurfaceMesh, shapes

    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    while len(f) < 2 * max_faces:
        v, f = shapes.subdivide(v, f)
    return decimate(SurfaceMesh(v, f), 4 * max_faces)


def _band_area(mesh, loop: tuple[int, ...], radius: float) -> float:
    """Area fraction of the faces that ``thicken_loop`` moves (a vertex within the band)."""
    from solver import shapes

    d = shapes.distance_along_edges(
        mesh.vertices, mesh.faces, loop, limit=(PLATEAU + FALLOFF) * radius
    )
    moved = np.isfinite(d)[mesh.faces].any(axis=1)
    return float(mesh.face_areas[moved].sum() / mesh.area)


def _thickness_classes(name: str, mesh, swap: bool) -> tuple[dict[str, np.ndarray], ThicknessModel]:
    """Vertices of every class of one model (class suffix -> (n, 3)) and its summary."""
    from solver import SurfaceMesh, homology_basis, shapes

    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    cuts = homology_basis(mesh, "shortest")
    radii = [c.length(mesh) / (2 * np.pi) for c in cuts]
    a, ra = cuts[0].vertices, radii[0]
    b = None
    if swap:
        from_a = shapes.distance_along_edges(v, f, a)
        b = next(
            (
                j
                for j in range(1, len(cuts))
                if from_a[list(cuts[j].vertices)].min() > (PLATEAU + FALLOFF) * (ra + radii[j])
            ),
            None,
        )
        if b is None:
            raise ValueError("no loop has a band disjoint from the shortest loop's")

    def thick(x: np.ndarray, loop: tuple[int, ...], amount: float) -> np.ndarray:
        return shapes.thicken_loop(x, f, loop, amount, plateau=PLATEAU, falloff=FALLOFF)

    classes = {"thin": thick(v, a, -THICKNESS), "orig": v, "thick": thick(v, a, THICKNESS)}
    if b is not None:
        bv = cuts[b].vertices
        classes["Athin-Bthick"] = thick(thick(v, a, -THICKNESS), bv, THICKNESS)
        classes["Athick-Bthin"] = thick(thick(v, a, THICKNESS), bv, -THICKNESS)
    for x in classes.values():  # combinatorially unchanged, so only a degenerate face could fail
        SurfaceMesh(x, f)
    h = mesh.mean_edge_length
    info = ThicknessModel(
        name,
        mesh.genus,
        mesh.n_faces,
        ra / h,
        _band_area(mesh, a, ra),
        None if b is None else radii[b] / h,
        None if b is None else _band_area(mesh, cuts[b].vertices, radii[b]),
        tuple(classes),
    )
    return classes, info


def _stretch(v: np.ndarray, factors: np.ndarray, seed: int) -> np.ndarray:
    """Scale by ``factors`` (3,) along the axes of a random rotation, about the centroid."""
    q, rr = np.linalg.qr(np.random.default_rng(seed).standard_normal((3, 3)))
    q = q * np.sign(np.diag(rr))
    c = v.mean(axis=0)
    return ((v - c) @ q * factors) @ q.T + c


def _nuisance(
    v: np.ndarray, f: np.ndarray, max_faces: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """One member of a class of set (d): deformation, stretch, remeshing, noise, rigid motion."""
    from service.batch.decimate import decimate
    from solver import SurfaceMesh, shapes

    v = shapes.deform(
        v, amplitude=float(rng.uniform(0.005, 0.015)), seed=int(rng.integers(1 << 30))
    )
    v = _stretch(v, 1.0 + rng.uniform(-0.03, 0.03, 3), int(rng.integers(1 << 30)))
    mesh = decimate(SurfaceMesh(v, f), int(rng.uniform(0.6, 1.0) * max_faces))
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    sigma = float(rng.uniform(0.02, 0.08)) * mesh.mean_edge_length
    v = v + rng.normal(0.0, sigma, len(v))[:, None] * shapes.vertex_normals(v, f)
    scale = float(np.exp(rng.uniform(np.log(0.5), np.log(3.0))))
    return shapes.rigid_motion(v, seed=int(rng.integers(1 << 30)), scale=scale), f


def build_thickness(
    data: Path, folder: Path, max_faces: int, members: int = 6
) -> tuple[Path, list[ThicknessModel], list[str]]:
    """Set (d): write the meshes and their manifest; returns the manifest, what was done per
    model, and the models left out (with the reason)."""
    from service.ingest.loader import MeshLoadError, mesh_to_bytes, parse_mesh
    from solver import MeshError, SurfaceMesh

    rows, models, skipped = [], [], []
    folder.mkdir(parents=True, exist_ok=True)
    for k, (rel, name, swap) in enumerate(THICKNESS_MODELS):
        src = data / rel
        try:
            base = _refined(parse_mesh(src.read_bytes(), src.name).mesh, max_faces)
            classes, info = _thickness_classes(name, base, swap)
        except (OSError, MeshLoadError, MeshError, ValueError) as exc:
            skipped.append(f"{rel}: {getattr(exc, 'code', None) or exc}")
            continue
        models.append(info)
        f = np.asarray(base.faces)
        for c, (suffix, v) in enumerate(classes.items()):
            label = f"{name}.{suffix}"
            rng = np.random.default_rng([7, k, c])
            for i in range(members):
                mv, mf = _nuisance(v, f, max_faces, rng)
                SurfaceMesh(mv, mf)  # a valid member, or a loud failure
                path = folder / f"{label}-{i}.ply"
                path.write_bytes(mesh_to_bytes(mv, mf, "ply", binary=True))
                rows.append((str(path), label, path.name))
    return _write_manifest(folder / "manifest.csv", rows), models, skipped


#: Two loops whose lengths differ by less than this (relative) count as tied in
#: :func:`generator_ties`.
TIE_MARGIN = 0.05


def build_straps(
    data: Path, folder: Path, max_faces: int, members: int = 5
) -> tuple[Path, list[str]]:
    """Set (e): per genus-0 model, ``members`` nuisance draws (as in set (d)) and one more draw
    with a thin strap glued on (solver.shapes.add_strap; genus 1), all in the model's class."""
    from service.batch.decimate import decimate
    from service.ingest.loader import MeshLoadError, mesh_to_bytes, parse_mesh
    from solver import SurfaceMesh
    from solver.shapes import add_strap

    rows, skipped = [], []
    folder.mkdir(parents=True, exist_ok=True)
    for k, (rel, label) in enumerate(STRAP_MODELS):
        src = data / rel
        try:
            base = decimate(parse_mesh(src.read_bytes(), src.name).mesh, int(0.8 * max_faces))
        except (OSError, MeshLoadError) as exc:
            skipped.append(f"{rel}: {getattr(exc, 'code', type(exc).__name__)}")
            continue
        rng = np.random.default_rng(7000 + k)
        v0, f0 = np.asarray(base.vertices), np.asarray(base.faces)
        for i in range(members + 1):
            v, f = _nuisance(v0, f0, int(0.8 * max_faces), rng)
            name = f"{label}-{i}"
            if i == members:
                try:
                    v, f = add_strap(v, f, seed=k, span=STRAP_SPAN, thinness=STRAP_THINNESS)
                except ValueError as exc:
                    skipped.append(f"{rel}: no strap ({exc})")
                    continue
                if SurfaceMesh(v, f).genus != 1:
                    skipped.append(f"{rel}: the strap did not add one handle")
                    continue
                name = f"{label}-strap"
            path = folder / f"{name}.ply"
            path.write_bytes(mesh_to_bytes(v, f, "ply", binary=True))
            rows.append((str(path), label, path.name))
    return _write_manifest(folder / "manifest.csv", rows), skipped


def generator_ties(manifest: Path, generators: int) -> dict[str, float]:
    """Per model of set (d): the fraction of its meshes on which the ``generators``-th and the
    next shortest loop of ``homology_basis(mesh, "shortest")`` differ in length by less than
    :data:`TIE_MARGIN`. On such a mesh a small nuisance changes which loops are the
    ``generators`` shortest; ``describe`` therefore also sweeps the loops tied with the G-th
    (``solver.descriptors.TIE_MARGIN``) and keeps the G families with the smallest beta = pi
    spectrum."""
    from service.ingest.loader import parse_mesh
    from solver import homology_basis

    tied: dict[str, list[bool]] = {}
    with manifest.open(newline="") as fh:
        for row in csv.DictReader(fh):
            path = Path(row["path"])
            mesh = parse_mesh(path.read_bytes(), path.name).mesh
            lengths = sorted(c.length(mesh) for c in homology_basis(mesh, "shortest"))
            tie = len(lengths) > generators and (
                lengths[generators] < (1 + TIE_MARGIN) * lengths[generators - 1]
            )
            tied.setdefault(model_of(row["label"]), []).append(bool(tie))
    return {m: float(np.mean(t)) for m, t in tied.items()}


def build_parts(parts: Path, folder: Path) -> Path:
    """Set (f): a manifest pointing at the CAD parts of ``parts`` (``MANIFEST.tsv``: path and
    class_label per row; no copies)."""
    rows = []
    with (parts / "MANIFEST.tsv").open(newline="") as fh:
        for row in csv.DictReader(fh, delimiter="\t"):
            rows.append((str(parts / row["path"]), row["class_label"], row["path"]))
    folder.mkdir(parents=True, exist_ok=True)
    return _write_manifest(folder / "manifest.csv", rows)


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
    #: Set (d), per kind and model (label prefix before "."): mean distance between members of
    #: one class over mean distance between members of different classes of the model.
    spread: dict[str, dict[str, float]] = field(default_factory=dict)
    #: Set (e), per kind: fraction of the strapped meshes whose nearest neighbour is in class.
    strap_nn: dict[str, float] = field(default_factory=dict)
    #: mAP of every block combination of the calibrated default kind (blocks joined by "+").
    ablation: dict[str, float] = field(default_factory=dict)
    #: Cross-validated block weights with whole classes held out (service.retrieval.ablation).
    fit: dict = field(default_factory=dict)
    #: The calibration the default kind was ranked under (Calibration.to_json()).
    calibration: dict = field(default_factory=dict)


def model_of(label: str) -> str:
    """The model a class of set (d) belongs to (``"kitten.thin"`` -> ``"kitten"``)."""
    return label.split(".", 1)[0]


def class_spread(vectors: np.ndarray, labels: list[str]) -> dict[str, float]:
    """Within-class over between-class mean Euclidean distance, per model (see SetResult)."""
    from service.retrieval.benchmark import pairwise_distances

    lab = np.asarray(labels)
    mod = np.array([model_of(x) for x in labels])
    out = {}
    for m in dict.fromkeys(mod):
        k = np.flatnonzero(mod == m)
        d = pairwise_distances(vectors[k])
        same = lab[k][:, None] == lab[k][None, :]
        np.fill_diagonal(same, False)
        differ = lab[k][:, None] != lab[k][None, :]
        if same.any() and differ.any():
            out[str(m)] = float(d[same].mean() / d[differ].mean())
    return out


#: Weights of the torus blocks tried offline (the stored vectors carry the configured weight).
TORUS_WEIGHTS = (0.25, 0.5, 2.0, 4.0, 8.0)


def _torus_weightings(data, cfg: dict) -> dict:
    """Retrieval of torus_shapedna / torus_hks with their torus block reweighted: the head
    (plain shapedna / hks) is kept, the tail scaled by w / configured weight. Named
    ``kind@w``."""
    from service.retrieval.benchmark import evaluate
    from solver import DescriptorConfig

    c = DescriptorConfig.from_json(json.dumps(cfg))
    lengths = c.lengths()
    heads = {"torus_shapedna": lengths["shapedna"], "torus_hks": lengths["hks"]}
    vecs = {}
    for kind, head in heads.items():
        x = data.vectors.get(kind)
        if x is None or not c.torus_weight:
            continue
        for w in TORUS_WEIGHTS:
            y = np.array(x, dtype=np.float64)
            y[:, head:] *= w / c.torus_weight
            vecs[f"{kind}@{w:g}"] = y
    if not vecs:
        return {}
    return evaluate(replace(data, vectors=vecs))


def run_set(
    name: str,
    manifest: Path,
    db: Path,
    config_name: str,
    config_json: str | None,
    workers: int,
    max_faces: int,
    out: Path,
) -> SetResult:
    from service.batch.indexing import Progress, discover, index_collection
    from service.retrieval.benchmark import run_benchmark
    from service.settings import Settings
    from service.store.storage import Storage

    settings = Settings(database_url=f"sqlite:///{db}", workers=0, descriptor_config=config_json)
    total = len(discover(manifest))
    print(f"\n== {name} [{config_name}]: indexing {total} meshes", flush=True)
    progress = Progress(total, sys.stderr, tty=False)
    summary = index_collection(
        manifest, settings, collection=name, workers=workers, max_faces=max_faces, progress=progress
    )
    for line in summary.lines():
        print(line)
    storage = Storage(settings)
    try:
        result, _ = run_benchmark(storage, name, None, out / f"{name}-{config_name}")
        cfg_text = storage.config.to_json()
    finally:
        storage.close()
    results = dict(result.results)
    results.update(_torus_weightings(result.data, json.loads(cfg_text)))
    overall = {kind: dict(r.overall) for kind, r in results.items()}
    per_class = {
        kind: {label: v["map"] for label, v in r.per_class.items()} for kind, r in results.items()
    }
    spread = {}
    if name == "thickness":
        spread = {
            kind: class_spread(result.data.vectors[kind], list(result.data.labels))
            for kind in result.results
        }
    strap_nn = {}
    if name == "straps":
        strap_nn = strap_neighbours(result.data)
    abl, fit, cal = {}, {}, {}
    if DEFAULT_KIND in result.data.vectors:
        abl, fit = block_study(result.data, json.loads(cfg_text))
        if DEFAULT_KIND in result.data.calibrations:
            cal = result.data.calibrations[DEFAULT_KIND].to_json()
    return SetResult(
        name,
        config_name,
        cfg_text,
        result.data.n_meshes,
        len(set(result.data.labels)),
        [f"{f.name} ({f.code})" for f in summary.failed],
        summary.seconds,
        overall,
        per_class,
        spread,
        strap_nn,
        abl,
        fit,
        cal,
    )


#: The default kind of the service (service.api.schemas.DEFAULT_KIND), calibrated.
DEFAULT_KIND = "blocks"
LETTERS = {
    "labelled": "a",
    "topology": "b",
    "hard": "c",
    "thickness": "d",
    "straps": "e",
    "parts": "f",
}


def block_study(data, cfg: dict) -> tuple[dict[str, float], dict]:
    """What each block of the default kind buys (every combination, calibrated units, equal
    weight) and block weights chosen by cross-validation with whole classes held out."""
    from service.retrieval.ablation import ablation, fit_weights
    from solver import DescriptorConfig
    from solver.blocks import kind_blocks

    blocks = kind_blocks(DescriptorConfig.from_json(json.dumps(cfg)), DEFAULT_KIND)
    x, labels = data.vectors[DEFAULT_KIND], list(data.labels)
    abl = {"+".join(names): m for names, m in ablation(x, blocks, labels)}
    try:
        f = fit_weights(x, blocks, labels)
        fit = {
            "cv_map": f.cv_map,
            "equal_map": f.equal_map,
            "fold_weights": f.fold_weights,
            "folds": f.folds,
        }
    except ValueError as exc:
        fit = {"error": str(exc)}
    return abl, fit


def strap_neighbours(data) -> dict[str, float]:
    """Per kind, the fraction of strapped meshes (set (e)) whose nearest other mesh shares
    their class."""
    from service.retrieval.benchmark import pairwise_distances

    labels = np.asarray(data.labels)
    strapped = np.array(["-strap" in n for n in data.names])
    out = {}
    for kind, x in data.vectors.items():
        d = pairwise_distances(np.asarray(x, dtype=np.float64))
        np.fill_diagonal(d, np.inf)
        nn = np.argmin(d[strapped], axis=1)
        out[kind] = float(np.mean(labels[nn] == labels[strapped])) if strapped.any() else 1.0
    return out


def measure_costs(
    samples: list[Path], configs: dict[str, str | None], repeats: int = 1
) -> dict[str, float]:
    """Mean seconds of one ``describe`` per sample mesh and configuration, measured in this
    process with the configurations interleaved per mesh (so machine load affects all alike)."""
    from service.ingest.loader import parse_mesh
    from service.jobs import compute
    from service.settings import load_config

    meshes = [parse_mesh(p.read_bytes(), p.name).mesh for p in samples]
    total = dict.fromkeys(configs, 0.0)
    for mesh in meshes:
        for _ in range(repeats):
            for name, cfg in configs.items():
                t = time.perf_counter()
                compute.describe_mesh(mesh, load_config(cfg))
                total[name] += time.perf_counter() - t
    n = max(1, len(meshes) * repeats)
    return {name: t / n for name, t in total.items()}


KINDS = (
    "shapedna",
    "ext_shapedna",
    "hks",
    "ext_hks",
    "canon_shapedna",
    "canon_hks",
    "blocks",
    "torus_shapedna",
    "torus_hks",
)
#: Rows of the overall tables: the kinds, then the torus kinds at the offline weights.
TABLE_KINDS = KINDS + tuple(
    f"{k}@{w:g}" for k in ("torus_shapedna", "torus_hks") for w in TORUS_WEIGHTS
)


def _thickness_tables(
    r: SetResult, models: list[ThicknessModel], ties: dict[str, float]
) -> list[str]:
    """Set (d): what was done per model, and mAP, class spread and generator ties per model."""
    from solver import DescriptorConfig

    G = DescriptorConfig().generators
    out = [
        "Per model: the refined base mesh, the tube radius r of loop A (and B) in mean edge "
        "lengths of the base and the area fraction its thickening moves:",
        "",
        "| model | genus | base faces | A: r / h | A: area moved | B: r / h | B: area moved "
        "| classes |",
        "|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for m in models:
        b = ("-", "-") if m.radius_b is None else (f"{m.radius_b:.1f}", f"{m.band_b:.3f}")
        out.append(
            f"| {m.name} | {m.genus} | {m.faces} | {m.radius_a:.1f} | {m.band_a:.3f} | "
            f"{b[0]} | {b[1]} | {', '.join(m.classes)} |"
        )
    out += [
        "",
        "mAP over the queries of each model's classes (the ranking still runs over the "
        "whole set), and the class spread of the plain Shape-DNA vectors (mean distance "
        "within a class / mean distance between the model's classes; 1 would mean the "
        "nuisance moves the phase-0 spectrum as much as the thickness), and the fraction of "
        "the model's meshes whose G-th and (G+1)-th shortest loops are tied (lengths within "
        f"{TIE_MARGIN:.0%}; G = {G}, the phase families of the default): there the G "
        "shortest loops alone would depend on the nuisance, so ``describe`` also sweeps the "
        "loops tied with the G-th (solver.descriptors.TIE_MARGIN) and keeps the G families "
        "with the smallest beta = pi spectrum:",
        "",
        "| model | " + " | ".join(KINDS) + " | spread (shapedna) | tied loops |",
        "|---|" + "---:|" * (len(KINDS) + 2),
    ]
    for m in models:
        cells = []
        for kind in KINDS:
            v = [x for c, x in r.per_class_map.get(kind, {}).items() if model_of(c) == m.name]
            cells.append(f"{np.mean(v):.3f}" if v else "-")
        sp, tie = r.spread.get("shapedna", {}).get(m.name), ties.get(m.name)
        out.append(
            f"| {m.name} | "
            + " | ".join(cells)
            + f" | {'-' if sp is None else f'{sp:.2f}'} | "
            + f"{'-' if tie is None else f'{tie:.2f}'} |"
        )
    return out + [""]


def _table(r: SetResult) -> list[str]:
    from service.retrieval.metrics import METRIC_NAMES

    names = {"nn": "NN", "ft": "FT", "st": "ST", "e": "E", "dcg": "DCG", "map": "mAP"}
    out = [
        "| kind | " + " | ".join(names[m] for m in METRIC_NAMES) + " |",
        "|---|" + "---:|" * len(METRIC_NAMES),
    ]
    for kind in TABLE_KINDS:
        if kind in r.overall:
            out.append(
                f"| {kind} | "
                + " | ".join(f"{r.overall[kind][m]:.3f}" for m in METRIC_NAMES)
                + " |"
            )
    return out


#: Done-when of the default kind per set: at least the best plain kind plus this (mAP), and an
#: absolute floor where one is set.
TARGETS = {"thickness": (0.05, None), "hard": (-0.01, 0.95)}


def _default_kind_tables(default: list[SetResult]) -> list[str]:
    """The default kind against the best plain kind, what each of its blocks buys, the
    cross-validated weights and the calibration of each set."""
    rows = [r for r in default if DEFAULT_KIND in r.overall]
    if not rows:
        return []
    order = sorted(rows, key=lambda r: LETTERS.get(r.name, "z"))
    head = " | ".join(f"({LETTERS.get(r.name, '?')}) {r.name}" for r in order)
    out = [
        f"### The default kind `{DEFAULT_KIND}` against the best plain kind",
        "",
        "| set | best plain kind | mAP | " + DEFAULT_KIND + " | difference | target | met |",
        "|---|---|---:|---:|---:|---|---|",
    ]
    for r in order:
        plain = max(("shapedna", "hks"), key=lambda k: r.overall[k]["map"])
        p, b = r.overall[plain]["map"], r.overall[DEFAULT_KIND]["map"]
        add, floor = TARGETS.get(r.name, (-0.01, None))
        need = max(p + add, floor or 0.0)
        target = f">= {plain} {add:+.2f}" + (f" and >= {floor}" if floor else "")
        out.append(
            f"| ({LETTERS.get(r.name, '?')}) {r.name} | {plain} | {p:.3f} | {b:.3f} | "
            f"{b - p:+.3f} | {target} | {'yes' if b >= need - 1e-9 else '**no**'} |"
        )
    names = list(order[0].ablation) if order[0].ablation else []
    if names:
        full = names[0]
        parts = full.split("+")
        pick = [full] + ["+".join(q for q in parts if q != drop) for drop in parts] + parts
        out += [
            "",
            f"What each block of `{DEFAULT_KIND}` buys (`phasedna bench --ablation`): "
            "mAP with the named blocks only, each in its calibrated units at equal weight "
            "(first row all blocks, then each block left out, then each block alone):",
            "",
            "| blocks | " + head + " |",
            "|---|" + "---:|" * len(order),
        ]
        for combo in pick:
            label = (
                combo
                if combo in (full, *parts)
                else "without " + next(q for q in parts if q not in combo.split("+"))
            )
            out.append(
                f"| {label} | "
                + " | ".join(f"{r.ablation.get(combo, float('nan')):.3f}" for r in order)
                + " |"
            )
    if any(r.fit for r in order):
        out += [
            "",
            "Block weights chosen by cross-validation with whole classes held out "
            "(`phasedna bench --fit`: classes dealt into 5 folds, weights from "
            "{0, 0.5, 1, 2} per block fitted on four folds, scored on the fifth, whose "
            "queries rank its own meshes only), held-out mAP against equal weights on the "
            "same folds:",
            "",
            "| | " + head + " |",
            "|---|" + "---:|" * len(order),
        ]
        for key, title in (
            ("cv_map", "fitted weights (held out)"),
            ("equal_map", "equal weights (same folds)"),
        ):
            out.append(
                f"| {title} | "
                + " | ".join(f"{r.fit[key]:.3f}" if key in r.fit else "-" for r in order)
                + " |"
            )
    if any(r.calibration for r in order):
        blocks = [b["name"] for b in next(r.calibration for r in order if r.calibration)["blocks"]]
        out += [
            "",
            "The calibration of each set (stored by the indexer, measured on all of the "
            "set's meshes without labels): per block the mean pairwise distance in raw "
            "units, marked * where the floor (one substantial handle) is used instead:",
            "",
            "| block | " + head + " |",
            "|---|" + "---:|" * len(order),
        ]
        for j, name in enumerate(blocks):
            cells = []
            for r in order:
                b = r.calibration["blocks"][j] if r.calibration else None
                cells.append(
                    "-"
                    if b is None
                    else f"{b['mean_distance']:.3g}"
                    + ("*" if b["mean_distance"] < b["floor"] else "")
                )
            out.append(f"| {name} | " + " | ".join(cells) + " |")
    return out + [""]


def render(
    results: list[SetResult],
    command: str,
    max_faces: int,
    skipped: list[str],
    total_seconds: float,
    costs: dict[str, float] | None = None,
    cost_note: str = "",
    models: list[ThicknessModel] | None = None,
    thickness_skipped: list[str] | None = None,
    ties: dict[str, float] | None = None,
    workers: int = 2,
) -> str:
    from solver import DescriptorConfig

    default = [r for r in results if r.config_name == "default"]
    lines = [
        "## Retrieval",
        "",
        "Leave-one-out retrieval (Princeton Shape Benchmark metrics, `service.retrieval.metrics`; Euclidean "
        "distance as in the search) of plain Shape-DNA / HKS (phase 0 only) against the "
        "phase-extended `ext_shapedna` / `ext_hks` (one block per generator family), the "
        "basis-free `canon_shapedna` / `canon_hks` (fixed block weights) and `blocks`, the "
        "default kind, ranked under each collection's calibration. Produced by "
        "`bench/retrieval.py` (its docstring describes the six collections) with",
        "",
        f"    {command}",
        "",
        f"Descriptor configuration (`DescriptorConfig()`, the default): `{DescriptorConfig().to_json()}`.",
        f"Meshes above {max_faces} faces are decimated with their topology kept (`--max-faces "
        f"{max_faces}` of `phasedna index`); whole run {total_seconds / 60:.1f} min with {workers} "
        f"indexing worker{'s' if workers != 1 else ''} on a 2-core machine shared with other "
        "jobs.",
        "",
    ]
    titles = {
        "labelled": "(a) labelled pose collections of the data folder",
        "topology": "(b) topology-rich set: genus >= 1 models, each a class (rigid motion, "
        "scaling, remeshing, noise, deformation)",
        "hard": "(c) hard synthetic set: handle thickness / which handle is thinner",
        "straps": "(e) thin extra handles: real genus-0 models under nuisance, and one draw "
        "each with a thin strap glued on (genus 1), in the same class",
        "parts": "(f) real CAD parts (../shared/data-parts: tessellated B-reps, classes by kind "
        "of part)",
        "thickness": f"(d) real-model thickness set: one handle or hole of a real genus >= 1 "
        f"model thinned / thickened by {THICKNESS:.0%} of its radius, or which of "
        "two is the thinner (deformation, stretch, remeshing, noise, rigid motion "
        "and scale within a class)",
    }
    for r in default:
        lines += [
            f"### {titles.get(r.name, r.name)}",
            "",
            f"{r.n_meshes} meshes in {r.n_classes} classes, indexed in {r.seconds:.0f} s.",
        ]
        if r.failed:
            lines.append(f"Left out by the indexer ({len(r.failed)}): " + ", ".join(r.failed) + ".")
        lines += [""] + _table(r) + [""]
        if r.name == "topology" and skipped:
            lines += ["Not used for (b): " + "; ".join(skipped) + ".", ""]
        if r.name == "thickness" and models:
            lines += _thickness_tables(r, models, ties or {})
            if thickness_skipped:
                lines += ["Not used for (d): " + "; ".join(thickness_skipped) + ".", ""]
    lines += _default_kind_tables(default)
    compared = [r for r in results if r.config_name != "default"]
    if compared:
        lines += [
            "### Configurations (mAP)",
            "",
            "| set | config | shapedna | ext_shapedna | hks | ext_hks | s / mesh | "
            "index wall time |",
            "|---|---|---:|---:|---:|---:|---:|---:|",
        ]
        for r in sorted(results, key=lambda r: (r.name, r.config_name != "default", r.config_name)):
            if r.name not in {c.name for c in compared}:
                continue
            cfg = json.loads(r.config_json)
            desc = f"{r.config_name} (k={cfg['k']}, steps={cfg['steps']}, G={cfg['generators']})"
            cost = f"{costs[r.config_name]:.1f}" if costs and r.config_name in costs else "-"
            lines.append(
                f"| {r.name} | {desc} | "
                + " | ".join(
                    f"{r.overall[k]['map']:.3f}"
                    for k in ("shapedna", "ext_shapedna", "hks", "ext_hks")
                )
                + f" | {cost} | {r.seconds:.0f} s |"
            )
        lines += [
            "",
            "s / mesh: " + cost_note + f"; index wall time: the set indexed with "
            f"{workers} worker{'s' if workers != 1 else ''} on a shared machine (load "
            "varies between rows).",
            "",
        ]
    lines += findings(results, costs, models, ties)
    return "\n".join(lines)


#: ext_shapedna mAP differences below this are treated as ties when choosing a configuration
#: (on 30 meshes, one query ranking one mesh differently moves mAP by about this much).
MAP_TIE = 0.02


def _thickness_findings(
    r: SetResult, models: list[ThicknessModel], ties: dict[str, float]
) -> list[str]:
    """Set (d): where plain Shape-DNA fails, and what the phase sweep does there."""

    def per_model(kind: str) -> dict[str, float]:
        maps = r.per_class_map.get(kind, {})
        return {
            m.name: float(np.mean([x for c, x in maps.items() if model_of(c) == m.name]))
            for m in models
            if any(model_of(c) == m.name for c in maps)
        }

    plain, ext = per_model("shapedna"), per_model("ext_shapedna")
    band = {m.name: m.band_a for m in models}
    hard = sorted((m for m in plain if plain[m] < 1.0 - MAP_TIE), key=plain.get)
    easy = [m for m in plain if m not in hard]
    out = []
    if hard:
        out.append(
            "- (d) per model (area fraction moved by thickening A): plain Shape-DNA mAP below "
            f"{1 - MAP_TIE:.2f} on "
            + ", ".join(
                f"{m} ({band[m]:.0%}: {plain[m]:.3f}, ext_shapedna {ext[m]:.3f})" for m in hard
            )
            + "; at least that on "
            + (
                ", ".join(f"{m} ({band[m]:.0%}: ext_shapedna {ext[m]:.3f})" for m in easy)
                or "no model"
            )
            + f". Mean ext_shapedna - shapedna over the first group "
            f"{np.mean([ext[m] - plain[m] for m in hard]):+.3f}."
        )
    gain = {m: ext[m] - plain[m] for m in plain}
    tied = [m for m in gain if ties.get(m, 0.0) >= 0.5]
    untied = [m for m in gain if m not in tied]
    if tied and untied:
        out.append(
            "- (d) ext_shapedna - shapedna mAP on the models where most meshes have tied loops "
            f"({', '.join(tied)}): {np.mean([gain[m] for m in tied]):+.3f} on average; on the "
            f"others ({', '.join(untied)}): {np.mean([gain[m] for m in untied]):+.3f}."
        )
    sp = r.spread.get("shapedna", {})
    if sp:
        out.append(
            f"- (d) class spread of the plain Shape-DNA vectors {min(sp.values()):.2f} to "
            f"{max(sp.values()):.2f} over the models (within / between a model's "
            "classes; 1 would mean the nuisance moves the phase-0 spectrum as much as the "
            "thickness does)."
        )
    swap = [c for c in r.per_class_map.get("shapedna", {}) if "Bth" in c]
    if swap:
        out.append(
            '- (d) "which loop is the thinner" classes, mAP shapedna / ext_shapedna: '
            + "; ".join(
                f"{c} {r.per_class_map['shapedna'][c]:.3f} / "
                f"{r.per_class_map['ext_shapedna'][c]:.3f}"
                for c in sorted(swap)
            )
            + "."
        )
    return out


def _family_count_findings(results: list[SetResult], models: list[ThicknessModel]) -> list[str]:
    """Set (d): ext_shapedna per model for the alternatives that change only G."""
    from solver import DescriptorConfig

    base = DescriptorConfig()
    runs = {r.config_name: r for r in results if r.name == "thickness"}
    if "default" not in runs:
        return []

    def per_model(r: SetResult) -> dict[str, float]:
        maps = r.per_class_map["ext_shapedna"]
        return {
            m.name: float(np.mean([x for c, x in maps.items() if model_of(c) == m.name]))
            for m in models
        }

    ref = per_model(runs["default"])
    out = []
    for name, (cfg, _sets) in ALTERNATIVES.items():
        if name not in runs or (cfg["k"], cfg["steps"]) != (base.k, base.steps):
            continue
        alt = per_model(runs[name])
        out.append(
            f"- (d) G={cfg['generators']} phase families ({name}) instead of "
            f"{base.generators}, ext_shapedna mAP per model: "
            + "; ".join(f"{m} {alt[m]:.3f} vs {ref[m]:.3f}" for m in ref)
            + "."
        )
    return out


def findings(
    results: list[SetResult],
    costs: dict[str, float] | None,
    models: list[ThicknessModel] | None = None,
    ties: dict[str, float] | None = None,
) -> list[str]:
    """Data-driven summary lines, and the configuration the benchmark chooses."""
    from solver import DescriptorConfig

    letters = LETTERS
    out = ["### Findings", ""]
    for r in results:
        if r.config_name != "default":
            continue
        m = {k: v["map"] for k, v in r.overall.items()}
        canon = (
            f"; canon_shapedna {m['canon_shapedna']:.3f} "
            f"({m['canon_shapedna'] - m['shapedna']:+.3f}), canon_hks {m['canon_hks']:.3f} "
            f"({m['canon_hks'] - m['hks']:+.3f})"
            if "canon_shapedna" in m
            else ""
        )
        out.append(
            f"- ({letters.get(r.name, '?')}) {r.name}: ext_shapedna mAP {m['ext_shapedna']:.3f} "
            f"vs shapedna {m['shapedna']:.3f} ({m['ext_shapedna'] - m['shapedna']:+.3f}); "
            f"ext_hks {m['ext_hks']:.3f} vs hks {m['hks']:.3f} ({m['ext_hks'] - m['hks']:+.3f})"
            + canon
            + "."
        )
        if r.strap_nn:
            out.append(
                "- (e) nearest neighbour of each strapped mesh (itself excluded) in its "
                "own class, per kind: "
                + ", ".join(f"{k} {v:.2f}" for k, v in r.strap_nn.items())
                + "."
            )
        if r.name == "thickness" and models:
            out += _thickness_findings(r, models, ties or {})
    out.append(
        "- A closed genus-0 surface has no cut, so its extended vectors repeat the phase-0 "
        "spectrum (the padding of missing generators) and rank like the plain ones; in (a) "
        "only the horse (two boundary loops, one arc) has a phase family. The E-measure "
        "stays low by definition: it looks 32 deep into classes of 2 to 12 meshes."
    )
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
        + (
            " -- the documented default."
            if chosen == "default"
            else f" ({costs[chosen]:.1f} s vs {costs['default']:.1f} s per mesh for the default "
            f"k={cfg['k']}, steps={cfg['steps']}, G={cfg['generators']}). The benchmark does not "
            "favour the current default; changing `DescriptorConfig()` changes every config "
            "hash, so stored descriptors would be recomputed."
        )
    )
    one_family = [
        n for n in sorted(compared) if ALTERNATIVES.get(n, ({}, ()))[0].get("generators") == 1
    ]
    for g1 in one_family:
        for set_name, letter in (("hard", "c"), ("thickness", "d")):
            runs = {r.config_name: r for r in results if r.name == set_name}
            if g1 not in runs or "default" not in runs:
                continue
            one, two = (runs[c].per_class_map["ext_shapedna"] for c in (g1, "default"))
            worse = [
                f"{c} {one[c]:.3f} vs {two[c]:.3f}"
                for c in sorted(two)
                if c in one and one[c] < two[c] - MAP_TIE
            ]
            h = by_set[set_name]
            why = (
                (
                    " (a handle has two loops, around its tube and through it, and G=1 sweeps "
                    "the phase across one of them only)"
                )
                if worse and set_name == "hard"
                else ""
            )
            out.append(
                f"- One phase family ({g1}) on ({letter}): ext_shapedna mAP {h[g1]:.3f} "
                f"vs {h['default']:.3f} with two; per class it loses more than {MAP_TIE} "
                f"on {'; '.join(worse) or 'no class'}{why}."
            )
    out += _family_count_findings(results, models or [])
    hard = {r.config_name: r for r in results if r.name == "hard"}
    if "k30-s9-G3" in hard and "k30-s9-G3" in costs:
        out.append(
            f"- Finer phase sampling with a third family (k30-s9-G3): "
            f"{by_set['hard']['k30-s9-G3']:.3f} on (c) at "
            f"{costs['k30-s9-G3'] / costs['default']:.1f}x the cost of the default."
        )
    return out + [""]


def update_readme(path: Path, section: str) -> None:
    """Replace (or append) the "## Retrieval" section of ``path``."""
    text = path.read_text() if path.exists() else "# Benchmarks\n"
    start = text.find("## Retrieval")
    if start < 0:
        new = text.rstrip("\n") + "\n\n" + section.rstrip("\n") + "\n"
    else:
        nxt = text.find("\n## ", start + 1)
        tail = "" if nxt < 0 else text[nxt + 1 :]
        new = text[:start] + section.rstrip("\n") + "\n" + ("\n" + tail if tail else "")
    path.write_text(new)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument(
        "--parts",
        type=Path,
        default=DEFAULT_PARTS,
        help="the labelled CAD parts of set (f) (a folder with MANIFEST.tsv)",
    )
    ap.add_argument(
        "--work",
        type=Path,
        default=None,
        help="folder for derived meshes and the database (default: temporary)",
    )
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "out" / "retrieval")
    ap.add_argument("--sets", default=",".join(SETS))
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--max-faces", type=int, default=6000)
    ap.add_argument(
        "--configs",
        action="store_true",
        help=f"also run (c) (and (b), (d)) with {sorted(ALTERNATIVES)}",
    )
    ap.add_argument("--readme", type=Path, default=None)
    ap.add_argument(
        "--costs",
        action="store_true",
        help="time describe() of the default configuration on the sample meshes",
    )
    args = ap.parse_args(argv)
    wanted = [s for s in args.sets.split(",") if s]
    unknown = set(wanted) - set(SETS)
    if unknown:
        ap.error(f"unknown sets {sorted(unknown)}; choose from {SETS}")
    have_data = (args.data / "CATALOG.tsv").exists()
    if not have_data and any(s in wanted for s in DATA_SETS):
        print(f"data folder {args.data} not found: skipping the real-data sets (a), (b) and (d)")
        wanted = [s for s in wanted if s not in DATA_SETS]
    if "parts" in wanted and not (args.parts / "MANIFEST.tsv").exists():
        print(f"parts folder {args.parts} not found: skipping set (f)")
        wanted = [s for s in wanted if s != "parts"]
    if not wanted:
        return 0
    started = time.monotonic()
    work = args.work or Path(tempfile.mkdtemp(prefix="phasedna-retrieval-"))
    db = work / "retrieval.db"
    manifests: dict[str, Path] = {}
    skipped: list[str] = []
    models: list[ThicknessModel] = []
    thickness_skipped: list[str] = []
    if "labelled" in wanted:
        manifests["labelled"] = build_labelled(args.data, work / "labelled")
    if "parts" in wanted:
        manifests["parts"] = build_parts(args.parts, work / "parts")
    if "topology" in wanted:
        t = time.monotonic()
        manifests["topology"], skipped = build_topology(
            args.data, work / "topology", args.max_faces
        )
        print(f"built set (b) in {time.monotonic() - t:.0f} s")
    if "hard" in wanted:
        t = time.monotonic()
        manifests["hard"] = build_hard(work / "hard", args.max_faces)
        print(f"built set (c) in {time.monotonic() - t:.0f} s")
    if "straps" in wanted:
        t = time.monotonic()
        manifests["straps"], strap_skipped = build_straps(
            args.data, work / "straps", args.max_faces
        )
        print(
            f"built set (e) in {time.monotonic() - t:.0f} s"
            + "".join(f"\n  left out: {s}" for s in strap_skipped)
        )
    if "thickness" in wanted:
        t = time.monotonic()
        manifests["thickness"], models, thickness_skipped = build_thickness(
            args.data, work / "thickness", args.max_faces
        )
        print(
            f"built set (d) in {time.monotonic() - t:.0f} s"
            + "".join(f"\n  left out: {s}" for s in thickness_skipped)
        )
    results = []
    for name, manifest in manifests.items():
        # the default config with the per-generator kinds that this benchmark compares
        results.append(
            run_set(
                name, manifest, db, "default", ext_default(), args.workers, args.max_faces, args.out
            )
        )
    if args.configs:
        for cname, (cfg, on) in ALTERNATIVES.items():
            for name in on:
                if name in manifests:
                    results.append(
                        run_set(
                            name,
                            manifests[name],
                            db,
                            cname,
                            json.dumps({**cfg, "ext_kinds": True}),
                            args.workers,
                            args.max_faces,
                            args.out,
                        )
                    )
    costs, cost_note = None, ""
    if args.configs or args.costs:
        samples = [work / "topology" / f"{m}-0.ply" for m in ("kitten", "botijo", "9handles")]
        samples += [work / "hard" / f"{c}-0.ply" for c in ("handle-0.16", "thin-at-end")]
        samples = [p for p in samples if p.exists()]
        if samples:
            configs = {"default": None}
            if args.configs:
                configs.update({k: json.dumps(v) for k, (v, _on) in ALTERNATIVES.items()})
            costs = measure_costs(samples, configs)
            cost_note = (
                f"mean time of one describe() over {len(samples)} sample meshes "
                f"({', '.join(p.stem for p in samples)}), one process, one BLAS thread, "
                "configurations interleaved"
            )
            print("describe() seconds per mesh:", {k: round(v, 2) for k, v in costs.items()})
    command = "python bench/retrieval.py " + " ".join(argv if argv is not None else sys.argv[1:])
    ties = None
    if "thickness" in manifests:
        from solver import DescriptorConfig

        ties = generator_ties(manifests["thickness"], DescriptorConfig().generators)
    section = render(
        results,
        command.strip(),
        args.max_faces,
        skipped,
        time.monotonic() - started,
        costs,
        cost_note,
        models,
        thickness_skipped,
        ties,
        args.workers,
    )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "retrieval.md").write_text(section + "\n")
    (args.out / "results.json").write_text(
        json.dumps(
            {
                "results": [r.__dict__ for r in results],
                "costs": costs,
                "cost_note": cost_note,
                "skipped": skipped,
                "thickness_models": [m.__dict__ for m in models],
                "thickness_skipped": thickness_skipped,
                "generator_ties": ties,
            },
            indent=2,
        )
        + "\n"
    )
    print("\n" + section)
    if args.readme:
        update_readme(args.readme, section)
        print(f"updated the Retrieval section of {args.readme}")
    if args.work is None:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
