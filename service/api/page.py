"""The web page for people at ``/`` and its static files under ``/static`` (shipped in the
package, no CDN: every script and style is here and pinned)."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

#: Folder of the page's files inside the installed package.
STATIC_DIR = Path(__file__).resolve().parents[1] / "static"

router = APIRouter(tags=["page"])


@router.get(
    "/",
    operation_id="getPage",
    summary="The web page: upload, browse, compare, see the eigenfunctions",
    response_class=FileResponse,
    responses={
        200: {
            "content": {"text/html": {"schema": {"type": "string"}}},
            "description": "The page (HTML).",
        }
    },
)
def get_page() -> FileResponse:
    """The single-page interface; it talks to this API with the same-origin ``/v1`` routes."""
    return FileResponse(
        STATIC_DIR / "index.html", media_type="text/html", headers={"Cache-Control": "no-cache"}
    )


def mount_static(app: FastAPI) -> None:
    """Serve :data:`STATIC_DIR` at ``/static`` (not part of the API contract)."""
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
