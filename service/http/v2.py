"""KServe v2 / Triton REST routes on the HTTP port: thin translation onto :mod:`service.core.v2_contract`.

JSON tensors and the binary tensor data extension (``Inference-Header-Content-Length``,
``binary_data_size``, ``binary_data`` / ``binary_data_output``). A JSON BYTES element is text, so
``IMAGE`` in JSON is the base64 text of the encoded image, and PNG outputs in JSON come back as
base64 text too. Errors are ``{"error": "..."}``. A body sent with ``Content-Encoding: gzip`` or ``deflate``
(tritonclient's ``request_compression_algorithm``) is inflated first, within the body limit
(:mod:`service.http.content_encoding`).
"""

from __future__ import annotations

import asyncio
import base64
import binascii
import functools
import json
import re
from typing import Any

import numpy as np
from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, Field, ValidationError

from service.core import v2_contract as v2
from service.core.errors import ErrorCode, ServiceError
from service.core.serving import NotReadyError, ServingCore, classify
from service.http import content_encoding
from service.http.handling import (
    HTTP_STATUS,
    BodyCharge,
    error_response,
    handling,
    read_request_body,
    run_until_disconnect,
)

HEADER_LENGTH = "inference-header-content-length"
HEADER_LENGTH_PATTERN = re.compile(r"[0-9]{1,12}")

# The protocol answers a caller's mistake with 400 (our /complete distinguishes 413 / 422).
V2_HTTP_STATUS: dict[ErrorCode, int] = {
    **HTTP_STATUS,
    ErrorCode.INVALID_FOV_CIRCLE: 400,
    ErrorCode.FOV_NOT_FOUND: 422,
    ErrorCode.INVALID_REQUEST: 400,
    ErrorCode.IMAGE_TOO_LARGE: 400,
}


def v2_status_of(code: ErrorCode | None) -> int:
    return 200 if code is None else V2_HTTP_STATUS[code]


def v2_error(error: ServiceError, request_id: str | None = None) -> JSONResponse:
    return error_response(error, request_id, V2_HTTP_STATUS[error.code], {"error": error.detail})


# --- the JSON request (validated by pydantic; its data checked by the contract) ------------------
class InputJson(BaseModel):
    name: str
    datatype: str
    shape: list[int]
    parameters: dict[str, Any] = Field(default_factory=dict)
    data: Any = None


class OutputJson(BaseModel):
    name: str
    parameters: dict[str, Any] = Field(default_factory=dict)


class InferRequestJson(BaseModel):
    id: str = ""
    parameters: dict[str, Any] = Field(default_factory=dict)
    inputs: list[InputJson]
    outputs: list[OutputJson] = Field(default_factory=list)


class ErrorJson(BaseModel):
    error: str = Field(description="What went wrong and what to do about it.")


V2_ERRORS: dict[int | str, dict[str, Any]] = {
    status: {"model": ErrorJson, "description": description}
    for status, description in {
        400: "Bad request: a tensor, parameter or image that breaks the model contract (the message says which).",
        401: "Missing or wrong API key (only when the server is configured with one).",
        404: "Unknown model or version (the model is 'fishdreamer', version '1').",
        413: "Body larger than the byte limit (a gzip / deflate body: once inflated).",
        415: "Content-Encoding other than gzip, deflate or identity (Accept-Encoding names those accepted).",
        429: "Queue full (a batch of N elements needs N free slots); retry after Retry-After seconds.",
        503: "Not ready (warming up, inference stalled, or shutting down).",
        504: "The request's deadline passed before inference.",
    }.items()
}
INFER_OPENAPI = {
    "requestBody": {
        "required": True,
        "description": "The inference request JSON; with Inference-Header-Content-Length, binary tensor data follows.",
        "content": {
            "application/json": {
                "schema": {
                    "type": "object",
                    "required": ["inputs"],
                    "properties": {
                        "id": {"type": "string"},
                        "parameters": {"type": "object"},
                        "inputs": {"type": "array", "items": InputJson.model_json_schema()},
                        "outputs": {"type": "array", "items": OutputJson.model_json_schema()},
                    },
                }
            },
            "application/octet-stream": {"schema": {"type": "string", "format": "binary"}},
        },
    }
}


def _documented(*statuses: int) -> dict[int | str, dict[str, Any]]:
    return {status: V2_ERRORS[status] for status in statuses}


def _flatten(values: Any) -> list[Any]:
    if not isinstance(values, list):
        return [values]
    flat: list[Any] = []
    for value in values:
        flat.extend(_flatten(value))
    return flat


def _json_bytes_element(name: str, index: int, value: Any) -> bytes:
    if not isinstance(value, str):
        raise v2.bad_request(f"input {name} element {index}: a JSON BYTES element must be a string")
    try:
        return base64.b64decode(value, validate=True)
    except (binascii.Error, ValueError):
        raise v2.bad_request(
            f"input {name} element {index} is not base64 text: in JSON, send each image as base64 of its "
            "encoded bytes, or send it as binary data (parameter binary_data_size)"
        ) from None


# A request to this model holds a few values per image (its base64 text, FOV_CIRCLE's 3 numbers) and a few
# parameters: past this many, JSON would expand ~30x in memory while parsed, so it is refused unparsed.
MAX_JSON_VALUES = 16384
# What parsing holds beside the body, charged to the body buffer meanwhile: the base64 text and its decoded bytes.
JSON_EXPANSION = 2


def check_json_size(document: bytes) -> None:
    """400 before parsing when the JSON holds more values than any request to this model (a C-speed count)."""
    values = document.count(b",") + document.count(b"[") + document.count(b"{")  # an upper bound on values
    if values > MAX_JSON_VALUES:
        raise v2.bad_request(
            f"the inference request JSON holds up to {values} values; at most {MAX_JSON_VALUES} are accepted "
            "(images as base64 text, FOV_CIRCLE as 3 numbers each): send large tensors as binary data"
        )


def check_input_headers(tensors: list[InputJson]) -> None:
    """400 for an unknown, repeated or mistyped input, or a bad binary_data_size, before any data is decoded.

    Otherwise decoding an input's data first would answer with what its data lack (not base64 text, not FP32
    numbers) rather than what to fix: its name or its datatype.
    """
    v2.check_input_names([(tensor.name, tensor.datatype) for tensor in tensors])
    for tensor in tensors:
        size = tensor.parameters.get("binary_data_size")
        if size is not None and (not isinstance(size, int) or isinstance(size, bool) or size < 0):
            raise v2.bad_request(
                f"input {tensor.name}: parameter binary_data_size must be a non-negative integer "
                f"(the byte count of its binary data after the JSON), got {repr(size)[:40]}"
            )


def parse_infer_body(body: bytes, header_length: str | None, model_name: str, model_version: str) -> v2.InferRequest:
    """The JSON header (and binary tensor data after it) → an :class:`~service.core.v2_contract.InferRequest`.

    Work proportional to the body: callers run it on a thread, never on the event loop.
    """
    json_size = len(body)
    if header_length is not None:
        # ASCII digits only: str.isdigit() also passes "²", which int() then refuses
        if not HEADER_LENGTH_PATTERN.fullmatch(header_length) or int(header_length) > len(body):
            raise v2.bad_request(
                f"Inference-Header-Content-Length {header_length!r} is not a byte count within the "
                f"{len(body)}-byte body"
            )
        json_size = int(header_length)
    check_json_size(body[:json_size])
    try:
        document = InferRequestJson.model_validate_json(body[:json_size])
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(str(p) for p in e['loc']) or 'body'}: {e['msg']}" for e in exc.errors())
        raise v2.bad_request(f"the inference request JSON is not valid: {problems}") from None
    check_input_headers(document.inputs)  # names, datatypes and sizes of all before any input's data
    binary = memoryview(body)[json_size:]
    offset = 0
    inputs = []
    for tensor in document.inputs:
        size = tensor.parameters.get("binary_data_size")
        if size is not None:
            if offset + size > len(binary):
                raise v2.bad_request(
                    f"input {tensor.name}: binary_data_size {size!r} runs past the body's "
                    f"{len(binary) - offset} remaining binary bytes"
                )
            inputs.append(
                v2.tensor_from_raw(tensor.name, tensor.datatype, tensor.shape, bytes(binary[offset : offset + size]))
            )
            offset += size
        elif tensor.data is None:
            raise v2.bad_request(f"input {tensor.name} has neither data nor parameter binary_data_size")
        elif tensor.datatype == "BYTES":
            values = [_json_bytes_element(tensor.name, i, v) for i, v in enumerate(_flatten(tensor.data))]
            inputs.append(v2.tensor_from_list(tensor.name, tensor.datatype, tensor.shape, values))
        else:
            inputs.append(v2.tensor_from_list(tensor.name, tensor.datatype, tensor.shape, _flatten(tensor.data)))
    if offset != len(binary):
        raise v2.bad_request(
            f"{len(binary) - offset} bytes of binary data after the JSON belong to no input; "
            "each binary input needs parameter binary_data_size"
        )
    return v2.InferRequest(
        model_name=model_name,
        model_version=model_version,
        id=document.id,
        parameters=document.parameters,
        inputs=inputs,
        outputs=[v2.RequestedOutput(o.name, o.parameters) for o in document.outputs],
    )


def _parse_and_plan(
    body: bytes, header_length: str | None, name: str, version: str, max_batch_size: int
) -> tuple[v2.InferRequest, v2.InferPlan]:
    infer_request = parse_infer_body(body, header_length, name, version)
    return infer_request, v2.plan_request(infer_request, max_batch_size)


def infer_response(response: v2.InferResponse, request: v2.InferRequest) -> Response:
    """JSON, with the outputs asked for as binary data after it (Inference-Header-Content-Length)."""
    binary_default = request.parameters.get("binary_data_output") is True
    asked = {o.name: o.parameters.get("binary_data", binary_default) is True for o in request.outputs}
    outputs_json = []
    chunks = []
    for tensor in response.outputs:
        entry: dict[str, Any] = {"name": tensor.name, "datatype": tensor.datatype, "shape": tensor.shape}
        if asked.get(tensor.name, binary_default):
            raw = v2.tensor_to_raw(tensor)
            entry["parameters"] = {"binary_data_size": len(raw)}
            chunks.append(raw)
        elif tensor.datatype == "BYTES":
            entry["data"] = [base64.b64encode(element).decode("ascii") for element in tensor.data]
        else:
            entry["data"] = np.asarray(tensor.data).reshape(-1).tolist()
        outputs_json.append(entry)
    header = json.dumps(
        {
            "model_name": response.model_name,
            "model_version": response.model_version,
            "id": response.id,
            "parameters": response.parameters,
            "outputs": outputs_json,
        },
        separators=(",", ":"),
    ).encode()
    headers = {"X-Request-Id": str(response.parameters.get("request_id", ""))}
    if not chunks:
        return Response(header, media_type="application/json", headers=headers)
    headers["Inference-Header-Content-Length"] = str(len(header))
    return Response(b"".join([header, *chunks]), media_type="application/octet-stream", headers=headers)


# --- the routes ----------------------------------------------------------------------------------
def create_router(core: ServingCore) -> APIRouter:
    router = APIRouter(prefix="/v2", tags=["KServe v2 (Open Inference Protocol)"])

    def model_info() -> dict[str, Any]:
        try:
            return core.model_info()
        except NotReadyError as exc:
            raise classify(exc) from None

    def answer(build: Any) -> Response:
        try:
            return JSONResponse(build())
        except ServiceError as error:
            return v2_error(error)

    @router.get("", summary="Server metadata: name, version, protocol extensions", responses=_documented(401))
    async def server_metadata() -> Response:
        return JSONResponse(v2.server_metadata())

    @router.get("/health/live", summary="Liveness (200 while the process serves)")
    async def live() -> Response:
        return JSONResponse({"live": True})

    @router.get(
        "/health/ready",
        summary="Readiness (200 once warmed up; 400 otherwise, as the protocol says)",
        responses=_documented(400),
    )
    async def ready() -> Response:
        if core.ready:
            return JSONResponse({"ready": True})
        return JSONResponse({"error": str(NotReadyError(core.state))}, status_code=400)

    def model_ready(name: str, version: str = "") -> Response:
        def build() -> dict[str, Any]:
            v2.check_model(name, version)
            if not core.ready:
                raise ServiceError(ErrorCode.INVALID_REQUEST, str(NotReadyError(core.state)))
            return {"name": name, "ready": True}

        return answer(build)

    def metadata(name: str, version: str = "") -> Response:
        def build() -> dict[str, Any]:
            v2.check_model(name, version)
            return v2.model_metadata(model_info())

        return answer(build)

    def config(name: str, version: str = "") -> Response:
        def build() -> dict[str, Any]:
            v2.check_model(name, version)
            return v2.model_config(model_info())

        return answer(build)

    async def infer(request: Request, name: str, version: str, path: str) -> Response:
        try:
            with handling(request, core, path, status_of=v2_status_of) as handled:
                v2.check_model(name, version)  # before the body is read
                charge = BodyCharge(core.body_buffer)  # a slow upload costs buffer, not a slot, while it arrives
                try:
                    body = await read_request_body(request, core, charge)
                    charge.add(JSON_EXPANSION * len(body))  # parsed, it is held twice more until admitted
                    infer_request, plan = await asyncio.to_thread(
                        _parse_and_plan, body, request.headers.get(HEADER_LENGTH), name, version, core.max_batch_size
                    )
                    handled.admit_frames(len(plan.frames))  # N elements take N of the max_queue slots
                    deadline = core.deadline_after(plan.timeout_s)
                    for frame in plan.frames:
                        frame.deadline = deadline
                    complete = functools.partial(handled.complete, admitted=charge.release)
                    results = await run_until_disconnect(request, v2.run_frames(complete, plan.frames))
                finally:
                    charge.release()
                return infer_response(v2.build_response(infer_request, plan, results), infer_request)
        except ServiceError as error:
            response = v2_error(error, error.request_id)
            if getattr(request.state, "close_connection", False):  # refused before its body was all read
                response.headers["Connection"] = "close"
            if error.code is ErrorCode.UNSUPPORTED_MEDIA_TYPE:
                response.headers["Accept-Encoding"] = content_encoding.ACCEPT_ENCODING  # RFC 7694
            return response

    for prefix, versioned in (("/models/{name}", False), ("/models/{name}/versions/{version}", True)):
        suffix = " (one version)" if versioned else ""
        errors = _documented(401, 404, 503)
        router.add_api_route(
            prefix, metadata, methods=["GET"], summary=f"Model metadata: tensors{suffix}", responses=errors
        )
        router.add_api_route(
            f"{prefix}/ready",
            model_ready,
            methods=["GET"],
            summary=f"Model readiness{suffix}",
            responses=_documented(400, 401, 404),
        )
        router.add_api_route(
            f"{prefix}/config", config, methods=["GET"], summary=f"Triton model config{suffix}", responses=errors
        )

    infer_responses: dict[int | str, dict[str, Any]] = {
        200: {"content": {"application/octet-stream": {}}, "description": "JSON, or JSON + binary tensor data."},
        **V2_ERRORS,
    }

    @router.post(
        "/models/{name}/infer",
        summary="Inference: JSON or binary tensors",
        responses=infer_responses,
        openapi_extra=INFER_OPENAPI,
    )
    async def infer_latest(request: Request, name: str) -> Response:
        return await infer(request, name, "", "/v2/models/{name}/infer")

    @router.post(
        "/models/{name}/versions/{version}/infer",
        summary="Inference on one version",
        responses=infer_responses,
        openapi_extra=INFER_OPENAPI,
    )
    async def infer_version(request: Request, name: str, version: str) -> Response:
        return await infer(request, name, version, "/v2/models/{name}/versions/{version}/infer")

    return router
