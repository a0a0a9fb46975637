"""openapi.yaml is the HTTP contract: it equals the app's generated spec, declares every error a
route can answer, and a property-based run (schemathesis, in-process ASGI) finds no 5xx and no
response that breaks it."""

from __future__ import annotations

import re
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
import schemathesis
import yaml
from hypothesis import HealthCheck, settings

from service.app import create_app
from service.openapi_export import build_spec, spec_yaml
from tests.service.api_support import API_KEY, REPO, make_settings

SPEC_PATH = REPO / "openapi.yaml"
WRITES = {"post", "delete"}


@pytest.fixture(scope="module")
def committed() -> dict:
    return yaml.safe_load(SPEC_PATH.read_text(encoding="utf-8"))


def _operations(spec: dict):
    for path, item in spec["paths"].items():
        for method, op in item.items():
            yield path, method, op


def test_committed_spec_equals_the_generated_one(committed):
    assert committed == build_spec(), (
        "openapi.yaml is out of date: run `python -m service.openapi_export openapi.yaml`"
    )
    assert SPEC_PATH.read_text(encoding="utf-8") == spec_yaml()


def test_spec_does_not_depend_on_settings(tmp_path):
    app = create_app(
        make_settings(tmp_path, api_key=API_KEY, max_upload_bytes=1000, max_vertices=10)
    )
    assert app.openapi() == build_spec()


def test_export_check_mode(tmp_path):
    stale = tmp_path / "openapi.yaml"
    stale.write_text("openapi: 3.1.0\n")
    run = [sys.executable, "-m", "service.openapi_export", "--check"]
    bad = subprocess.run([*run, str(stale)], cwd=REPO, capture_output=True, text=True)
    good = subprocess.run([*run, str(SPEC_PATH)], cwd=REPO, capture_output=True, text=True)
    assert (bad.returncode, good.returncode) == (1, 0)
    assert "out of date" in bad.stderr


def test_operation_ids_are_stable_and_unique(committed):
    ids = {(path, method): op["operationId"] for path, method, op in _operations(committed)}
    assert len(set(ids.values())) == len(ids)
    assert all(re.fullmatch(r"[a-z][A-Za-z]+", i) for i in ids.values())
    assert ids[("/v1/meshes", "post")] == "uploadMesh"
    assert ids[("/v1/search", "post")] == "searchByMesh"
    assert ids[("/v1/meshes/{mesh_id}/neighbors", "get")] == "getNeighbors"


def test_every_error_status_is_declared_as_problem_json(committed):
    for path, method, op in _operations(committed):
        responses = op["responses"]
        where = f"{method.upper()} {path}"
        for status, response in responses.items():
            if status[0] in "45":
                assert list(response["content"]) == ["application/problem+json"], where
                schema = response["content"]["application/problem+json"]["schema"]
                assert schema == {"$ref": "#/components/schemas/Problem"}, where
        params = [p for p in op.get("parameters", []) if p["in"] != "path"]
        if params or "requestBody" in op:
            assert "422" in responses, f"{where} validates input but does not declare 422"
        if "{mesh_id}" in path or "{job_id}" in path:
            assert "404" in responses, where
        if method in WRITES:
            # optional: only a server started with PHASEDNA_API_KEY requires it
            assert "401" in responses and op["security"] == [{}, {"HTTPBearer": []}], where
        if "requestBody" in op:
            assert {"400", "413", "415"} <= set(responses), where
            assert list(op["requestBody"]["content"]) == ["multipart/form-data"], where
    assert "HTTPValidationError" not in committed["components"]["schemas"]


def test_healthcheck_path_of_the_docker_image_is_in_the_spec(committed):
    assert "get" in committed["paths"]["/healthz"]


# -- property-based run --------------------------------------------------------------------------
# The app is built at import (parametrize needs the schema at collection); it touches no database
# before the first request. With an API key, so that schemathesis' auth checks see writes refused
# without it.
_DB_DIR = tempfile.TemporaryDirectory(prefix="phasedna-schemathesis-")
_APP = create_app(make_settings(Path(_DB_DIR.name), api_key=API_KEY))
# The schema cannot say which bytes are a valid mesh, so for the two routes that take a mesh file a
# schema-valid request may also be refused as not a mesh (415), too large (413) or invalid (422).
_MESH_ROUTES_ACCEPT = ["2xx", "401", "404", "409", "413", "415", "422"]
# Likewise the picture routes: how many phases a stored mesh takes (one per generator), and
# whether it has isolated zeros or characteristic cycles at all (not for a solid), is a property
# of the mesh that no schema can state, so a schema-valid request may be refused with 422 there.
MESH_DEPENDENT_OPERATIONS = (
    "uploadMesh",
    "searchByMesh",
    "getEigenfunction",
    "getEigenfunctionPlot",
    "getZeros",
    "getNodal",
)
_CONFIG = schemathesis.Config.from_dict(
    {
        "generation": {"max-examples": 15},
        "operations": [
            {
                "include-operation-id": op_id,
                "checks": {"positive_data_acceptance": {"expected-statuses": _MESH_ROUTES_ACCEPT}},
            }
            for op_id in MESH_DEPENDENT_OPERATIONS
        ],
    }
)
schema = schemathesis.openapi.from_path(SPEC_PATH, config=_CONFIG)
schema.app = _APP


@pytest.fixture(scope="module", autouse=True)
def _cleanup_database():
    yield
    _APP.state.storage_provider.close()
    _DB_DIR.cleanup()


@schema.parametrize()
@settings(deadline=None, suppress_health_check=list(HealthCheck), max_examples=15)
def test_schemathesis_finds_no_server_error_and_no_schema_violation(case):
    case.call_and_validate(headers={"Authorization": f"Bearer {API_KEY}"})
