"""Routes ``GET /healthz`` and ``GET /v1/config``."""

from __future__ import annotations

import json

from fastapi import APIRouter, Request

from service.api.deps import SettingsDep, config_kinds, get_storage
from service.api.responses import problems
from service.errors import ApiError
from service.schemas import ConfigOut, HealthOut

router = APIRouter(tags=["system"])


def package_version() -> str:
    """Installed version of the phasedna distribution ("0+unknown" from a bare checkout)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("phasedna")
    except PackageNotFoundError:
        return "0+unknown"


@router.get(
    "/healthz",
    operation_id="healthz",
    summary="Liveness and database reachability",
    response_model=HealthOut,
    responses=problems(503),
)
def healthz(request: Request) -> HealthOut:
    """``{"status": "ok"}`` when the database opens and answers a trivial query; 503 otherwise."""
    try:
        get_storage(request).list_meshes(offset=0, limit=1)
    except Exception as exc:  # noqa: BLE001 - any database failure means unhealthy
        raise ApiError(503, "unavailable",
                       f"the database does not answer ({type(exc).__name__}); check "
                       "PHASEDNA_DATABASE_URL and the disk") from exc
    return HealthOut(status="ok", version=package_version())


@router.get(
    "/v1/config",
    operation_id="getConfig",
    summary="The descriptor configuration in use",
    response_model=ConfigOut,
)
def get_config(settings: SettingsDep) -> ConfigOut:
    """Descriptor config (JSON), its version and hash, and the descriptor kinds it produces."""
    from service.compute import load_config

    config = load_config(settings.descriptor_config)
    return ConfigOut(version=str(config.version), config_hash=str(config.config_hash),
                     config=json.loads(config.to_json()), kinds=config_kinds(config))
