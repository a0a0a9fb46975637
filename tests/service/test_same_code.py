"""One bad mesh, one code: an HTTP upload (for a mesh the upload accepts: the code its job fails
with, computed by a real worker and its computing process), ``phasedna index`` on a folder (the
console command, real local worker processes) and ``POST /v1/search`` (the real app, the real
child pool) all answer the same stable code of :mod:`service.error_codes`.

The six failures of a computation — a crash, a timeout, out of memory, a bad mesh, too few nodes
(a config without refinement), a solver failure — get one code and one HTTP status through an
upload (its job, computed by a real worker), ``POST /v1/search``, the pictures, ``phasedna
index`` on a local pool and on a Dask ``LocalCluster``, and ``phasedna describe``. The crash,
timeout, memory and solver failures are the failing doubles of :mod:`tests.service.faults`,
installed through the test-only seam ``compute_module`` (``PHASEDNA_COMPUTE_MODULE`` for the
console commands)."""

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
from tests.service.faults import faulty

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
        [
            sys.executable,
            "-m",
            "service.cli",
            "index",
            str(folder),
            "--db",
            f"sqlite:///{base / 'index.db'}",
            "--collection",
            "bad",
            "--workers",
            "1",
        ],
        capture_output=True,
        text=True,
        env={**os.environ, **CHILD_ENV},
        cwd=REPO,
        timeout=600,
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


# -- the six failures of a computation ------------------------------------------------------------
#: Failing compute / render doubles (tests.service.faults) act on these markers in a mesh's name.
FAULTS = {
    "crash": ("segv", "worker_crashed"),
    "timeout": ("sleep=600", "compute_timeout"),
    "out_of_memory": ("memory", "out_of_memory"),
    "solver_failure": ("raise", "compute_failed"),
}
FIN = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 -1 0\nv 0 0 1\nf 1 2 3\nf 2 1 4\nf 1 2 5\n"
TET = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
#: name -> (file name, bytes, code): meshes that fail for real (too_few_nodes under UNREFINED)
REAL = {
    "bad_mesh": ("fin.obj", FIN, "non_manifold"),
    "too_few_nodes": ("tet.obj", TET, "too_few_nodes"),
}
SIX = [*FAULTS, *REAL]
TIMEOUT = 6.0


def _unrefined() -> str:
    from service.settings import load_config

    return type(load_config(None))(refine_min_vertices=0, refine_max_edge=0.0).to_json()


def _six_files() -> dict[str, tuple[str, bytes]]:
    """case -> (file name, bytes): a distinct torus named with its fault, or the real mesh."""
    files = {
        case: (
            faulty(f"{case}.obj", fault),
            mesh_to_bytes(*shapes.torus(R=1.0 + 0.1 * i, r=0.4, nu=16, nv=8), "obj"),
        )
        for i, (case, (fault, _)) in enumerate(FAULTS.items())
    }
    files.update({case: (filename, data) for case, (filename, data, _) in REAL.items()})
    return files


def _expected(case: str) -> str:
    return FAULTS[case][1] if case in FAULTS else REAL[case][2]


def _environment(db: str | None = None) -> dict[str, str]:
    """The environment of the console commands: the failing doubles, the unrefined config,
    the short timeout."""
    env = {
        **os.environ,
        **CHILD_ENV,
        "PHASEDNA_COMPUTE_MODULE": "tests.service.faults",
        "PHASEDNA_DESCRIPTOR_CONFIG": _unrefined(),
        "PHASEDNA_JOB_TIMEOUT_SECONDS": str(TIMEOUT),
    }
    return env


@pytest.fixture(scope="module")
def six_settings(tmp_path_factory):
    return make_settings(
        tmp_path_factory.mktemp("six"),
        compute_module="tests.service.faults",
        descriptor_config=_unrefined(),
        job_timeout_seconds=TIMEOUT,
        max_attempts=1,
    )


@pytest.fixture(scope="module")
def six_client(six_settings):
    with TestClient(create_app(six_settings), raise_server_exceptions=False) as c:
        yield c


def _problem(r) -> tuple[str, int]:
    assert r.headers["content-type"].startswith("application/problem+json"), r.text
    return r.json()["code"], r.status_code


@pytest.fixture(scope="module")
def six_uploads(six_client, six_settings) -> dict[str, tuple[str, int, str | None]]:
    """case -> (code, HTTP status, stored mesh id): the upload's problem, or its job's error
    code (a job answers its code's status)."""
    out: dict[str, tuple[str, int, str | None]] = {}
    jobs: dict[str, tuple[str, str]] = {}
    for case, (filename, data) in _six_files().items():
        r = upload(six_client, data, filename)
        if r.status_code == 202:
            jobs[case] = (r.json()["job_id"], r.json()["mesh"]["id"])
        else:
            out[case] = (*_problem(r), None)
    while run_worker(six_settings, once=True):
        pass
    for case, (job_id, mesh_id) in jobs.items():
        job = six_client.get(f"/v1/jobs/{job_id}").json()
        assert job["status"] == "failed", job
        out[case] = (job["error_code"], ERRORS[job["error_code"]].status, mesh_id)
    return out


@pytest.fixture(scope="module")
def six_searches(six_client) -> dict[str, tuple[str, int]]:
    """case -> (code, status) of ``POST /v1/search`` with the mesh as the query."""
    return {
        case: _problem(
            six_client.post("/v1/search", files={"file": (filename, data)}, data={"k": "3"})
        )
        for case, (filename, data) in _six_files().items()
    }


@pytest.fixture(scope="module")
def six_pictures(six_client, six_uploads) -> dict[str, tuple[str, int]]:
    """case -> (code, status) of an eigenfunction picture of the stored mesh. The bad mesh and
    the tetrahedron are stored as a laxer loader once stored them (the upload refuses both now);
    the tetrahedron's picture asks for eigenfunction 4 of its 4 nodes (eigenfunction 0 of a
    tetrahedron is a picture: a picture needs only the eigenpairs it shows)."""
    storage = six_client.app.state.storage_provider.get()
    ids = {case: mesh_id for case, (_, _, mesh_id) in six_uploads.items() if mesh_id}
    fin = {
        "n_vertices": 5,
        "n_faces": 3,
        "genus": 0,
        "n_boundaries": 1,
        "n_components": 1,
        "euler_characteristic": 1,
        "area": 1.0,
    }
    tet = {**fin, "n_vertices": 4, "n_faces": 4, "n_boundaries": 0, "euler_characteristic": 2}
    ids["bad_mesh"] = storage.add_mesh(FIN, "obj", name="fin.obj", topology=fin)[0].id
    ids["too_few_nodes"] = storage.add_mesh(TET, "obj", name="tet.obj", topology=tet)[0].id
    mode = {"too_few_nodes": 4}
    return {
        case: _problem(
            six_client.get(f"/v1/meshes/{mesh_id}/eigenfunctions/{mode.get(case, 0)}.png")
        )
        for case, mesh_id in ids.items()
    }


def _index_failures(folder, db, *extra: str) -> dict[str, str]:
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "service.cli",
            "index",
            str(folder),
            "--db",
            f"sqlite:///{db}",
            "--collection",
            "six",
            *extra,
        ],
        capture_output=True,
        text=True,
        env=_environment(),
        cwd=REPO,
        timeout=900,
    )
    assert f"failed {len(SIX)} of {len(SIX)} files" in run.stdout, run.stdout + run.stderr
    printed = dict(re.findall(r"^  (\S+): (\w+): ", run.stdout, flags=re.MULTILINE))
    by_file = {filename: case for case, (filename, _) in _six_files().items()}
    return {by_file[f]: code for f, code in printed.items()}


@pytest.fixture(scope="module")
def six_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("six-index") / "meshes"
    folder.mkdir()
    for filename, data in _six_files().values():
        (folder / filename).write_bytes(data)
    return folder


@pytest.fixture(scope="module")
def six_index_local(six_folder) -> dict[str, str]:
    """case -> the code ``phasedna index --workers 2`` prints for its file."""
    return _index_failures(six_folder, six_folder.parent / "local.db", "--workers", "2")


@pytest.fixture(scope="module")
def six_index_dask(six_folder) -> dict[str, str]:
    """case -> the code ``phasedna index --dask`` prints, on a local cluster of 2 worker
    processes that may start computing processes (non-daemonic workers)."""
    distributed = pytest.importorskip("distributed")
    import dask

    with (
        dask.config.set({"distributed.worker.daemon": False}),
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as c,
    ):
        return _index_failures(
            six_folder, six_folder.parent / "dask.db", "--dask", c.scheduler_address
        )


@pytest.fixture(scope="module")
def six_describes(six_folder) -> dict[str, str]:
    """case -> the code ``phasedna describe`` reports for the file (exit status 1)."""
    codes = {}
    for case, (filename, _) in _six_files().items():
        run = subprocess.run(
            [sys.executable, "-m", "service.cli", "describe", str(six_folder / filename)],
            capture_output=True,
            text=True,
            env=_environment(),
            cwd=REPO,
            timeout=600,
        )
        assert run.returncode == 1, run.stdout + run.stderr
        found = re.search(re.escape(filename) + r": (\w+): ", run.stderr)
        assert found, run.stderr
        codes[case] = found[1]
    return codes


@pytest.mark.parametrize("case", SIX)
def test_each_failure_gets_one_code_and_status_on_every_path(
    case, six_uploads, six_searches, six_pictures, six_index_local, six_index_dask, six_describes
):
    code = _expected(case)
    status = ERRORS[code].status
    got = {
        "upload": six_uploads[case][:2],
        "search": six_searches[case],
        "index": (six_index_local[case], ERRORS[six_index_local[case]].status),
        "index --dask": (six_index_dask[case], ERRORS[six_index_dask[case]].status),
        "describe": (six_describes[case], ERRORS[six_describes[case]].status),
        "pictures": six_pictures[case],
    }
    assert got == dict.fromkeys(got, (code, status))
