"""Helpers shared by the API test files: settings, meshes as upload bytes, a real server process.

Everything is built in code: meshes come from :mod:`solver.shapes`, files from
:func:`service.ingest.loader.mesh_to_bytes`, databases are SQLite files under pytest's ``tmp_path``.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from service.ingest.loader import mesh_to_bytes
from service.settings import Settings
from solver import shapes

REPO = Path(__file__).resolve().parents[2]
API_KEY = "test-key-0123456789abcdef"


def reference_descriptor(data: bytes) -> Any:
    """The descriptor of an upload under the default config, computed independently of the
    server (in a one-BLAS-thread child process, as the workers compute)."""
    from service.ingest.loader import parse_mesh
    from service.jobs.child import ChildPool
    from service.jobs.compute import compute
    from service.settings import load_config

    mesh = parse_mesh(data).mesh
    pool = ChildPool(timeout_seconds=300)
    try:
        return pool.run(compute, mesh, load_config(None).to_json()).descriptor
    finally:
        pool.close()


def make_settings(tmp_path: Path, **overrides: Any) -> Settings:
    """Settings on a fresh SQLite file in ``tmp_path`` (no worker processes)."""
    values: dict[str, Any] = {"database_url": f"sqlite:///{tmp_path / 'api.db'}", "workers": 0}
    values.update(overrides)
    return Settings(**values)


def obj_bytes(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    return mesh_to_bytes(vertices, faces, "obj")


def torus_obj(R: float = 1.0, r: float = 0.4, nu: int = 16, nv: int = 8) -> bytes:
    return obj_bytes(*shapes.torus(R=R, r=r, nu=nu, nv=nv))


def sphere_obj(subdivisions: int = 2, radius: float = 1.0) -> bytes:
    return obj_bytes(*shapes.sphere(subdivisions=subdivisions, radius=radius))


def moved(vertices: np.ndarray, faces: np.ndarray, seed: int, scale: float) -> bytes:
    """OBJ of a rotated, translated and scaled copy."""
    return obj_bytes(shapes.rigid_motion(vertices, seed=seed, scale=scale), faces)


def upload(client: Any, data: bytes, filename: str = "mesh.obj", **fields: Any) -> Any:
    """POST /v1/meshes with ``data`` as the multipart ``file``."""
    headers = fields.pop("headers", None)
    form = {k: str(v) for k, v in fields.items() if v is not None}
    return client.post("/v1/meshes", files={"file": (filename, data)}, data=form, headers=headers)


def assert_problem(response: Any, status: int, code: str) -> dict[str, Any]:
    """The response is ``application/problem+json`` with this status and code."""
    assert response.status_code == status, (response.status_code, response.text)
    assert response.headers["content-type"].startswith("application/problem+json")
    body = response.json()
    assert body["status"] == status
    assert body["code"] == code, body
    assert body["detail"]
    return body


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for(predicate: Any, timeout: float, interval: float = 0.2, what: str = "") -> Any:
    """Poll ``predicate()`` until it returns a truthy value; fail after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what or predicate}")
        time.sleep(interval)


class Server:
    """A ``phasedna serve`` subprocess on a free loopback port."""

    def __init__(self, db_url: str, workers: int, log_path: Path, env: dict[str, str]) -> None:
        self.port = free_port()
        self.base_url = f"http://127.0.0.1:{self.port}"
        self.log_path = log_path
        self._log = open(log_path, "ab")  # noqa: SIM115 - closed in stop()
        full_env = {**os.environ, **env}
        # the repository on the path, so that a test-only compute module (tests.service.faults)
        # imports in the server's processes as it does here
        full_env["PYTHONPATH"] = os.pathsep.join(
            p for p in (str(REPO), full_env.get("PYTHONPATH", "")) if p
        )
        script = Path(sys.executable).parent / "phasedna"  # the console script, if installed
        command = [str(script)] if script.exists() else [sys.executable, "-m", "service.cli"]
        self.process = subprocess.Popen(
            [
                *command,
                "serve",
                "--host",
                "127.0.0.1",
                "--port",
                str(self.port),
                "--db",
                db_url,
                "--workers",
                str(workers),
                "--log-level",
                "warning",
            ],
            cwd=REPO,
            env=full_env,
            stdout=self._log,
            stderr=subprocess.STDOUT,
        )

    def wait_ready(self, timeout: float = 60.0) -> None:
        def up() -> bool:
            if self.process.poll() is not None:
                raise AssertionError(f"server exited with {self.process.returncode}:\n{self.log()}")
            try:
                return httpx.get(self.base_url + "/healthz", timeout=2).status_code == 200
            except httpx.HTTPError:
                return False

        wait_for(up, timeout, what="the server to answer /healthz")

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 60.0) -> int:
        """Signal the server and wait; returns its exit status."""
        if self.process.poll() is None:
            self.process.send_signal(sig)
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(10)
                raise AssertionError(
                    f"server did not stop within {timeout:g} s after signal {sig}:\n{self.log()}"
                ) from None
        self._log.close()
        return int(self.process.returncode)

    def log(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")


@contextmanager
def running_server(
    db_url: str,
    tmp_path: Path,
    *,
    workers: int = 2,
    env: dict[str, str] | None = None,
    name: str = "server",
) -> Iterator[Server]:
    """Start a server, wait for /healthz, stop it with SIGTERM afterwards (status must be 0)."""
    server = Server(db_url, workers, tmp_path / f"{name}.log", env or {})
    try:
        server.wait_ready()
        yield server
    except BaseException:
        server.stop()
        raise
    status = server.stop()
    assert status == 0, f"server exited with {status} after SIGTERM:\n{server.log()}"


def wait_jobs_done(client: httpx.Client, job_ids: list[str], timeout: float) -> dict[str, Any]:
    """Poll GET /v1/jobs/{id} until every job is done or failed; returns the final records."""
    final: dict[str, Any] = {}

    def all_finished() -> bool:
        for job_id in job_ids:
            if job_id in final:
                continue
            body = client.get(f"/v1/jobs/{job_id}").json()
            if body["status"] in ("done", "failed"):
                final[job_id] = body
        return len(final) == len(job_ids)

    wait_for(all_finished, timeout, interval=0.5, what=f"{len(job_ids)} jobs")
    return final
