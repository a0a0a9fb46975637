"""HTTP routes of the phasedna API, one thin module per resource; shared pieces in ``deps``."""

from __future__ import annotations

from fastapi import APIRouter

from service.api import jobs, meshes, search, system

api_router = APIRouter()
api_router.include_router(system.router)
api_router.include_router(meshes.router)
api_router.include_router(jobs.router)
api_router.include_router(search.router)

__all__ = ["api_router"]
