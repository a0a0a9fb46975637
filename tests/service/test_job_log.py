"""The server's log as an operator reads it (a real ``phasedna serve`` with one worker process,
real SQLite): every job ends with one line naming the mesh, the outcome, the duration and the
attempts, a failure too; start-up prints no library noise (alembic's INFO lines)."""

from __future__ import annotations

import re

import httpx

from tests.service.api_support import running_server, sphere_obj, wait_for, wait_jobs_done

END_LINE = re.compile(
    r"job (?P<job>[0-9a-f]{32}) end: mesh '(?P<name>[^']*)' \((?P<mesh>[0-9a-f]{32})\) "
    r"(?P<outcome>.+) after (?P<seconds>\d+\.\d) s, attempt (?P<attempt>\d+) of (?P<of>\d+)$"
)


def _end_lines(log: str) -> dict[str, re.Match[str]]:
    found = {}
    for line in log.splitlines():
        m = END_LINE.search(line)
        if m:
            found[m["job"]] = m
    return found


def test_job_end_lines_for_a_success_and_a_failure(tmp_path):
    good = sphere_obj(1)
    bad = sphere_obj(2)
    doomed = "doomed[fault:raise=the solver gave up here].obj"
    env = {"PHASEDNA_COMPUTE_MODULE": "tests.service.faults", "PHASEDNA_MAX_ATTEMPTS": "3"}
    db = f"sqlite:///{tmp_path / 'log.db'}"
    with (
        running_server(db, tmp_path, workers=1, env=env, name="log") as server,
        httpx.Client(base_url=server.base_url, timeout=30) as client,
    ):
        jobs = {}
        for name, data in (("ball.obj", good), (doomed, bad)):
            r = client.post("/v1/meshes", files={"file": (name, data)})
            assert r.status_code == 202, r.text
            jobs[name] = (r.json()["job_id"], r.json()["mesh"]["id"])
        final = wait_jobs_done(client, [j for j, _ in jobs.values()], timeout=300)
        assert final[jobs["ball.obj"][0]]["status"] == "done"
        assert final[jobs[doomed][0]]["status"] == "failed"
        lines = wait_for(
            lambda: (found := _end_lines(server.log())) and len(found) >= 2 and found,
            30,
            what="two job end lines in the log",
        )
        log = server.log()
    done = lines[jobs["ball.obj"][0]]
    assert (done["name"], done["mesh"], done["outcome"]) == (
        "ball.obj",
        jobs["ball.obj"][1],
        "done",
    )
    assert (done["attempt"], done["of"]) == ("1", "3")
    failed = lines[jobs[doomed][0]]
    assert (failed["name"], failed["mesh"]) == (doomed, jobs[doomed][1])
    assert failed["outcome"] == "failed (compute_failed: RuntimeError: the solver gave up here)"
    assert failed["attempt"] == "1"  # a recurring failure is final at once
    assert float(done["seconds"]) >= 0 and float(failed["seconds"]) >= 0
    # the failure is a warning, the success an info line
    assert " WARNING " in next(x for x in log.splitlines() if jobs[doomed][0] + " end" in x)
    assert " INFO " in next(x for x in log.splitlines() if jobs["ball.obj"][0] + " end" in x)
    # one end line per job, and start-up without alembic's INFO lines
    assert sum(1 for x in log.splitlines() if " end: mesh " in x) == 2
    assert "alembic" not in log, [x for x in log.splitlines() if "alembic" in x][:3]
    assert "worker" in log and "started" in log  # the worker's own start line is still there
