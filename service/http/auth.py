"""The API key over HTTP: a middleware that answers 401 before the body is read (the rules: service/core/auth.py)."""

from __future__ import annotations

import json

from starlette.types import ASGIApp, Receive, Scope, Send

from service.core.auth import (
    HOW_TO_AUTHENTICATE,
    OPEN_HTTP_PATHS,
    OPEN_HTTP_PREFIXES,
    TWICE,
    key_matches,
    presented_once,
    refusal,
)
from service.core.errors import ErrorCode


class HttpApiKeyMiddleware:
    """401 for any protected route without the right key (before the body is read)."""

    def __init__(self, app: ASGIApp, api_key: str) -> None:
        self.app = app
        self.api_key = api_key

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        path = scope.get("path", "")
        if scope["type"] != "http" or path in OPEN_HTTP_PATHS or path.startswith(OPEN_HTTP_PREFIXES):
            await self.app(scope, receive, send)
            return
        fields = ((k.decode("latin-1"), v.decode("latin-1")) for k, v in scope.get("headers", []))
        presented, once = presented_once(fields)
        if once and key_matches(presented, self.api_key):
            await self.app(scope, receive, send)
            return
        detail = refusal(presented, HOW_TO_AUTHENTICATE) if once else TWICE
        body = json.dumps({"error": ErrorCode.UNAUTHENTICATED.value, "detail": detail}).encode()
        await send(
            {
                "type": "http.response.start",
                "status": 401,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode()),
                    (b"www-authenticate", b'Bearer realm="fishdreamer"'),
                ],
            }
        )
        await send({"type": "http.response.body", "body": body})
