"""``phasedna serve --processes N``: several HTTP processes on one port (a real server)."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import httpx
import pytest

from service.cli import main
from tests.service.api_support import running_server, torus_obj, wait_for

pytestmark = pytest.mark.skipif(os.name != "posix", reason="POSIX signals")


def _answers(base_url: str) -> dict[str, object]:
    """/healthz over a new connection (so that any of the processes may take it)."""
    response = httpx.get(base_url + "/healthz", timeout=10, headers={"connection": "close"})
    assert response.status_code == 200, response.text
    return dict(response.json())


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def test_processes_share_the_port_and_a_killed_one_is_replaced(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'p.db'}"
    with running_server(url, tmp_path, workers=1, env={"PHASEDNA_HTTP_PROCESSES": "2"}) as server:
        seen: set[int] = set()

        def both_answer() -> bool:
            body = _answers(server.base_url)
            seen.add(int(body["process"]))  # type: ignore[call-overload]
            return len(seen) == 2 and body["workers_alive"] == body["workers_expected"] == 1

        wait_for(both_answer, 30, interval=0.05, what="two HTTP processes and the worker")
        assert server.process.pid not in seen  # the parent only supervises

        # one database behind both: a mesh uploaded through one is computed and read by any
        with httpx.Client(base_url=server.base_url, timeout=30) as client:
            up = client.post("/v1/meshes", files={"file": ("t.obj", torus_obj())})
            assert up.status_code == 202, up.text
            mesh_id = up.json()["mesh"]["id"]
        wait_for(
            lambda: (
                httpx.get(
                    f"{server.base_url}/v1/meshes/{mesh_id}", headers={"connection": "close"}
                ).json()["status"]
                == "done"
            ),
            120,
            what="the mesh to be computed",
        )
        for _ in range(10):
            got = httpx.get(
                f"{server.base_url}/v1/meshes/{mesh_id}", headers={"connection": "close"}
            )
            assert got.status_code == 200 and got.json()["status"] == "done"

        victim, other = sorted(seen)
        os.kill(victim, signal.SIGKILL)
        wait_for(lambda: _gone(victim), 10, what="the killed process to go")
        answered = {int(_answers(server.base_url)["process"]) for _ in range(5)}  # type: ignore[call-overload]
        assert victim not in answered  # the survivor (or a replacement) takes every connection

        def replaced() -> set[int]:
            pid = int(_answers(server.base_url)["process"])  # type: ignore[call-overload]
            return {pid} - {victim, other}

        (new,) = wait_for(replaced, 60, interval=0.05, what="a replacement process")
        # Ctrl-C in a terminal reaches the whole process group: the parent stops everything,
        # the children do not end on their own (and are not restarted), the status is 0
        for pid in (server.process.pid, other, new):
            os.kill(pid, signal.SIGINT)
        assert server.process.wait(60) == 0, server.log()
        assert server.log().count("restarting") == 1  # only the killed one
    for pid in (other, new):
        assert wait_for(lambda p=pid: _gone(p), 10, what=f"process {pid} to stop")


def test_a_process_count_out_of_range_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    start = time.monotonic()
    assert main(["serve", "--processes", "0", "--db", f"sqlite:///{tmp_path / 'x.db'}"]) == 2
    assert "PHASEDNA_HTTP_PROCESSES=0 is outside 1 .." in capsys.readouterr().err
    assert time.monotonic() - start < 30


def test_the_shared_socket_says_it_is_tcp() -> None:
    # asyncio turns on TCP_NODELAY only for sockets whose proto is IPPROTO_TCP; on one created
    # with proto 0 every small response waited for the client's delayed ACK (~40 ms a request)
    import socket

    from service.api.processes import bind_socket

    sock = bind_socket("127.0.0.1", 0)
    try:
        assert sock.proto == socket.IPPROTO_TCP and sock.get_inheritable()
        with socket.create_connection(sock.getsockname(), timeout=5):
            conn, _ = sock.accept()
            with conn:
                assert conn.proto == socket.IPPROTO_TCP
    finally:
        sock.close()
