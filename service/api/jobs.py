"""Route ``GET /v1/jobs/{job_id}``: state of a descriptor computation."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path

from service.api.deps import StorageDep, is_valid_id, job_out
from service.api.errors import ApiError
from service.api.responses import problems
from service.api.schemas import JobOut

router = APIRouter(prefix="/v1/jobs", tags=["jobs"])


@router.get(
    "/{job_id}",
    operation_id="getJob",
    summary="State of a descriptor job",
    response_model=JobOut,
    responses=problems(404),
)
def get_job(
    job_id: Annotated[str, Path(description="Job id (32 hex digits); anything else is 404.")],
    storage: StorageDep,
) -> JobOut:
    """queued | running | done | failed, with the error code and message when failed."""
    record = storage.get_job(job_id) if is_valid_id(job_id) else None
    if record is None:
        raise ApiError(
            404,
            "not_found",
            f"no job with id {job_id!r}; the upload answer names the job of each mesh",
        )
    return job_out(record)
