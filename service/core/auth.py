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
from collections.abc import Iterable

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
