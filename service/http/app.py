"""HTTP front end (FastAPI): a thin translator from requests onto the shared :class:`ServingCore`."""

from __future__ import annotations

import base64
import logging
import time
from difflib import get_close_matches
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from fastapi_offline import FastAPIOffline
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from starlette.datastructures import UploadFile
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from model.encode import MEDIA_TYPES
from model.errors import FovError
from model.frame import FovCircle
from service.core.errors import ErrorCode, ServiceError
from service.core.frame_metrics import FrameMetrics
from service.core.pipeline import (
    CompletionRequest,
    CompletionResult,
    OutputFormatError,
    OutputOptions,
    checked_fov_circle,
)
from service.core.serving import NotReadyError, RequestHandling, ServingCore, classify
from service.core.tracing import TRACE_RESPONSE_HEADER
from service.http import cameras as camera_http
from service.http import content_encoding
from service.http.accept import IMAGE_TYPES, NotAcceptable, negotiated_image_format
from service.http.auth import HttpApiKeyMiddleware
from service.http.framing import AmbiguousFramingMiddleware
from service.http.handling import (
    BodyCharge,
    error_response,
    handling,
    read_request_body,
    route_label,
    run_until_disconnect,
)
from service.http.head import HeadAsGetMiddleware, allowed_methods
from service.http.v2 import create_router

log = logging.getLogger(__name__)

RAW_IMAGE_TYPES = ("image/", "application/octet-stream")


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


class CompletionResponse(BaseModel):
    request_id: str
    width: int
    height: int
    fov_circle: FovCircleOut
    completed_image_png: str = Field(
        description="Base64 PNG, the input's size; observed pixels unchanged. Empty when image_format is jpeg or "
        "webp (then in completed_image) or include_completed=false."
    )
    completed_image_format: str = Field("png", description="Format of the completed image: png, jpeg or webp.")
    completed_image: str | None = Field(None, description="Base64 JPEG or WebP, when image_format asked for one.")
    label_png: str | None = Field(
        description="Base64 PNG, uint8 Cityscapes trainIds, 255 = void (label_format=palette: an 8-bit palette "
        "PNG whose indices are the trainIds and whose colours are the rendering)."
    )
    label_color_png: str | None = Field(description="Base64 PNG, Cityscapes palette rendering (RGB).")
    confidence_png: str | None = Field(None, description="Base64 PNG, uint8 confidence × 255 (when asked).")
    source_png: str | None = Field(
        None, description="Base64 PNG, uint8 per pixel: 0 observed, 1 model, 2 classical fill (when asked)."
    )
    metrics: FrameMetrics


class CompleteOptions(BaseModel):
    """The options of POST /complete, as query parameters or multipart text fields (the query wins)."""

    model_config = ConfigDict(extra="forbid")  # parse_options refuses unknown names; the schema says so too
    cx: float | None = Field(
        None,
        description="FoV circle centre x (input px); give cx, cy and r together, or "
        "none (the circle is then detected from the dark border).",
    )
    cy: float | None = Field(None, description="FoV circle centre y (input px).")
    r: float | None = Field(None, description="FoV circle radius (input px).")
    include_confidence: bool = Field(False, description="Add confidence_png.")
    include_source: bool = Field(False, description="Add source_png (what each pixel of the completed image is).")
    include_label: bool = Field(True, description="Add label_png and label_color_png (false = label_format none).")
    include_completed: bool = Field(True, description="Add the completed image (false: labels and metrics only).")
    image_format: str = Field(
        "png",
        description="Completed image format: png (lossless, default), jpeg or webp; Accept: image/jpeg, "
        "image/webp or image/png answers with the image bytes alone in that format.",
    )
    image_quality: int | None = Field(None, description="jpeg / webp quality 1-100 (default 90 / 80).")
    label_format: str = Field(
        "png",
        description="png: trainId label_png + RGB label_color_png (default); palette: one 8-bit palette PNG in "
        "label_png that is both (label_color_png omitted); gray: label_png only; color: label_color_png only; none.",
    )
    camera_id: str | None = Field(
        None, max_length=128, description="Frames with one camera_id reuse one detected FoV circle (per frame size)."
    )
    reset_camera: bool = Field(False, description="Forget camera_id's cached circle first (400 when none is cached).")
    require_fov: bool | None = Field(
        None,
        description="Refuse (422 fov_not_found) a frame whose FoV border cannot be found, e.g. a plain photo, "
        "instead of assuming the inscribed circle (metrics.fov_source 'fallback'); default: the server's "
        "require_fov setting (off).",
    )

    def fov_circle(self) -> FovCircle | None:
        """All three of cx, cy, r, or none; impossible circles refused before the image is decoded."""
        values = {"cx": self.cx, "cy": self.cy, "r": self.r}
        missing = [name for name, value in values.items() if value is None]
        if len(missing) == 3:
            return None
        if missing:
            raise FovError(f"the FoV circle needs cx, cy and r together; missing {', '.join(missing)}")
        return checked_fov_circle(self.cx, self.cy, self.r)  # type: ignore[arg-type]

    def outputs(self, accepted_format: str | None = None) -> OutputOptions:
        """The output options; ``OutputFormatError`` (400) names what is supported when a format is not."""
        explicit = "image_format" in self.model_fields_set
        if accepted_format is not None and "include_completed" in self.model_fields_set and not self.include_completed:
            raise OutputFormatError(
                "Accept asks for the completed image alone, and include_completed=false for none of it; drop one"
            )
        if self.image_format.lower() not in IMAGE_TYPES.values():
            raise OutputFormatError(
                f"image_format {self.image_format!r} is not supported over HTTP; use png, jpeg or webp "
                "(raw uint8 pixels are a gRPC option)"
            )
        return OutputOptions(
            include_label=self.include_label and accepted_format is None,
            include_confidence=self.include_confidence and accepted_format is None,
            include_source=self.include_source and accepted_format is None,
            include_completed=self.include_completed or accepted_format is not None,
            image_format=self.image_format.lower() if explicit or accepted_format is None else accepted_format,
            image_quality=self.image_quality,
            label_format=self.label_format.lower(),
        )


class CompleteUpload(CompleteOptions):
    """The multipart/form-data body of POST /complete (only the OpenAPI schema is built from it)."""

    image: bytes = Field(description="Fisheye image (PNG, JPEG, WebP, BMP, TIFF).")
    gt_image: bytes | None = Field(None, description="Ground-truth complete image, same size: adds PSNR/SSIM.")
    gt_label: bytes | None = Field(None, description="Ground-truth trainId label PNG, same size: adds mIoU.")


FOV_FIELDS = frozenset({"cx", "cy", "r"})
MAX_FORM_FIELDS = 32  # text fields of a multipart body: the options (14) with room, not unbounded
OPTION_FIELDS = tuple(CompleteOptions.model_fields)


UPLOAD_FIELDS = ("image", "gt_image", "gt_label")


def _shown(name: str, limit: int = 40) -> str:
    """A caller's name as echoed back: escaped first, then cut, so its length is bounded whatever it holds."""
    shown = ascii(name)
    return shown if len(shown) <= limit + 2 else shown[:limit] + "…" + shown[0]  # closed by its own quote


def parse_options(values: Any, where: str = "query parameter", uploads: tuple[str, ...] = ()) -> CompleteOptions:
    """Query parameters or form fields → options, each value parsed once; a blank value counts as absent."""
    repeated = sorted(name for name in set(values.keys()) if len(values.getlist(name)) > 1)
    if repeated:  # which of two values was meant is the caller's to say, not ours to guess
        raise ServiceError(
            ErrorCode.INVALID_REQUEST,
            f"{where} {', '.join(map(_shown, repeated[:5]))} given more than once; give each once",
        )
    unknown = sorted(set(values.keys()) - {*OPTION_FIELDS, *uploads})
    if unknown:  # a misspelt option would be ignored without a word: the caller would never learn it did nothing
        known = (*OPTION_FIELDS, *uploads)
        hints = [
            _shown(n) + "".join(f" (did you mean {m!r}?)" for m in get_close_matches(n, known, 1)) for n in unknown[:5]
        ]
        more = f" and {len(unknown) - 5} more" if len(unknown) > 5 else ""
        raise ServiceError(
            ErrorCode.INVALID_REQUEST, f"unknown {where} {', '.join(hints)}{more}; known: {', '.join(known)}"
        )
    given = {name: values[name] for name in OPTION_FIELDS if name in values and values[name] != ""}
    try:
        return CompleteOptions.model_validate(given)
    except ValidationError as exc:
        problems = [(str(e["loc"][0]) if e["loc"] else "?", e) for e in exc.errors()]
        detail = "; ".join(f"{name}={e.get('input')!r}: {e['msg']}" for name, e in problems)
        code = ErrorCode.INVALID_FOV_CIRCLE if FOV_FIELDS & {n for n, _ in problems} else ErrorCode.INVALID_REQUEST
        raise ServiceError(code, detail) from None


def _openapi_query_parameters() -> list[dict[str, Any]]:
    schema = CompleteOptions.model_json_schema()
    return [
        {"name": name, "in": "query", "required": False, "description": prop.pop("description", ""), "schema": prop}
        for name, prop in schema["properties"].items()
    ]


COMPLETE_OPENAPI = {
    "parameters": _openapi_query_parameters(),
    "requestBody": {
        "required": True,
        "content": {
            "multipart/form-data": {"schema": CompleteUpload.model_json_schema()},
            "image/*": {"schema": {"type": "string", "format": "binary"}},
            "application/octet-stream": {"schema": {"type": "string", "format": "binary"}},
        },
    },
}


class ClassInfo(BaseModel):
    train_id: int
    name: str
    color: list[int]


class ModelInfoResponse(BaseModel):
    model_config = ConfigDict(extra="allow")
    variant: str
    input_size: int
    num_classes: int
    classes: list[ClassInfo] = Field(description="Cityscapes trainIds 0-18 and void (train_id 255, as in label_png).")
    palette: list[list[int]] = Field(description="RGB colour of each class, in the order of classes.")
    runtime: str
    device: str
    precision: str
    runtime_detail: str = Field("", description="e.g. the thread count or the CUDA device name.")
    runtime_selection: str = Field("", description="Why this runtime: as configured, or runtime=auto's probe.")
    provenance: dict[str, Any]


ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    status: {"model": ErrorResponse, "description": description}
    for status, description in {
        400: "Bad image or request (empty, undecodable, truncated or too small).",
        401: "Missing or wrong API key (only when the server is configured with one).",
        413: "Body larger than the byte limit, or an image header claiming more pixels than the pixel limit.",
        415: "Content type is neither multipart/form-data nor an image.",
        422: "Invalid parameters (e.g. the FoV circle), or fov_not_found: require_fov and no fisheye border found.",
        408: "The request body did not arrive within the body timeout (the connection is closed).",
        429: "Queue, request memory or body buffer full; retry after the Retry-After header's seconds.",
        503: "Not ready (warming up, inference stalled, or shutting down).",
        504: "The request's deadline passed before inference.",
    }.items()
}


# --- request parsing -----------------------------------------------------------------------------


async def _read_upload(form: Any, name: str, required: bool) -> bytes | None:
    part = form.get(name)
    if part is None:
        if required:
            raise ServiceError(ErrorCode.MISSING_IMAGE, f"multipart body has no {name!r} file field")
        return None
    if not isinstance(part, UploadFile):
        raise ServiceError(ErrorCode.BAD_REQUEST, f"multipart field {name!r} must be a file, not a text value")
    data = await part.read()
    if not data and not required:  # an empty ground truth would score nothing without a word
        raise ServiceError(ErrorCode.EMPTY_BODY, f"the {name!r} field is empty; attach the file or leave it out")
    return data


async def parse_complete_request(
    request: Request, core: ServingCore, request_id: str, charge: BodyCharge
) -> CompletionRequest:
    """A multipart form or a raw image body → a transport-neutral :class:`CompletionRequest`."""
    content_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
    is_multipart = content_type == "multipart/form-data"
    if content_type and not is_multipart and not content_type.startswith(RAW_IMAGE_TYPES):
        raise ServiceError(
            ErrorCode.UNSUPPORTED_MEDIA_TYPE,
            f"content type {content_type!r} is not accepted; send multipart/form-data with an 'image' file "
            "field, or the image bytes with Content-Type image/png (or image/jpeg, application/octet-stream)",
        )
    options = parse_options(request.query_params)
    if not is_multipart or options.model_fields_set >= FOV_FIELDS:  # else form fields may complete the circle
        options.fov_circle()  # cheap checks before reading the body
    options.outputs(accepted_image_format(request))
    body = await read_request_body(request, core, charge)
    if not body:
        raise ServiceError(ErrorCode.EMPTY_BODY, "the request body is empty; send an image")
    gt_image = gt_label = None
    if is_multipart:

        async def replay() -> Message:
            return {"type": "http.request", "body": body, "more_body": False}

        try:
            form = await Request(request.scope, replay).form(max_files=4, max_fields=MAX_FORM_FIELDS)
        except StarletteHTTPException as exc:  # the form parser's own refusals (too many fields or files)
            raise ServiceError(ErrorCode.BAD_REQUEST, f"multipart form refused: {exc.detail}") from None
        try:
            image = await _read_upload(form, "image", required=True)
            gt_image = await _read_upload(form, "gt_image", required=False)
            gt_label = await _read_upload(form, "gt_label", required=False)
            from_query = {name: getattr(options, name) for name in options.model_fields_set}
            options = parse_options(form, "form field", UPLOAD_FIELDS).model_copy(update=from_query)
        finally:
            await form.close()
        if not image:
            raise ServiceError(ErrorCode.EMPTY_BODY, "the 'image' field is empty; attach the image file")
    else:
        image = body
    return CompletionRequest(
        image=image,
        fov_circle=options.fov_circle(),
        gt_image=gt_image or None,
        gt_label=gt_label or None,
        outputs=options.outputs(accepted_image_format(request)),
        camera_id=options.camera_id or None,
        reset_camera=options.reset_camera,
        require_fov=options.require_fov,
        request_id=request_id,
    )


def accepted_image_format(request: Request) -> str | None:
    """The completed-image format an ``Accept`` header prefers to JSON (image bytes alone), else None.

    q-values count (``service.http.accept``); a header that names only image types we cannot produce is
    refused (400) rather than answered with JSON the caller did not ask for.
    """
    accept = ", ".join(request.headers.getlist("accept"))  # several Accept headers are one list (RFC 9110 §5.3)
    try:
        return negotiated_image_format(accept)
    except NotAcceptable:
        raise ServiceError(
            ErrorCode.BAD_REQUEST,
            f"Accept: {accept[:200]} accepts neither JSON nor an image type this service produces; accept "
            "image/png, image/jpeg, image/webp or application/json",
        ) from None


def _b64(data: bytes | None) -> str | None:
    return base64.b64encode(data).decode("ascii") if data is not None else None


def completion_response(result: CompletionResult) -> CompletionResponse:
    c = result.fov_circle
    outputs = result.outputs
    as_png = outputs.completed_image_format == "png"
    return CompletionResponse(
        request_id=result.request_id,
        width=result.width,
        height=result.height,
        fov_circle=FovCircleOut(cx=c.cx, cy=c.cy, r=c.r),
        completed_image_png=(_b64(outputs.completed_image_png) or "") if as_png else "",
        completed_image_format=outputs.completed_image_format,
        completed_image=None if as_png else _b64(outputs.completed_image_png),
        label_png=_b64(result.outputs.label_png),
        label_color_png=_b64(result.outputs.label_color_png),
        confidence_png=_b64(result.outputs.confidence_png),
        source_png=_b64(result.outputs.source_png),
        metrics=result.metrics,
    )


# --- statuses ------------------------------------------------------------------------------------


# --- metrics middleware --------------------------------------------------------------------------
class RequestMetricsMiddleware:
    """Counts and times every response the core's request handling did not already count."""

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
            state = scope.get("state", {})
            if not state.get("observed"):  # inference routes are counted by ServingCore.handling
                route = scope.get("route")
                path = getattr(route, "path", None) or "unmatched"
                elapsed = time.perf_counter() - started
                self.core.metrics.observe_request(route_label(scope["method"], path), status, elapsed)
                level = logging.INFO if status >= 500 else logging.DEBUG
                fields = {"transport": "http", "route": path, "status": status, "latency_ms": round(elapsed * 1000, 2)}
                if "request_id" in state:
                    fields["request_id"] = state["request_id"]
                log.log(level, "%s %s %d %.1f ms", scope["method"], scope["path"], status, elapsed * 1000, extra=fields)


# --- the app -------------------------------------------------------------------------------------
async def _complete_admitted(request: Request, core: ServingCore, handled: RequestHandling) -> Response:
    """Read, run and answer one /complete request that holds an admission slot."""
    charge = BodyCharge(core.body_buffer)  # the body costs buffer, not an inference slot, while it arrives
    try:
        completion_request = await parse_complete_request(request, core, handled.request_id, charge)
        image_only = accepted_image_format(request) is not None
        completion_request.deadline = core.deadline_after(None)
        # once admitted, the body is part of the request's footprint: the buffer has it back
        result = await run_until_disconnect(request, handled.complete(completion_request, admitted=charge.release))
    finally:
        charge.release()
    headers = {
        "X-Request-Id": result.request_id,
        "X-Batch-Size": str(result.metrics.batch_size),
        "X-FoV-Source": result.metrics.fov_source,  # "fallback": no FoV border found, the inscribed circle assumed
    }
    if handled.trace is not None:
        headers[TRACE_RESPONSE_HEADER] = handled.trace.traceresponse
    if image_only:
        media_type = MEDIA_TYPES[result.outputs.completed_image_format]
        return Response(result.outputs.completed_image_png, media_type=media_type, headers=headers)
    return Response(completion_response(result).model_dump_json(), media_type="application/json", headers=headers)


_HTTP_CODES = {400: "bad_request", 404: "not_found", 405: "method_not_allowed", 413: "body_too_large"}


def create_app(core: ServingCore) -> FastAPI:
    # FastAPIOffline serves /docs and /redoc with Swagger UI and ReDoc from its package, not a CDN: a site without
    # internet (a fleet depot) still gets the docs; under /static/ they are open like the demo page's assets.
    app = FastAPIOffline(
        static_url="/static/api-docs",
        favicon_url="/static/favicon.svg",
        title="FishDreamer Serving",
        description="Fisheye semantic completion: texture outpainting and segmentation beyond the FoV.",
        version="1.0",
    )
    app.state.core = core
    app.add_middleware(HeadAsGetMiddleware)  # innermost: auth and metrics see the request as sent
    app.add_middleware(AmbiguousFramingMiddleware)  # before auth: a smuggling shape is refused whoever sends it
    if core.settings.api_key is not None:  # added first, so the metrics middleware around it counts the 401s
        app.add_middleware(HttpApiKeyMiddleware, api_key=core.settings.api_key.get_secret_value())
    app.add_middleware(RequestMetricsMiddleware, core=core)

    @app.exception_handler(ServiceError)
    async def _service_error(request: Request, exc: ServiceError) -> JSONResponse:
        response = error_response(exc, getattr(request.state, "request_id", None))
        if getattr(request.state, "close_connection", False):  # refused before its body was all read
            response.headers["Connection"] = "close"
        if exc.code is ErrorCode.UNSUPPORTED_MEDIA_TYPE and request.headers.get("content-encoding"):
            response.headers["Accept-Encoding"] = content_encoding.ACCEPT_ENCODING  # RFC 7694
        return response

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(_: Request, exc: StarletteHTTPException) -> JSONResponse:
        code = _HTTP_CODES.get(exc.status_code, f"http_{exc.status_code}")
        headers = dict(exc.headers or {})  # e.g. a 405's Allow
        if "Allow" in headers:
            headers["Allow"] = allowed_methods(headers["Allow"])
        return JSONResponse({"error": code, "detail": str(exc.detail)}, status_code=exc.status_code, headers=headers)

    @app.exception_handler(RequestValidationError)
    async def _validation_error(_: Request, exc: RequestValidationError) -> JSONResponse:
        problems = "; ".join(f"{'.'.join(str(p) for p in e.get('loc', ()))}: {e.get('msg')}" for e in exc.errors())
        return JSONResponse({"error": ErrorCode.INVALID_REQUEST.value, "detail": problems}, status_code=422)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        return error_response(classify(exc), getattr(request.state, "request_id", None))

    @app.post(
        "/complete",
        response_model=CompletionResponse,
        responses={
            200: {"content": {"image/png": {}}, "description": "JSON, or the completed PNG with Accept: image/png."},
            **ERROR_RESPONSES,
        },
        openapi_extra=COMPLETE_OPENAPI,
        summary="Complete one fisheye frame beyond its field of view",
    )
    async def complete(request: Request) -> Response:
        # A full server refuses before reading the body; the slot lasts until the answer is built.
        with handling(request, core, "/complete") as handled:
            return await _complete_admitted(request, core, handled)

    @app.get("/healthz", summary="Liveness: the process is up")
    async def healthz() -> dict[str, str]:
        return {"status": "ok", "state": core.state.value}

    @app.get("/readyz", summary="Readiness: warmed up and accepting", responses={503: {"model": ErrorResponse}})
    async def readyz() -> Response:
        if not core.ready:
            return error_response(classify(NotReadyError(core.state)))
        return JSONResponse({"status": "ready"})

    @app.get("/v1/model", response_model=ModelInfoResponse, summary="Model metadata", responses={503: {}})
    async def model_info() -> Response:
        try:
            return JSONResponse(core.model_info())
        except NotReadyError as exc:
            return error_response(classify(exc))

    @app.get("/metrics", summary="Prometheus metrics", response_class=Response)
    async def metrics() -> Response:
        return Response(core.metrics.render(), media_type=core.metrics.content_type)

    app.include_router(create_router(core))
    app.include_router(camera_http.create_router(core.cameras))
    _include_web_demo(app)
    return app


def _include_web_demo(app: FastAPI) -> None:
    try:
        from service.http import web
    except ModuleNotFoundError as exc:
        if exc.name != "service.http.web":
            raise
        return
    app.include_router(web.router)
