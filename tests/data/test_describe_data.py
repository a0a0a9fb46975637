"""Every mesh of the shared real-data folder that the loader accepts gets its descriptors.

One batch index of the whole folder (``phasedna index``'s code path, two worker processes, a
real SQLite file) and HTTP uploads of the libigl tutorial meshes to a real server. A failure
other than a loader refusal of bad input (non-manifold, damaged files) fails the test.
"""

from __future__ import annotations

from pathlib import Path

import httpx
import numpy as np
import pytest

from service.batch.indexing import discover, index_collection
from service.error_codes import MESH_CODES
from service.settings import Settings
from service.store.storage import Storage
from solver import DescriptorConfig
from tests.service.api_support import running_server, wait_jobs_done

pytestmark = pytest.mark.slow

#: The libigl tutorial meshes that failed after upload before the eigensolver fallbacks.
TUTORIAL = ["bunny.off", "fertility.off", "lion.off", "camelhead.off", "screwdriver.off"]


@pytest.fixture(scope="module")
def indexed(data_dir: Path, tmp_path_factory: pytest.TempPathFactory):
    db = tmp_path_factory.mktemp("data") / "data.db"
    settings = Settings(database_url=f"sqlite:///{db}", workers=0)
    summary = index_collection(data_dir, settings, collection="data", workers=2)
    return settings, summary, len(discover(data_dir))


def test_every_accepted_mesh_of_the_folder_is_described(indexed) -> None:
    _settings, summary, total = indexed
    assert summary.total == total and not summary.interrupted
    refused = {f.name: f.code for f in summary.failed if f.code in MESH_CODES}
    failed = [
        f"{f.name}: {f.code}: {f.message}" for f in summary.failed if f.code not in MESH_CODES
    ]
    assert failed == [], "accepted meshes the solver could not describe:\n" + "\n".join(failed)
    assert len(summary.indexed) + len(summary.skipped) + len(refused) == total
    # the folder's named defective inputs are refused as bad input, nothing else is lost
    assert len(summary.indexed) >= 100
    for name in TUTORIAL:
        assert f"libigl-tutorial-data/{name}" in summary.indexed


def test_stored_descriptors_are_finite_and_certified(indexed) -> None:
    settings, summary, _ = indexed
    with Storage(settings, migrate=True) as st:
        records, offset = [], 0
        while True:
            page, count = st.list_meshes(collection="data", offset=offset, limit=100)
            records += page
            offset += len(page)
            if not page or offset >= count:
                break
        assert len(records) == len(summary.indexed)
        worst = 0.0
        for rec in records:
            kinds = st.descriptor_kinds(rec.id)
            assert set(DescriptorConfig().kinds) <= set(kinds)
            for kind in kinds:
                vec, _ = st.get_descriptor(rec.id, kind)
                assert np.all(np.isfinite(vec)), (rec.name, kind)
            spec = st.get_spectrum(rec.id)
            assert spec is not None and len(spec["solve_paths"]) == len(spec["phases"])
            bound = spec["max_error_bound"]
            assert np.isfinite(bound) and bound <= 1e-5, (rec.name, bound, spec["solve_paths"])
            worst = max(worst, bound)
            lam = np.asarray(spec["eigenvalues"])
            assert np.all(np.diff(lam, axis=1) >= -1e-9 * np.abs(lam).max(axis=1, keepdims=True))


def test_the_libigl_tutorial_meshes_are_described_after_http_upload(
    data_dir: Path, tmp_path: Path
) -> None:
    db = f"sqlite:///{tmp_path / 'upload.db'}"
    folder = data_dir / "libigl-tutorial-data"
    with (
        running_server(db, tmp_path, workers=2) as server,
        httpx.Client(base_url=server.base_url, timeout=60) as c,
    ):
        jobs = {}
        for name in TUTORIAL:
            r = c.post("/v1/meshes", files={"file": (name, (folder / name).read_bytes())})
            assert r.status_code == 202, r.text
            jobs[r.json()["job_id"]] = (name, r.json()["mesh"]["id"])
        final = wait_jobs_done(c, list(jobs), timeout=600)
        for job_id, (name, mesh_id) in jobs.items():
            job = final[job_id]
            assert job["status"] == "done" and job["attempts"] == 1, (name, job)
            spec = c.get(f"/v1/meshes/{mesh_id}/spectrum").json()
            assert spec["max_error_bound"] <= 1e-5 and len(spec["solve_paths"]) > 0
            r = c.get(f"/v1/meshes/{mesh_id}/neighbors", params={"kind": "canon_shapedna", "k": 4})
            assert r.status_code == 200 and len(r.json()["neighbors"]) == len(TUTORIAL) - 1
