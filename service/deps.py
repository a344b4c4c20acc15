"""Dependencies of the routes, as ``Annotated`` aliases."""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from service.catalog import RobotCatalog
from service.settings import Settings

__all__ = [
    "BodyDep",
    "CatalogDep",
    "SettingsDep",
    "get_catalog",
    "get_settings",
    "read_body",
    "require_token",
]

_bearer = HTTPBearer(auto_error=False, description="MROBOT_API_TOKEN, when it is set")


async def get_settings(request: Request) -> Settings:
    """The app's settings."""
    settings: Settings = request.app.state.settings
    return settings


async def get_catalog(request: Request) -> RobotCatalog:
    """The app's preset catalog."""
    catalog: RobotCatalog = request.app.state.catalog
    return catalog


SettingsDep = Annotated[Settings, Depends(get_settings)]
CatalogDep = Annotated[RobotCatalog, Depends(get_catalog)]


async def require_token(
    settings: SettingsDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """401 unless the bearer token equals MROBOT_API_TOKEN (constant-time); open if unset."""
    if settings.api_token is None:
        return
    expected = settings.api_token.get_secret_value().encode()
    given = credentials.credentials.encode() if credentials is not None else b""
    if credentials is None or not hmac.compare_digest(given, expected):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "missing or wrong bearer token",
            headers={"WWW-Authenticate": "Bearer"},
        )


async def read_body(request: Request) -> bytes:
    """The raw request body (the size limit is enforced while it streams); decoding and
    validation happen in the worker thread of the route, off the event loop."""
    return await request.body()


BodyDep = Annotated[bytes, Depends(read_body)]
