"""What both HTTP front ends (our /complete API and KServe v2) share: a request's admission through the core,
its body read within the byte, buffer and time limits, the client watched while it waits, and the error answer.

``service.http.app`` and ``service.http.v2`` import this module and nothing from each other.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Iterator
from typing import Any

from fastapi import Request
from fastapi.responses import JSONResponse
from starlette.requests import ClientDisconnect

from service.core.batcher import QueueFullError
from service.core.errors import ErrorCode, ServiceError
from service.core.memory import MemoryAccount, mib
from service.core.serving import ServingCore, sanitized_request_id
from service.http import content_encoding

DISCARD_FACTOR = 4  # an oversized body is read (and dropped) up to this × the limit, so the client sees 413
DRAIN_IDLE_S = 0.5  # a body refused mid-upload is drained until it ends or pauses this long, then answered
DRAIN_MARGIN_S = 1.0  # a body still arriving when the server shuts down is answered this long before the drain ends


class BodyCharge:
    """The bytes of one body being received, charged to the core's body buffer until it is admitted."""

    def __init__(self, account: MemoryAccount) -> None:
        self.account = account
        self.bytes = 0

    def add(self, nbytes: int) -> None:
        if self.bytes + nbytes > self.account.budget_bytes:  # alone more than the whole buffer: no retry helps
            raise ServiceError(
                ErrorCode.BODY_TOO_LARGE,
                f"the request needs over {self.account.budget_bytes} bytes while it is received, all the server "
                "holds at once for bodies (max_body_buffer_mib); downscale or recompress",
            )
        if not self.account.try_charge(nbytes):
            raise QueueFullError(
                0,
                1.0,
                f"the server is receiving {mib(self.account.held_bytes)} of request bodies at once, its "
                "limit; retry in 1 s",
            )
        self.bytes += nbytes

    def release(self) -> None:
        self.account.release(self.bytes)
        self.bytes = 0


async def read_limited_body(request: Request, limit: int, charge: BodyCharge | None = None) -> bytes:
    """The body, or 413 once it passes ``limit`` bytes (checked before anything is decoded); what is kept
    is charged to ``charge`` as it arrives."""
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit * DISCARD_FACTOR:
        raise ServiceError(ErrorCode.BODY_TOO_LARGE, f"body is {int(declared)} bytes, the limit is {limit} bytes")
    chunks: list[bytes] = []
    size = 0
    refused: Exception | None = None  # the buffer's answer, given once the rest of the body is drained
    stream = request.stream()
    try:
        while True:
            try:  # a refused body is drained while it flows, so the client reads the answer, not a reset
                chunk = await (asyncio.wait_for(anext(stream), DRAIN_IDLE_S) if refused else anext(stream))
            except (StopAsyncIteration, asyncio.TimeoutError):
                break
            size += len(chunk)
            if size > limit * DISCARD_FACTOR:
                break
            if size > limit or refused is not None:
                continue
            if charge is not None:
                try:
                    charge.add(len(chunk))
                except (QueueFullError, ServiceError) as exc:
                    refused, chunks = exc, []
                    charge.release()  # what this body held goes back to the others at once
                    continue
            chunks.append(chunk)
    except ClientDisconnect:  # the client's doing, not a server fault: 499, no traceback
        raise ServiceError(ErrorCode.CLIENT_DISCONNECTED, f"the client went away after {size} body bytes") from None
    if size > limit:
        raise ServiceError(ErrorCode.BODY_TOO_LARGE, f"body is over {limit} bytes (the limit); downscale or recompress")
    if refused is not None:
        raise refused
    return b"".join(chunks)


async def _unless_shut_down(reading: asyncio.Future[bytes], core: ServingCore) -> bytes:
    """``reading``'s body, or 503 when the server began to shut down and the drain ends before the body does.

    The answer comes ``DRAIN_MARGIN_S`` before uvicorn's own graceful timeout would cancel the request (then a
    text 500 and a traceback in the log)."""
    shutdown = asyncio.ensure_future(core.draining.wait())
    try:
        done, _ = await asyncio.wait({reading, shutdown}, return_when=asyncio.FIRST_COMPLETED)
        if reading not in done:
            done, _ = await asyncio.wait({reading}, timeout=max(0.0, core.settings.drain_timeout_s - DRAIN_MARGIN_S))
        if reading in done:
            return reading.result()
        raise ServiceError(
            ErrorCode.NOT_READY,
            "the server shut down before this request's body had arrived; send it to another instance",
            1.0,
        )
    finally:
        shutdown.cancel()
        reading.cancel()  # a no-op once it is done


async def read_body_in_time(request: Request, core: ServingCore, charge: BodyCharge) -> bytes:
    """The body within ``http_body_timeout_s`` of the head (a slow upload is cut off with 408), and before a
    shutdown's drain ends (503)."""
    timeout_s = core.settings.http_body_timeout_s
    reading = asyncio.ensure_future(
        asyncio.wait_for(read_limited_body(request, core.settings.max_body_bytes, charge), timeout_s)
    )
    try:
        return await _unless_shut_down(reading, core)
    except asyncio.TimeoutError:  # TimeoutError itself only from 3.11; we support 3.10
        request.state.close_connection = True
        raise ServiceError(
            ErrorCode.BODY_TIMEOUT,
            f"the request body did not arrive within {timeout_s:g} s of its head; send it faster or smaller",
        ) from None
    except Exception:  # refused mid-body (too large, buffer full): the rest may still be on its way
        request.state.close_connection = True
        raise


async def read_request_body(request: Request, core: ServingCore, charge: BodyCharge) -> bytes:
    """The body in time and within its limits (``read_body_in_time``), traced, with its ``Content-Encoding``
    undone: 415 for a coding we do not take, before any of it is read; inflated off the event loop within
    ``max_body_bytes``, and what it inflates to charged to the body buffer too."""
    encoding = ", ".join(request.headers.getlist("content-encoding")) or None  # several headers are one list
    content_encoding.check_codings(encoding)
    received = time.perf_counter()
    body = await read_body_in_time(request, core, charge)
    trace_body_receive(request, received, len(body))
    if content_encoding.codings(encoding):
        body = await asyncio.to_thread(content_encoding.inflate, body, encoding, core.settings.max_body_bytes)
        charge.add(len(body))
    return body


def request_id_of(request: Request) -> str:
    """This request's id (the caller's X-Request-Id when sane), fixed on first use so errors carry it too."""
    known = getattr(request.state, "request_id", None)
    if known is None:
        known = request.state.request_id = sanitized_request_id(request.headers.get("x-request-id"))
    return known


async def run_until_disconnect(request: Request, work: Any) -> Any:
    """Await ``work``; if the client disconnects first, cancel it (its frame is dropped unbatched)."""
    task = asyncio.ensure_future(work)

    async def wait_for_disconnect() -> None:
        while (await request.receive())["type"] != "http.disconnect":
            pass

    watcher = asyncio.ensure_future(wait_for_disconnect())
    try:
        await asyncio.wait({task, watcher}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        watcher.cancel()
    if not task.done():
        task.cancel()
        raise ServiceError(ErrorCode.CLIENT_DISCONNECTED, "the client went away")
    return task.result()


HTTP_STATUS: dict[ErrorCode, int] = {
    ErrorCode.INVALID_IMAGE: 400,
    ErrorCode.IMAGE_TOO_LARGE: 413,
    ErrorCode.INVALID_FOV_CIRCLE: 422,
    ErrorCode.FOV_NOT_FOUND: 422,
    ErrorCode.INVALID_REQUEST: 422,
    ErrorCode.BAD_REQUEST: 400,
    ErrorCode.EMPTY_BODY: 400,
    ErrorCode.MISSING_IMAGE: 400,
    ErrorCode.BODY_TOO_LARGE: 413,
    ErrorCode.BODY_TIMEOUT: 408,
    ErrorCode.UNSUPPORTED_MEDIA_TYPE: 415,
    ErrorCode.NOT_FOUND: 404,
    ErrorCode.UNAUTHENTICATED: 401,
    ErrorCode.QUEUE_FULL: 429,
    ErrorCode.NOT_READY: 503,
    ErrorCode.DEADLINE_EXCEEDED: 504,
    ErrorCode.CLIENT_DISCONNECTED: 499,
    ErrorCode.INFERENCE_FAILED: 500,
    ErrorCode.INTERNAL: 500,
}


def http_status_of(code: ErrorCode | None) -> int:
    return 200 if code is None else HTTP_STATUS[code]


def trace_body_receive(request: Request, received_perf_s: float, body_bytes: int) -> None:
    """The body's arrival as a stage span of the request's trace (when tracing is on)."""
    trace = getattr(request.state, "trace", None)
    if trace is not None:
        trace.stage("body receive", received_perf_s, time.perf_counter() - received_perf_s, body_bytes=body_bytes)


HTTP_METHODS = frozenset({"GET", "HEAD", "POST", "PUT", "DELETE", "CONNECT", "OPTIONS", "TRACE", "PATCH"})


def route_label(method: str, path: str) -> str:
    """The metrics' route label; any other method token is OTHER, so a client cannot mint a series per request."""
    return f"{method if method in HTTP_METHODS else 'OTHER'} {path}"


@contextlib.contextmanager
def handling(request: Request, core: ServingCore, path: str, status_of: Any = http_status_of) -> Iterator[Any]:
    """The core's request handling for an HTTP inference route (the metrics middleware then skips it)."""
    request.state.observed = True
    with core.handling(
        transport="http",
        route=route_label(request.method, path),
        request_id=request_id_of(request),
        status_of=status_of,
        trace_carrier=request.headers,  # a W3C traceparent makes the request span its child
    ) as handled:
        request.state.trace = handled.trace
        yield handled


def error_response(
    error: ServiceError, request_id: str | None = None, status: int | None = None, body: dict[str, Any] | None = None
) -> JSONResponse:
    """The JSON error answer (``body`` replaces ours for front ends with another error shape)."""
    status = status or HTTP_STATUS[error.code]
    headers = {}
    if body is None:
        body = {"error": error.code.value, "detail": error.detail}
        if request_id is not None and status >= 500:  # the caller's handle on the server log entry
            body["request_id"] = request_id
    if error.retry_after_s is not None and status in (429, 503):
        headers["Retry-After"] = str(max(1, math.ceil(error.retry_after_s)))
    if request_id is not None:
        headers["X-Request-Id"] = request_id
    return JSONResponse(body, status_code=status, headers=headers)
