"""Repair with a record: meshes that are invalid as stored but have one sound repair are
repaired (and the record says what and how many), through the loader, the real HTTP upload with
a real worker, and the CLI; ``PHASEDNA_REPAIR=strict`` refuses them; what has no sound repair is
still refused with its code."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.ingest.loader import MeshLoadError, mesh_to_bytes, parse_mesh
from service.ingest.repair import STRAY_AREA_SHARE
from service.jobs.child import CHILD_ENV
from service.jobs.worker import run_worker
from solver import SurfaceMesh, shapes
from tests.service.api_support import REPO, make_settings, upload

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def obj(v: np.ndarray, polygons: list[list[int]]) -> bytes:
    """An OBJ file of polygons (0-based here; lists may repeat a vertex)."""
    rows = [f"v {a!r} {b!r} {c!r}" for a, b, c in np.asarray(v, dtype=float).tolist()]
    rows += ["f " + " ".join(str(i + 1) for i in p) for p in polygons]
    return ("\n".join(rows) + "\n").encode()


def cube12() -> tuple[np.ndarray, np.ndarray]:
    v = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
    quads = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    f = np.array([[q[0], q[1], q[2]] for q in quads] + [[q[0], q[2], q[3]] for q in quads])
    return v, f


TET_V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
TET_F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def capsule(n_lat: int = 8, n_lon: int = 16, height: float = 1.0) -> bytes:
    """A UV-sphere capsule written as a quad grid whose pole rows collapse onto one vertex: each
    pole quad uses its pole twice, so fan triangulation gives one triangle per pole quad that
    uses a vertex twice (2 n_lon in all)."""
    theta = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    phi = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    z = np.cos(t) + np.sign(np.cos(t)) * height / 2
    rings = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), z], axis=-1).reshape(-1, 3)
    top, bottom = len(rings), len(rings) + 1
    v = np.vstack([rings, [[0, 0, 1 + height / 2], [0, 0, -1 - height / 2]]])

    def at(i: int, j: int) -> int:
        if i == 0:
            return top
        if i == n_lat:
            return bottom
        return (i - 1) * n_lon + j % n_lon

    quads = [
        [at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1)]
        for i in range(n_lat)
        for j in range(n_lon)
    ]
    return obj(v, quads)


def teapot_with_bow_tie() -> bytes:
    """A body and a spout (two spheres, the spout a fifth of the area) sharing one vertex."""
    bv, bf = shapes.sphere(subdivisions=2)
    sv, sf = shapes.sphere(subdivisions=2, radius=0.5)
    tip = int(np.argmax(bv[:, 0]))
    base = int(np.argmin(sv[:, 0]))
    sv = sv + (bv[tip] - sv[base])  # the spout's vertex `base` lands on the body's tip
    index = np.arange(len(sv)) + len(bv)
    index[base] = tip
    index[base + 1 :] -= 1
    v = np.vstack([bv, np.delete(sv, base, axis=0)])
    return obj(v, np.vstack([bf, index[sf]]).tolist())


def duplicate_faces() -> bytes:
    v, f = shapes.sphere(subdivisions=2)
    return obj(v, np.vstack([f, f[[3, 50, 200]]]).tolist())


def glued_tetrahedra() -> bytes:
    """Two tetrahedra glued on a face: the face is listed once in each orientation."""
    v = np.vstack([TET_V, [[0.4, 0.4, -1.0]]])
    below = [[0, 1, 2], [0, 4, 1], [1, 4, 2], [2, 4, 0]]
    return obj(v, TET_F.tolist() + below)


#: name -> (bytes, the record the upload must answer, genus, components after the repair)
CASES = {
    "cube": (obj(*cube12()), {}, 0, 1),
    "tetrahedron": (obj(TET_V, TET_F.tolist()), {}, 0, 1),
    "capsule": (capsule(), {"repeated_vertex_faces": 32}, 0, 1),
    "teapot with a bow-tie": (teapot_with_bow_tie(), {"split_vertices": 1}, 0, 2),
    "duplicate faces": (duplicate_faces(), {"duplicate_faces": 3}, 0, 1),
    "glued tetrahedra": (glued_tetrahedra(), {"opposite_face_pairs": 1}, 0, 1),
}


@pytest.mark.parametrize("name", list(CASES))
def test_the_loader_repairs_with_a_record_and_strict_refuses(name):
    data, record, genus, components = CASES[name]
    loaded = parse_mesh(data, f"{name}.obj")
    assert loaded.repairs == record
    mesh = loaded.mesh
    assert (mesh.genus, mesh.n_components, mesh.n_boundaries) == (genus, components, 0)
    if record:
        with pytest.raises(MeshLoadError) as info:
            parse_mesh(data, repair="strict")
        assert "PHASEDNA_REPAIR=strict" in info.value.message
        assert info.value.code in ("non_manifold", "degenerate_faces", "invalid_mesh")
    else:
        assert parse_mesh(data, repair="strict").repairs == {}


def test_the_capsule_keeps_its_shape():
    mesh = parse_mesh(capsule()).mesh
    v = mesh.vertices
    n = np.cross(
        v[mesh.faces[:, 1]] - v[mesh.faces[:, 0]], v[mesh.faces[:, 2]] - v[mesh.faces[:, 0]]
    )
    outward = np.einsum("ij,ij->i", n, v[mesh.faces].mean(axis=1))
    assert np.all(outward > 0)  # consistently outward, nothing flipped


def test_a_zero_area_face_of_a_closed_surface_is_flipped_away():
    """A T-junction as mesh generators leave it: a vertex in the middle of an edge of a closed
    cube, closed by a zero-area face. The flip splits the neighbour at that vertex: the surface
    stays closed, its area and genus are unchanged."""
    v, f = cube12()
    a, b = 0, 1  # the cube edge run 0 -> 1 by face (0, 1, 3)
    t1 = f.tolist().index([0, 1, 3])
    c = 3
    m = len(v)
    v = np.vstack([v, 0.5 * (v[a] + v[b])])
    faces = [r for i, r in enumerate(f.tolist()) if i != t1]
    faces += [[a, m, c], [m, b, c], [a, b, m]]  # the last one has zero area
    loaded = parse_mesh(obj(v, faces))
    assert loaded.repairs == {"zero_area_faces": 1}
    mesh = loaded.mesh
    assert (mesh.n_boundaries, mesh.euler_characteristic, mesh.n_vertices) == (0, 2, 9)
    assert mesh.area == pytest.approx(6.0, rel=1e-12)
    with pytest.raises(MeshLoadError) as info:
        parse_mesh(obj(v, faces), repair="strict")
    assert info.value.code == "degenerate_faces"


def test_sheets_meeting_at_an_edge_are_split_and_a_fin_is_refused_by_name():
    v, f = cube12()
    # a second cube, moved by (1, 1, 0): its edge (0, 1) lands on the first cube's edge (6, 7)
    v2 = v + [1.0, 1.0, 0.0]
    index = np.arange(8) + 8
    index[0], index[1] = 6, 7  # (1, 1, 0) and (1, 1, 1) of the first cube
    keep = np.setdiff1d(np.arange(8), [0, 1])
    both = np.vstack([v, v2[keep]])
    index[keep] = 8 + np.arange(len(keep))
    loaded = parse_mesh(obj(both, np.vstack([f, index[f]]).tolist()))
    assert loaded.repairs == {"split_vertices": 2}
    assert (loaded.mesh.n_components, loaded.mesh.n_boundaries) == (2, 0)
    fin = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 -1 0\nv 0 0 1\nf 1 2 3\nf 2 1 4\nf 1 2 5\n"
    with pytest.raises(MeshLoadError) as info:
        parse_mesh(fin)
    assert info.value.code == "non_manifold" and "edge (0, 1)" in info.value.message
    assert "ambiguous" in info.value.message


def test_stray_components_are_dropped_with_a_record():
    """The kitten of the shared data carries four small tetrahedra (2 % of the area each): a
    component below STRAY_AREA_SHARE of the area is dropped; parts of similar size are kept."""
    v, f = shapes.sphere(subdivisions=3)
    parts_v, parts_f = [v], [f]
    for k in range(4):
        parts_f.append(TET_F + sum(len(x) for x in parts_v))
        parts_v.append(0.3 * TET_V + [3.0 + k, 0, 0])
    data = mesh_to_bytes(np.vstack(parts_v), np.vstack(parts_f), "obj")
    loaded = parse_mesh(data)
    assert loaded.repairs == {"small_components": 4}
    assert loaded.mesh.n_components == 1 and loaded.mesh.n_vertices == len(v)
    share = 0.5 * 0.09 * (3 + np.sqrt(3)) / (loaded.mesh.area + 4 * 0.5 * 0.09 * (3 + np.sqrt(3)))
    assert share < STRAY_AREA_SHARE
    with pytest.raises(MeshLoadError) as info:
        parse_mesh(data, repair="strict")
    assert info.value.code == "invalid_mesh" and "stray components" in info.value.message
    two = mesh_to_bytes(np.vstack([v, v + [3, 0, 0]]), np.vstack([f, f + len(v)]), "obj")
    assert parse_mesh(two).mesh.n_components == 2 and parse_mesh(two).repairs == {}


def test_the_repair_setting_is_checked():
    with pytest.raises(ValueError, match="repair"):
        make_settings(REPO, repair="sometimes")
    with pytest.raises(ValueError, match="repair"):
        parse_mesh(obj(*cube12()), repair="sometimes")


def test_the_cases_through_the_real_upload_and_worker(tmp_path):
    settings = make_settings(tmp_path)
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        ids = {}
        for name, (data, record, _genus, components) in CASES.items():
            r = upload(c, data, f"{name}.obj")
            assert r.status_code == 202, r.text
            mesh = r.json()["mesh"]
            assert mesh["repairs"] == record, name
            assert mesh["topology"]["n_components"] == components
            ids[name] = mesh["id"]
        while run_worker(settings, once=True):
            pass
        for name, mesh_id in ids.items():
            got = c.get(f"/v1/meshes/{mesh_id}").json()
            assert got["status"] == "done", (name, got)
            assert got["repairs"] == CASES[name][1]
            vec = c.get(f"/v1/meshes/{mesh_id}/descriptor", params={"kind": "shapedna"}).json()
            assert np.all(np.isfinite(vec["vector"])) and len(vec["vector"]) == 20
        listed = {m["id"]: m["repairs"] for m in c.get("/v1/meshes").json()["items"]}
        assert listed == {ids[n]: CASES[n][1] for n in CASES}
        # the two cubes are neighbours: the 12-triangle one and a fine one
        fine = mesh_to_bytes(*_fine_cube(), "obj")
        r = upload(c, fine, "fine-cube.obj")
        while run_worker(settings, once=True):
            pass
        near = c.get(f"/v1/meshes/{ids['cube']}/neighbors", params={"k": 1}).json()
        assert near["neighbors"][0]["id"] == r.json()["mesh"]["id"]
    (tmp_path / "strict").mkdir()
    strict = make_settings(tmp_path / "strict", repair="strict")
    with TestClient(create_app(strict), raise_server_exceptions=False) as c:
        for name, (data, record, _g, _c) in CASES.items():
            r = upload(c, data, f"{name}.obj")
            if record:
                assert r.status_code == 422, (name, r.text)
                assert "PHASEDNA_REPAIR=strict" in r.json()["detail"]
            else:
                assert r.status_code == 202 and r.json()["mesh"]["repairs"] == {}


def _fine_cube() -> tuple[np.ndarray, np.ndarray]:
    from solver.refine import subdivide_triangles

    v, f = cube12()
    for _ in range(5):
        v, f = subdivide_triangles(v, f)
    return SurfaceMesh(v, f).vertices, f  # 12 288 faces


def test_the_cases_through_the_cli(tmp_path):
    for name, (data, record, _genus, _components) in CASES.items():
        path = tmp_path / f"{name.replace(' ', '_')}.obj"
        path.write_bytes(data)
        run = subprocess.run(
            [sys.executable, "-m", "service.cli", "describe", str(path), "--json"],
            capture_output=True,
            text=True,
            env={**os.environ, **CHILD_ENV},
            cwd=REPO,
            timeout=600,
        )
        assert run.returncode == 0, run.stderr
        out = json.loads(run.stdout)
        assert out["repairs"] == record, name
        assert np.all(np.isfinite(out["descriptors"]["shapedna"]))
    text = subprocess.run(
        [sys.executable, "-m", "service.cli", "describe", str(tmp_path / "capsule.obj")],
        capture_output=True,
        text=True,
        env={**os.environ, **CHILD_ENV},
        cwd=REPO,
        timeout=600,
    )
    assert "repairs: 32 faces using one vertex twice dropped" in text.stdout, text.stdout
    strict = subprocess.run(
        [sys.executable, "-m", "service.cli", "describe", str(tmp_path / "capsule.obj")],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=600,
        env={**os.environ, **CHILD_ENV, "PHASEDNA_REPAIR": "strict"},
    )
    assert strict.returncode != 0 and "degenerate_faces" in strict.stderr + strict.stdout


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("boundary", ["neumann", "dirichlet"])
def test_the_upload_gate_counts_the_nodes_of_the_refined_mesh(order, boundary):
    from service.ingest.feasibility import free_nodes
    from solver.refine import subdivide_triangles

    disk = SurfaceMesh(*shapes.disk(n=3))
    v, f = disk.vertices, disk.faces
    for levels in (1, 2):
        v, f = subdivide_triangles(v, f)
        assert free_nodes(disk, order, boundary, levels) == free_nodes(
            SurfaceMesh(v, f), order, boundary
        )


def test_a_double_sided_sheet_keeps_one_side():
    v, f = shapes.disk(n=4)
    loaded = parse_mesh(obj(v, np.vstack([f, f[:, ::-1]]).tolist()))
    assert loaded.repairs == {"duplicate_faces": len(f)}
    assert (loaded.mesh.n_faces, loaded.mesh.n_boundaries) == (len(f), 1)
