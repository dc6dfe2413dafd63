"""HEAD for every GET route: the GET answer's status and headers, without its body (RFC 9110 §9.3.2).

FastAPI routes declared with ``@app.get`` match GET only, so probes and caches that send HEAD got
405. This middleware routes a HEAD request as GET and drops the body, so every GET route (and the
static files) answers HEAD the same way, and a 405 still names what the route does accept.
"""

from __future__ import annotations

from starlette.types import ASGIApp, Message, Receive, Scope, Send


class HeadAsGetMiddleware:
    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] != "HEAD":
            await self.app(scope, receive, send)
            return
        as_get = {**scope, "method": "GET"}  # a copy: the server still knows the request was HEAD

        async def send_headers_only(message: Message) -> None:
            if message["type"] == "http.response.body":
                if message.get("more_body", False):
                    return
                message = {"type": "http.response.body", "body": b"", "more_body": False}
            await send(message)

        try:
            await self.app(as_get, receive, send_headers_only)
        finally:
            if "route" in as_get:  # the outer metrics middleware labels the answer by its route
                scope["route"] = as_get["route"]


def allowed_methods(allow: str) -> str:
    """A route's ``Allow`` header value with HEAD added wherever GET is allowed (this middleware serves it)."""
    methods = [m.strip() for m in allow.split(",") if m.strip()]
    if "GET" in methods and "HEAD" not in methods:
        methods.append("HEAD")
    return ", ".join(sorted(methods))
