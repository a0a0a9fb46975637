"""End to end against real ``phasedna serve`` processes (uvicorn on a free loopback port, real
worker processes, a real database: an SQLite file and a PostgreSQL server): retrieval of shape variants, restarts, concurrency."""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

import httpx
import numpy as np
import pytest

from solver import shapes
from tests.service.api_support import (
    moved,
    obj_bytes,
    running_server,
    torus_obj,
    wait_jobs_done,
)

pytestmark = pytest.mark.slow

JOB_TIMEOUT = 600.0
UPLOAD_LIMIT = 1024 * 1024


def _shape_pairs() -> dict[str, tuple[bytes, bytes]]:
    """Each shape and a variant of it: remeshed at another resolution, rotated, moved, scaled."""
    pairs = {}
    s0, s1 = shapes.sphere(2), shapes.sphere(3)
    pairs["sphere"] = (obj_bytes(*s0), moved(*s1, seed=11, scale=2.0))
    thin0 = shapes.torus(R=1.0, r=0.3, nu=24, nv=12)
    thin1 = shapes.torus(R=1.0, r=0.3, nu=32, nv=16)
    pairs["thin_torus"] = (obj_bytes(*thin0), moved(*thin1, seed=12, scale=0.5))
    fat0 = shapes.torus(R=1.0, r=0.6, nu=24, nv=12)
    fat1 = shapes.torus(R=1.0, r=0.6, nu=30, nv=15, diagonal="alternate")
    pairs["fat_torus"] = (obj_bytes(*fat0), moved(*fat1, seed=13, scale=3.0))
    g0 = shapes.genus_surface(2, resolution=3)
    g1 = shapes.genus_surface(2, resolution=4)
    pairs["genus2"] = (obj_bytes(*g0), moved(*g1, seed=14, scale=1.5))
    return pairs


def _kind(client: httpx.Client) -> str:
    kinds = client.get("/v1/config").json()["kinds"]
    return "ext_shapedna" if "ext_shapedna" in kinds else "shapedna"


def _neighbors(client: httpx.Client, mesh_id: str, kind: str) -> list[dict]:
    r = client.get(f"/v1/meshes/{mesh_id}/neighbors", params={"k": 10, "kind": kind})
    assert r.status_code == 200, r.text
    return r.json()["neighbors"]


def test_variants_are_nearest_neighbours_and_survive_restarts(tmp_path, db_url):
    db = db_url
    env = {"PHASEDNA_MAX_UPLOAD_BYTES": str(UPLOAD_LIMIT)}
    pairs = _shape_pairs()
    ids: dict[str, str] = {}
    jobs: list[str] = []

    # 1. accept uploads with no worker running: everything stays queued in the database
    with (
        running_server(db, tmp_path, workers=0, env=env, name="accept") as server,
        httpx.Client(base_url=server.base_url, timeout=60) as c,
    ):
        for name, (base, variant) in pairs.items():
            for suffix, data in (("", base), ("_variant", variant)):
                r = c.post(
                    "/v1/meshes",
                    files={"file": (f"{name}{suffix}.obj", data)},
                    data={"label": name},
                )
                assert r.status_code == 202, r.text
                ids[name + suffix] = r.json()["mesh"]["id"]
                jobs.append(r.json()["job_id"])
        assert {c.get(f"/v1/jobs/{j}").json()["status"] for j in jobs} == {"queued"}

        # the streaming size limit through a real server, chunked without Content-Length
        def chunks():
            yield (b'--b\r\nContent-Disposition: form-data; name="file"; filename="x.obj"\r\n\r\n')
            for _ in range(64):
                yield b"v 0 0 0\n" * 8192

        r = c.post(
            "/v1/meshes",
            content=chunks(),
            headers={"content-type": "multipart/form-data; boundary=b"},
        )
        assert r.status_code == 413 and r.json()["code"] == "too_large"
        assert r.request.headers.get("transfer-encoding") == "chunked"
        assert c.get("/healthz").status_code == 200

    # 2. restart with workers: the queued jobs are resumed and computed
    with (
        running_server(db, tmp_path, workers=2, env=env, name="compute") as server,
        httpx.Client(base_url=server.base_url, timeout=60) as c,
    ):
        final = wait_jobs_done(c, jobs, JOB_TIMEOUT)
        failed = {j: b for j, b in final.items() if b["status"] != "done"}
        assert not failed, failed
        kind = _kind(c)
        name_of = {i: n for n, i in ids.items()}
        ranking = {}
        for name, mesh_id in ids.items():
            found = _neighbors(c, mesh_id, kind)
            ranking[name] = [n["id"] for n in found]
            assert mesh_id not in ranking[name] and len(found) == len(ids) - 1
            distances = [n["distance"] for n in found]
            assert distances == sorted(distances)
            partner = name[: -len("_variant")] if name.endswith("_variant") else name + "_variant"
            assert name_of[found[0]["id"]] == partner, (name, [name_of[i] for i in ranking[name]])
        vectors = {
            n: c.get(f"/v1/meshes/{i}/descriptor", params={"kind": kind}).json()["vector"]
            for n, i in ids.items()
        }
        # search by upload: another variant of the fat torus finds the fat tori first
        fat = shapes.torus(R=1.0, r=0.6, nu=28, nv=14)
        r = c.post(
            "/v1/search",
            files={"file": ("q.obj", moved(*fat, seed=99, scale=0.7))},
            data={"kind": kind, "k": "2"},
        )
        assert r.status_code == 200, r.text
        assert {name_of[n["id"]] for n in r.json()["neighbors"]} == {
            "fat_torus",
            "fat_torus_variant",
        }
        assert c.get("/v1/meshes").json()["total"] == len(ids)  # the query was not stored

    # 3. restart again: everything is still there, answers unchanged
    with (
        running_server(db, tmp_path, workers=0, env=env, name="restart") as server,
        httpx.Client(base_url=server.base_url, timeout=60) as c,
    ):
        listing = c.get("/v1/meshes", params={"limit": 100}).json()
        assert listing["total"] == len(ids)
        assert {m["id"]: m["status"] for m in listing["items"]} == {i: "done" for i in ids.values()}
        assert {m["label"] for m in listing["items"]} == set(pairs)
        for name, mesh_id in ids.items():
            assert [n["id"] for n in _neighbors(c, mesh_id, kind)] == ranking[name]
            again = c.get(f"/v1/meshes/{mesh_id}/descriptor", params={"kind": kind}).json()
            np.testing.assert_array_equal(again["vector"], vectors[name])
        topo = c.get(f"/v1/meshes/{ids['genus2']}").json()["topology"]
        assert (topo["genus"], topo["euler_characteristic"], topo["n_boundaries"]) == (2, -2, 0)


def test_twenty_concurrent_uploads_are_all_accepted_and_computed(tmp_path, db_url):
    db = db_url
    meshes = [torus_obj(R=1.0, r=0.4, nu=12 + i, nv=8) for i in range(20)]
    barrier = threading.Barrier(20)
    with (
        running_server(db, tmp_path, workers=2, name="concurrent") as server,
        httpx.Client(base_url=server.base_url, timeout=120) as c,
    ):

        def send(i: int) -> httpx.Response:
            with httpx.Client(base_url=server.base_url, timeout=120) as own:
                barrier.wait()
                return own.post(
                    "/v1/meshes",
                    files={"file": (f"t{i}.obj", meshes[i])},
                    data={"collection": "burst"},
                )

        with ThreadPoolExecutor(max_workers=20) as pool:
            responses = list(pool.map(send, range(20)))
        assert [r.status_code for r in responses] == [202] * 20, [r.text for r in responses]
        ids = {r.json()["mesh"]["id"] for r in responses}
        assert len(ids) == 20
        final = wait_jobs_done(c, [r.json()["job_id"] for r in responses], JOB_TIMEOUT)
        assert {b["status"] for b in final.values()} == {"done"}, final
        assert c.get("/v1/meshes", params={"collection": "burst"}).json()["total"] == 20
        log = server.log()
    assert "database is locked" not in log
    assert "Traceback" not in log
