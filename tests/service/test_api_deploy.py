"""docker/: what can be checked without a Docker daemon — the image installs the package the way
the Makefile does, runs as a non-root user, checks a health route that exists, and the compose file
builds that image with the database in a named volume at /data."""

from __future__ import annotations

import re
import shlex

import pytest
import yaml

from service.openapi_export import build_spec
from service.settings import Settings
from tests.service.api_support import REPO

DOCKER = REPO / "docker"


@pytest.fixture(scope="module")
def dockerfile() -> list[tuple[str, str]]:
    """(instruction, arguments) pairs, with line continuations joined."""
    text = (DOCKER / "Dockerfile").read_text(encoding="utf-8")
    text = re.sub(r"\\\n", " ", text)
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), rest.strip()))
    return out


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load((DOCKER / "compose.yaml").read_text(encoding="utf-8"))


def _pip_install_args(command: str) -> list[str]:
    words = shlex.split(command)
    i = next(i for i in range(len(words) - 1) if words[i : i + 2] == ["pip", "install"])
    return words[i + 2 :]


def _makefile_install() -> str:
    """The recipe line of the Makefile's non-development install target."""
    lines = (REPO / "Makefile").read_text(encoding="utf-8").splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("$(VENV)/.installed:"))
    for line in lines[start + 1 :]:
        if not line.startswith("\t"):
            break
        if "pip install" in line:
            return line.strip()
    raise AssertionError("the Makefile's $(VENV)/.installed target has no pip install line")


def _expand_extras(command: str, extras: str) -> str:
    """The RUN line's words as /bin/sh expands them with the build argument EXTRAS=``extras``."""
    import subprocess

    words = shlex.split(command)
    script = " ".join('"' + w + '"' for w in words)
    out = subprocess.run(
        ["sh", "-c", f"printf '%s\\n' {script}"],
        env={"EXTRAS": extras},
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    return shlex.join(out.splitlines())


def test_image_installs_the_package_like_the_makefile(dockerfile):
    runs = [args for word, args in dockerfile if word == "RUN" and "pip install" in args]
    assert len(runs) == 1
    args = dict(a.partition("=")[::2] for w, a in dockerfile if w == "ARG")
    assert args["EXTRAS"] == '""'  # no extras unless asked for
    docker_args = _pip_install_args(_expand_extras(runs[0], ""))
    make_args = [a for a in _pip_install_args(_makefile_install()) if a not in ("-e", "--editable")]
    # the same target and options; the image installs it non-editable (no checkout to edit)
    assert docker_args == make_args
    assert "." in docker_args and not any("[" in a for a in docker_args)  # no extras
    assert runs[0].startswith("python -m pip install")
    # the PostgreSQL image adds the postgres extra, which pyproject.toml declares
    assert _pip_install_args(_expand_extras(runs[0], "postgres"))[-1] == ".[postgres]"
    import tomllib

    extras = tomllib.loads((REPO / "pyproject.toml").read_text())["project"][
        "optional-dependencies"
    ]
    assert any(d.startswith("psycopg") for d in extras["postgres"])


def test_image_base_user_and_command(dockerfile):
    words = dict(dockerfile)
    assert words["FROM"] == "python:3.11-slim"
    users = [args for word, args in dockerfile if word == "USER"]
    assert users and users[-1] not in ("root", "0")
    assert [w for w, _ in dockerfile].index("USER") > [w for w, _ in dockerfile].index("RUN")
    assert words["CMD"] == '["phasedna", "serve"]'
    env = " ".join(args for word, args in dockerfile if word == "ENV")
    assert "PHASEDNA_DATABASE_URL=sqlite:////data/phasedna.db" in env
    assert "PHASEDNA_HOST=0.0.0.0" in env


def test_image_copies_what_the_install_needs(dockerfile):
    names = {src for word, args in dockerfile if word == "COPY" for src in args.split()[:-1]}
    for needed in ("pyproject.toml", "README.md", "solver", "service"):
        assert any(needed in c for c in names), needed
        assert (REPO / needed).exists()
    ignore = (DOCKER / "Dockerfile.dockerignore").read_text(encoding="utf-8").splitlines()
    for needed in ("!pyproject.toml", "!README.md", "!solver/**", "!service/**"):
        assert needed in ignore


def test_healthcheck_hits_a_route_of_the_app(dockerfile):
    checks = [args for word, args in dockerfile if word == "HEALTHCHECK"]
    assert len(checks) == 1
    command = checks[0].split("CMD", 1)[1]
    assert "python -c" in command and "urllib.request" in command
    path = re.search(r"/[a-z/]+", command.split("127.0.0.1:%s", 1)[1]).group(0)
    assert path == "/healthz"
    assert "get" in build_spec()["paths"][path]


def test_compose_builds_the_image_with_a_named_volume(compose):
    service = compose["services"]["phasedna"]
    assert "profiles" not in service  # the default `up` runs it
    build = service["build"]
    assert (DOCKER / build["context"] / build["dockerfile"]).resolve() == DOCKER / "Dockerfile"
    volume, _, target = service["volumes"][0].partition(":")
    assert target == "/data" and volume in compose["volumes"]
    env = service["environment"]
    assert env["PHASEDNA_DATABASE_URL"] == "sqlite:////data/phasedna.db"
    # the compose environment is a valid configuration
    s = Settings(**{k.removeprefix("PHASEDNA_").lower(): v for k, v in env.items()})
    assert (s.database_url, s.host, s.port, s.workers) == (
        "sqlite:////data/phasedna.db",
        "0.0.0.0",
        8000,
        2,
    )
    port = service["ports"][0].rsplit(":", 1)[1]
    assert int(port) == s.port


def test_compose_postgres_profile_runs_phasedna_on_the_official_image(compose):
    services = compose["services"]
    db, app = services["postgres"], services["phasedna-pg"]
    assert db["profiles"] == app["profiles"] == ["postgres"]
    assert db["image"].split(":")[0] == "postgres"  # the official image
    assert db["volumes"][0].partition(":")[0] in compose["volumes"]
    assert app["build"]["args"]["EXTRAS"] == "postgres"
    assert app["depends_on"]["postgres"]["condition"] == "service_healthy"
    env = app["environment"]
    s = Settings(**{k.removeprefix("PHASEDNA_").lower(): v for k, v in env.items()})
    from sqlalchemy.engine import make_url

    url = make_url(s.database_url)
    assert (url.drivername, url.host, url.port) == ("postgresql+psycopg", "postgres", 5432)
    assert (url.username, url.password, url.database) == (
        db["environment"]["POSTGRES_USER"],
        db["environment"]["POSTGRES_PASSWORD"],
        db["environment"]["POSTGRES_DB"],
    )
    assert app["ports"][0].rsplit(":", 1)[1] == str(s.port)
