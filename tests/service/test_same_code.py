"""One bad mesh, one code: an HTTP upload (for a mesh the upload accepts: the code its job fails
with, computed by a real worker and its computing process), ``phasedna index`` on a folder (the
console command, real local worker processes) and ``POST /v1/search`` (the real app, the real
child pool) all answer the same stable code of :mod:`service.error_codes`."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.error_codes import ERRORS
from service.ingest.loader import mesh_to_bytes
from service.jobs.child import CHILD_ENV
from service.jobs.worker import run_worker
from solver import shapes
from tests.service.api_support import REPO, make_settings, upload

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def _huge_sphere(scale: float = 1e150) -> bytes:
    """A closed sphere whose coordinates (1e150) make its area overflow: the loader reads it,
    nothing can compute with it; at 1e160 even its extent overflows, which the loader refuses."""
    v, f = shapes.sphere(subdivisions=1)
    return mesh_to_bytes(v * scale, f, "ply", binary=True)


#: name -> (file name, bytes, the code every path must give)
BAD = {
    "unparseable": ("junk.obj", b"this is not a mesh at all\njust words\n", "unsupported_format"),
    "no_faces": ("points.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "empty_mesh"),
    "non_manifold": (
        "fin.obj",
        b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 -1 0\nv 0 0 1\nf 1 2 3\nf 2 1 4\nf 1 2 5\n",
        "non_manifold",
    ),
    # (a mesh too coarse for the default config is refined, not refused: no too_few_nodes here;
    # tests/service/test_hostile.py refuses one under a config without refinement)
    "overflowing": ("huge.ply", _huge_sphere(), "invalid_mesh"),
    "overflowing_extent": ("huger.ply", _huge_sphere(1e160), "invalid_mesh"),
}


@pytest.fixture(scope="module")
def settings(tmp_path_factory):
    return make_settings(tmp_path_factory.mktemp("same-code"))


@pytest.fixture(scope="module")
def client(settings):
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        yield c


@pytest.fixture(scope="module")
def upload_codes(client, settings) -> dict[str, str]:
    """name -> the upload's problem code, or (accepted upload) its job's error code."""
    codes: dict[str, str] = {}
    jobs: dict[str, str] = {}
    for name, (filename, data, _) in BAD.items():
        r = upload(client, data, filename)
        if r.status_code == 202:
            jobs[name] = r.json()["job_id"]
        else:
            assert 400 <= r.status_code < 500, r.text
            assert r.headers["content-type"].startswith("application/problem+json")
            codes[name] = r.json()["code"]
    while run_worker(settings, once=True):
        pass
    for name, job_id in jobs.items():
        job = client.get(f"/v1/jobs/{job_id}").json()
        assert job["status"] == "failed", job
        codes[name] = job["error_code"]
    return codes


@pytest.fixture(scope="module")
def index_codes(tmp_path_factory) -> dict[str, str]:
    """name -> the code ``phasedna index`` prints for the file among its failures."""
    base = tmp_path_factory.mktemp("same-code-index")
    folder = base / "meshes"
    folder.mkdir()
    for filename, data, _ in BAD.values():
        (folder / filename).write_bytes(data)
    run = subprocess.run(
        [sys.executable, "-m", "service.cli", "index", str(folder),
         "--db", f"sqlite:///{base / 'index.db'}", "--collection", "bad", "--workers", "1"],
        capture_output=True, text=True, env={**os.environ, **CHILD_ENV}, cwd=REPO, timeout=600,
    )
    assert run.returncode != 0, run.stdout  # every file failed
    assert f"failed {len(BAD)} of {len(BAD)} files" in run.stdout, run.stdout + run.stderr
    printed = dict(re.findall(r"^  (\S+): (\w+): ", run.stdout, flags=re.MULTILINE))
    by_file = {filename: name for name, (filename, _, _) in BAD.items()}
    return {by_file[f]: code for f, code in printed.items() if f in by_file}


@pytest.fixture(scope="module")
def search_codes(client) -> dict[str, str]:
    """name -> the problem code of ``POST /v1/search`` with the mesh as the query."""
    codes = {}
    for name, (filename, data, _) in BAD.items():
        r = client.post("/v1/search", files={"file": (filename, data)}, data={"k": "3"})
        assert 400 <= r.status_code < 500, r.text
        assert r.headers["content-type"].startswith("application/problem+json")
        assert r.status_code == ERRORS[r.json()["code"]].status
        codes[name] = r.json()["code"]
    return codes


@pytest.mark.parametrize("name", list(BAD))
def test_the_same_bad_mesh_gets_the_same_code_on_every_path(
    name, upload_codes, index_codes, search_codes
):
    expected = BAD[name][2]
    assert {
        "upload": upload_codes[name],
        "index": index_codes[name],
        "search": search_codes[name],
    } == {"upload": expected, "index": expected, "search": expected}
