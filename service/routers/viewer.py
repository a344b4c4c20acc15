"""The browser viewer: ``/viewer`` (the page) and its built assets; ``/`` redirects there.

The assets are built from ``viewer/`` by ``npm run build`` into ``service/static/viewer``
and ship with the package, so the page needs nothing but the service. They need no token:
the page asks for one and sends it with its ``/v1`` requests.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, HTTPException, status
from fastapi import Path as PathParam
from starlette.responses import FileResponse, RedirectResponse, Response

__all__ = ["VIEWER_DIR", "router"]

VIEWER_DIR = Path(__file__).resolve().parents[1] / "static" / "viewer"
"""Where ``npm run build`` puts the viewer (``index.html`` and ``assets/``)."""

_IMMUTABLE = "public, max-age=31536000, immutable"
_NOT_BUILT = (
    "the viewer's assets are not built: run 'cd viewer && npm ci && npm run build' "
    "(they are written to service/static/viewer)"
)

router = APIRouter(tags=["viewer"], include_in_schema=False)


@router.get("/")
def root() -> RedirectResponse:
    """Redirect to the viewer."""
    return RedirectResponse("/viewer", status_code=status.HTTP_307_TEMPORARY_REDIRECT)


@router.get("/viewer")
@router.get("/viewer/")
def viewer_page() -> Response:
    """The viewer page."""
    index = VIEWER_DIR / "index.html"
    if not index.is_file():
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, _NOT_BUILT)
    return FileResponse(index, media_type="text/html", headers={"Cache-Control": "no-cache"})


@router.get("/viewer/assets/{name}")
def viewer_asset(
    name: Annotated[str, PathParam(pattern=r"^[A-Za-z0-9_.-]+$", max_length=200)],
) -> FileResponse:
    """A built asset; the names carry a content hash, so they are cached for good."""
    assets = VIEWER_DIR / "assets"
    path = assets / name
    if name.startswith(".") or not path.is_file() or path.resolve().parent != assets.resolve():
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no viewer asset '{name}'")
    return FileResponse(path, headers={"Cache-Control": _IMMUTABLE})
