"""A bare ASGI app for ``bench/http.py``: it reads the request body and answers the bytes of
the file ``$MROBOT_BENCH_BARE_BODY`` as JSON, with no work in between, so that the round
trip of a large request through it is the wire's share (uvicorn, the loopback, the client)."""

from __future__ import annotations

import os
from typing import Any

_BODY = open(os.environ["MROBOT_BENCH_BARE_BODY"], "rb").read()  # noqa: SIM115
_HEADERS = [(b"content-type", b"application/json"), (b"content-length", b"%d" % len(_BODY))]


async def app(scope: dict[str, Any], receive: Any, send: Any) -> None:
    """Read the whole request, answer the prepared bytes."""
    if scope["type"] != "http":
        return
    more = True
    while more:
        message = await receive()
        more = message.get("more_body", False)
    await send({"type": "http.response.start", "status": 200, "headers": _HEADERS})
    await send({"type": "http.response.body", "body": _BODY})
