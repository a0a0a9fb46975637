"""HTTP API against the real app and a real database (SQLite and PostgreSQL, through ``db_url``); jobs are computed by a real worker
(``run_worker(once=True)``, which uses a real computing process)."""

from __future__ import annotations

import io
import threading
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.api.deps import SearchLimits
from service.app import create_app
from service.jobs.child import ChildCrashed, ChildFailed, ChildPool, ChildTimeout, RunnerBusy
from service.jobs.worker import run_worker
from service.settings import load_config
from solver import shapes
from tests.service.api_support import (
    assert_problem,
    make_settings,
    moved,
    obj_bytes,
    reference_descriptor,
    sphere_obj,
    torus_obj,
    upload,
)

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


@pytest.fixture()
def settings(tmp_path, db_url):
    return make_settings(tmp_path, database_url=db_url, compute_module="tests.service.faults")


@pytest.fixture()
def client(settings):
    with TestClient(create_app(settings)) as c:
        yield c


def _kind(client: TestClient) -> str:
    """The extended Shape-DNA when the config produces it, else the plain one."""
    kinds = client.get("/v1/config").json()["kinds"]
    return "ext_shapedna" if "ext_shapedna" in kinds else "shapedna"


# -- upload, dedup, read, list, delete ---------------------------------------------------------
def test_upload_answers_202_with_record_topology_and_queued_job(client):
    r = upload(client, torus_obj(nu=16, nv=8), "ring.obj", label="torus")
    assert r.status_code == 202
    body = r.json()
    mesh = body["mesh"]
    assert body["created"] is True
    assert body["job_id"] == mesh["job_id"] and len(body["job_id"]) == 32
    assert r.headers["location"] == f"/v1/meshes/{mesh['id']}"
    assert (mesh["name"], mesh["label"], mesh["collection"], mesh["format"]) == (
        "ring.obj",
        "torus",
        "default",
        "obj",
    )
    assert mesh["status"] == "queued"
    # a 16 x 8 torus grid: 128 vertices, 256 triangles, genus 1, Euler characteristic 0
    t = mesh["topology"]
    assert (
        t["n_vertices"],
        t["n_faces"],
        t["genus"],
        t["n_boundaries"],
        t["n_components"],
        t["euler_characteristic"],
    ) == (128, 256, 1, 0, 1, 0)
    # area of the inscribed polyhedral torus is below the smooth 4 pi^2 R r and close to it
    assert 0.9 * 4 * np.pi**2 * 0.4 < t["area"] < 4 * np.pi**2 * 0.4
    job = client.get(f"/v1/jobs/{body['job_id']}").json()
    assert (job["status"], job["mesh_id"], job["attempts"]) == ("queued", mesh["id"], 0)


def test_same_bytes_same_collection_answer_200_existing_record_without_new_job(client):
    data = sphere_obj(1)
    first = upload(client, data, "a.obj")
    again = upload(client, data, "other-name.obj")
    elsewhere = upload(client, data, "a.obj", collection="other")
    assert (first.status_code, again.status_code, elsewhere.status_code) == (202, 200, 202)
    assert again.json()["created"] is False
    assert again.json()["mesh"]["id"] == first.json()["mesh"]["id"]
    assert again.json()["job_id"] == first.json()["job_id"]
    assert elsewhere.json()["mesh"]["id"] != first.json()["mesh"]["id"]
    assert client.get("/v1/meshes", params={"collection": "default"}).json()["total"] == 1


def test_name_defaults_to_file_name_without_directories(client):
    r = upload(client, sphere_obj(1), "../../etc/ball.obj")
    assert r.json()["mesh"]["name"] == "ball.obj"
    r = upload(client, torus_obj(), "x.obj", name="  my torus ")
    assert r.json()["mesh"]["name"] == "my torus"


def test_list_filters_and_paginates(client):
    ids = []
    for i, (label, coll) in enumerate([("a", "c1"), ("b", "c1"), ("a", "c1"), ("a", "c2")]):
        ids.append(
            upload(
                client, torus_obj(nu=12 + i, nv=6), f"{i}.obj", label=label, collection=coll
            ).json()["mesh"]["id"]
        )
    page = client.get("/v1/meshes", params={"collection": "c1", "label": "a"}).json()
    assert page["total"] == 2 and {m["id"] for m in page["items"]} == {ids[0], ids[2]}
    first = client.get("/v1/meshes", params={"limit": 3, "offset": 0}).json()
    rest = client.get("/v1/meshes", params={"limit": 3, "offset": 3}).json()
    assert first["total"] == rest["total"] == 4
    assert (len(first["items"]), len(rest["items"])) == (3, 1)
    assert {m["id"] for m in first["items"] + rest["items"]} == set(ids)


def test_get_and_delete(client):
    mesh_id = upload(client, sphere_obj(1)).json()["mesh"]["id"]
    assert client.get(f"/v1/meshes/{mesh_id}").json()["id"] == mesh_id
    assert client.delete(f"/v1/meshes/{mesh_id}").status_code == 204
    assert_problem(client.get(f"/v1/meshes/{mesh_id}"), 404, "not_found")
    assert_problem(client.delete(f"/v1/meshes/{mesh_id}"), 404, "not_found")
    assert client.get("/v1/meshes").json()["total"] == 0


# -- results of the computation ----------------------------------------------------------------
def test_descriptor_spectrum_and_plot_after_the_job(client, settings):
    data = torus_obj(nu=20, nv=10)
    body = upload(client, data, "t.obj").json()
    mesh_id, job_id = body["mesh"]["id"], body["job_id"]
    kind = _kind(client)
    assert_problem(
        client.get(f"/v1/meshes/{mesh_id}/descriptor", params={"kind": kind}), 409, "not_ready"
    )
    assert_problem(client.get(f"/v1/meshes/{mesh_id}/spectrum"), 409, "not_ready")

    assert run_worker(settings, once=True) == 1
    assert client.get(f"/v1/jobs/{job_id}").json()["status"] == "done"
    assert client.get(f"/v1/meshes/{mesh_id}").json()["status"] == "done"

    d = client.get(f"/v1/meshes/{mesh_id}/descriptor", params={"kind": kind}).json()
    config = client.get("/v1/config").json()
    assert d["config_hash"] == config["config_hash"] == load_config(None).config_hash
    # the stored vector is the descriptor of the uploaded mesh under the served config
    expected = reference_descriptor(data).vector(kind)
    assert d["length"] == len(d["vector"]) == expected.size
    np.testing.assert_allclose(d["vector"], expected, rtol=1e-5, atol=1e-6)

    spectrum = client.get(f"/v1/meshes/{mesh_id}/spectrum").json()
    assert len(spectrum["eigenvalues"]) == len(spectrum["phases"]) >= 1
    lam = np.asarray(spectrum["eigenvalues"][0])
    assert np.all(np.diff(lam) >= -1e-9) and lam[0] > -1e-8  # sorted, non-negative


def test_spectrum_plot_is_a_png(client, settings):
    import matplotlib.image

    mesh_id = upload(client, torus_obj(nu=20, nv=10)).json()["mesh"]["id"]
    assert_problem(client.get(f"/v1/meshes/{mesh_id}/spectrum.png"), 409, "not_ready")
    run_worker(settings, once=True)
    png = client.get(f"/v1/meshes/{mesh_id}/spectrum.png")
    assert png.status_code == 200 and png.headers["content-type"] == "image/png"
    image = matplotlib.image.imread(io.BytesIO(png.content), format="png")
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100


def test_failed_job_reports_code_and_message_and_descriptor_is_not_ready(client, settings):
    body = upload(client, sphere_obj(1), "ball[fault:raise=solver exploded].obj").json()
    for _ in range(settings.max_attempts):
        run_worker(settings, once=True)
    job = client.get(f"/v1/jobs/{body['job_id']}").json()
    # a solver failure is deterministic: the job fails at its first attempt
    assert job["status"] == "failed" and job["attempts"] == 1
    assert job["error_code"] == "compute_failed" and "solver exploded" in job["error_message"]
    problem = assert_problem(
        client.get(f"/v1/meshes/{body['mesh']['id']}/neighbors", params={"kind": _kind(client)}),
        409,
        "not_ready",
    )
    assert "failed" in problem["detail"]


def test_neighbors_rank_the_collection_by_descriptor_distance(client, settings):
    tv, tf = shapes.torus(R=1.0, r=0.35, nu=24, nv=12)
    sv, sf = shapes.sphere(2)
    meshes = {
        "torus": obj_bytes(tv, tf),
        "torus_moved": moved(tv, tf, seed=1, scale=2.5),
        "sphere": obj_bytes(sv, sf),
        "sphere_moved": moved(sv, sf, seed=2, scale=0.5),
        "fat_torus": torus_obj(R=1.0, r=0.7, nu=24, nv=12),
    }
    ids = {
        name: upload(client, data, f"{name}.obj", label=name.split("_")[0]).json()["mesh"]["id"]
        for name, data in meshes.items()
    }
    other = upload(client, torus_obj(R=1, r=0.35, nu=24, nv=12), collection="elsewhere")
    assert other.status_code == 202
    assert run_worker(settings, once=True) == len(meshes) + 1
    kind = _kind(client)

    vectors = {
        name: np.asarray(
            client.get(f"/v1/meshes/{i}/descriptor", params={"kind": kind}).json()["vector"]
        )
        for name, i in ids.items()
    }
    r = client.get(f"/v1/meshes/{ids['torus']}/neighbors", params={"k": 10, "kind": kind})
    body = r.json()
    assert r.status_code == 200 and body["collection"] == "default"
    found = [n["id"] for n in body["neighbors"]]
    # itself excluded, the other collection excluded, everything else ranked
    assert ids["torus"] not in found and other.json()["mesh"]["id"] not in found
    assert sorted(found) == sorted(i for n, i in ids.items() if n != "torus")
    assert found[0] == ids["torus_moved"]  # rigid motion and scale do not change the descriptor
    name_of = {i: n for n, i in ids.items()}
    for n in body["neighbors"]:
        assert n["name"] == f"{name_of[n['id']]}.obj"
        expected = np.linalg.norm(vectors["torus"] - vectors[name_of[n["id"]]])
        assert n["distance"] == pytest.approx(expected, rel=1e-4, abs=1e-5)
    distances = [n["distance"] for n in body["neighbors"]]
    assert distances == sorted(distances)
    top2 = client.get(f"/v1/meshes/{ids['sphere']}/neighbors", params={"k": 2, "kind": kind})
    assert [n["id"] for n in top2.json()["neighbors"]][0] == ids["sphere_moved"]
    assert len(top2.json()["neighbors"]) == 2


def test_search_by_upload_ranks_without_storing(client, settings):
    sv, sf = shapes.sphere(2)
    tv, tf = shapes.torus(R=1.0, r=0.4, nu=24, nv=12)
    ids = {
        name: upload(client, data, f"{name}.obj").json()["mesh"]["id"]
        for name, data in {"sphere": obj_bytes(sv, sf), "torus": obj_bytes(tv, tf)}.items()
    }
    run_worker(settings, once=True)
    kind = _kind(client)
    query = moved(tv, tf, seed=5, scale=3.0)
    r = client.post("/v1/search", files={"file": ("q.obj", query)}, data={"k": "5", "kind": kind})
    assert r.status_code == 200, r.text
    body = r.json()
    assert [n["id"] for n in body["neighbors"]] == [ids["torus"], ids["sphere"]]
    assert body["neighbors"][0]["distance"] < 1e-3 * body["neighbors"][1]["distance"]
    assert body["topology"]["genus"] == 1 and body["config_hash"] == load_config(None).config_hash
    assert client.get("/v1/meshes").json()["total"] == 2  # the query was not stored
    empty = client.post(
        "/v1/search",
        files={"file": ("q.obj", query)},
        data={"kind": kind, "collection": "nothing-here"},
    )
    assert empty.status_code == 200 and empty.json()["neighbors"] == []


def test_search_vertex_cap_is_smaller_than_the_upload_cap(tmp_path):
    limits = SearchLimits(max_vertices=100, max_faces=1000)
    with TestClient(create_app(make_settings(tmp_path), search_limits=limits)) as c:
        data = sphere_obj(2)  # 162 vertices
        assert_problem(
            c.post("/v1/search", files={"file": ("s.obj", data)}, data={"kind": _kind(c)}),
            413,
            "too_large",
        )
        assert upload(c, data).status_code == 202


def test_search_timeout_kills_the_computation_and_answers_504(tmp_path):
    limits = SearchLimits(timeout_seconds=0.05)
    with TestClient(create_app(make_settings(tmp_path), search_limits=limits)) as c:
        data = obj_bytes(*shapes.sphere(5))  # 10242 vertices: far more than 50 ms
        start = time.monotonic()
        r = c.post("/v1/search", files={"file": ("s.obj", data)}, data={"kind": _kind(c)})
        assert_problem(r, 504, "compute_timeout")
        assert time.monotonic() - start < 30


def test_search_busy_answers_503_when_every_slot_is_taken(tmp_path):
    limits = SearchLimits(slots=1, queue_seconds=0.2)
    app = create_app(make_settings(tmp_path), search_limits=limits)
    holder = threading.Thread(target=app.state.search_runner.run, args=(time.sleep, 3.0))
    with TestClient(app) as c:
        holder.start()
        time.sleep(0.5)
        r = c.post("/v1/search", files={"file": ("s.obj", sphere_obj(1))}, data={"kind": _kind(c)})
        assert_problem(r, 503, "busy")
        assert r.headers["retry-after"] == "10"
    holder.join()


# -- the pool of computing children -------------------------------------------------------------
def test_child_pool_results_errors_crashes_and_timeouts():
    runner = ChildPool(timeout_seconds=5.0, slots=2, queue_seconds=1.0)
    assert runner.run(divmod, 17, 5) == (3, 2)
    with pytest.raises(ChildFailed) as failed:
        runner.run(int, "not a number")
    assert failed.value.kind == "ValueError" and "not a number" in failed.value.message
    import os

    with pytest.raises(ChildCrashed) as crashed:
        runner.run(os._exit, 7)
    assert crashed.value.exitcode == 7
    slow = ChildPool(timeout_seconds=0.5)
    start = time.monotonic()
    with pytest.raises(ChildTimeout):
        slow.run(time.sleep, 30.0)
    assert time.monotonic() - start < 10  # killed, not waited for


def test_child_pool_refuses_when_busy():
    runner = ChildPool(timeout_seconds=10.0, slots=1, queue_seconds=0.2)
    holder = threading.Thread(target=runner.run, args=(time.sleep, 2.0))
    holder.start()
    time.sleep(0.3)
    with pytest.raises(RunnerBusy):
        runner.run(divmod, 1, 1)
    holder.join()
    assert runner.run(divmod, 9, 4) == (2, 1)  # the slot is free again


# -- system routes -----------------------------------------------------------------------------
def test_config_and_health(client):
    config = client.get("/v1/config").json()
    cfg = load_config(None)
    assert config["config_hash"] == cfg.config_hash and config["version"] == str(cfg.version)
    assert load_config(__import__("json").dumps(config["config"])).config_hash == cfg.config_hash
    assert set(config["kinds"]) >= {"shapedna"}
    health = client.get("/healthz")
    assert health.status_code == 200 and health.json()["status"] == "ok"


def test_health_is_503_when_the_database_cannot_be_opened(tmp_path):
    blocker = tmp_path / "not-a-directory"
    blocker.write_text("x")
    settings = make_settings(tmp_path, database_url=f"sqlite:///{blocker}/db.sqlite")
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        assert_problem(c.get("/healthz"), 503, "unavailable")


def test_api_key_protects_writes_only(tmp_path):
    settings = make_settings(tmp_path, api_key="k" * 20)
    with TestClient(create_app(settings)) as c:
        assert_problem(upload(c, sphere_obj(1)), 401, "unauthorized")
        ok = upload(c, sphere_obj(1), headers={"Authorization": "Bearer " + "k" * 20})
        assert ok.status_code == 202
        mesh_id = ok.json()["mesh"]["id"]
        assert c.get(f"/v1/meshes/{mesh_id}").status_code == 200  # reads stay open
        assert_problem(c.delete(f"/v1/meshes/{mesh_id}"), 401, "unauthorized")
        assert (
            c.delete(
                f"/v1/meshes/{mesh_id}", headers={"Authorization": "Bearer " + "k" * 20}
            ).status_code
            == 204
        )
