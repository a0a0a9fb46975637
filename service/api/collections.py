"""Route ``GET /v1/collections``: which collections hold meshes, and how many."""

from __future__ import annotations

from fastapi import APIRouter

from service.api.deps import StorageDep
from service.api.schemas import CollectionListOut, CollectionOut

router = APIRouter(prefix="/v1/collections", tags=["meshes"])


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
