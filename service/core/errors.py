"""The service's one error vocabulary, free of any transport.

The core raises :class:`ServiceError` with an :class:`ErrorCode`; each front end owns a table from
code to its own status (HTTP status, gRPC status code), and a test checks every table covers every code.
"""

from __future__ import annotations

from enum import Enum


class ErrorCode(str, Enum):
    """Stable machine-readable reasons a request failed (the ``error`` field clients branch on)."""

    INVALID_IMAGE = "invalid_image"  # empty, undecodable, truncated, too small, unsupported mode
    IMAGE_TOO_LARGE = "image_too_large"  # the header claims more pixels than the pixel limit
    INVALID_FOV_CIRCLE = "invalid_fov_circle"
    FOV_NOT_FOUND = "fov_not_found"  # require_fov: no fisheye border found (a plain photo); nothing was painted
    INVALID_REQUEST = "invalid_request"  # a parameter that does not parse or is out of range
    BAD_REQUEST = "bad_request"  # a malformed request: wrong field kinds, tensors that break the model contract
    EMPTY_BODY = "empty_body"
    MISSING_IMAGE = "missing_image"
    BODY_TOO_LARGE = "body_too_large"
    BODY_TIMEOUT = "body_timeout"  # the request body did not arrive in time (a slow upload)
    UNSUPPORTED_MEDIA_TYPE = "unsupported_media_type"
    NOT_FOUND = "not_found"  # an unknown route, model or model version
    UNAUTHENTICATED = "unauthenticated"
    QUEUE_FULL = "queue_full"
    NOT_READY = "not_ready"  # warming up, stalled or draining
    DEADLINE_EXCEEDED = "deadline_exceeded"
    CLIENT_DISCONNECTED = "client_disconnected"
    INFERENCE_FAILED = "inference_failed"  # the runtime raised: the server's fault
    INTERNAL = "internal"


SERVER_FAULTS = frozenset({ErrorCode.INFERENCE_FAILED, ErrorCode.INTERNAL})


class ServiceError(Exception):
    """A failure as every transport reports it: a stable code, a message saying what to do, a retry hint."""

    def __init__(self, code: ErrorCode, detail: str, retry_after_s: float | None = None) -> None:
        super().__init__(code, detail)
        self.code = code
        self.detail = detail
        self.retry_after_s = retry_after_s
        self.request_id: str | None = None  # set by the core's request handling, for the caller's answer

    @property
    def server_fault(self) -> bool:
        return self.code in SERVER_FAULTS

    def __str__(self) -> str:
        return f"{self.code.value}: {self.detail}"
