"""Optional API-key authentication, off unless ``api_key`` is set, for both transports.

HTTP: ``X-API-Key: KEY`` or ``Authorization: Bearer KEY`` on every route except the probes (ours
and v2's), the API docs and the demo page's static files. gRPC: metadata ``authorization: Bearer KEY``
or ``x-api-key: KEY`` on every method of every service except health and reflection (load
balancers and tooling probe them). Keys are compared in constant time.

Decided: a key is presented once. Two ``X-API-Key`` (or two ``Authorization``) fields are refused
401, whatever they hold, rather than one of them silently winning (a proxy that adds its own header
would otherwise decide which key counts). Whitespace around a value is not part of it (RFC 9110
§5.5; h11 strips it from HTTP fields already), so ``KEY `` is ``KEY`` on both transports.
"""

from __future__ import annotations

import hmac
import json
from collections.abc import Awaitable, Callable, Iterable

import grpc
from starlette.types import ASGIApp, Receive, Scope, Send

from service.core.errors import ErrorCode
from service.grpc.limits import refusing_before_receiving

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


TWICE = "the API key was sent more than once; send one 'X-API-Key' or one 'Authorization' field"


def presented_once(fields: Iterable[tuple[str, str]]) -> tuple[str | None, bool]:
    """(the presented key, whether it was presented once) from header fields / metadata as (name, value)."""
    values: dict[str, list[str]] = {"authorization": [], "x-api-key": []}
    for name, value in fields:
        if name.lower() in values:
            values[name.lower()].append(value)
    once = all(len(found) <= 1 for found in values.values())
    authorization, api_key = (values[name][0] if values[name] else None for name in ("authorization", "x-api-key"))
    return presented_key(authorization, api_key), once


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
        presented, once = presented_once(handler_call_details.invocation_metadata or ())
        if once and key_matches(presented, self.api_key):
            return handler
        return _refusing(handler, refusal(presented, HOW_TO_AUTHENTICATE_GRPC) if once else TWICE)


def _refusing(handler: grpc.RpcMethodHandler, detail: str) -> grpc.RpcMethodHandler:
    """The same method, answering UNAUTHENTICATED before the request message is received."""
    return refusing_before_receiving(handler, grpc.StatusCode.UNAUTHENTICATED, detail)
