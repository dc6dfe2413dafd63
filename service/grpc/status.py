"""gRPC's status table for the service's error vocabulary, and how an error ends a call."""

from __future__ import annotations

import grpc

from service.core.errors import ErrorCode, ServiceError

GRPC_STATUS: dict[ErrorCode, grpc.StatusCode] = {
    ErrorCode.INVALID_IMAGE: grpc.StatusCode.INVALID_ARGUMENT,
    ErrorCode.IMAGE_TOO_LARGE: grpc.StatusCode.INVALID_ARGUMENT,  # the caller's argument, not a server limit
    ErrorCode.INVALID_FOV_CIRCLE: grpc.StatusCode.INVALID_ARGUMENT,
    ErrorCode.FOV_NOT_FOUND: grpc.StatusCode.FAILED_PRECONDITION,  # the frame is fine, just not a fisheye one
    ErrorCode.INVALID_REQUEST: grpc.StatusCode.INVALID_ARGUMENT,
    ErrorCode.BAD_REQUEST: grpc.StatusCode.INVALID_ARGUMENT,
    ErrorCode.EMPTY_BODY: grpc.StatusCode.INVALID_ARGUMENT,
    ErrorCode.MISSING_IMAGE: grpc.StatusCode.INVALID_ARGUMENT,
    ErrorCode.BODY_TOO_LARGE: grpc.StatusCode.RESOURCE_EXHAUSTED,  # as grpcio's own message limit answers
    ErrorCode.BODY_TIMEOUT: grpc.StatusCode.DEADLINE_EXCEEDED,  # HTTP only: gRPC messages arrive whole
    ErrorCode.UNSUPPORTED_MEDIA_TYPE: grpc.StatusCode.INVALID_ARGUMENT,
    ErrorCode.NOT_FOUND: grpc.StatusCode.NOT_FOUND,
    ErrorCode.UNAUTHENTICATED: grpc.StatusCode.UNAUTHENTICATED,
    ErrorCode.QUEUE_FULL: grpc.StatusCode.RESOURCE_EXHAUSTED,
    ErrorCode.NOT_READY: grpc.StatusCode.UNAVAILABLE,
    ErrorCode.DEADLINE_EXCEEDED: grpc.StatusCode.DEADLINE_EXCEEDED,
    ErrorCode.CLIENT_DISCONNECTED: grpc.StatusCode.CANCELLED,
    ErrorCode.INFERENCE_FAILED: grpc.StatusCode.INTERNAL,
    ErrorCode.INTERNAL: grpc.StatusCode.INTERNAL,
}


def grpc_status_of(code: ErrorCode | None) -> str:
    """The metrics label of an outcome: the gRPC status name."""
    return "OK" if code is None else GRPC_STATUS[code].name


async def abort_with(context: grpc.aio.ServicerContext, error: ServiceError, request_id: str | None = None) -> None:
    """End the call with the error's status, its code in trailing metadata and, on a server fault, the id."""
    metadata: list[tuple[str, str]] = [("fishdreamer-error", error.code.value)]
    detail = error.detail
    if error.retry_after_s:
        metadata.append(("retry-after-s", f"{error.retry_after_s:.0f}"))
    if request_id is not None:
        metadata.append(("fishdreamer-request-id", request_id))
        if error.server_fault:
            detail = f"{detail} (request id {request_id})"  # the caller's handle on the server log entry
    context.set_trailing_metadata(tuple(metadata))
    await context.abort(GRPC_STATUS[error.code], detail)
