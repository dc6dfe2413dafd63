"""HTTP front end (FastAPI): a thin translator from requests onto the shared :class:`ServingCore`."""

from __future__ import annotations

import asyncio
import base64
import logging
import math
import re
import time
import uuid
from typing import Any

import grpc
from fastapi import FastAPI, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, ConfigDict, Field
from starlette.datastructures import UploadFile
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from model.errors import FovError
from model.frame import FovCircle
from service.auth import HttpApiKeyMiddleware
from service.batcher import QueueFullError
from service.core import NotReadyError, ServiceError, ServingCore, classify
from service.http_head import HeadAsGetMiddleware, allowed_methods
from service.pipeline import CompletionRequest, CompletionResult, OutputOptions, checked_fov_circle

log = logging.getLogger(__name__)

RAW_IMAGE_TYPES = ("image/", "application/octet-stream")
DISCARD_FACTOR = 4  # an oversized body is read (and dropped) up to this × the limit, so the client sees 413


# --- wire schema (the OpenAPI document is generated from these) ----------------------------------
class ErrorResponse(BaseModel):
    error: str = Field(description="Stable machine-readable code, e.g. invalid_image, queue_full.")
    detail: str = Field(description="What went wrong and what to do about it.")
    request_id: str | None = Field(
        None, description="On server-side failures (5xx): quote it when reporting. X-Request-Id carries it always."
    )


class FovCircleOut(BaseModel):
    cx: float
    cy: float
    r: float


class Timings(BaseModel):
    decode: float
    prepare: float
    queue_wait: float
    inference: float
    postprocess: float
    encode: float
    total: float


class RegionFractions(BaseModel):
    in_fov: dict[str, float] = Field(description="Class name → fraction of the in-FoV pixels.")
    beyond_fov: dict[str, float] = Field(description="Class name → fraction of the beyond-FoV pixels.")


class RegionConfidence(BaseModel):
    in_fov: float | None
    beyond_fov: float | None


class Quality(BaseModel):
    """Quality against the ground truth sent with the request (PSNR in dB, mIoU in %); null = not computable."""

    model_config = ConfigDict(extra="allow")
    psnr: float | None = Field(None, description="Whole frame, from gt_image.")
    ssim: float | None = None
    psnr_blind: float | None = Field(None, description="Blind area (beyond the FoV) only.")
    ssim_blind: float | None = None
    miou: float | None = Field(None, description="Whole frame, from gt_label (19 classes, 255 ignored).")
    miou_in_fov: float | None = None
    miou_beyond_fov: float | None = None
    pixel_accuracy: float | None = None


class CompletionMetrics(BaseModel):
    model_config = ConfigDict(extra="allow")
    timings_ms: Timings
    batch_size: int = Field(description="Frames in the inference batch this request ran in.")
    runtime: str
    device: str
    precision: str
    blind_fraction: float = Field(description="Fraction of the image outside the FoV circle.")
    class_fractions: RegionFractions
    mean_confidence: RegionConfidence
    quality: Quality | None = None


class CompletionResponse(BaseModel):
    request_id: str
    width: int
    height: int
    fov_circle: FovCircleOut
    completed_image_png: str = Field(description="Base64 PNG, the input's size; observed pixels unchanged.")
    label_png: str | None = Field(description="Base64 PNG, uint8 Cityscapes trainIds, 255 = void.")
    label_color_png: str | None = Field(description="Base64 PNG, Cityscapes palette rendering.")
    confidence_png: str | None = Field(None, description="Base64 PNG, uint8 confidence × 255 (when asked).")
    metrics: CompletionMetrics


class ClassInfo(BaseModel):
    train_id: int
    name: str
    color: list[int]


class ModelInfoResponse(BaseModel):
    model_config = ConfigDict(extra="allow")
    variant: str
    input_size: int
    num_classes: int
    classes: list[ClassInfo]
    runtime: str
    device: str
    precision: str
    provenance: dict[str, Any]


ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    status: {"model": ErrorResponse, "description": description}
    for status, description in {
        400: "Bad image or request (empty, undecodable, truncated or too small).",
        401: "Missing or wrong API key (only when the server is configured with one).",
        413: "Body larger than the byte limit, or an image header claiming more pixels than the pixel limit.",
        415: "Content type is neither multipart/form-data nor an image.",
        422: "Invalid parameters (e.g. the FoV circle).",
        429: "Queue full; retry after the Retry-After header's seconds.",
        503: "Not ready (warming up, inference stalled, or shutting down).",
        504: "The request's deadline passed before inference.",
    }.items()
}

COMPLETE_REQUEST_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "required": ["image"],
                    "properties": {
                        "image": {"type": "string", "format": "binary", "description": "Fisheye image."},
                        "gt_image": {"type": "string", "format": "binary", "description": "Ground-truth image."},
                        "gt_label": {"type": "string", "format": "binary", "description": "trainId label PNG."},
                        "cx": {"type": "number"},
                        "cy": {"type": "number"},
                        "r": {"type": "number"},
                        "include_confidence": {"type": "boolean"},
                    },
                }
            },
            "image/*": {"schema": {"type": "string", "format": "binary"}},
            "application/octet-stream": {"schema": {"type": "string", "format": "binary"}},
        },
    }
}


# --- request parsing -----------------------------------------------------------------------------
def _error(status: int, code: str, detail: str) -> ServiceError:
    return ServiceError(code, detail, status, grpc.StatusCode.INVALID_ARGUMENT)


async def read_limited_body(request: Request, limit: int) -> bytes:
    """The body, or 413 once it passes ``limit`` bytes (checked before anything is decoded)."""
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit * DISCARD_FACTOR:
        raise _error(413, "body_too_large", f"body is {int(declared)} bytes, the limit is {limit} bytes")
    chunks: list[bytes] = []
    size = 0
    async for chunk in request.stream():
        size += len(chunk)
        if size <= limit:
            chunks.append(chunk)
        elif size > limit * DISCARD_FACTOR:
            break
    if size > limit:
        raise _error(413, "body_too_large", f"body is over {limit} bytes (the limit); downscale or recompress")
    return b"".join(chunks)


def _parse_float(name: str, value: Any) -> float | None:
    if value is None or value == "":
        return None
    try:
        return float(value)
    except (TypeError, ValueError):
        raise _error(422, "invalid_fov_circle", f"{name}={value!r} is not a number") from None


def parse_fov_circle(cx: Any, cy: Any, r: Any) -> FovCircle | None:
    """All three of cx, cy, r (input pixels), or none (the FoV circle is then detected)."""
    values = {name: _parse_float(name, v) for name, v in (("cx", cx), ("cy", cy), ("r", r))}
    missing = [name for name, v in values.items() if v is None]
    if len(missing) == 3:
        return None
    if missing:
        detail = f"the FoV circle needs cx, cy and r together; missing {', '.join(missing)}"
        raise _error(422, "invalid_fov_circle", detail)
    try:
        return checked_fov_circle(values["cx"], values["cy"], values["r"])
    except FovError as exc:
        raise classify(exc) from None


def _parse_bool(name: str, value: Any, default: bool) -> bool:
    if value is None or value == "":
        return default
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in ("1", "true", "yes", "on"):
        return True
    if text in ("0", "false", "no", "off"):
        return False
    raise _error(422, "invalid_request", f"{name}={value!r} is not a boolean (use true or false)")


async def _read_upload(form: Any, name: str, required: bool) -> bytes | None:
    part = form.get(name)
    if part is None:
        if required:
            raise _error(400, "missing_image", f"multipart body has no {name!r} file field")
        return None
    if not isinstance(part, UploadFile):
        raise _error(400, "invalid_request", f"multipart field {name!r} must be a file, not a text value")
    return await part.read()


async def parse_complete_request(request: Request, core: ServingCore, query: dict[str, Any]) -> CompletionRequest:
    """A multipart form or a raw image body → a transport-neutral :class:`CompletionRequest`."""
    content_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
    is_multipart = content_type == "multipart/form-data"
    if content_type and not is_multipart and not content_type.startswith(RAW_IMAGE_TYPES):
        raise _error(
            415,
            "unsupported_media_type",
            f"content type {content_type!r} is not accepted; send multipart/form-data with an 'image' file "
            "field, or the image bytes with Content-Type image/png (or image/jpeg, application/octet-stream)",
        )
    parse_fov_circle(query["cx"], query["cy"], query["r"])  # cheap checks before reading the body
    body = await read_limited_body(request, core.settings.max_body_bytes)
    if not body:
        raise _error(400, "empty_body", "the request body is empty; send an image")
    fields = dict(query)
    gt_image = gt_label = None
    if is_multipart:

        async def replay() -> Message:
            return {"type": "http.request", "body": body, "more_body": False}

        form = await Request(request.scope, replay).form(max_files=4, max_fields=16)
        try:
            image = await _read_upload(form, "image", required=True)
            gt_image = await _read_upload(form, "gt_image", required=False)
            gt_label = await _read_upload(form, "gt_label", required=False)
            for key in ("cx", "cy", "r", "include_confidence", "include_label"):
                if key in form and fields.get(key) is None:
                    fields[key] = form[key]
        finally:
            await form.close()
        if not image:
            raise _error(400, "empty_body", "the 'image' field is empty; attach the image file")
    else:
        image = body
    return CompletionRequest(
        image=image,
        fov_circle=parse_fov_circle(fields["cx"], fields["cy"], fields["r"]),
        gt_image=gt_image or None,
        gt_label=gt_label or None,
        outputs=OutputOptions(
            include_label=_parse_bool("include_label", fields.get("include_label"), True),
            include_confidence=_parse_bool("include_confidence", fields.get("include_confidence"), False),
        ),
        request_id=request_id_of(request),
    )


REQUEST_ID_PATTERN = re.compile(r"[A-Za-z0-9._:-]{1,128}")


def request_id_of(request: Request) -> str:
    """The caller's X-Request-Id when it is a sane token (it reaches logs and headers), else a fresh id."""
    known = getattr(request.state, "request_id", None)
    if known is None:
        given = request.headers.get("x-request-id", "")
        known = given if REQUEST_ID_PATTERN.fullmatch(given) else uuid.uuid4().hex
        request.state.request_id = known
    return known


def _b64(data: bytes | None) -> str | None:
    return base64.b64encode(data).decode("ascii") if data is not None else None


def completion_response(result: CompletionResult) -> CompletionResponse:
    c = result.fov_circle
    return CompletionResponse(
        request_id=result.request_id,
        width=result.width,
        height=result.height,
        fov_circle=FovCircleOut(cx=c.cx, cy=c.cy, r=c.r),
        completed_image_png=_b64(result.outputs.completed_image_png) or "",
        label_png=_b64(result.outputs.label_png),
        label_color_png=_b64(result.outputs.label_color_png),
        confidence_png=_b64(result.outputs.confidence_png),
        metrics=CompletionMetrics.model_validate(result.metrics),
    )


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
        raise ServiceError("client_disconnected", "the client went away", 499, grpc.StatusCode.CANCELLED)
    return task.result()


# --- metrics middleware --------------------------------------------------------------------------
class RequestMetricsMiddleware:
    """Counts every response by route template and status, and times it."""

    def __init__(self, app: ASGIApp, core: ServingCore) -> None:
        self.app = app
        self.core = core

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        status = 500

        async def send_and_record(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_and_record)
        finally:
            route = scope.get("route")
            path = getattr(route, "path", None) or "unmatched"
            elapsed = time.perf_counter() - started
            self.core.metrics.observe_request(f"{scope['method']} {path}", status, elapsed)
            level = logging.INFO if path == "/complete" or status >= 500 else logging.DEBUG
            fields = {"transport": "http", "route": path, "status": status, "latency_ms": round(elapsed * 1000, 2)}
            if "request_id" in scope.get("state", {}):
                fields["request_id"] = scope["state"]["request_id"]
            log.log(level, "%s %s %d %.1f ms", scope["method"], scope["path"], status, elapsed * 1000, extra=fields)


# --- the app -------------------------------------------------------------------------------------
async def _complete_admitted(request: Request, core: ServingCore, query: dict[str, Any]) -> Response:
    """Read, run and answer one /complete request that holds an admission slot."""
    completion_request = await parse_complete_request(request, core, query)
    wants_png = "image/png" in request.headers.get("accept", "")
    if wants_png:
        completion_request.outputs = OutputOptions(include_label=False, include_confidence=False)
    completion_request.deadline = core.deadline_after(None)
    try:
        result = await run_until_disconnect(request, core.complete(completion_request))
    except ServiceError:
        raise
    except Exception as exc:
        raise classify(exc) from None
    headers = {"X-Request-Id": result.request_id, "X-Batch-Size": str(result.metrics["batch_size"])}
    if wants_png:
        return Response(result.outputs.completed_image_png, media_type="image/png", headers=headers)
    return Response(completion_response(result).model_dump_json(), media_type="application/json", headers=headers)


def _error_json(error: ServiceError, request_id: str | None = None) -> JSONResponse:
    headers = {}
    body = {"error": error.code, "detail": error.detail}
    if error.retry_after_s is not None and error.http_status in (429, 503):
        headers["Retry-After"] = str(max(1, math.ceil(error.retry_after_s)))
    if request_id is not None:
        headers["X-Request-Id"] = request_id
        if error.http_status >= 500:  # the caller's handle on the server log entry
            body["request_id"] = request_id
    return JSONResponse(body, status_code=error.http_status, headers=headers)


_HTTP_CODES = {400: "bad_request", 404: "not_found", 405: "method_not_allowed", 413: "body_too_large"}


def create_app(core: ServingCore) -> FastAPI:
    app = FastAPI(
        title="FishDreamer Serving",
        description="Fisheye semantic completion: texture outpainting and segmentation beyond the FoV.",
        version="1.0",
    )
    app.state.core = core
    app.add_middleware(HeadAsGetMiddleware)  # innermost: auth and metrics see the request as sent
    if core.settings.api_key is not None:  # added first, so the metrics middleware around it counts the 401s
        app.add_middleware(HttpApiKeyMiddleware, api_key=core.settings.api_key.get_secret_value())
    app.add_middleware(RequestMetricsMiddleware, core=core)

    @app.exception_handler(ServiceError)
    async def _service_error(request: Request, exc: ServiceError) -> JSONResponse:
        return _error_json(exc, getattr(request.state, "request_id", None))

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(_: Request, exc: StarletteHTTPException) -> JSONResponse:
        code = _HTTP_CODES.get(exc.status_code, f"http_{exc.status_code}")
        headers = dict(exc.headers or {})  # e.g. a 405's Allow
        if "Allow" in headers:
            headers["Allow"] = allowed_methods(headers["Allow"])
        return JSONResponse({"error": code, "detail": str(exc.detail)}, status_code=exc.status_code, headers=headers)

    @app.exception_handler(RequestValidationError)
    async def _validation_error(_: Request, exc: RequestValidationError) -> JSONResponse:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e.get('loc', ()))}: {e.get('msg')}" for e in exc.errors()
        )
        return JSONResponse({"error": "invalid_request", "detail": problems}, status_code=422)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        return _error_json(classify(exc), getattr(request.state, "request_id", None))

    @app.post(
        "/complete",
        response_model=CompletionResponse,
        responses={
            200: {"content": {"image/png": {}}, "description": "JSON, or the completed PNG with Accept: image/png."},
            **ERROR_RESPONSES,
        },
        openapi_extra=COMPLETE_REQUEST_BODY,
        summary="Complete one fisheye frame beyond its field of view",
    )
    async def complete(
        request: Request,
        cx: float | None = Query(None, description="FoV circle centre x (input px); with cy and r."),
        cy: float | None = Query(None, description="FoV circle centre y (input px)."),
        r: float | None = Query(None, description="FoV circle radius (input px)."),
        include_confidence: bool | None = Query(None, description="Add confidence_png."),
        include_label: bool | None = Query(None, description="Add label_png and label_color_png (default on)."),
    ) -> Response:
        request_id_of(request)  # fixed first, so every answer, errors included, carries it
        if not core.ready:
            raise classify(NotReadyError(core.state))
        query = {"cx": cx, "cy": cy, "r": r, "include_confidence": include_confidence, "include_label": include_label}
        try:
            # A full server refuses before reading the body; the slot lasts until the answer is built.
            with core.admission():
                return await _complete_admitted(request, core, query)
        except QueueFullError as exc:
            raise classify(exc) from None

    @app.get("/healthz", summary="Liveness: the process is up")
    async def healthz() -> dict[str, str]:
        return {"status": "ok", "state": core.state.value}

    @app.get("/readyz", summary="Readiness: warmed up and accepting", responses={503: {"model": ErrorResponse}})
    async def readyz() -> Response:
        if not core.ready:
            return _error_json(classify(NotReadyError(core.state)))
        return JSONResponse({"status": "ready"})

    @app.get("/v1/model", response_model=ModelInfoResponse, summary="Model metadata", responses={503: {}})
    async def model_info() -> Response:
        try:
            return JSONResponse(core.model_info())
        except NotReadyError as exc:
            return _error_json(classify(exc))

    @app.get("/metrics", summary="Prometheus metrics", response_class=Response)
    async def metrics() -> Response:
        return Response(core.metrics.render(), media_type=core.metrics.content_type)

    _include_web_demo(app)
    return app


def _include_web_demo(app: FastAPI) -> None:
    try:
        from service import web
    except ModuleNotFoundError as exc:
        if exc.name != "service.web":
            raise
        return
    app.include_router(web.router)
