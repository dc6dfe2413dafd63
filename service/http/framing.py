"""A request whose body length is said twice, by ``Transfer-Encoding`` and ``Content-Length``, is refused.

RFC 9112 §6.1: such a request's body boundary is ambiguous (what a proxy in front may read differently: the
shape of request smuggling); a server may refuse it and must close the connection after answering. h11 reads
it as chunked and uvicorn keeps the connection alive, so it is answered here, 400 with ``Connection: close``.
"""

from __future__ import annotations

import json

from starlette.types import ASGIApp, Receive, Scope, Send

DETAIL = "the request has both Transfer-Encoding and Content-Length; send one (RFC 9112 §6.1)"


class AmbiguousFramingMiddleware:
    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http":
            names = {name.lower() for name, _ in scope["headers"]}
            if b"transfer-encoding" in names and b"content-length" in names:
                body = json.dumps({"error": "bad_request", "detail": DETAIL}).encode()
                headers = [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode()),
                    (b"connection", b"close"),
                ]
                await send({"type": "http.response.start", "status": 400, "headers": headers})
                await send({"type": "http.response.body", "body": body})
                return
        await self.app(scope, receive, send)
