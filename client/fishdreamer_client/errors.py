"""The service's errors as exceptions: each carries the service's error code, its message and a retry hint.

The service answers a failure with a stable code (``queue_full``, ``invalid_image``, …): over HTTP in the
JSON body's ``error`` field, over gRPC in the ``fishdreamer-error`` trailing metadata (or a stream's
``FrameError.error``). The class says what a caller can do about it; ``code`` says exactly what happened.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any


class FishDreamerError(Exception):
    """A request the service (or the way to it) did not complete."""

    def __init__(
        self,
        code: str,
        message: str,
        status: int | str | None = None,
        retry_after_s: float | None = None,
        request_id: str | None = None,
    ) -> None:
        super().__init__(f"{code}: {message}")
        self.code = code  # the service's error code, e.g. "queue_full"; a client-side one for transport failures
        self.message = message
        self.status = status  # the HTTP status (int) or the gRPC status name (str)
        self.retry_after_s = retry_after_s
        self.request_id = request_id

    @property
    def retryable(self) -> bool:
        """Whether the same request may succeed later (the server was full, warming up or unreachable)."""
        return self.code in RETRYABLE_CODES


class InvalidRequestError(FishDreamerError):
    """The request cannot succeed as sent: fix the image, the FoV circle or a parameter."""


class AuthenticationError(FishDreamerError):
    """No API key, or the wrong one: pass ``api_key=``."""


class NotFoundError(FishDreamerError):
    """An unknown route, model or camera id."""


class UnavailableError(FishDreamerError):
    """The server is full, warming up, draining or unreachable: retried with back-off, then raised."""


class DeadlineExceededError(FishDreamerError):
    """The answer (or the request body) did not arrive in time."""


class RequestCancelledError(FishDreamerError):
    """The server saw the caller go away before the answer was ready."""


class ServerError(FishDreamerError):
    """The server's own fault (its log has the request id)."""


# Every code the service emits (service/core/errors.py's ErrorCode; a test checks the two agree).
SERVICE_ERRORS: dict[str, type[FishDreamerError]] = {
    "invalid_image": InvalidRequestError,
    "image_too_large": InvalidRequestError,
    "invalid_fov_circle": InvalidRequestError,
    "fov_not_found": InvalidRequestError,
    "invalid_request": InvalidRequestError,
    "bad_request": InvalidRequestError,
    "empty_body": InvalidRequestError,
    "missing_image": InvalidRequestError,
    "body_too_large": InvalidRequestError,
    "body_timeout": DeadlineExceededError,
    "unsupported_media_type": InvalidRequestError,
    "not_found": NotFoundError,
    "unauthenticated": AuthenticationError,
    "queue_full": UnavailableError,
    "not_ready": UnavailableError,
    "deadline_exceeded": DeadlineExceededError,
    "client_disconnected": RequestCancelledError,
    "inference_failed": ServerError,
    "internal": ServerError,
}
# Codes the client itself reports when no service answer names one.
UNREACHABLE = "unreachable"  # no connection (refused, DNS, TLS handshake) or gRPC UNAVAILABLE
MESSAGE_TOO_LARGE = "message_too_large"  # grpcio's own receive/send limit
RETRYABLE_CODES = frozenset({"queue_full", "not_ready", UNREACHABLE})

# A gRPC status without the service's code (grpcio's own, a proxy's): the closest class.
_GRPC_FALLBACK: dict[str, tuple[str, type[FishDreamerError]]] = {
    "UNAVAILABLE": (UNREACHABLE, UnavailableError),
    "DEADLINE_EXCEEDED": ("deadline_exceeded", DeadlineExceededError),
    "UNAUTHENTICATED": ("unauthenticated", AuthenticationError),
    "INVALID_ARGUMENT": ("invalid_request", InvalidRequestError),
    "NOT_FOUND": ("not_found", NotFoundError),
    "CANCELLED": ("cancelled", RequestCancelledError),
    "INTERNAL": ("internal", ServerError),
    "UNKNOWN": ("internal", ServerError),
}
_HTTP_FALLBACK: dict[int, type[FishDreamerError]] = {401: AuthenticationError, 404: NotFoundError}


def service_error(
    code: str,
    message: str,
    status: int | str | None = None,
    retry_after_s: float | None = None,
    request_id: str | None = None,
) -> FishDreamerError:
    """The exception for one of the service's error codes (an unknown code gets the base class)."""
    cls = SERVICE_ERRORS.get(code, FishDreamerError)
    return cls(code, message, status, retry_after_s, request_id)


def error_from_http(status: int, headers: Mapping[str, str], body: Any) -> FishDreamerError:
    """An HTTP error answer: ``{"error": code, "detail": message}`` and a ``Retry-After`` header on 429/503."""
    retry_after = _seconds(headers.get("retry-after"))
    request_id = headers.get("x-request-id")
    if isinstance(body, Mapping) and isinstance(body.get("error"), str):
        detail = body.get("detail")
        message = detail if isinstance(detail, str) else str(detail)
        return service_error(body["error"], message, status, retry_after, body.get("request_id") or request_id)
    if isinstance(body, Mapping) and "error" in body:  # the v2 routes' {"error": message}
        return _by_http_status(status, str(body["error"]), retry_after, request_id)
    return _by_http_status(status, str(body)[:200], retry_after, request_id)


def _by_http_status(status: int, message: str, retry_after: float | None, request_id: str | None) -> FishDreamerError:
    if status in (429, 503):
        return UnavailableError(
            "queue_full" if status == 429 else "not_ready", message, status, retry_after, request_id
        )
    if status >= 500:
        return ServerError("internal", message, status, retry_after, request_id)
    cls = _HTTP_FALLBACK.get(status, InvalidRequestError)
    return cls(f"http_{status}", message, status, retry_after, request_id)


def error_from_grpc(status_name: str, details: str, trailing: Iterable[tuple[str, Any]] = ()) -> FishDreamerError:
    """A gRPC failure: the status, its details and the service's ``fishdreamer-error`` trailing metadata."""
    metadata = {key: value for key, value in trailing}
    retry_after = _seconds(metadata.get("retry-after-s"))
    request_id = metadata.get("fishdreamer-request-id")
    code = metadata.get("fishdreamer-error")
    if isinstance(code, str):
        return service_error(code, details, status_name, retry_after, request_id)
    if status_name == "RESOURCE_EXHAUSTED":
        if "larger than max" in details:  # grpcio's message limit: the same request fails again
            return InvalidRequestError(MESSAGE_TOO_LARGE, details, status_name, None, request_id)
        return UnavailableError("queue_full", details, status_name, retry_after, request_id)
    fallback_code, cls = _GRPC_FALLBACK.get(status_name, (status_name.lower(), FishDreamerError))
    return cls(fallback_code, details, status_name, retry_after, request_id)


def message_too_large(size: int, limit: int, what: str = "request message") -> InvalidRequestError:
    """A request over the gRPC message limit, refused by the client before it is sent: grpc core on the server
    would end the whole call (a CompleteStream with every frame on it), so the frame fails alone instead."""
    return InvalidRequestError(
        MESSAGE_TOO_LARGE,
        f"the {what} is {size} bytes, over the gRPC message limit of {limit} bytes (the server's "
        "max_body_bytes; the client's max_message_bytes); downscale or recompress the image",
        "RESOURCE_EXHAUSTED",
    )


def error_from_frame(frame_error: Any) -> FishDreamerError:
    """One frame's error on a CompleteStream (``fishdreamer.v1.FrameError``)."""
    retry_after = frame_error.retry_after_s if frame_error.retry_after_s > 0 else None
    return service_error(frame_error.error, frame_error.detail, frame_error.code_name, retry_after)


def _seconds(value: Any) -> float | None:
    try:
        seconds = float(value)
    except (TypeError, ValueError):
        return None
    return seconds if math.isfinite(seconds) and seconds >= 0 else None
