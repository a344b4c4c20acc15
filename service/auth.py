"""Bearer-token authentication of every ``/v1`` route, as a pure ASGI middleware.

It runs before routing, validation and any read of the body, so a request without the
token costs almost nothing and learns nothing (not even whether a path exists); with no
token configured it is a pass-through. The comparison is constant-time
(:func:`hmac.compare_digest`). ``/healthz``, ``/readyz``, the viewer and the API docs stay
open.
"""

from __future__ import annotations

import hmac

import orjson
from starlette._utils import get_route_path
from starlette.types import ASGIApp, Receive, Scope, Send

from service.responses import send_json

__all__ = ["SCHEME_NAME", "BearerTokenAuth", "has_token", "protected", "route_path"]

SCHEME_NAME = "HTTPBearer"
"""Name of the security scheme in the OpenAPI document."""

_UNAUTHORIZED = orjson.dumps({"detail": "missing or wrong bearer token"})
_CHALLENGE = ((b"www-authenticate", b"Bearer"),)


def protected(path: str) -> bool:
    """Whether ``path`` (relative to the app's root path) needs the token (``/v1`` routes)."""
    return path == "/v1" or path.startswith("/v1/")


def route_path(scope: Scope) -> str:
    """The request path as the router matches it: without the root path (``--root-path``
    behind a proxy), which uvicorn leaves in ``scope["path"]`` (Starlette's own rule, the
    one FastAPI's routing uses, so the check and the routing always see the same path)."""
    return get_route_path(scope)


def has_token(scope: Scope, expected: bytes | None) -> bool:
    """Whether the request carries ``Authorization: Bearer <expected>`` (constant-time
    comparison); always True when no token is configured (``expected`` None)."""
    if expected is None:
        return True
    given = b""
    for name, value in scope["headers"]:
        if name == b"authorization":
            scheme, _, credentials = value.partition(b" ")
            if scheme.lower() == b"bearer":
                given = credentials.strip()
            break
    return bool(given) and hmac.compare_digest(given, expected)


class BearerTokenAuth:
    """Answer 401 to ``/v1`` requests without ``Authorization: Bearer <token>``."""

    def __init__(self, app: ASGIApp, *, token: str | None) -> None:
        self.app = app
        self.expected = None if token is None else token.encode()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Check the header of protected HTTP requests, then pass them on."""
        if self.expected is None or scope["type"] != "http" or not protected(route_path(scope)):
            await self.app(scope, receive, send)
            return
        if has_token(scope, self.expected):
            await self.app(scope, receive, send)
            return
        await send_json(send, 401, _UNAUTHORIZED, extra_headers=_CHALLENGE)
