"""The picture endpoints against the real app (real SQLite, the real isolated child): every
answer is checked against the solver called directly on the same mesh, and bad parameters are
problem+json 4xx."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.ingest.loader import parse_mesh
from solver import Cut, characteristic_cycles, homology_rank, isolated_zeros, shapes
from solver import spectrum as solve_spectrum
from tests.service.api_support import assert_problem, make_settings, obj_bytes, upload

TORUS = obj_bytes(*shapes.torus(R=1.0, r=0.4, nu=16, nv=8))
SPHERE = obj_bytes(*shapes.sphere(subdivisions=1))
DISK = obj_bytes(*shapes.disk(n=6))


def described(data: bytes):
    """The mesh the server's descriptors and pictures are computed on: the upload refined to
    the default config's minimum resolution."""
    from solver import DescriptorConfig
    from solver.refine import refine_mesh

    cfg = DescriptorConfig()
    return refine_mesh(parse_mesh(data).mesh, cfg.refine_min_vertices, cfg.refine_max_edge)[0]


def png_size(data: bytes) -> tuple[int, int]:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", data[16:24])
    return width, height


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    app = create_app(make_settings(tmp_path_factory.mktemp("pictures")))
    with TestClient(app) as c:
        ids = {
            name: upload(c, data, f"{name}.obj").json()["mesh"]["id"]
            for name, data in (("torus", TORUS), ("sphere", SPHERE), ("disk", DISK))
        }
        c.ids = ids  # type: ignore[attr-defined]
        yield c


def _cuts(body: dict) -> list[Cut]:
    return [Cut(tuple(c["vertices"]), c["closed"]) for c in body["cuts"]]


def test_eigenfunction_json_is_the_solvers_eigenpair_with_its_zeros(client):
    mesh = described(TORUS)
    r = client.get(f"/v1/meshes/{client.ids['torus']}/eigenfunctions/3", params={"phases": [1.2]})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["phases"] == [1.2, 0.0]  # padded with 0 for the second generator
    cuts = _cuts(body)
    assert len(cuts) == homology_rank(mesh) == 2
    lengths = [c.length(mesh) for c in cuts]
    assert lengths == sorted(lengths)  # the descriptors' order, shortest first
    ref = solve_spectrum(mesh, 4, cuts, [1.2, 0.0], vectors=True)
    assert body["eigenvalue"] == pytest.approx(ref.eigenvalues[3], rel=1e-6)
    x = np.asarray(body["real"]) + 1j * np.asarray(body["imag"])
    assert x.shape == (mesh.n_vertices,) == (body["n_vertices"],)
    np.testing.assert_allclose(np.abs(x), body["modulus"], atol=2e-6)
    # the same eigenvector up to a unit factor (both are B-normalised)
    overlap = abs(np.vdot(ref.eigenvectors[:, 3], x)) / (
        np.linalg.norm(x) * np.linalg.norm(ref.eigenvectors[:, 3])
    )
    assert overlap == pytest.approx(1.0, abs=1e-4)
    zeros = isolated_zeros(mesh, x, cuts, [1.2, 0.0])
    assert body["zeros"]["n_zeros"] == zeros.n_zeros
    assert body["zeros"]["indices"] == zeros.indices.tolist()
    assert body["zeros"]["index_sum"] == 0  # a flat bundle on a closed surface


def test_zeros_endpoint_matches_the_eigenfunctions_zeros(client):
    mesh = described(DISK)
    mesh_id = client.ids["disk"]
    r = client.get(f"/v1/meshes/{mesh_id}/zeros", params={"index": 2})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["phases"] == []  # a disk has no generators
    ref = solve_spectrum(mesh, 3)
    assert body["eigenvalue"] == pytest.approx(ref.eigenvalues[2], rel=1e-6)
    field = client.get(f"/v1/meshes/{mesh_id}/eigenfunctions/2").json()
    assert {k: body[k] for k in field["zeros"]} == field["zeros"]
    assert body["index_sum"] == sum(body["indices"])
    assert len(body["points"]) == len(body["faces"]) == body["n_zeros"]


def test_eigenfunction_png_changes_with_the_phase_and_is_cached(client):
    base = f"/v1/meshes/{client.ids['torus']}/eigenfunctions/1.png"
    a = client.get(base, params={"phases": [0.5], "size": 400})
    b = client.get(base, params={"phases": [2.5], "size": 400})
    again = client.get(base, params={"phases": [0.5], "size": 400})
    assert a.status_code == b.status_code == 200, (a.text, b.text)
    assert a.headers["content-type"] == "image/png"
    assert png_size(a.content)[0] == 400
    assert a.content != b.content
    assert (a.headers["x-render-cache"], again.headers["x-render-cache"]) == ("miss", "hit")
    assert again.content == a.content


def test_nodal_gives_one_characteristic_cycle_per_generator(client):
    mesh = described(TORUS)
    r = client.get(f"/v1/meshes/{client.ids['torus']}/nodal")
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["n_generators"] == 2 and len(body["cycles"]) == 2
    classes = np.array([c["homology_class"] for c in body["cycles"]])
    assert round(abs(np.linalg.det(classes))) % 2 == 1  # independent over Z_2
    cuts = _cuts(client.get(f"/v1/meshes/{client.ids['torus']}/eigenfunctions/0").json())
    ref = characteristic_cycles(mesh, cuts)
    assert [c["length"] for c in body["cycles"]] == pytest.approx([c.length for c in ref])
    for cycle in body["cycles"]:
        assert cycle["curves"] and all(len(cv["points"]) >= 3 for cv in cycle["curves"])
    sphere = client.get(f"/v1/meshes/{client.ids['sphere']}/nodal").json()
    assert sphere == {"n_generators": 0, "n_components": 1, "components": [], "cycles": []}


def test_geometry_and_thumbnail(client):
    mesh = described(TORUS)
    geo = client.get(f"/v1/meshes/{client.ids['torus']}/geometry").json()
    assert (geo["kind"], geo["n_vertices"], geo["n_faces"]) == (
        "surface",
        mesh.n_vertices,
        mesh.n_faces,
    )
    np.testing.assert_allclose(np.reshape(geo["vertices"], (-1, 3)), mesh.vertices, atol=1e-6)
    np.testing.assert_array_equal(np.reshape(geo["faces"], (-1, 3)), mesh.faces)
    r = client.get(f"/v1/meshes/{client.ids['torus']}/thumbnail.png", params={"size": 96})
    assert r.status_code == 200 and png_size(r.content) == (96, 96)
    pixels = r.content
    other = client.get(f"/v1/meshes/{client.ids['sphere']}/thumbnail.png", params={"size": 96})
    assert other.content != pixels


def test_spectrum_png_fine_sweep_on_demand(client):
    mesh_id = client.ids["torus"]
    r = client.get(f"/v1/meshes/{mesh_id}/spectrum.png", params={"steps": 9, "k": 5})
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "image/png" and png_size(r.content)[0] > 400
    # without steps the stored grid is drawn, which needs the (not yet run) descriptor job
    assert_problem(client.get(f"/v1/meshes/{mesh_id}/spectrum.png"), 409, "not_ready")


@pytest.mark.parametrize(
    ("path", "params", "status", "code"),
    [
        ("eigenfunctions/40", {}, 422, "invalid_request"),
        ("eigenfunctions/-1", {}, 422, "invalid_request"),
        ("eigenfunctions/x", {}, 422, "invalid_request"),
        ("eigenfunctions/1", {"phases": ["7"]}, 422, "invalid_request"),
        ("eigenfunctions/1", {"phases": ["nan"]}, 422, "invalid_request"),
        ("eigenfunctions/1", {"phases": ["1", "1", "1"]}, 422, "invalid_request"),
        ("eigenfunctions/1.png", {"size": 10}, 422, "invalid_request"),
        ("eigenfunctions/1.png", {"size": 5000}, 422, "invalid_request"),
        ("zeros", {"index": 99}, 422, "invalid_request"),
        ("thumbnail.png", {"size": 9999}, 422, "invalid_request"),
        ("spectrum.png", {"steps": 2}, 422, "invalid_request"),
        ("spectrum.png", {"steps": 500}, 422, "invalid_request"),
        ("spectrum.png", {"steps": 5, "k": 0}, 422, "invalid_request"),
    ],
)
def test_bad_parameters_are_problem_json(client, path, params, status, code):
    assert_problem(
        client.get(f"/v1/meshes/{client.ids['torus']}/{path}", params=params), status, code
    )


def test_phases_on_a_sphere_and_unknown_meshes(client):
    body = assert_problem(
        client.get(f"/v1/meshes/{client.ids['sphere']}/eigenfunctions/1", params={"phases": [1.0]}),
        422,
        "invalid_request",
    )
    assert "0 homology generator" in body["detail"]
    for path in (
        "eigenfunctions/0",
        "eigenfunctions/0.png",
        "zeros",
        "nodal",
        "geometry",
        "thumbnail.png",
    ):
        assert_problem(client.get(f"/v1/meshes/{'0' * 32}/{path}"), 404, "not_found")
        assert_problem(client.get(f"/v1/meshes/not-an-id/{path}"), 404, "not_found")


def test_page_and_its_static_files_are_served(client):
    page = client.get("/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    html = page.text
    for ref in ("/static/app.js", "/static/style.css", "/static/vendor/three/three.module.min.js"):
        assert ref in html
        assert client.get(ref).status_code == 200, ref
    assert "http://" not in html.replace("http://127.0.0.1", "") and "https://" not in html
    js = client.get("/static/app.js").text
    assert "https://" not in js and "http://" not in js
    licence = client.get("/static/vendor/three/LICENSE")
    assert licence.status_code == 200 and "MIT" in licence.text
    assert_problem(client.get("/static/nothing.js"), 404, "not_found")
