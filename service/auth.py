"""Optional API-key authentication, off unless ``api_key`` is set, for both transports.

HTTP: ``X-API-Key: KEY`` or ``Authorization: Bearer KEY`` on every route except the probes (ours
and v2's), the API docs and the demo page's static files. gRPC: metadata ``authorization: Bearer KEY``
or ``x-api-key: KEY`` on every method of every service except health and reflection (load
balancers and tooling probe them). Keys are compared in constant time.
"""

from __future__ import annotations

import hmac
import json
from collections.abc import Awaitable, Callable, Iterable
from typing import Any

import grpc
from starlette.types import ASGIApp, Receive, Scope, Send

from service.errors import ErrorCode

# Routes a probe, a browser or a schema tool needs without a key; everything else is protected.
OPEN_HTTP_PATHS = frozenset(
    {"/healthz", "/readyz", "/v2/health/live", "/v2/health/ready", "/docs", "/docs/oauth2-redirect", "/redoc"}
    | {"/openapi.json", "/", "/samples"}
)
OPEN_HTTP_PREFIXES = ("/static/",)
HOW_TO_AUTHENTICATE = "send the key as 'X-API-Key: KEY' or 'Authorization: Bearer KEY'"
HOW_TO_AUTHENTICATE_GRPC = "send the key as metadata 'authorization: Bearer KEY' or 'x-api-key: KEY'"


def presented_key(authorization: str | None, api_key_header: str | None) -> str | None:
    """The key a caller presented in either header form, or None."""
    if api_key_header:
        return api_key_header.strip()
    if authorization:
        scheme, _, token = authorization.strip().partition(" ")
        if scheme.lower() == "bearer" and token.strip():
            return token.strip()
    return None


def key_matches(presented: str | None, api_key: str) -> bool:
    return presented is not None and hmac.compare_digest(presented.encode(), api_key.encode())


def refusal(presented: str | None, how: str) -> str:
    if presented is None:
        return f"this server requires an API key; {how}"
    return f"the API key is not valid; {how}"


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
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        presented = presented_key(headers.get("authorization"), headers.get("x-api-key"))
        if key_matches(presented, self.api_key):
            await self.app(scope, receive, send)
            return
        body = json.dumps(
            {"error": ErrorCode.UNAUTHENTICATED.value, "detail": refusal(presented, HOW_TO_AUTHENTICATE)}
        ).encode()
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


class GrpcApiKeyInterceptor(grpc.aio.ServerInterceptor):
    """UNAUTHENTICATED for every method outside ``open_prefixes`` without the right metadata key."""

    def __init__(self, api_key: str, open_prefixes: Iterable[str]) -> None:
        self.api_key = api_key
        self.open_prefixes = tuple(open_prefixes)

    async def intercept_service(
        self,
        continuation: Callable[[grpc.HandlerCallDetails], Awaitable[grpc.RpcMethodHandler]],
        handler_call_details: grpc.HandlerCallDetails,
    ) -> grpc.RpcMethodHandler:
        handler = await continuation(handler_call_details)
        if handler is None or handler_call_details.method.startswith(self.open_prefixes):
            return handler
        metadata = {key.lower(): value for key, value in (handler_call_details.invocation_metadata or ())}
        presented = presented_key(metadata.get("authorization"), metadata.get("x-api-key"))
        if key_matches(presented, self.api_key):
            return handler
        return _refusing(handler, refusal(presented, HOW_TO_AUTHENTICATE_GRPC))


def _refusing(handler: grpc.RpcMethodHandler, detail: str) -> grpc.RpcMethodHandler:
    """The same method shape, answering UNAUTHENTICATED without running the servicer."""

    async def abort(_: Any, context: grpc.aio.ServicerContext) -> None:
        await context.abort(grpc.StatusCode.UNAUTHENTICATED, detail)

    async def abort_stream(_: Any, context: grpc.aio.ServicerContext) -> Any:
        await context.abort(grpc.StatusCode.UNAUTHENTICATED, detail)
        yield  # unreachable: makes this an async generator, as streaming responses require

    if handler.response_streaming:
        field = "stream_stream" if handler.request_streaming else "unary_stream"
        return handler._replace(**{field: abort_stream})
    field = "stream_unary" if handler.request_streaming else "unary_unary"
    return handler._replace(**{field: abort})
