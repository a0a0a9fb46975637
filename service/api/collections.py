"""Routes of collections: ``GET /v1/collections`` (which collections hold meshes, and how many)
and ``GET /v1/collections/{name}/calibration`` (the calibrated metric of a collection)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path

from service.api.deps import StorageDep
from service.api.errors import ApiError
from service.api.responses import problems
from service.api.schemas import (
    COLLECTION_PATTERN,
    BlockScaleOut,
    CalibrationOut,
    CalibrationsOut,
    CollectionListOut,
    CollectionOut,
)
from service.limits import COLLECTION_RULE, is_valid_collection
from service.store.calibrated_metric import FREEZE_MESHES, MIN_MESHES

router = APIRouter(prefix="/v1/collections", tags=["collections"])


@router.get(
    "",
    operation_id="listCollections",
    summary="List the collections that hold meshes, with their counts",
    response_model=CollectionListOut,
)
def list_collections(storage: StorageDep) -> CollectionListOut:
    """Every collection with at least one mesh, by name, read from the collection counters."""
    found = storage.collections()
    return CollectionListOut(
        collections=[CollectionOut(name=name, n_meshes=n) for name, n in found],
        total=sum(n for _, n in found),
    )


@router.get(
    "/{name}/calibration",
    operation_id="getCalibration",
    summary="The calibrated metric of a collection",
    response_model=CalibrationsOut,
    responses=problems(422),
)
def get_calibration(
    name: Annotated[
        str, Path(pattern=COLLECTION_PATTERN, description=f"Collection name ({COLLECTION_RULE}).")
    ],
    storage: StorageDep,
) -> CalibrationsOut:
    """Per calibrated descriptor kind: the scale of each block (each block divided by its mean
    pairwise distance over the collection, floored), its version and whether it is frozen. A
    collection without a stored calibration (too few meshes, or none yet) shows the default:
    scale 1 everywhere, version 0."""
    if not is_valid_collection(name):
        raise ApiError(
            422, "invalid_request", f"collection name {name!r} is invalid: {COLLECTION_RULE}"
        )
    return CalibrationsOut(
        collection=name,
        min_meshes=MIN_MESHES,
        freeze_meshes=FREEZE_MESHES,
        calibrations=[
            CalibrationOut(
                collection=c.collection,
                kind=c.kind,  # type: ignore[arg-type]
                config_hash=c.config_hash,
                version=c.version,
                n_meshes=c.n_meshes,
                frozen=c.frozen,
                method=c.method,
                blocks=[BlockScaleOut(**b.to_json()) for b in c.blocks],
            )
            for c in storage.calibrations(name)
        ],
    )
