"""fishdreamer-client: complete fisheye frames on a FishDreamer server over HTTP or gRPC, sync or async.

    from fishdreamer_client import HttpClient, GrpcClient
    with GrpcClient("127.0.0.1:50051") as client:
        completion = client.complete("frame.png", include_confidence=True)
        completion.completed_image, completion.labels, completion.metrics.timings_ms.total

``connect("http://…")`` / ``connect("grpc://host:port")`` pick the transport from the address. Errors are
:class:`FishDreamerError` subclasses carrying the service's error code; full queues and warm-ups are retried.
"""

from __future__ import annotations

from typing import Any

from fishdreamer_client.base import AsyncClientBase, Frame
from fishdreamer_client.errors import (
    AuthenticationError,
    DeadlineExceededError,
    FishDreamerError,
    InvalidRequestError,
    NotFoundError,
    RequestCancelledError,
    ServerError,
    UnavailableError,
)
from fishdreamer_client.grpc_transport import AsyncGrpcClient
from fishdreamer_client.http_transport import AsyncHttpClient
from fishdreamer_client.options import CompleteOptions
from fishdreamer_client.results import (
    ClassInfo,
    Completion,
    FovCircle,
    FrameMetrics,
    Health,
    ModelInfo,
    SourceFractions,
    StreamResult,
    Timings,
)
from fishdreamer_client.retry import NO_RETRY, Retry
from fishdreamer_client.sync import GrpcClient, HttpClient

__all__ = [
    "NO_RETRY",
    "AsyncClientBase",
    "AsyncGrpcClient",
    "AsyncHttpClient",
    "AuthenticationError",
    "ClassInfo",
    "CompleteOptions",
    "Completion",
    "DeadlineExceededError",
    "FishDreamerError",
    "FovCircle",
    "Frame",
    "FrameMetrics",
    "GrpcClient",
    "Health",
    "HttpClient",
    "InvalidRequestError",
    "ModelInfo",
    "NotFoundError",
    "RequestCancelledError",
    "Retry",
    "ServerError",
    "SourceFractions",
    "StreamResult",
    "Timings",
    "UnavailableError",
    "connect",
    "connect_async",
]


def _split(target: str) -> tuple[str, str, dict[str, Any]]:
    scheme, sep, rest = target.partition("://")
    if not sep:
        return "grpc", target, {}
    if scheme in ("http", "https"):
        return "http", target, {}
    if scheme in ("grpc", "grpcs"):
        return "grpc", rest, {"tls": True} if scheme == "grpcs" else {}
    raise ValueError(f"{target!r}: use http(s)://HOST:PORT or grpc(s)://HOST:PORT")


def connect(target: str, **kw: Any) -> HttpClient | GrpcClient:
    """A blocking client for ``http(s)://host:port`` or ``grpc(s)://host:port`` (bare ``host:port``: gRPC)."""
    transport, address, extra = _split(target)
    return HttpClient(address, **kw) if transport == "http" else GrpcClient(address, **extra, **kw)


def connect_async(target: str, **kw: Any) -> AsyncHttpClient | AsyncGrpcClient:
    """The async twin of :func:`connect`."""
    transport, address, extra = _split(target)
    return AsyncHttpClient(address, **kw) if transport == "http" else AsyncGrpcClient(address, **extra, **kw)
