"""Hostile input to the HTTP API: every case answers its status and stable code as
``application/problem+json`` (validated against the ``Problem`` model), never a 500."""

from __future__ import annotations

import asyncio
import contextlib
import gzip
import io
import json
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.api.schemas import Problem
from service.app import create_app
from service.ingest.loader import mesh_to_bytes
from service.limits import API_MAX_PAGE, COLLECTION_MAX_LEN, NAME_MAX_LEN
from solver import shapes
from tests.service.api_support import (
    API_KEY,
    REPO,
    assert_problem,
    make_settings,
    running_server,
    sphere_obj,
    upload,
    wait_for,
)

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

LIMIT = 64 * 1024  # upload limit of the test app, bytes
MAX_VERTICES = 100  # vertex cap of the test app
BOUNDARY = "hostileboundary"


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    settings = make_settings(
        tmp_path_factory.mktemp("hostile"), max_upload_bytes=LIMIT, max_vertices=MAX_VERTICES
    )
    return create_app(settings)


@pytest.fixture(scope="module")
def client(app):
    with TestClient(app, raise_server_exceptions=False) as c:
        yield c


@pytest.fixture(scope="module")
def stored_id(client):
    r = upload(client, sphere_obj(1))  # 42 vertices
    assert r.status_code == 202
    return r.json()["mesh"]["id"]


def problem(response, status: int, code: str) -> dict:
    body = assert_problem(response, status, code)
    Problem.model_validate(body)
    return body


def _search(client, data: bytes, filename: str = "mesh.obj", **form):
    return client.post(
        "/v1/search", files={"file": (filename, data)}, data={"kind": "shapedna", **form}
    )


def _tetra(fmt: str, binary: bool = False) -> bytes:
    v = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]
    f = [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]
    return mesh_to_bytes(v, f, fmt, binary=binary)


def _sphere(fmt: str) -> bytes:
    """A 42-vertex sphere: enough free nodes for the default descriptor config."""
    return mesh_to_bytes(*shapes.sphere(subdivisions=1), fmt)


def _zip_of(data: bytes) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("mesh.obj", data)
    return buf.getvalue()


OBJ_NAN = b"v 0 0 0\nv 1 0 0\nv nan 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
OBJ_OUT_OF_RANGE = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n"
# three triangles on the edge (1, 2): not a 2-manifold
OBJ_NON_MANIFOLD = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 -1 0\nv 0 0 1\nf 1 2 3\nf 2 1 4\nf 1 2 5\n"
# a collinear face beside a good one: dropped as a repair (it lies on the boundary)
OBJ_REPAIRABLE_DEGENERATE = b"v 0 0 0\nv 1 0 0\nv 2 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 4\n"
# nothing but a collinear face: no repair leaves a surface
OBJ_DEGENERATE = b"v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n"

BAD_FILES = [
    ("empty file", b"", 422, "empty_mesh"),
    ("random bytes", np.random.default_rng(7).bytes(4096), 415, "unsupported_format"),
    ("zip renamed .obj", _zip_of(_tetra("obj")), 415, "unsupported_format"),
    ("gzip renamed .obj", gzip.compress(_tetra("obj")), 415, "unsupported_format"),
    ("truncated binary PLY", _tetra("ply", binary=True)[:-20], 422, "invalid_mesh"),
    ("truncated ascii PLY", _tetra("ply")[:-12], 422, "invalid_mesh"),
    ("OBJ with NaN", OBJ_NAN, 422, "invalid_mesh"),
    ("face index out of range", OBJ_OUT_OF_RANGE, 422, "invalid_mesh"),
    ("non-manifold edge", OBJ_NON_MANIFOLD, 422, "non_manifold"),
    ("degenerate face", OBJ_DEGENERATE, 422, "degenerate_faces"),
    ("above the vertex cap", sphere_obj(2), 413, "too_large"),  # 162 > 100 vertices
]


@pytest.mark.parametrize(
    ("name", "data", "status", "code"), BAD_FILES, ids=[case[0] for case in BAD_FILES]
)
def test_bad_mesh_files_are_refused_on_upload_and_search(client, name, data, status, code):
    before = client.get("/v1/meshes").json()["total"]
    body = problem(upload(client, data, "mesh.obj"), status, code)
    assert body["instance"] == "/v1/meshes"
    problem(_search(client, data), status, code)
    assert client.get("/v1/meshes").json()["total"] == before  # nothing stored


def test_a_degenerate_face_with_one_sound_repair_is_repaired_or_refused_when_strict(
    client, tmp_path
):
    r = upload(client, OBJ_REPAIRABLE_DEGENERATE, "sliver.obj", collection="repairs")
    assert r.status_code == 202, r.text
    assert r.json()["mesh"]["repairs"]["zero_area_faces"] == 1
    strict = make_settings(tmp_path, repair="strict")
    with TestClient(create_app(strict), raise_server_exceptions=False) as c:
        body = problem(upload(c, OBJ_REPAIRABLE_DEGENERATE, "sliver.obj"), 422, "degenerate_faces")
        assert "PHASEDNA_REPAIR=strict" in body["detail"]


def test_the_file_name_does_not_choose_the_format(client):
    # a valid PLY called .obj is accepted as PLY; an OBJ called .stl as OBJ
    r = upload(client, _sphere("ply"), "fake.obj")
    assert r.status_code == 202 and r.json()["mesh"]["format"] == "ply"
    r = upload(client, _sphere("obj"), "fake.stl", collection="names")
    assert r.status_code == 202 and r.json()["mesh"]["format"] == "obj"


# -- request shape -----------------------------------------------------------------------------
@pytest.mark.parametrize("route", ["/v1/meshes", "/v1/search"])
def test_wrong_content_types(client, route):
    obj = _tetra("obj")
    problem(
        client.post(route, content=obj, headers={"content-type": "application/json"}),
        415,
        "unsupported_media_type",
    )
    problem(
        client.post(route, content=obj, headers={"content-type": "text/plain"}),
        415,
        "unsupported_media_type",
    )
    problem(client.post(route, data={"file": obj.decode()}), 415, "unsupported_media_type")
    problem(client.post(route), 415, "unsupported_media_type")


@pytest.mark.parametrize("route", ["/v1/meshes", "/v1/search"])
def test_malformed_multipart(client, route):
    # empty multipart body, a form without the file field, no boundary, a broken boundary
    multipart = {"content-type": f"multipart/form-data; boundary={BOUNDARY}"}
    body = problem(client.post(route, content=b"", headers=multipart), 422, "invalid_request")
    assert body["errors"][0]["loc"] == ["body", "file"]
    problem(client.post(route, files={"other": ("a.obj", _tetra("obj"))}), 422, "invalid_request")
    problem(
        client.post(route, content=b"x", headers={"content-type": "multipart/form-data"}),
        400,
        "bad_request",
    )
    problem(client.post(route, content=b"garbage", headers=multipart), 400, "bad_request")


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("collection", "has space"),
        ("collection", "../up"),
        ("collection", "x" * (COLLECTION_MAX_LEN + 1)),
        ("name", "n" * (NAME_MAX_LEN + 1)),
        ("label", "l" * (NAME_MAX_LEN + 1)),
    ],
)
def test_invalid_form_fields(client, field, value):
    body = problem(upload(client, _tetra("obj"), **{field: value}), 422, "invalid_request")
    assert body["errors"][0]["loc"] == ["body", field]


# -- size limit ----------------------------------------------------------------------------------
def _oversized_obj() -> bytes:
    data = b"# padding\n" * (LIMIT // 10 + 10) + _tetra("obj")
    assert len(data) > LIMIT
    return data


@pytest.mark.parametrize("route", ["/v1/meshes", "/v1/search"])
def test_body_over_the_limit_with_content_length(client, route):
    r = client.post(route, files={"file": ("big.obj", _oversized_obj())}, data={"kind": "shapedna"})
    body = problem(r, 413, "too_large")
    assert str(LIMIT) in body["detail"]


@pytest.mark.parametrize("route", ["/v1/meshes", "/v1/search"])
def test_chunked_body_over_the_limit_is_cut_off_while_streaming(app, route):
    """No Content-Length: the server stops reading within one chunk past the limit."""
    chunk = b"v 0 0 0\n" * 1024  # 8 KiB
    sent = 0

    async def body():
        nonlocal sent
        yield (
            f'--{BOUNDARY}\r\nContent-Disposition: form-data; name="file"; '
            f'filename="big.obj"\r\n\r\n'
        ).encode()
        for _ in range(10_000):  # 80 MiB if it were all read
            sent += len(chunk)
            yield chunk

    async def post() -> httpx.Response:
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://test") as c:
            return await c.post(
                route,
                content=body(),
                headers={"content-type": f"multipart/form-data; boundary={BOUNDARY}"},
            )

    r = asyncio.run(post())
    assert "content-length" not in r.request.headers
    assert r.request.headers["transfer-encoding"] == "chunked"
    problem(r, 413, "too_large")
    assert sent <= LIMIT + 2 * len(chunk)


def test_content_length_over_the_limit_is_refused_before_reading(app):
    read = 0

    async def body():
        nonlocal read
        read += 1
        yield b"x" * (LIMIT + 1)

    async def post() -> httpx.Response:
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://test") as c:
            return await c.post(
                "/v1/meshes",
                content=body(),
                headers={
                    "content-type": f"multipart/form-data; boundary={BOUNDARY}",
                    "content-length": str(10**12),
                },
            )

    r = asyncio.run(post())
    body_json = problem(r, 413, "too_large")
    assert "declares 1000000000000 bytes" in body_json["detail"]
    assert read == 0


# -- ids, parameters -----------------------------------------------------------------------------
MESH_ROUTES = ["", "/descriptor", "/spectrum", "/spectrum.png", "/neighbors"]
BAD_IDS = [
    "0123456789abcdef0123456789abcdef",
    "zzz",
    "1",
    "0123456789ABCDEF0123456789ABCDEF",
    "..%2F..%2Fetc%2Fpasswd",
    "a" * 300,
    "%00",
    "' OR 1=1 --",
]


@pytest.mark.parametrize("bad_id", BAD_IDS)
def test_unknown_and_malformed_ids_are_404(client, bad_id):
    for suffix in MESH_ROUTES:
        problem(client.get(f"/v1/meshes/{bad_id}{suffix}"), 404, "not_found")
    problem(client.delete(f"/v1/meshes/{bad_id}"), 404, "not_found")
    problem(client.get(f"/v1/jobs/{bad_id}"), 404, "not_found")


# (an empty form field counts as absent, as HTML forms send them, so "" is only a query case)
@pytest.mark.parametrize("k", ["0", "-1", "101", "1.5", "ten", ""])
def test_bad_k(client, stored_id, k):
    body = problem(
        client.get(f"/v1/meshes/{stored_id}/neighbors", params={"k": k, "kind": "shapedna"}),
        422,
        "invalid_request",
    )
    assert body["errors"][0]["loc"] == ["query", "k"]
    if k:
        body = problem(_search(client, _tetra("obj"), k=k), 422, "invalid_request")
        assert body["errors"][0]["loc"] == ["body", "k"]


@pytest.mark.parametrize("kind", ["nope", "SHAPEDNA", "", "ext_shapedna; DROP TABLE meshes"])
def test_unknown_kind(client, stored_id, kind):
    for route in ("neighbors", "descriptor"):
        body = problem(
            client.get(f"/v1/meshes/{stored_id}/{route}", params={"kind": kind}),
            422,
            "invalid_request",
        )
        assert body["errors"][0]["loc"] == ["query", "kind"]
    if kind:
        problem(_search(client, _tetra("obj"), kind=kind), 422, "invalid_request")


@pytest.mark.parametrize(
    "params",
    [
        {"limit": 0},
        {"limit": API_MAX_PAGE + 1},
        {"offset": -1},
        {"collection": "bad name"},
        {"label": "l" * (NAME_MAX_LEN + 1)},
    ],
)
def test_bad_list_parameters(client, params):
    problem(client.get("/v1/meshes", params=params), 422, "invalid_request")


def test_unknown_route_and_wrong_method(client, stored_id):
    problem(client.get("/v2/meshes"), 404, "not_found")
    r = client.put(f"/v1/meshes/{stored_id}")
    problem(r, 405, "method_not_allowed")
    assert set(r.headers["allow"].replace(" ", "").split(",")) == {"GET", "DELETE"}
    problem(client.get("/v1/search"), 405, "method_not_allowed")


# -- API key ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def keyed_client(tmp_path_factory):
    settings = make_settings(tmp_path_factory.mktemp("keyed"), api_key=API_KEY)
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        yield c


@pytest.mark.parametrize(
    "authorization",
    [
        None,
        "Bearer wrong-key-0123456789",
        f"Basic {API_KEY}",
        "Bearer",
        f"Bearer {API_KEY}x",
        f"bearer{API_KEY}",
    ],
)
def test_writes_need_the_api_key(keyed_client, authorization):
    headers = {} if authorization is None else {"Authorization": authorization}
    for response in (
        upload(keyed_client, _tetra("obj"), headers=headers),
        keyed_client.post(
            "/v1/search",
            files={"file": ("m.obj", _tetra("obj"))},
            data={"kind": "shapedna"},
            headers=headers,
        ),
        keyed_client.delete("/v1/meshes/0123456789abcdef0123456789abcdef", headers=headers),
    ):
        problem(response, 401, "unauthorized")
        assert response.headers["www-authenticate"].startswith("Bearer")


def test_the_right_key_is_accepted_and_reads_need_none(keyed_client):
    good = {"Authorization": f"Bearer {API_KEY}"}
    r = upload(keyed_client, _sphere("obj"), headers=good)
    assert r.status_code == 202
    mesh_id = r.json()["mesh"]["id"]
    assert keyed_client.get(f"/v1/meshes/{mesh_id}").status_code == 200
    assert keyed_client.get("/v1/meshes").status_code == 200
    assert keyed_client.get(f"/v1/jobs/{r.json()['job_id']}").status_code == 200
    # auth is checked before the body: a bad body with no key is 401, with the key 415
    problem(
        keyed_client.post(
            "/v1/meshes", content=b"{}", headers={"content-type": "application/json"}
        ),
        401,
        "unauthorized",
    )
    problem(
        keyed_client.post(
            "/v1/meshes", content=b"{}", headers={"content-type": "application/json", **good}
        ),
        415,
        "unsupported_media_type",
    )


# -- line structure: padding and overlong lines are refused before tokenizing -----------------
BIG_LIMIT = 8 * 1024 * 1024
TRIANGLE = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"


@pytest.fixture(scope="module")
def big_client(tmp_path_factory):
    settings = make_settings(tmp_path_factory.mktemp("big"), max_upload_bytes=BIG_LIMIT)
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        yield c


PADDED = [
    ("a triangle then newlines", TRIANGLE + b"\n" * (4 * 1024 * 1024)),
    ("newlines then a sphere", b"\n" * (2 * 1024 * 1024) + sphere_obj(1)),
    ("blank lines of spaces", sphere_obj(1) + b"   \r\n\t\n" * 300_000),
    ("comment lines", sphere_obj(1) + b"#\n" * 1_000_000),
    ("one long comment", sphere_obj(1) + b"# " + b"x" * (3 * 1024 * 1024) + b"\n"),
    ("a vertex line of a million tokens", b"v " + b"0 " * 1_000_000 + b"\n" + TRIANGLE),
    ("a face line of 100k corners", sphere_obj(1) + b"f " + b"1 2 3 " * 30_000 + b"\n"),
    ("OFF padded with newlines", b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n" + b"\n" * 200_000),
]


@pytest.mark.parametrize(("name", "data"), PADDED, ids=[case[0] for case in PADDED])
def test_padded_and_overlong_text_is_refused_as_bad_line_structure(big_client, name, data):
    before = big_client.get("/v1/meshes").json()["total"]
    body = problem(upload(big_client, data), 422, "bad_line_structure")
    assert body["detail"]
    problem(_search(big_client, data), 422, "bad_line_structure")
    assert big_client.get("/v1/meshes").json()["total"] == before


def test_ordinary_comments_and_blank_lines_are_accepted(big_client):
    data = b"# exported\n\n" + sphere_obj(1).replace(b"\nf ", b"\n\n# face\nf ", 5)
    r = upload(big_client, data, collection="commented")
    assert r.status_code == 202, r.text


def test_padding_is_refused_in_bounded_time():
    """The check is byte-level: 30 MiB of newlines are refused in well under a second of CPU
    (the tokenizer took 9 s and a gigabyte for them)."""
    from service.ingest.loader import MeshLoadError, parse_mesh

    data = TRIANGLE + b"\n" * (30 * 1024 * 1024)
    start = time.process_time()
    with pytest.raises(MeshLoadError) as info:
        parse_mesh(data)
    assert info.value.code == "bad_line_structure"
    assert time.process_time() - start < 1.5


# -- what the computation needs is checked at upload ---------------------------------------------
SMALL = [
    ("a single triangle", TRIANGLE, "3 free nodes"),
    ("a tetrahedron", _tetra("obj"), "4 free nodes"),
    (
        "two tetrahedra",
        mesh_to_bytes(
            np.vstack([np.eye(3, k=0).tolist() + [[0, 0, 0]], np.eye(3).tolist() + [[0, 0, 0]]])
            + np.repeat([[0, 0, 0], [5, 0, 0]], 4, axis=0),
            [
                [0, 2, 1],
                [0, 1, 3],
                [0, 3, 2],
                [1, 2, 3],
                [4, 6, 5],
                [4, 5, 7],
                [4, 7, 6],
                [5, 6, 7],
            ],
            "obj",
        ),
        "2 components",
    ),
]


@pytest.mark.parametrize(("name", "data", "says"), SMALL, ids=[case[0] for case in SMALL])
def test_meshes_too_small_for_the_descriptor_config_are_refused_at_upload(
    tmp_path, name, data, says
):
    """Under a config without refinement (as stored before it existed) a coarse mesh is
    refused before a job is queued; the default config refines it and accepts it."""
    from service.settings import load_config

    unrefined = type(load_config(None))(refine_min_vertices=0, refine_max_edge=0.0)
    settings = make_settings(tmp_path, descriptor_config=unrefined.to_json())
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        body = problem(upload(c, data), 422, "too_few_nodes")
        assert says in body["detail"] and "k=20" in body["detail"]
        assert c.get("/v1/meshes").json()["total"] == 0  # no job queued to fail later
    (tmp_path / "default").mkdir()
    with TestClient(
        create_app(make_settings(tmp_path / "default")), raise_server_exceptions=False
    ) as c:
        assert upload(c, data).status_code == 202


def test_a_dirichlet_config_refuses_closed_meshes(tmp_path):
    from service.settings import load_config

    config = load_config(None)
    dirichlet = type(config)(**{**config.__dict__, "boundary": "dirichlet"})
    settings = make_settings(tmp_path, descriptor_config=dirichlet.to_json())
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        body = problem(upload(c, sphere_obj(1)), 422, "too_few_nodes")
        assert "Dirichlet" in body["detail"]


def test_free_nodes_follow_the_element_order_and_the_boundary():
    from service.ingest.feasibility import free_nodes
    from service.ingest.loader import parse_mesh

    disk = parse_mesh(mesh_to_bytes(*shapes.sphere(1), "obj")).mesh
    assert free_nodes(disk, 1, "neumann") == disk.n_vertices == 42
    assert free_nodes(disk, 2, "neumann") == 42 + disk.n_edges
    quad = parse_mesh(
        b"v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv .5 .5 0\nf 1 2 5\nf 2 3 5\nf 3 4 5\nf 4 1 5\n"
    ).mesh
    assert free_nodes(quad, 1, "dirichlet") == 1  # only the centre is free
    assert free_nodes(quad, 2, "dirichlet") == 1 + 4  # and the four inner edges


# -- one rule per field ------------------------------------------------------------------------------
def test_two_file_parts_are_refused(client):
    files = [("file", ("a.obj", sphere_obj(1))), ("file", ("b.obj", _sphere("obj")))]
    for route in ("/v1/meshes", "/v1/search"):
        body = problem(
            client.post(route, files=files, data={"kind": "shapedna"}), 422, "invalid_request"
        )
        assert body["errors"][0]["loc"] == ["body", "file"]


def test_an_empty_collection_is_refused_by_every_route(client):
    problem(client.get("/v1/meshes", params={"collection": ""}), 422, "invalid_request")
    for route in ("/v1/meshes", "/v1/search"):
        r = client.post(
            route,
            files={"file": ("m.obj", sphere_obj(1))},
            data={"collection": "", "kind": "shapedna"},
        )
        body = problem(r, 422, "invalid_request")
        assert body["errors"][0]["loc"] == ["body", "collection"]


def test_a_file_name_with_control_characters_is_refused_for_them(client):
    body = problem(upload(client, sphere_obj(1), "bad\x1b[31mname.obj"), 422, "invalid_request")
    assert "U+001B at position 3" in body["detail"] and "control" in body["detail"]
    assert "at most" not in body["detail"]


# -- upload slots --------------------------------------------------------------------------------
def test_uploads_past_the_parsing_slots_are_429_with_retry_after(tmp_path):
    settings = make_settings(tmp_path, upload_slots=1, upload_queue_seconds=0.2)
    app = create_app(settings)
    held, release = threading.Event(), threading.Event()

    def occupy() -> None:
        with app.state.upload_slots.hold():
            held.set()
            release.wait(30)

    with TestClient(app, raise_server_exceptions=False) as c:
        holder = threading.Thread(target=occupy)
        holder.start()
        try:
            assert held.wait(10)
            r = upload(c, sphere_obj(1))
            problem(r, 429, "too_many_uploads")
            assert int(r.headers["retry-after"]) >= 1
        finally:
            release.set()
            holder.join(10)
        assert upload(c, sphere_obj(1)).status_code == 202  # the slot is free again


# -- authentication from the head ----------------------------------------------------------------
def test_an_unauthenticated_upload_is_refused_before_its_body_is_read(tmp_path):
    app = create_app(make_settings(tmp_path, api_key=API_KEY))
    read = 0

    async def body():
        nonlocal read
        for _ in range(31):
            read += 1
            yield b"x" * (1024 * 1024)

    async def post(headers: dict) -> httpx.Response:
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://test") as c:
            return await c.post(
                "/v1/meshes",
                content=body(),
                headers={
                    "content-type": f"multipart/form-data; boundary={BOUNDARY}",
                    "content-length": str(31 * 1024 * 1024),
                    **headers,
                },
            )

    for headers in ({}, {"Authorization": "Bearer wrong-key-0123456789"}):
        read = 0
        r = asyncio.run(post(headers))
        problem(r, 401, "unauthorized")
        assert r.headers["connection"] == "close"
        assert read <= 1  # the transport may pull one chunk; the app reads none
    # every POST needs the key, routed or not; other unrouted writes stay 404 / 405
    with TestClient(app, raise_server_exceptions=False) as c:
        for path in ("/v2/meshes", "/v1/meshes/", "/nonexistent"):
            r = c.post(path, content=b"x" * 1024)
            problem(r, 401, "unauthorized")
            assert r.headers["connection"] == "close"
        problem(
            c.post("/v2/meshes", headers={"Authorization": f"Bearer {API_KEY}"}), 404, "not_found"
        )
        problem(c.put("/v1/meshes"), 405, "method_not_allowed")


def test_an_early_413_closes_the_connection(client):
    r = client.post("/v1/meshes", files={"file": ("big.obj", _oversized_obj())})
    problem(r, 413, "too_large")
    assert r.headers["connection"] == "close"


# -- health that tells the truth -------------------------------------------------------------------
def test_health_reports_workers_queue_and_goes_503_while_the_database_is_locked(tmp_path):
    import sqlite3

    settings = make_settings(tmp_path)
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        assert upload(c, sphere_obj(1)).status_code == 202
        body = c.get("/healthz").json()
        assert body["status"] == "ok" and body["database_writable"] is True
        assert (body["queued"], body["running"], body["workers_expected"]) == (1, 0, 0)
        blocker = sqlite3.connect(tmp_path / "api.db", isolation_level=None)
        blocker.execute("BEGIN EXCLUSIVE")  # another writer holds the database
        try:
            start = time.monotonic()
            problem(c.get("/healthz"), 503, "unavailable")
            assert time.monotonic() - start < 5
        finally:
            blocker.execute("ROLLBACK")
            blocker.close()
        assert c.get("/healthz").status_code == 200


# -- against a real server -----------------------------------------------------------------------
# ``phasedna serve`` in a subprocess (uvicorn on a loopback port, a real SQLite file): what a
# hostile client does to the process, its connections and its memory.
MIB = 1024 * 1024
HEAD_TIMEOUT = 1.0  # PHASEDNA_HEADER_TIMEOUT_SECONDS of the live servers


BODY_TIMEOUT = 8.0  # PHASEDNA_BODY_TIMEOUT_SECONDS of the live servers


def _live_env(**extra: str) -> dict[str, str]:
    return {
        "PHASEDNA_HEADER_TIMEOUT_SECONDS": str(HEAD_TIMEOUT),
        "PHASEDNA_BODY_TIMEOUT_SECONDS": str(BODY_TIMEOUT),
        "PHASEDNA_KEEP_ALIVE_SECONDS": "2",
        "OPENBLAS_NUM_THREADS": "1",
        **extra,
    }


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("live")
    with running_server(
        f"sqlite:///{tmp / 'live.db'}", tmp, workers=0, env=_live_env(), name="live"
    ) as server:
        server.db_path = tmp / "live.db"
        yield server


def _raw(server, head: bytes) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", server.port), timeout=10)
    sock.sendall(head)
    return sock


def _read_response(sock: socket.socket) -> bytes:
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = sock.recv(65536)
        if not chunk:
            break
        data += chunk
    return data


def _closed_by_server(sock: socket.socket, within: float) -> bool:
    """True when the server closes the connection within ``within`` seconds, whatever the
    client still sends."""
    sock.settimeout(within)
    try:
        while True:
            if not sock.recv(65536):
                return True
    except (ConnectionResetError, BrokenPipeError):
        return True
    except TimeoutError:
        return False


def _head(method: str, path: str, length: int, **headers: str) -> bytes:
    lines = [
        f"{method} {path} HTTP/1.1",
        "Host: 127.0.0.1",
        f"Content-Type: multipart/form-data; boundary={BOUNDARY}",
        f"Content-Length: {length}",
        *(f"{k}: {v}" for k, v in headers.items()),
    ]
    return ("\r\n".join(lines) + "\r\n\r\n").encode()


def _raw_problem(response: bytes, status: int, code: str) -> dict:
    """The problem+json body of a raw HTTP response the server wrote itself."""
    head, _, body = response.partition(b"\r\n\r\n")
    assert head.startswith(f"HTTP/1.1 {status} ".encode()), head
    assert b"content-type: application/problem+json" in head.lower()
    assert b"connection: close" in head.lower()
    parsed = json.loads(body)
    Problem.model_validate(parsed)
    assert (parsed["status"], parsed["code"]) == (status, code)
    return parsed


def _tree_rss(pid: int) -> int:
    """Resident bytes of process ``pid`` and all its descendants (from /proc)."""
    parents: dict[int, int] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parents[int(stat.parent.name)] = int(fields[1])
    tree, frontier = {pid}, [pid]
    while frontier:
        parent = frontier.pop()
        children = [p for p, pp in parents.items() if pp == parent and p not in tree]
        tree.update(children)
        frontier.extend(children)
    total = 0
    for p in tree:
        try:
            status = Path(f"/proc/{p}/status").read_text()
        except OSError:
            continue
        rss = re.search(r"VmRSS:\s+(\d+) kB", status)
        total += int(rss.group(1)) * 1024 if rss else 0
    return total


@pytest.mark.slow
def test_unfinished_request_heads_are_closed_after_the_header_timeout(live):
    socks = [_raw(live, b"POST /v1/meshes HTTP/1.1\r\nHost: x\r\nX-Slow: ") for _ in range(300)]
    try:
        time.sleep(HEAD_TIMEOUT + 2.0)
        closed = sum(_closed_by_server(s, 0.5) for s in socks)
        assert closed == len(socks)
    finally:
        for s in socks:
            s.close()
    # a trickling head is closed too: a byte now and then does not keep it open
    trickle = _raw(live, b"GET /healthz HTTP/1.1\r\n")
    for _ in range(int(HEAD_TIMEOUT / 0.25) + 8):
        try:
            trickle.sendall(b"X")
        except OSError:
            break
        time.sleep(0.25)
    assert _closed_by_server(trickle, 1.0)
    trickle.close()
    assert httpx.get(live.base_url + "/healthz", timeout=10).status_code == 200


@pytest.mark.slow
def test_a_413_by_content_length_closes_the_connection(live):
    sock = _raw(live, _head("POST", "/v1/meshes", 200 * MIB))
    response = _read_response(sock)
    assert response.startswith(b"HTTP/1.1 413") and b"connection: close" in response.lower()
    sent = 0
    with contextlib.suppress(OSError):
        for _ in range(200):
            sock.sendall(b"x" * MIB)
            sent += MIB
    assert _closed_by_server(sock, 5.0)
    assert sent < 200 * MIB
    sock.close()


@pytest.mark.slow
def test_an_unauthenticated_upload_is_answered_401_from_the_head(tmp_path):
    db = f"sqlite:///{tmp_path / 'keyed.db'}"
    with running_server(
        db, tmp_path, workers=0, env=_live_env(PHASEDNA_API_KEY=API_KEY), name="keyed"
    ) as server:
        sock = _raw(server, _head("POST", "/v1/meshes", 31 * MIB))  # no body byte sent
        response = _read_response(sock)
        assert response.startswith(b"HTTP/1.1 401"), response
        assert b"connection: close" in response.lower()
        assert _closed_by_server(sock, 5.0)
        sock.close()


@pytest.mark.slow
def test_four_concurrent_hostile_30_mib_uploads_stay_under_400_mb(live):
    payloads = [
        TRIANGLE + b"\n" * (30 * MIB),
        sphere_obj(1) + b"#\n" * (15 * MIB),
        b"v " + b"0 " * (15 * MIB) + b"\n" + TRIANGLE,
        b"\n" * (30 * MIB) + sphere_obj(1),
    ]
    peak, done = _tree_rss(live.process.pid), threading.Event()
    baseline = peak

    def sample() -> None:
        nonlocal peak
        while not done.is_set():
            peak = max(peak, _tree_rss(live.process.pid))
            time.sleep(0.02)

    def post(data: bytes) -> httpx.Response:
        with httpx.Client(base_url=live.base_url, timeout=120) as c:
            return c.post("/v1/meshes", files={"file": ("hostile.obj", data)})

    sampler = threading.Thread(target=sample)
    sampler.start()
    try:
        with ThreadPoolExecutor(4) as pool:
            responses = list(pool.map(post, payloads))
    finally:
        done.set()
        sampler.join()
    for r in responses:
        problem(r, 422, "bad_line_structure")
    print(f"server tree RSS: baseline {baseline / MIB:.0f} MiB, peak {peak / MIB:.0f} MiB")
    assert peak < 400 * 1e6, f"peak {peak / MIB:.0f} MiB (baseline {baseline / MIB:.0f} MiB)"


def _chattr(flag: str, *paths: Path) -> bool:
    existing = [str(p) for p in paths if p.exists()]
    run = subprocess.run(["chattr", flag, *existing], capture_output=True)
    return run.returncode == 0


@pytest.mark.slow
def test_an_unwritable_database_is_503_unavailable_and_health_tells(live):
    """The database file made unwritable under a running server (immutable: even root cannot
    write it): uploads are 503 ``unavailable`` on a connection that stays usable, /healthz goes
    503 within seconds, and both recover when the file is writable again."""
    if shutil.which("chattr") is None:
        pytest.skip("chattr is not available")
    files = (live.db_path, live.db_path.with_name(live.db_path.name + "-wal"))
    with httpx.Client(base_url=live.base_url, timeout=60) as c:
        assert upload(c, sphere_obj(1), collection="before").status_code == 202
        if not _chattr("+i", *files):
            pytest.skip("the file system does not support immutable files")
        try:
            start = time.monotonic()
            wait_for(lambda: c.get("/healthz").status_code == 503, 10, what="/healthz 503")
            assert time.monotonic() - start < 10
            problem(c.get("/healthz"), 503, "unavailable")
            r = upload(c, sphere_obj(2), collection="during")
            body = problem(r, 503, "unavailable")
            assert "database" in body["detail"]
            assert c.get("/v1/config").status_code == 200  # the same keep-alive connection
        finally:
            _chattr("-i", *files)
        wait_for(lambda: c.get("/healthz").status_code == 200, 10, what="/healthz 200")
        assert upload(c, sphere_obj(2), collection="after").status_code == 202


def test_a_database_that_cannot_be_opened_at_start_up_is_one_line(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "service.cli",
            "serve",
            "--workers",
            "0",
            "--db",
            f"sqlite:///{blocker}/db.sqlite",
            "--port",
            "1",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode != 0
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in run.stderr, run.stderr
    assert "cannot open the database" in lines[0] and str(blocker) in lines[0]


# -- solids held to the standard of surfaces (against the live server) ---------------------------
VTK_HEAD = b"# vtk DataFile Version 3.0\nbomb\nASCII\n"
GRID_BOMBS = [
    (
        "STRUCTURED_POINTS",
        VTK_HEAD + b"DATASET STRUCTURED_POINTS\nDIMENSIONS 200 200 200\n"
        b"ORIGIN 0 0 0\nSPACING 1 1 1\n",
    ),
    (
        "RECTILINEAR_GRID",
        VTK_HEAD
        + b"DATASET RECTILINEAR_GRID\nDIMENSIONS 200 200 200\n"
        + b"".join(
            f"{axis}_COORDINATES 200 float\n".encode()
            + b" ".join(str(i).encode() for i in range(200))
            + b"\n"
            for axis in "XYZ"
        ),
    ),
    (
        "STRUCTURED_GRID",
        VTK_HEAD + b"DATASET STRUCTURED_GRID\nDIMENSIONS 200 200 200\n"
        b"POINTS 8000000 float\n0 0 0\n",
    ),
]


def _solid(fmt: str) -> bytes:
    from tests.service.test_solids import TORUS, solid_bytes

    return solid_bytes(*TORUS, fmt)


def _post_solid(
    base_url: str, data: bytes, name: str = "bomb.vtk", route: str = "/v1/meshes", **form: str
) -> httpx.Response:
    with httpx.Client(base_url=base_url, timeout=120) as c:
        return c.post(route, files={"file": (name, data)}, data=form)


def _peak_rss_while(pid: int, work) -> tuple[int, int, object]:
    """(baseline, peak) resident bytes of the process tree of ``pid`` around ``work()``, and its
    result."""
    baseline = peak = _tree_rss(pid)
    done = threading.Event()

    def sample() -> None:
        nonlocal peak
        while not done.is_set():
            peak = max(peak, _tree_rss(pid))
            time.sleep(0.02)

    sampler = threading.Thread(target=sample)
    sampler.start()
    try:
        result = work()
    finally:
        done.set()
        sampler.join()
    return baseline, peak, result


@pytest.mark.slow
def test_vtk_grid_bombs_are_refused_from_the_header_one_and_four_at_once(live):
    for dataset, data in GRID_BOMBS:
        assert len(data) < 4096
        start = time.monotonic()
        baseline, peak, r = _peak_rss_while(
            live.process.pid, lambda d=data: _post_solid(live.base_url, d)
        )
        body = problem(r, 422, "invalid_mesh")
        assert f"DATASET {dataset}" in body["detail"] and "cannot hold tetrahedra" in body["detail"]
        assert time.monotonic() - start < 5
        assert peak - baseline < 400 * 1e6, f"{dataset}: +{(peak - baseline) / MIB:.0f} MiB"
    four = [GRID_BOMBS[0][1], GRID_BOMBS[1][1], GRID_BOMBS[0][1], GRID_BOMBS[2][1]]
    with ThreadPoolExecutor(4) as pool:
        baseline, peak, responses = _peak_rss_while(
            live.process.pid, lambda: list(pool.map(lambda d: _post_solid(live.base_url, d), four))
        )
    for r in responses:
        problem(r, 422, "invalid_mesh")
    print(f"four grid bombs: baseline {baseline / MIB:.0f} MiB, peak {peak / MIB:.0f} MiB")
    assert peak - baseline < 400 * 1e6, f"+{(peak - baseline) / MIB:.0f} MiB"


def _binary_vtk(points: int, cells: int) -> bytes:
    return (
        b"# vtk DataFile Version 3.0\nx\nBINARY\nDATASET UNSTRUCTURED_GRID\n"
        + f"POINTS {points} float\n".encode()
        + b"\0" * 48
        + f"\nCELLS {cells} {5 * cells}\n".encode()
        + b"\0" * 20
    )


def _medit(vertices: bytes, tets: bytes) -> bytes:
    return b"MeshVersionFormatted 2\nDimension 3\nVertices\n" + vertices + tets + b"End\n"


TET_VERTICES = b"4\n0 0 0 0\n1 0 0 0\n0 1 0 0\n0 0 1 0\n"
SOLID_CASES = [
    # (name, bytes, status, code, words in the detail)
    ("truncated VTK", lambda: _solid("vtk")[:-300], 422, "invalid_mesh", "could not be read"),
    (
        "VTK POLYDATA",
        lambda: (
            VTK_HEAD + b"DATASET POLYDATA\nPOINTS 3 float\n0 0 0 1 0 0 0 1 0\n"
            b"POLYGONS 1 4\n3 0 1 2\n"
        ),
        422,
        "invalid_mesh",
        "DATASET POLYDATA",
    ),
    ("binary VTK, huge POINTS", lambda: _binary_vtk(10**9, 1), 413, "too_large", "points"),
    (
        "binary VTK, POINTS beyond the bytes",
        lambda: _binary_vtk(20_000, 1),
        422,
        "invalid_mesh",
        "truncated",
    ),
    ("binary VTK, huge CELLS", lambda: _binary_vtk(4, 10**9), 413, "too_large", "cells"),
    (
        "Medit with one 30 MB line",
        lambda: _medit(b"4\n" + b"0 " * (15 * MIB) + b"\n", b""),
        422,
        "bad_line_structure",
        "line of",
    ),
    (
        "Medit padded to 30 MiB",
        lambda: _medit(TET_VERTICES, b"Tetrahedra\n1\n1 2 3 4 0\n") + b"\n" * (30 * MIB),
        422,
        "bad_line_structure",
        "blank",
    ),
    (
        "Medit with 0 tetrahedra",
        lambda: _medit(TET_VERTICES, b"Tetrahedra\n0\n"),
        422,
        "invalid_mesh",
        "no tetrahedra",
    ),
    (
        "Medit declaring 10^9 vertices",
        lambda: _medit(b"1000000000\n0 0 0 0\n", b""),
        413,
        "too_large",
        "vertices",
    ),
    (
        "Gmsh that is not one",
        lambda: b"$MeshFormat\n2.2 0 8\n$EndMeshFormat\n$Nodes\nmany\n",
        422,
        "invalid_mesh",
        "could not be read",
    ),
]


@pytest.mark.slow
@pytest.mark.parametrize("route", ["/v1/meshes", "/v1/search"])
def test_bad_solids_are_4xx_with_the_reason_on_upload_and_search(live, route):
    with httpx.Client(base_url=live.base_url, timeout=120) as c:
        before = c.get("/v1/meshes").json()["total"]
        for name, make, status, code, words in SOLID_CASES:
            form = {"kind": "shapedna"} if route == "/v1/search" else {}
            r = c.post(route, files={"file": ("solid.mesh", make())}, data=form)
            body = problem(r, status, code)
            assert words in body["detail"], (name, body["detail"])
            assert "Traceback" not in body["detail"]
        assert c.get("/v1/meshes").json()["total"] == before
        assert c.get("/healthz").status_code == 200  # the server lives on


def test_a_single_tetrahedron_is_refined_by_default_and_too_small_without_refinement(tmp_path):
    """The default config refines a coarse solid to its minimum resolution, so one tetrahedron
    is accepted; a config without refinement (as stored before it existed) refuses it at upload
    with the node count, before a job is queued."""
    from service.settings import load_config

    tet = _medit(TET_VERTICES, b"Tetrahedra\n1\n1 2 3 4 0\n")
    with TestClient(create_app(make_settings(tmp_path)), raise_server_exceptions=False) as c:
        r = c.post("/v1/meshes", files={"file": ("tet.mesh", tet)})
        assert r.status_code == 202, r.text
        assert r.json()["mesh"]["format"] == "medit"
    unrefined = type(load_config(None))(refine_min_vertices=0, refine_max_edge=0.0)
    (tmp_path / "unrefined").mkdir()
    settings = make_settings(tmp_path / "unrefined", descriptor_config=unrefined.to_json())
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        body = problem(
            c.post("/v1/meshes", files={"file": ("tet.mesh", tet)}), 422, "too_few_nodes"
        )
        assert "solid has 4 free nodes" in body["detail"], body["detail"]
        assert c.get("/v1/meshes").json()["total"] == 0


@pytest.mark.slow
def test_a_solid_past_the_parsing_memory_is_413_not_the_servers_memory(live):
    """A bomb the header scan does not know (a FIELD array of 2e8 doubles after a valid tetrahedron
    mesh) meets the parsing child's address-space limit."""
    valid = _solid("vtk")
    bomb = valid + b"FIELD FieldData 1\nbig 1 200000000 double\n0\n"
    baseline, peak, r = _peak_rss_while(live.process.pid, lambda: _post_solid(live.base_url, bomb))
    body = problem(r, 413, "too_large")
    assert "solid" in body["detail"]
    assert peak - baseline < 400 * 1e6
    r = _post_solid(live.base_url, valid, "torus.vtk", collection="solid-ok")
    assert r.status_code == 202 and r.json()["mesh"]["format"] == "vtk"


@pytest.mark.slow
def test_search_takes_solids_like_surfaces(live):
    r = _post_solid(
        live.base_url,
        _solid("medit"),
        "torus.mesh",
        route="/v1/search",
        kind="shapedna",
        collection="nothing-here",
    )
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["neighbors"] == [] and body["topology"]["genus"] == 1


def test_describe_query_and_index_take_solids(tmp_path, capsys):
    from service.cli import main

    folder = tmp_path / "meshes"
    folder.mkdir()
    for fmt, suffix in (("medit", ".mesh"), ("gmsh", ".msh"), ("vtk", ".vtk")):
        (folder / f"torus{suffix}").write_bytes(_solid(fmt))
    (folder / "sphere.obj").write_bytes(sphere_obj(1))
    solid = str(folder / "torus.mesh")
    capsys.readouterr()
    assert main(["describe", solid, "--json"]) == 0
    described = json.loads(capsys.readouterr().out)
    assert described["format"] == "medit" and described["topology"]["genus"] == 1
    assert described["descriptors"]["shapedna"]
    db = f"sqlite:///{tmp_path / 'index.db'}"
    assert main(["index", str(folder), "--db", db, "--workers", "0", "--labels", "none"]) == 0
    from service.store.storage import Storage

    with Storage(make_settings(tmp_path, database_url=db)) as storage:
        records, total = storage.list_meshes(limit=10)
    assert total == 4  # the three solids and the surface: none left out
    assert sorted(r.format for r in records) == ["gmsh", "medit", "obj", "vtk"]
    capsys.readouterr()
    assert main(["query", solid, "--db", db, "-k", "3", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 3  # the same solid in its three formats, before the sphere
    assert sorted(r["name"] for r in rows) == ["torus.mesh", "torus.msh", "torus.vtk"]
    assert max(r["distance"] for r in rows) < 1e-4


# -- connections -----------------------------------------------------------------------------------
def _client_from(address: str, base_url: str, timeout: float = 10) -> httpx.Client:
    """An HTTP client whose connections come from the loopback ``address`` (127.0.0.x)."""
    return httpx.Client(
        base_url=base_url, timeout=timeout, transport=httpx.HTTPTransport(local_address=address)
    )


@pytest.mark.slow
def test_one_flooding_peer_gets_the_503s_and_no_one_else(live):
    """One client keeps 256 half-open connections (reopened as the server closes them); 64
    /healthz probes from another address all answer 200, the flooder's surplus is 503."""
    stop, refused = threading.Event(), []

    def flood() -> None:
        socks: list[socket.socket] = []
        while not stop.is_set():
            socks = [s for s in socks if s.fileno() >= 0]
            while len(socks) < 256 and not stop.is_set():
                try:
                    socks.append(_raw(live, b"GET /healthz HTTP/1.1\r\nHost: x\r\n"))
                except OSError:
                    break
            for s in list(socks):
                s.setblocking(False)
                try:
                    data = s.recv(4096)
                except BlockingIOError:
                    continue
                except OSError:
                    data = b""
                if data.startswith(b"HTTP/1.1 503"):
                    refused.append(data)
                s.close()
                socks.remove(s)
            time.sleep(0.05)
        for s in socks:
            s.close()

    flooder = threading.Thread(target=flood)
    flooder.start()
    try:
        time.sleep(1.0)
        statuses = []
        with _client_from("127.0.0.2", live.base_url) as c:
            for _ in range(64):
                statuses.append(c.get("/healthz", headers={"Connection": "close"}).status_code)
    finally:
        stop.set()
        flooder.join(30)
    assert statuses == [200] * 64
    assert refused
    _raw_problem(refused[0], 503, "too_many_connections")


@pytest.mark.slow
def test_a_body_trickled_at_one_byte_a_second_is_408_within_the_body_timeout(live):
    sock = _raw(live, _head("POST", "/v1/meshes", 1000))
    start, answer = time.monotonic(), b""
    sock.settimeout(0.05)
    with contextlib.suppress(OSError):
        while time.monotonic() - start < BODY_TIMEOUT + 5:
            sock.sendall(b"x")
            try:
                answer += sock.recv(65536)
            except TimeoutError:
                pass
            if answer:
                break
            time.sleep(1.0)
    elapsed = time.monotonic() - start
    assert "PHASEDNA_BODY_TIMEOUT_SECONDS" in _raw_problem(answer, 408, "request_timeout")["detail"]
    assert BODY_TIMEOUT - 0.5 < elapsed < BODY_TIMEOUT + 3
    assert _closed_by_server(sock, 3.0)
    sock.close()
    time.sleep(0.5)
    assert "Traceback" not in live.log()  # the abandoned request ends quietly


@pytest.mark.slow
def test_a_100_kb_request_line_is_400_in_one_read_or_many(live):
    line = b"GET /v1/meshes?" + b"a" * (100 * 1024) + b" HTTP/1.1\r\nHost: x\r\n\r\n"
    for pieces in (1, 7):
        sock = socket.create_connection(("127.0.0.1", live.port), timeout=10)
        step = -(-len(line) // pieces)
        with contextlib.suppress(OSError):
            for i in range(0, len(line), step):
                sock.sendall(line[i : i + step])
        response = b""
        with contextlib.suppress(OSError):
            while chunk := sock.recv(65536):
                response += chunk
        assert "16384 bytes" in _raw_problem(response, 400, "bad_request")["detail"]
        sock.close()
    # a head just under the limit still passes
    ok = httpx.get(live.base_url + "/healthz", headers={"X-Pad": "p" * 8000}, timeout=10)
    assert ok.status_code == 200


@pytest.mark.slow
def test_unauthenticated_posts_to_unrouted_paths_are_401_from_the_head(tmp_path):
    db = f"sqlite:///{tmp_path / 'keyed.db'}"
    with running_server(
        db, tmp_path, workers=0, env=_live_env(PHASEDNA_API_KEY=API_KEY), name="keyed"
    ) as server:
        for path in ("/v1/meshes/", "/nonexistent"):
            sock = _raw(server, _head("POST", path, 1024 * MIB))  # 1 GiB declared, none sent
            response = _read_response(sock)
            assert response.startswith(b"HTTP/1.1 401"), response
            assert b"connection: close" in response.lower()
            sent = 0
            with contextlib.suppress(OSError):
                for _ in range(1024):
                    sock.sendall(b"x" * MIB)
                    sent += MIB
            assert _closed_by_server(sock, 5.0)
            assert sent < 256 * MIB, f"{path}: {sent / MIB:.0f} MiB taken in"
            sock.close()
        # a routed write with the key is not refused; an unrouted one with it is 404
        with httpx.Client(
            base_url=server.base_url, timeout=30, headers={"Authorization": f"Bearer {API_KEY}"}
        ) as c:
            r = c.post("/nonexistent", content=b"x" * 100_000)
            problem(r, 404, "not_found")
            assert r.headers["connection"] == "close"  # its body is not read
            assert upload(c, sphere_obj(1)).status_code == 202


# -- pictures that cannot stall the server ---------------------------------------------------------
def _stored_torus(base_url: str, collection: str, headers: dict | None = None) -> str:
    from tests.service.api_support import torus_obj

    with httpx.Client(base_url=base_url, timeout=60, headers=headers) as c:
        r = upload(c, torus_obj(nu=12, nv=6), "torus.obj", collection=collection)
        assert r.status_code in (200, 202), r.text
        return r.json()["mesh"]["id"]


def _sweep_url(mesh_id: str, steps: int, k: int) -> str:
    return f"/v1/meshes/{mesh_id}/spectrum.png?steps={steps}&k={k}"


@pytest.mark.slow
def test_identical_concurrent_renders_are_computed_once(live):
    mesh_id = _stored_torus(live.base_url, "coalesce")

    def get(_: int) -> httpx.Response:
        with httpx.Client(base_url=live.base_url, timeout=120) as c:
            return c.get(_sweep_url(mesh_id, 33, 12))

    with ThreadPoolExecutor(4) as pool:
        responses = list(pool.map(get, range(4)))
    assert [r.status_code for r in responses] == [200] * 4
    kinds = sorted(r.headers["x-render-cache"] for r in responses)
    assert kinds.count("miss") == 1, kinds  # computed once; the others shared it or hit
    assert len({r.content for r in responses}) == 1


@pytest.mark.slow
def test_a_clients_renders_past_its_share_are_429_and_others_are_served(live):
    """One client fires 14 sweeps: 8 (its share) are taken, the rest 429; another client's
    sweep, sent after them, gets the heavy slot next, not after the first client's eight."""
    mesh_id = _stored_torus(live.base_url, "share")

    def get(steps: int, address: str = "127.0.0.1") -> tuple[httpx.Response, float]:
        with _client_from(address, live.base_url, 120) as c:
            r = c.get(_sweep_url(mesh_id, steps, 6))
            return r, time.monotonic()

    with ThreadPoolExecutor(15) as pool:  # past the default share of 8
        burst = [pool.submit(get, steps) for steps in range(40, 54)]
        time.sleep(1.0)
        sent = time.monotonic()
        other = pool.submit(get, 39, "127.0.0.3")
        responses = [f.result() for f in burst]
        theirs, their_end = other.result()
    statuses = sorted(r.status_code for r, _ in responses)
    assert statuses.count(200) <= 8 and statuses.count(429) >= 6, statuses
    assert set(statuses) <= {200, 429}
    refused = next(r for r, _ in responses if r.status_code == 429)
    body = problem(refused, 429, "too_many_renders")
    assert "share" in body["detail"] and int(refused.headers["retry-after"]) >= 1
    assert theirs.status_code == 200 and theirs.headers["content-type"] == "image/png"
    ahead = sum(1 for r, end in responses if r.status_code == 200 and sent < end < their_end)
    assert ahead <= 2, f"{ahead} of the first client's sweeps finished while the other's waited"


@pytest.mark.slow
def test_45_queued_sweeps_leave_the_server_responsive_and_sigterm_cancels_them(tmp_path):
    from tests.service.api_support import Server

    # 45 client threads on a loaded machine may take a while to send their heads
    env = _live_env(
        PHASEDNA_RENDER_QUEUE="64",
        PHASEDNA_RENDER_CLIENT_SHARE="64",
        PHASEDNA_HEADER_TIMEOUT_SECONDS="30",
    )
    server = Server(f"sqlite:///{tmp_path / 'sweeps.db'}", 0, tmp_path / "sweeps.log", env)
    try:
        server.wait_ready()
        mesh_id = _stored_torus(server.base_url, "sweeps")
        results: list[httpx.Response | Exception] = []

        def get(i: int) -> None:  # from five client addresses, nine sweeps each
            try:
                with _client_from(f"127.0.0.{10 + i % 5}", server.base_url, 120) as c:
                    results.append(c.get(_sweep_url(mesh_id, 17 + i, 24)))
            except httpx.HTTPError as exc:
                results.append(exc)

        threads = [threading.Thread(target=get, args=(i,)) for i in range(45)]
        for t in threads:
            t.start()
        time.sleep(1.5)
        with _client_from("127.0.0.2", server.base_url, 30) as c:  # a monitor, a user
            worst = 0.0
            for _ in range(10):
                start = time.monotonic()
                assert c.get("/healthz").status_code == 200
                worst = max(worst, time.monotonic() - start)
                time.sleep(0.1)
            start = time.monotonic()
            assert upload(c, sphere_obj(1), collection="during").status_code == 202
            upload_seconds = time.monotonic() - start
            start = time.monotonic()
            r = _search(c, sphere_obj(1), collection="during")
            search_seconds = time.monotonic() - start
            assert r.status_code == 200, r.text
        print(
            f"while 45 sweeps queued: /healthz at most {worst * 1000:.0f} ms, upload "
            f"{upload_seconds:.2f} s, search {search_seconds:.2f} s"
        )
        assert worst < 1.0, f"/healthz took {worst:.2f} s while the sweeps queued"
        assert upload_seconds < 5.0 and search_seconds < 30.0
        unanswered = 45 - len(results)
        assert unanswered > 5, "the sweeps were not queued at SIGTERM"
        start = time.monotonic()
        status = server.stop(signal.SIGTERM, timeout=30)
        stopped = time.monotonic() - start
        for t in threads:
            t.join(30)
    finally:
        if server.process.poll() is None:
            server.stop(signal.SIGKILL)
    assert status == 0, server.log()
    print(f"SIGTERM with {unanswered} sweeps unanswered: stopped in {stopped:.2f} s")
    assert stopped < 10, f"the server took {stopped:.1f} s to stop"
    answered = [r for r in results if isinstance(r, httpx.Response)]
    assert len(answered) == 45, results
    codes = {(r.status_code, r.headers.get("content-type", "").split(";")[0]) for r in answered}
    assert codes <= {(200, "image/png"), (503, "application/problem+json")}, codes
    cancelled = [r for r in answered if r.status_code == 503]
    assert cancelled, "no queued sweep was cancelled"
    for r in cancelled:
        problem(r, 503, "shutting_down")


@pytest.mark.slow
def test_expensive_renders_need_the_key_when_the_setting_asks(tmp_path):
    db = f"sqlite:///{tmp_path / 'renders.db'}"
    key = {"Authorization": f"Bearer {API_KEY}"}
    env = _live_env(PHASEDNA_API_KEY=API_KEY, PHASEDNA_RENDER_KEY_REQUIRED="true")
    with running_server(db, tmp_path, workers=0, env=env, name="render-key") as server:
        mesh_id = _stored_torus(server.base_url, "keyed", headers=key)
        expensive = [
            _sweep_url(mesh_id, 5, 4),
            f"/v1/meshes/{mesh_id}/nodal",
            f"/v1/meshes/{mesh_id}/eigenfunctions/1.png?size=1600",
        ]
        with httpx.Client(base_url=server.base_url, timeout=120) as c:
            for url in expensive:
                body = problem(c.get(url), 401, "unauthorized")
                assert "expensive renders" in body["detail"]
                problem(
                    c.get(url, headers={"Authorization": "Bearer wrong-key-0123456789"}),
                    401,
                    "unauthorized",
                )
            for url in expensive:
                assert c.get(url, headers=key).status_code == 200, url
            # the quick renders stay open to everyone
            assert c.get(f"/v1/meshes/{mesh_id}/eigenfunctions/1.png?size=640").status_code == 200
            assert c.get(f"/v1/meshes/{mesh_id}/thumbnail.png").status_code == 200


def test_render_clients_are_served_in_turn_and_shutdown_refuses_the_waiting():
    """The scheduler's own rules, with real child processes: one slot; client A queues three
    renders, then B one: B's runs second, not last; at a shutdown what waits is refused."""
    from service.render.scheduler import RenderRefused, RenderScheduler

    async def scenario() -> tuple[list[str], list[str]]:
        renders = RenderScheduler({"quick": 1}, queue=8, share=3, timeout_seconds=60)
        order: list[str] = []

        async def one(name: str, client: str, seconds: float = 0.2) -> None:
            value, _ = await renders.run("quick", name, client, time.sleep, lambda: (seconds,))
            assert value is None
            order.append(name)

        try:
            tasks = [asyncio.create_task(one(n, "A")) for n in ("a1", "a2", "a3")]
            await asyncio.sleep(0)
            tasks.append(asyncio.create_task(one("b1", "B")))
            await asyncio.sleep(0)
            with pytest.raises(RenderRefused, match="share"):  # A's fourth: past its share
                await renders.run("quick", "a4", "A", time.sleep, lambda: (0.2,))
            await asyncio.gather(*tasks)
            late = [asyncio.create_task(one(n, "C", 30.0)) for n in ("c1", "c2", "c3")]
            await asyncio.sleep(0.5)  # c1 runs, c2 and c3 wait
            start = time.monotonic()
            renders.shutdown()
            outcomes = await asyncio.gather(*late, return_exceptions=True)
            assert time.monotonic() - start < 3  # the running one is stopped, not awaited
            return order, [type(o).__name__ for o in outcomes]
        finally:
            renders.close()

    order, outcomes = asyncio.run(scenario())
    assert order == ["a1", "b1", "a2", "a3"]
    assert outcomes == ["RenderShutdown"] * 3


@pytest.mark.parametrize(
    ("writer", "binary"),
    [
        ("vtk", True),
        ("vtk", False),
        ("vtk42", True),
        ("gmsh", True),
        ("gmsh", False),
        ("gmsh22", True),
        ("gmsh22", False),
        ("medit", False),
    ],
)
def test_every_solid_writer_passes_the_header_checks_and_meets_the_caps(tmp_path, writer, binary):
    """The header checks refuse no valid file (binary or text, every version meshio writes),
    and the counts they read are the solid's: its own size passes the caps, one less does not."""
    import meshio

    from service.ingest import parse_upload
    from service.ingest.loader import MeshLoadError
    from tests.service.test_solids import TORUS

    vertices, tets = TORUS
    path = tmp_path / ("t.mesh" if writer == "medit" else "t.vtk" if "vtk" in writer else "t.msh")
    options = {} if writer == "medit" else {"binary": binary}
    meshio.write(path, meshio.Mesh(vertices, [("tetra", tets)]), file_format=writer, **options)
    data = path.read_bytes()
    loaded = parse_upload(data, max_vertices=len(vertices), max_faces=len(tets))
    assert (loaded.kind, loaded.mesh.n_tets) == ("solid", len(tets))
    for caps in ({"max_vertices": len(vertices) - 1}, {"max_faces": len(tets) - 1}):
        with pytest.raises(MeshLoadError) as refused:
            parse_upload(data, **caps)
        assert refused.value.code == "too_large"
