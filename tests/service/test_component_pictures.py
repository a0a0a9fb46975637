"""Meshes of several connected components on the picture endpoints (real app, real SQLite, the
real render child): the zero modes are counted (one per component on which the bundle is
trivial) and agree with the solver's spectrum, and characteristic cycles are computed on each
component that has generators, equal to the solver's cycles of that component alone. Also the
one phase colour table shared by the page and the PNGs."""

from __future__ import annotations

import io

import matplotlib
import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.ingest.loader import parse_mesh
from service.render.colours import phase_colours
from service.render.fields import component_submesh, cut_components, live_zeros
from solver import Cut, DescriptorConfig, characteristic_cycles, isolated_zeros, shapes
from solver import spectrum as solve_spectrum
from tests.service.api_support import make_settings, obj_bytes, upload

TORUS_KW = {"R": 1.0, "r": 0.4, "nu": 16, "nv": 8}
TORUS_SPHERE = obj_bytes(*shapes.two_components(TORUS_KW, sphere_subdivisions=1))


def _two_tori() -> tuple[np.ndarray, np.ndarray]:
    va, fa = shapes.torus(**TORUS_KW)
    vb, fb = shapes.torus(R=1.0, r=0.3, nu=18, nv=8)
    return np.vstack([va, vb + [4.0, 0.0, 0.0]]), np.vstack([fa, fb + len(va)])


TWO_TORI = obj_bytes(*_two_tori())


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    # refinement off: the pictures are drawn on the meshes as parsed, which the tests rebuild
    unrefined = DescriptorConfig(refine_min_vertices=0, refine_max_edge=0.0).to_json()
    app = create_app(
        make_settings(tmp_path_factory.mktemp("components"), descriptor_config=unrefined)
    )
    with TestClient(app) as c:
        c.ids = {  # type: ignore[attr-defined]
            name: upload(c, data, f"{name}.obj").json()["mesh"]["id"]
            for name, data in (("torus_sphere", TORUS_SPHERE), ("two_tori", TWO_TORI))
        }
        yield c


def _cuts(body: dict) -> list[Cut]:
    return [Cut(tuple(c["vertices"]), c["closed"]) for c in body["cuts"]]


def test_zero_modes_are_one_per_component_with_a_trivial_bundle(client):
    mesh = parse_mesh(TORUS_SPHERE).mesh
    assert mesh.n_components == 2
    mesh_id = client.ids["torus_sphere"]
    untwisted = client.get(f"/v1/meshes/{mesh_id}/eigenfunctions/2").json()
    cuts = _cuts(untwisted)
    assert [c["component"] for c in untwisted["cuts"]] == [0, 0]  # the torus comes first
    assert untwisted["n_components"] == 2 and untwisted["zero_modes"] == 2
    twisted = client.get(
        f"/v1/meshes/{mesh_id}/eigenfunctions/2", params={"phases": [np.pi / 2]}
    ).json()
    assert twisted["zero_modes"] == 1  # the sphere's constant only
    # whole turns are trivial too
    full = client.get(
        f"/v1/meshes/{mesh_id}/eigenfunctions/2", params={"phases": [2 * np.pi, 0.0]}
    ).json()
    assert full["zero_modes"] == 2
    for phases, zero_modes in (([0.0, 0.0], 2), ([np.pi / 2, 0.0], 1), ([0.0, 1.0], 1)):
        lam = solve_spectrum(mesh, 4, cuts, phases).eigenvalues
        scale = lam[zero_modes]  # the first non-zero mode
        assert scale > 1e-2
        assert np.all(np.abs(lam[:zero_modes]) < 1e-9 * scale), (phases, lam)


def test_characteristic_cycles_of_each_component(client):
    mesh = parse_mesh(TWO_TORI).mesh
    mesh_id = client.ids["two_tori"]
    cuts = _cuts(client.get(f"/v1/meshes/{mesh_id}/eigenfunctions/0").json())
    where = cut_components(mesh, cuts)
    assert sorted(where.tolist()) == [0, 0, 1, 1]
    r = client.get(f"/v1/meshes/{mesh_id}/nodal")
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["n_generators"] == 4 and body["n_components"] == 2
    assert [p["component"] for p in body["components"]] == [0, 1]  # the larger first
    assert body["components"][0]["area"] > body["components"][1]["area"]
    assert len(body["cycles"]) == 4
    for part in body["components"]:
        k = part["component"]
        assert part["generators"] == np.flatnonzero(where == k).tolist()
        sub, sub_cuts = component_submesh(mesh, k, [cuts[j] for j in part["generators"]])
        ref = characteristic_cycles(sub, sub_cuts)
        mine = [c for c in body["cycles"] if c["component"] == k]
        assert [c["length"] for c in mine] == pytest.approx([c.length for c in ref])
        for c, want in zip(mine, ref, strict=True):
            cls = np.asarray(c["homology_class"])
            assert cls[part["generators"]].tolist() == want.homology_class.tolist()
            assert not cls[np.setdiff1d(np.arange(4), part["generators"])].any()
    # the torus and sphere: only the torus has generators; the sphere is said to have none
    other = client.get(f"/v1/meshes/{client.ids['torus_sphere']}/nodal").json()
    assert [p["component"] for p in other["components"]] == [0]
    assert len(other["cycles"]) == 2 and {c["component"] for c in other["cycles"]} == {0}


def test_component_submesh_is_the_component_alone():
    v, f = shapes.two_components(TORUS_KW, sphere_subdivisions=1)
    mesh = parse_mesh(obj_bytes(v, f)).mesh
    alone = parse_mesh(obj_bytes(*shapes.torus(**TORUS_KW))).mesh
    sub, _ = component_submesh(mesh, 0, [])
    np.testing.assert_allclose(sub.vertices, alone.vertices, atol=1e-9)
    np.testing.assert_array_equal(sub.faces, alone.faces)


def test_one_phase_colour_table_for_the_page_and_the_pictures(client):
    served = client.get("/static/phase-colours.json")
    assert served.status_code == 200
    table = served.json()
    rgb = np.asarray(table["rgb"], dtype=np.float64) / 255
    assert rgb.shape == (256, 3)
    np.testing.assert_allclose(rgb, phase_colours())
    # it is matplotlib's cyclic twilight_shifted, sampled at -pi + 2 pi i / 256
    want = matplotlib.colormaps["twilight_shifted"](np.arange(256) / 256)[:, :3]
    np.testing.assert_allclose(rgb, want, atol=0.5 / 255 + 1e-12)
    # cyclic: the two ends meet
    assert np.abs(rgb[0] - rgb[-1]).max() < 0.03
    # the PNG of an eigenfunction paints its faces with that table: a real positive function
    # (phase 0, entry 128) on a flat square, seen from above, is that colour, shaded
    from matplotlib.image import imread

    from service.retrieval.plots import eigenfunction_png

    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
    f = np.array([[0, 1, 2], [0, 2, 3]])
    png = eigenfunction_png(v, f, np.ones(4, dtype=complex), view=(90.0, -90.0), n_levels=0)
    pixels = np.asarray(imread(io.BytesIO(png), format="png"))[..., :3]
    centre = pixels[pixels.shape[0] // 2, pixels.shape[1] * 2 // 5]
    expected = rgb[128]  # facing the viewer: shade 1
    np.testing.assert_allclose(centre, expected, atol=2 / 255)
    js = client.get("/static/app.js").text
    assert "/static/phase-colours.json" in js  # the 3D view samples the same table


def test_no_zeros_where_the_eigenfunction_vanishes(client):
    """An eigenfunction living on one component is solver noise on the others (on the shared
    kitten ~2e-11 of its largest value, random phases): the "zeros" of the noise are dropped,
    those where it lives are the solver's and sum to 0."""
    mesh = parse_mesh(TORUS_SPHERE).mesh
    phases = [np.pi / 2, 0.0]
    body = client.get(
        f"/v1/meshes/{client.ids['torus_sphere']}/eigenfunctions/4", params={"phases": phases}
    ).json()
    cuts = _cuts(body)
    x = np.asarray(body["real"]) + 1j * np.asarray(body["imag"])
    on_sphere = mesh.vertex_component == 1
    assert np.abs(x[on_sphere]).max() > 0.1  # mode 4 lives on the sphere
    rng = np.random.default_rng(5)
    # the sphere's mode, and solver noise on the torus (above the zeros' exact-zero tolerance,
    # below the pictures' OFF_MODULUS)
    noisy = np.where(
        on_sphere, x, 2e-11 * (rng.standard_normal(x.size) + 1j * rng.standard_normal(x.size))
    )
    raw = isolated_zeros(mesh, noisy, cuts, phases)
    where = mesh.face_component[raw.faces]
    assert np.any(where == 0) and np.any(where == 1)  # noise zeros on the torus too
    kept = live_zeros(mesh, noisy, raw)
    assert kept.faces.tolist() == raw.faces[where == 1].tolist()
    assert kept.indices.tolist() == raw.indices[where == 1].tolist()
    assert kept.index_sum == 0  # the sphere's zeros: a closed surface
    # and the endpoint reports the sphere's zeros only
    faces = np.asarray(body["zeros"]["faces"], dtype=np.int64)
    assert faces.size > 0 and np.all(mesh.face_component[faces] == 1)


def test_zero_modes_of_a_solid_of_two_components(tmp_path):
    """Two disjoint solid tori: one zero mode per component whose cocycle phase is trivial,
    as the solver's spectrum shows."""
    from solver.solid import TetMesh, solid_spectrum, solid_torus
    from tests.service.test_solids import solid_bytes

    va, ta = solid_torus(cells=(2, 8, 2))
    vb, tb = solid_torus(inner=0.5, outer=1.2, cells=(2, 8, 2))
    vertices = np.vstack([va, vb + [4.0, 0.0, 0.0]])
    tets = np.vstack([ta, tb + len(va)])
    mesh = TetMesh(vertices, tets)
    assert mesh.n_components == 2 and mesh.b1 == 2
    with TestClient(create_app(make_settings(tmp_path))) as c:
        mesh_id = upload(c, solid_bytes(vertices, tets, "medit"), "rings.mesh").json()["mesh"]["id"]
        for phases, want in (([], 2), ([np.pi / 2], 1), ([np.pi / 2, np.pi], 0)):
            body = c.get(f"/v1/meshes/{mesh_id}/eigenfunctions/0", params={"phases": phases}).json()
            assert (body["n_components"], body["zero_modes"]) == (2, want), (phases, body)
            full = np.concatenate([phases, np.zeros(2 - len(phases))])
            lam = solid_spectrum(mesh, 3, mesh.cocycles, full).eigenvalues
            assert np.all(np.abs(lam[:want]) < 1e-9 * lam[want]) and lam[want] > 1e-3, lam
