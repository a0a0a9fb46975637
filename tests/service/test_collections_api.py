"""``GET /v1/collections`` (the page's collection menu and the CLI's hint read the same counters)
and the service's one default kind in ``GET /v1/config``, against the real app and SQLite."""

from __future__ import annotations

from fastapi.testclient import TestClient

from service.api.schemas import DEFAULT_KIND
from service.app import create_app
from tests.service.api_support import make_settings, sphere_obj, torus_obj, upload


def test_collections_with_their_counts(tmp_path):
    with TestClient(create_app(make_settings(tmp_path))) as client:
        assert client.get("/v1/collections").json() == {"collections": [], "total": 0}
        ids = {}
        for name, data, collection in (
            ("a1", torus_obj(), "alpha"),
            ("a2", sphere_obj(1), "alpha"),
            ("b1", sphere_obj(1), "beta"),
        ):
            r = upload(client, data, f"{name}.obj", collection=collection)
            assert r.status_code == 202, r.text
            ids[name] = r.json()["mesh"]["id"]
        # the same bytes again in the same collection are no new mesh
        assert upload(client, sphere_obj(1), "again.obj", collection="beta").status_code == 200
        body = client.get("/v1/collections").json()
        assert body == {
            "collections": [{"name": "alpha", "n_meshes": 2}, {"name": "beta", "n_meshes": 1}],
            "total": 3,
        }
        listed = client.get("/v1/meshes", params={"collection": "alpha"}).json()
        assert listed["total"] == 2 and {m["collection"] for m in listed["items"]} == {"alpha"}
        assert client.delete(f"/v1/meshes/{ids['b1']}").status_code == 204
        body = client.get("/v1/collections").json()
        assert body == {"collections": [{"name": "alpha", "n_meshes": 2}], "total": 2}


def test_config_names_the_default_kind(tmp_path):
    with TestClient(create_app(make_settings(tmp_path))) as client:
        config = client.get("/v1/config").json()
    assert config["default_kind"] == DEFAULT_KIND.value
    assert config["default_kind"] in config["kinds"]
