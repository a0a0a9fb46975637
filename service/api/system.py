"""Routes ``GET /healthz`` and ``GET /v1/config``."""

from __future__ import annotations

import json
import os

from fastapi import APIRouter, Request

from service.api.deps import SettingsDep, config_kinds, get_storage
from service.api.errors import ApiError
from service.api.responses import problems
from service.api.schemas import DEFAULT_KIND, ConfigOut, HealthOut
from service.settings import load_config
from service.version import package_version

router = APIRouter(tags=["system"])


@router.get(
    "/healthz",
    operation_id="healthz",
    summary="Can the service accept uploads: database reads and writes, workers, queue",
    response_model=HealthOut,
    responses=problems(503),
)
def healthz(request: Request) -> HealthOut:
    """200 when the database answers a read and takes a write (``status`` ``"degraded"`` when
    fewer workers than configured are alive); 503 ``unavailable`` when uploads cannot be stored."""
    from service.api.health import describe_failure, probe_engine, report

    state = request.app.state
    try:
        storage = get_storage(request)
    except Exception as exc:  # noqa: BLE001 - any database failure means unhealthy
        raise ApiError(
            503,
            "unavailable",
            f"the database does not answer ({describe_failure(exc)}); check "
            "PHASEDNA_DATABASE_URL and the disk",
        ) from exc
    engine = getattr(state, "health_engine", None)
    if engine is None:
        engine = state.health_engine = probe_engine(state.settings.database_url)
    pool = getattr(state, "worker_pool", None)
    expected = int(getattr(pool, "n", 0)) if pool is not None else 0
    found = report(storage, engine, expected, pool)
    if not found.accepts_uploads:
        what = "answer" if not found.database_readable else "take writes"
        raise ApiError(
            503,
            "unavailable",
            f"the database does not {what} ({found.problem}); uploads cannot be "
            "stored; check PHASEDNA_DATABASE_URL, the file's permissions and the disk",
        )
    degraded = found.workers_alive is not None and found.workers_alive < expected
    return HealthOut(
        status="degraded" if degraded else "ok",
        version=package_version(),
        database_writable=True,
        workers_expected=expected,
        workers_alive=found.workers_alive,
        queued=found.queued or 0,
        running=found.running or 0,
        process=os.getpid(),
    )


@router.get(
    "/v1/config",
    operation_id="getConfig",
    summary="The descriptor configuration in use",
    response_model=ConfigOut,
)
def get_config(settings: SettingsDep) -> ConfigOut:
    """Descriptor config (JSON), its version and hash, and the descriptor kinds it produces."""
    config = load_config(settings)
    return ConfigOut(
        version=str(config.version),
        config_hash=str(config.config_hash),
        config=json.loads(config.to_json()),
        kinds=config_kinds(config),
        default_kind=DEFAULT_KIND,
    )
